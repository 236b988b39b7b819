"""Per-vehicle flight-mode machine with a PX4 and an ArduPilot personality.

It decides, from commands and setpoint streams, what the vehicle's control mode is
(``sitl_mock.vehicle``: IDLE, ATTITUDE, TORQUE, POSITION, CLIMB_RATE) and what it tracks. It
knows nothing of sockets: the fleet hands it decoded messages and simulated time.

Behaviour copied from the real autopilots (DESIGN.md s5, s8):
- PX4 refuses OFFBOARD unless setpoints have been streaming (> 2 Hz for > 1 s); when they
  stop for COM_OF_LOSS_T it runs COM_OBL_RC_ACT (hold or land).
- ArduPilot GUIDED reads SET_ATTITUDE_TARGET thrust as a climb rate (0.5 = hold) unless
  GUID_OPTIONS bit 3 is set; after GUID_TIMEOUT without setpoints it levels and holds.
- The thrust curve hovers at MPC_THR_HOVER on PX4 (0.5); ArduPilot hovers near 0.36 while its
  MOT_THST_HOVER parameter says 0.39, as the real ArduPilot SITL does (with ``attitude:
  autopilot`` the curve is the autopilot's own, ``sitl_mock.motors``; with the companion it is
  linear through that hover).
- Arming is refused until the estimate is valid (``sitl_mock.readiness``).
- With ``attitude: autopilot`` a setpoint reaches the attitude loop ``setpoint_latency_s`` after
  it arrives (the autopilot's MAVLink receive and setpoint hand-off, and what the real SITL's
  sensor pipeline adds, in one pure delay).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from . import frames
from .personalities import TAKEOFF_ALT, Personality
from .vehicle import ATTITUDE, CLIMB_RATE, IDLE, POSITION, TORQUE

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4


@dataclass
class Setpoint:
    kind: str  # "attitude", "rates", "position", "torque"
    t: float  # simulated time it arrived
    eta_enu_flu: tuple[float, float, float] = (0.0, 0.0, 0.0)
    thrust: float = 0.0  # normalized
    pos_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)
    torque: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rates_flu: tuple[float, float, float] = (0.0, 0.0, 0.0)  # body rates, rad/s
    echo_ms: int = 0


@dataclass
class Autopilot:
    """One vehicle's autopilot. ``row`` is its index in the fleet arrays."""

    row: int
    personality: Personality
    spawn_enu: np.ndarray
    weight_n: float
    params: dict[str, float] = field(default_factory=dict)
    # the vehicle's thrust curve, thrust / weight of a throttle; None: linear through the hover
    thrust_ratio: Callable[[float], float] | None = None
    hover: float = math.nan  # the throttle that hovers (NaN: the personality's true_hover)
    setpoint_latency_s: float = 0.0
    ready_s: float = 0.0  # simulated time from which it may arm
    arm_denied_text: str = "Arming denied"
    armed: bool = False
    mode: str = ""
    stream: deque[float] = field(default_factory=lambda: deque(maxlen=64))
    setpoint: Setpoint | None = None
    statustext: list[tuple[int, str]] = field(default_factory=list)
    failsafe: str = ""
    _landed_since: float | None = None
    _takeoff_alt: float = TAKEOFF_ALT
    _stream_start: float | None = None
    _takeoff_target: tuple[float, float, float] | None = None
    _pending: deque[Setpoint] = field(default_factory=deque)  # arrived, not yet at the attitude loop

    def __post_init__(self) -> None:
        self.params = {**self.personality.params, **self.params, self.personality.sysid_param: self.row + 1.0}
        self.mode = self.personality.hold if self.personality.name == "px4" else "STABILIZE"
        if math.isnan(self.hover):
            self.hover = self.personality.true_hover

    # ------------------------------------------------------------------ what it reports
    @property
    def custom_mode(self) -> int:
        return self.personality.modes[self.mode]

    def say(self, severity: int, text: str) -> None:
        self.statustext.append((severity, text))  # longer than 50 bytes: sent in chunks

    # ------------------------------------------------------------------ inputs
    def on_setpoint(self, sp: Setpoint) -> None:
        """A setpoint arrives: it counts for the stream rules now and is followed once the
        setpoint latency has passed."""
        if not self.stream or sp.t - self.stream[-1] >= 0.5:
            self._stream_start = sp.t  # a new stream (the first, or after a gap)
        self.stream.append(sp.t)
        if self.setpoint_latency_s > 0.0 and sp.kind in ("attitude", "rates"):
            self._pending.append(sp)
        else:  # torque goes to the mixer as it comes, a position to the position loop
            self._pending.clear()  # the newest setpoint wins
            self._follow(sp)

    def _follow(self, sp: Setpoint) -> None:
        if self.failsafe == "guided timeout":
            self.failsafe = ""  # Copter resumes on the next target
            self.say(6, "Guided: setpoints resumed")
        if sp.kind in ("attitude", "rates") and math.isnan(sp.thrust):  # throttle ignored
            prev = self.setpoint
            sp.thrust = prev.thrust if prev is not None and not math.isnan(prev.thrust) else self.hover
        self.setpoint = sp

    def _follow_due(self, t: float) -> None:
        while self._pending and self._pending[0].t + self.setpoint_latency_s <= t + 1e-9:
            self._follow(self._pending.popleft())

    def streaming(self, t: float) -> bool:
        """PX4's rule: an unbroken stream (no gap of 0.5 s or more: faster than 2 Hz) that
        started more than a second ago, its last setpoint fresh."""
        last = self.stream[-1] if self.stream else None
        return (
            last is not None
            and self._stream_start is not None
            and t - last < 0.5
            and t - self._stream_start > 1.0
        )

    def arm(self, on: bool, landed: bool, force: bool = False, t: float = math.inf) -> int:
        """Arm or disarm at simulated time t (arming waits for a valid estimate, ``ready_s``)."""
        if on == self.armed:
            return ACCEPTED
        if on and t < self.ready_s - 1e-9:
            self.say(2, self.arm_denied_text)
            return DENIED
        if not landed and not force:  # arming or disarming in the air needs the force code
            return DENIED
        self.armed = on
        self._landed_since = None
        self.say(6, "Armed" if on else "Disarmed")
        return ACCEPTED

    def set_mode(self, name: str, t: float, landed: bool) -> int:
        p = self.personality
        if name not in p.modes:
            return DENIED
        if name == "OFFBOARD" and not self.streaming(t):
            self.say(4, "Offboard denied: no setpoint stream")
            return DENIED
        if name == p.takeoff == "AUTO.TAKEOFF" and not self.armed:
            return DENIED
        if name != self.mode:
            self.say(6, f"Mode {name}")
        self.mode = name
        self.failsafe = ""
        return ACCEPTED

    def takeoff(self, alt: float, t: float, landed: bool) -> int:
        if not self.armed:
            return DENIED
        if self.personality.name == "ardupilot" and self.mode not in ("GUIDED", "GUIDED_NOGPS"):
            return DENIED
        self._takeoff_alt = (
            alt if alt > 0.0 and math.isfinite(alt) else self.params.get("MIS_TAKEOFF_ALT", 2.5)
        )
        self._takeoff_target = (math.nan, math.nan, self._takeoff_alt)
        if self.personality.name == "px4":
            self.mode = "AUTO.TAKEOFF"
            self.say(6, "Takeoff")
        else:  # ArduPilot climbs in GUIDED until a new target arrives
            self._pending.clear()
            self.setpoint = Setpoint("position", t, pos_enu=self._takeoff_target)
        return ACCEPTED

    # ------------------------------------------------------------------ the clock
    def update(self, t: float, landed: bool, crashed: bool, pos_enu: np.ndarray) -> None:
        """Timeouts and transitions at simulated time t."""
        if self._pending:
            self._follow_due(t)
        if crashed and self.armed:
            self.armed = False
            self.failsafe = "crash"
            self.say(2, "Crash detected: disarmed")
        self._check_setpoint_loss(t)
        self._check_landed(t, landed)
        if self.mode == "AUTO.TAKEOFF" and pos_enu[2] >= self.spawn_enu[2] + self._takeoff_alt - 0.2:
            self.mode = "AUTO.LOITER"
            self.say(6, "Takeoff complete")

    def _check_setpoint_loss(self, t: float) -> None:
        sp = self.setpoint
        if not self.armed or sp is None or (sp.kind == "position" and self.personality.name == "ardupilot"):
            return
        if self.mode == "OFFBOARD":
            if t - sp.t > self.params["COM_OF_LOSS_T"]:
                action = int(self.params["COM_OBL_RC_ACT"])
                self.mode = "AUTO.LAND" if action == 4 else "AUTO.LOITER"
                self.failsafe = "offboard lost"
                self.say(4, f"Failsafe: offboard lost, {'land' if action == 4 else 'hold'}")
        elif (
            self.mode in ("GUIDED", "GUIDED_NOGPS")
            and sp.kind == "attitude"
            and t - sp.t > self.params["GUID_TIMEOUT"]
            and self.failsafe != "guided timeout"
        ):
            self.failsafe = "guided timeout"
            self.say(4, "Guided: setpoint timeout, holding")

    def _check_landed(self, t: float, landed: bool) -> None:
        landing = self.mode in ("AUTO.LAND", "LAND")
        if not (self.armed and landed and landing):
            self._landed_since = None
            return
        if self._landed_since is None:
            self._landed_since = t
        elif t - self._landed_since > 0.5:
            self.armed = False
            self._landed_since = None
            self.say(6, "Landing detected: disarmed")

    # ------------------------------------------------------------------ the output
    def thrust_n(self, normalized: float) -> float:
        """The vehicle's thrust curve (a fresh vehicle's): linear through the hover throttle
        unless the autopilot path gives its own."""
        d = max(0.0, min(1.0, normalized))
        if self.thrust_ratio is not None:
            return self.weight_n * self.thrust_ratio(d)
        return self.weight_n * d / self.hover

    def control(self, pos_enu: np.ndarray, yaw: float) -> tuple[int, dict[str, object]]:
        """The fleet control mode for this vehicle and what it tracks."""
        if not self.armed:
            return IDLE, {}
        sp = self.setpoint
        if self.mode in ("AUTO.LAND", "LAND"):
            return POSITION, {"land": True}
        if self.mode == "AUTO.TAKEOFF" and self._takeoff_target is not None:
            return POSITION, {"target": self._takeoff_target}  # streamed setpoints wait
        offboard = self.mode in ("OFFBOARD", "GUIDED", "GUIDED_NOGPS")
        if not offboard or sp is None or self.failsafe:
            return POSITION, {"hold": True}
        if sp.kind == "position":
            return POSITION, {"target": sp.pos_enu}
        if sp.kind == "torque":
            return TORQUE, {"torque": sp.torque, "thrust": self.thrust_n(sp.thrust)}
        if sp.kind == "rates":
            return ATTITUDE, {
                "rates": sp.rates_flu,
                "thrust": self.thrust_n(sp.thrust),
                "throttle": sp.thrust,
            }
        ap_climb = self.personality.name == "ardupilot" and not int(self.params["GUID_OPTIONS"]) & 8
        if ap_climb:
            climb = (sp.thrust - 0.5) * 2.0 * self.params["PILOT_SPEED_UP"] / 100.0
            return CLIMB_RATE, {"eta": sp.eta_enu_flu, "climb": climb}
        return ATTITUDE, {"eta": sp.eta_enu_flu, "thrust": self.thrust_n(sp.thrust), "throttle": sp.thrust}


def setpoint_from_attitude_target(msg: object, t: float) -> Setpoint | None:
    """SET_ATTITUDE_TARGET -> Setpoint, or None if it is nonsense (counted by the caller).

    The quaternion rotates LOCAL_NED into BODY_FRD and must be unit length within 1e-3
    (ArduPilot's rule). With the attitude ignored (type_mask bit 7) the body rates are the
    setpoint, all three of them (all used or all ignored); the vehicle integrates them into
    the attitude its companion loop tracks. With the throttle ignored (bit 6) the last thrust
    is kept.
    """
    q = [float(c) for c in msg.q]  # type: ignore[attr-defined]
    thrust = float(msg.thrust)  # type: ignore[attr-defined]
    type_mask = int(msg.type_mask)  # type: ignore[attr-defined]
    if type_mask & 0x40:  # ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE: keep the last thrust
        thrust = 0.5
    elif not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
        return None
    echo = int(msg.time_boot_ms)  # type: ignore[attr-defined]
    if type_mask & 0x80:  # ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
        rates = [float(msg.body_roll_rate), float(msg.body_pitch_rate), float(msg.body_yaw_rate)]  # type: ignore[attr-defined]
        if type_mask & 0x07 or not all(math.isfinite(r) and abs(r) <= 20.0 for r in rates):
            return None
        flu = (rates[0], -rates[1], -rates[2])
        sp = Setpoint("rates", t, rates_flu=flu, thrust=thrust, echo_ms=echo)
    else:
        norm = math.sqrt(sum(c * c for c in q))
        if not math.isfinite(norm) or abs(norm - 1.0) > 1e-3:
            return None
        r = frames.rot_of_quat(np.array(q) / norm)
        eta = frames.euler_ned_frd_to_enu_flu(*frames.euler_of(r))
        sp = Setpoint("attitude", t, eta_enu_flu=eta, thrust=thrust, echo_ms=echo)
    if type_mask & 0x40:
        sp.thrust = math.nan  # filled in from the previous setpoint by on_setpoint
    return sp
