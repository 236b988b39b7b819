"""``quadlink companion``: the tracking differentiator and the attitude RISE (paper Eq. 12-14,
42-51) as their own loop beside one vehicle (DESIGN.md s1, s5).

It sits between a client and the vehicle as a MAVLink proxy (``quadlink.mavlink.proxy``): the
client's SET_ATTITUDE_TARGET stream is its setpoint, everything else passes through. It asks
the vehicle for ATTITUDE_QUATERNION at the loop rate and runs one control step per sample,
clocked by the sample's time_boot_ms (never the wall clock), answering each with one
SET_ACTUATOR_CONTROL_TARGET (group 0): roll, pitch, yaw torque normalized in FRD, and
thrust 0..1.

Frames: the law works on ZYX Euler angles in world ENU / body FLU and gives torque [N m] in
FLU (``quadlink.control.attitude``); ``quadlink.model.frames`` turns it into FRD at the wire.

Physics first (DESIGN.md s6): sampled at dt, the law's rate feedback multiplies the rate
error by 1 - (Ks + 1) dt / J each tick, and the paper's gains need >= 1 kHz. The companion
checks its gains against its rate before it runs (``check_gains``) and ships
``COMPANION_250HZ`` for the 250 Hz a MAVLink telemetry stream gives.

On setpoint loss (none for ``--loss-timeout`` of vehicle time) it does what an autopilot does
on offboard loss: level at the current yaw with hover thrust for ``--hold-s``, then the
``--loss-action`` (land, hold, none).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import select
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from quadlink.control.attitude import AttitudeRise, sampled_gain_ratio
from quadlink.control.gains import PAPER
from quadlink.control.rise import RiseGains
from quadlink.errors import FlightError, QuadlinkError
from quadlink.mavlink import proxy as mp
from quadlink.mavlink.codec import Attitude
from quadlink.mavlink.link import command_name, result_name
from quadlink.model import frames

Array = NDArray[np.float64]
Log = Callable[[str], None]

MIN_RATE_HZ = 250.0  # the fastest telemetry stream a MAVLink vehicle gives (sitl_mock caps there)
MAX_RATE_HZ = 10_000.0

# The paper's attitude gains (PAPER.attitude) scaled for a 250 Hz loop on the default airframe:
# gamma and delta x 0.2, Ks x 0.01, beta x 0.25. How they were chosen: the sampled rate
# feedback (Ks + 1) dt / J must stay below 1 to survive one tick of link delay (a torque that
# misses its tick is held one more), and the "+ 1" in the law (Ks + I) already spends 0.53 of
# it on roll at 250 Hz, so Ks can only be a small fraction of the paper's; gamma and delta,
# which set the slow poles, then came down until the whole discrete loop (``closed_loop_radius``:
# plant without its angular drag, 0 and 1 tick of delay) is stable with room to spare, for a
# 30 % lighter or 50 % heavier vehicle too, its slowest decay about 8 1/s on roll and pitch and
# 3 1/s on yaw; beta came down with them, as it integrates alongside delta. On sitl_mock's plant
# and mixer (tests/test_companion.py, on the plant and over MAVLink) it takes a 10-degree roll
# step to 90 % in 0.18-0.2 s with a 2-degree overshoot (the law feeds the raw step into its
# integral: a zero at about -gamma delta / (gamma + delta), slower than the poles) and leaves
# 0.001 degree after 2 s.
COMPANION_250HZ = RiseGains(
    lam=PAPER.attitude.lam * 0.2,  # gamma: 10, 10, 3  [1/s]
    sigma=PAPER.attitude.sigma * 0.2,  # delta: 10, 10, 4  [1/s]
    ks=PAPER.attitude.ks * 0.01,  # Ks: 0.1, 0.05, 0.1  [N m s/rad]
    beta=PAPER.attitude.beta * 0.25,  # beta: 1, 1.25, 2.5  [N m/s]
)
# The tracking differentiator's r [rad/s^2]: the paper's r_phi = 1. Stepped by forward Euler
# its x2 chatters by r dt, 0.004 rad/s at 250 Hz (sitl_mock's r = 20 would put 0.08 rad/s into
# e2, about 0.13 N m of torque noise on the rotors). The price: x2 needs 2 sqrt(step / r) to
# settle, 0.84 s for a 10-degree setpoint step, and biases the attitude by x2 / gamma meanwhile
# (about 2 degrees at worst). --td-r trades one for the other.
COMPANION_TD_R = PAPER.td_r

GAIN_SETS: dict[str, tuple[RiseGains, float]] = {
    "companion-250hz": (COMPANION_250HZ, COMPANION_TD_R),
    "paper": (PAPER.attitude, PAPER.td_r),
}

# sitl_mock's default airframe (the paper's vehicle, quadlink.plant.dynamics.Airframe). For a
# real vehicle these come from its airframe: inertia from its model or a swing test, the
# torque scales from what the vehicle's mixer makes of a normalized +-1 command.
_ARM_M = 0.2
_ROTOR_MAX_N = 1.5e-6 * 2582.0**2  # thrust_coeff * rotor_speed_max^2, about 10 N
_YAW_PER_THRUST_M = 3.1e-7 / 1.5e-6  # torque_coeff / thrust_coeff
DEFAULT_INERTIA = (7.5e-3, 7.5e-3, 1.3e-2)  # kg m^2, roll, pitch, yaw
DEFAULT_TORQUE_SCALE_RP = 2.0 * _ARM_M * _ROTOR_MAX_N  # N m at +-1 on roll and pitch (4.0)
DEFAULT_TORQUE_SCALE_YAW = 4.0 * _YAW_PER_THRUST_M * _ROTOR_MAX_N  # N m at +-1 on yaw (8.27)

STATUS_EVERY_S = 3.0  # wall clock: a status line for the operator, nothing to do with control
HEARTBEAT_EVERY_S = 1.0
REQUEST_RETRY_S = 1.0
ACTION_RETRY_S = 0.5  # vehicle time, as MAVSDK retries a command ...
ACTION_TRIES = 4  # ... 4 times in all
GAP_RESTART_S = 0.1  # a hole this long in the attitude stream restarts the law
RATE_WINDOW = 64  # samples the measured loop rate is taken over
RATE_OK = 0.8  # the stream must run at >= 80 % of --rate before torque is sent

LOSS_ACTIONS = ("land", "hold", "none")


# ---------------------------------------------------------------------- gains against rate
def closed_loop_radius(gains: RiseGains, inertia: Array, rate_hz: float, delay_ticks: int) -> Array:
    """Spectral radius (3,) per axis of the sampled attitude RISE around a constant setpoint.

    Per axis, the plant J eta'' = tau (angular drag left out: a real airframe's is unknown, and
    drag only helps) under a zero-order hold of dt = 1 / rate_hz, the law linearized
    (tanh e2 ~ e2) with its integral stepped as ``rise_step`` steps it, and the torque applied
    ``delay_ticks`` ticks late. Below 1: stable.
    """
    dt = 1.0 / rate_hz
    out = np.empty(3)
    for i in range(3):
        J = float(inertia[i])
        k1 = float(gains.ks[i]) + 1.0
        lam = float(gains.lam[i])
        c = k1 * float(gains.sigma[i]) + float(gains.beta[i])
        ad = np.array([[1.0, dt], [0.0, 1.0]])
        bd = np.array([dt * dt / 2.0, dt]) / J
        s = np.array([lam, 1.0])  # -e2 = eta_dot + lam eta
        n = 3 + delay_ticks  # eta, eta_dot, integral, torques in flight
        m = np.zeros((n, n))
        u_row = np.zeros(n)  # u_k = -(k1 + dt c) s.x_k + I_{k-1}
        u_row[:2] = -(k1 + dt * c) * s
        u_row[2] = 1.0
        m[2, :2] = -dt * c * s
        m[2, 2] = 1.0
        if delay_ticks == 0:
            m[:2, :] = np.outer(bd, u_row)
            m[:2, :2] += ad
        else:
            m[:2, :2] = ad
            m[:2, n - 1] = bd  # the oldest torque in flight is the one applied
            m[3, :] = u_row
            for j in range(4, n):
                m[j, j - 1] = 1.0
        out[i] = float(np.max(np.abs(np.linalg.eigvals(m))))
    return out


def gains_stable(gains: RiseGains, inertia: Array, rate_hz: float) -> bool:
    """Stable at rate_hz on time and with one tick of link delay, and the rate feedback's
    sampled ratio below 1 (the limit with that delay; 2 without)."""
    ratio = sampled_gain_ratio(gains.ks, inertia, rate_hz)
    if not np.all(ratio < 1.0):
        return False
    return all(np.all(closed_loop_radius(gains, inertia, rate_hz, d) < 1.0) for d in (0, 1))


def min_stable_rate(gains: RiseGains, inertia: Array) -> float | None:
    """The lowest rate [Hz, rounded up to 10] at which ``gains_stable``; None above 100 kHz."""
    rate = float(np.max((np.asarray(gains.ks) + 1.0) / np.asarray(inertia)))  # the ratio's limit
    while rate <= 100_000.0:
        if gains_stable(gains, inertia, rate):
            return math.ceil(rate / 10.0) * 10.0
        rate *= 1.02
    return None


def _triple(a: Array, fmt: str = "g") -> str:
    return "/".join(format(float(x), fmt) for x in a)


def check_gains(name: str, gains: RiseGains, inertia: Array, rate_hz: float) -> None:
    """Refuse (QuadlinkError, one line) gains that the sampled loop cannot hold at rate_hz,
    naming the gains and the rate, and saying which rate or gain set would work."""
    if gains_stable(gains, inertia, rate_hz):
        return
    ratio = sampled_gain_ratio(gains.ks, inertia, rate_hz)
    need = min_stable_rate(gains, inertia)
    fixes = [f"they need --rate >= {need:g} Hz" if need is not None else "no rate holds them"]
    others = [n for n, (g, _) in GAIN_SETS.items() if n != name and gains_stable(g, inertia, rate_hz)]
    if others:
        fixes.append(f"or use --gains {others[0]} at {rate_hz:g} Hz")
    raise QuadlinkError(
        f"--gains {name} (Ks {_triple(gains.ks)}, gamma {_triple(gains.lam)}, "
        f"delta {_triple(gains.sigma)}, beta {_triple(gains.beta)}) are unstable at --rate {rate_hz:g} Hz "
        f"on --inertia {_triple(inertia)} kg m^2: the sampled rate feedback (Ks+1) dt/J is "
        f"{_triple(ratio, '.2f')} and must stay below 1 (one tick of link delay); " + ", ".join(fixes)
    )


# ---------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class CompanionConfig:
    """Everything ``quadlink companion`` takes. Units: Hz, s, N m, kg m^2, normalized 0..1."""

    vehicle_url: str
    listen_url: str
    rate_hz: float = MIN_RATE_HZ
    gains_name: str = "companion-250hz"
    td_r: float | None = None  # None: the gain set's
    inertia: tuple[float, float, float] = DEFAULT_INERTIA
    torque_scale_rp: float = DEFAULT_TORQUE_SCALE_RP
    torque_scale_yaw: float = DEFAULT_TORQUE_SCALE_YAW
    hover_throttle: float = 0.5
    loss_timeout_s: float = 0.5
    hold_s: float = 1.0
    loss_action: str = "land"
    target_system: int | None = None
    quiet: bool = False

    def validate(self) -> None:
        """Raise QuadlinkError naming the option and what it expects."""

        def positive(option: str, value: float) -> None:
            if not (math.isfinite(value) and value > 0.0):
                raise QuadlinkError(f"{option}: expected a finite number > 0, got {value:g}")

        if not (math.isfinite(self.rate_hz) and MIN_RATE_HZ <= self.rate_hz <= MAX_RATE_HZ):
            raise QuadlinkError(
                f"--rate: expected a loop rate of {MIN_RATE_HZ:g} to {MAX_RATE_HZ:g} Hz, got {self.rate_hz:g}"
            )
        if self.gains_name not in GAIN_SETS:
            raise QuadlinkError(f"--gains: expected one of {', '.join(GAIN_SETS)}, got {self.gains_name!r}")
        if self.td_r is not None:
            positive("--td-r", self.td_r)
        if len(self.inertia) != 3:
            raise QuadlinkError(f"--inertia: expected JX,JY,JZ in kg m^2, got {len(self.inertia)} values")
        for j in self.inertia:
            positive("--inertia", j)
        positive("--torque-scale-rp", self.torque_scale_rp)
        positive("--torque-scale-yaw", self.torque_scale_yaw)
        if not (math.isfinite(self.hover_throttle) and 0.0 < self.hover_throttle < 1.0):
            raise QuadlinkError(
                f"--hover-throttle: expected the normalized thrust that holds the vehicle's weight, "
                f"between 0 and 1, got {self.hover_throttle:g}"
            )
        positive("--loss-timeout", self.loss_timeout_s)
        if not (math.isfinite(self.hold_s) and self.hold_s >= 0.0):
            raise QuadlinkError(f"--hold-s: expected a number of seconds >= 0, got {self.hold_s:g}")
        if self.loss_action not in LOSS_ACTIONS:
            raise QuadlinkError(
                f"--loss-action: expected one of {', '.join(LOSS_ACTIONS)}, got {self.loss_action!r}"
            )
        if self.target_system is not None and not 1 <= self.target_system <= 255:
            raise QuadlinkError(f"--target-system: expected a system id 1-255, got {self.target_system}")

    @property
    def gains(self) -> RiseGains:
        return GAIN_SETS[self.gains_name][0]

    @property
    def td(self) -> float:
        return self.td_r if self.td_r is not None else GAIN_SETS[self.gains_name][1]

    @property
    def torque_scale_frd(self) -> Array:
        """N m per unit of normalized command, roll, pitch, yaw (FRD and FLU alike: scales)."""
        return np.array([self.torque_scale_rp, self.torque_scale_rp, self.torque_scale_yaw])


# ---------------------------------------------------------------------- the control law
class TorqueLaw:
    """TD + attitude RISE -> normalized FRD torque: no I/O, no clock but the caller's t.

    ``step(t, eta_d, eta, eta_dot)`` takes the vehicle's time [s], the setpoint and attitude
    as ENU/FLU Euler angles [rad] and Euler rates [rad/s]; it returns the normalized torque
    (3,) in FRD (-1..1 each) and the law's torque (3,) [N m] in FLU before the limit. The
    part the limit cuts off is handed back to the law next step as its anti-windup residual.
    """

    def __init__(self, gains: RiseGains, td_r: float, torque_scale: Array) -> None:
        self.rise = AttitudeRise(gains, td_r)
        self.scale = np.asarray(torque_scale, dtype=np.float64)
        self.residual = np.zeros(3)

    def reset(self) -> None:
        """Start the law again from the next step: zero integral, e2(0) and the differentiator
        taken afresh, so its first output is zero torque."""
        self.rise.reset()
        self.residual[:] = 0.0

    def step(self, t_s: float, eta_d: Array, eta: Array, eta_dot: Array) -> tuple[Array, Array]:
        tau_flu = self.rise.update(t_s, eta_d, eta, eta_dot, self.residual)[0]
        controls = np.clip(frames.flu_to_frd(tau_flu) / self.scale, -1.0, 1.0)
        produced_flu = frames.frd_to_flu(controls * self.scale)
        self.residual[:] = tau_flu - produced_flu
        return controls, tau_flu.copy()


# ---------------------------------------------------------------------- the loop
WAITING = "waiting for setpoints"
TRACKING = "tracking"
LEVEL_HOLD = "setpoint lost: level hold"
ACTION_SENT = "setpoint lost: loss action sent"
HANDED_OVER = "setpoint lost: vehicle's own mode"


class Companion:
    """The companion loop beside one vehicle. Links open on construction (errors there are
    the user's: bad URL, busy port); ``run(should_stop)`` loops until should_stop() is true,
    then closes them."""

    def __init__(self, cfg: CompanionConfig, log: Log | None = None) -> None:
        cfg.validate()
        inertia = np.array(cfg.inertia, dtype=np.float64)
        check_gains(cfg.gains_name, cfg.gains, inertia, cfg.rate_hz)
        self.cfg = cfg
        self.log: Log = log or (lambda text: print(text, file=sys.stderr, flush=True))
        self.law = TorqueLaw(cfg.gains, cfg.td, cfg.torque_scale_frd)
        _warm_up(cfg)  # compile (or load) the kernels now, not on the first flying tick
        self.proxy = mp.Proxy(cfg.vehicle_url, cfg.listen_url, cfg.rate_hz, cfg.target_system)
        self.phase = WAITING
        self.setpoint: mp.AttitudeSetpoint | None = None
        self.thrust = cfg.hover_throttle  # the last thrust the client sent (kept if it ignores throttle)
        self.setpoint_ms: int | None = None  # vehicle time the newest setpoint arrived at
        self.vehicle_ms: int | None = None  # newest attitude stamp
        self.stamps: deque[int] = deque(maxlen=RATE_WINDOW)
        self.running_at_rate = False
        self.loss_ms = 0
        self.hold_yaw = 0.0
        self.action_tries = 0
        self.action_sent_ms = 0
        self.action_failed = False
        self.steps = 0
        self.sent = 0
        self.restarts = 0
        self.last_controls = np.zeros(4)
        self.last_tau = np.zeros(3)
        self._stream_requested_wall: float | None = None
        self._stream_acked = False
        self._slow_since_wall: float | None = None
        self._heartbeat_wall = 0.0
        self._status_wall = time.monotonic()

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        self.proxy.close()

    def __enter__(self) -> Companion:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def run(self, should_stop: Callable[[], bool]) -> None:
        cfg = self.cfg
        self.log(
            f"quadlink companion: {cfg.vehicle_url} <-> {cfg.listen_url}, attitude RISE at "
            f"{cfg.rate_hz:g} Hz (gains {cfg.gains_name}, td r {cfg.td:g}), on setpoint loss: level "
            f"{cfg.hold_s:g} s after {cfg.loss_timeout_s:g} s, then {cfg.loss_action}"
        )
        try:
            fds = self.proxy.fds()
            while not should_stop():
                with contextlib.suppress(OSError, ValueError):  # a closed link: recv() says so
                    select.select(fds, [], [], 0.02)
                self.poll_once()
        finally:
            self.close()

    def poll_once(self) -> None:
        """Drain both links once and do what arrived: setpoints, then control steps."""
        for sp in self.proxy.poll_listen():
            self._on_setpoint(sp)
        samples = self.proxy.poll_vehicle()
        for k, att in enumerate(samples):
            # Every sample steps the law (its integral is sampled as designed), but only the
            # newest of a backlog is answered: the vehicle acts on the last one anyway.
            self._on_attitude(att, answer=k == len(samples) - 1)
        self._housekeeping(time.monotonic())

    # ------------------------------------------------------------------ inputs
    def _on_setpoint(self, sp: mp.AttitudeSetpoint) -> None:
        if self.phase not in (WAITING, TRACKING):
            lost_s = (self.vehicle_ms - self.loss_ms) / 1000.0 if self.vehicle_ms is not None else 0.0
            self.log(f"quadlink companion: setpoints resumed ({lost_s:.2f} s after the loss): tracking")
            self.law.reset()  # the integrators restart on the new stream
            self.restarts += 1
        if self.phase != TRACKING:
            self.phase = TRACKING
        self.setpoint = sp
        if sp.thrust is not None:
            self.thrust = sp.thrust
        self.setpoint_ms = self.vehicle_ms  # None until the vehicle's clock is heard

    def _on_attitude(self, att: Attitude, answer: bool = True) -> None:
        t_ms = att.stamp_ms
        if self.vehicle_ms is not None and t_ms <= self.vehicle_ms:
            if self.vehicle_ms - t_ms < 1000:
                return  # a duplicate or a reordered sample: the law has moved past it
            self.log(
                f"quadlink companion: vehicle clock went back ({self.vehicle_ms} -> {t_ms} ms): rebooted?"
            )
            self.stamps.clear()
            self.running_at_rate = False
            self.setpoint_ms = t_ms if self.setpoint_ms is not None else None
            self.law.reset()
        elif self.vehicle_ms is not None and t_ms - self.vehicle_ms > GAP_RESTART_S * 1000.0:
            self.law.reset()  # a long gap: the law's step would integrate stale errors
            self.restarts += 1
        self.vehicle_ms = t_ms
        if self.setpoint is not None and self.setpoint_ms is None:
            self.setpoint_ms = t_ms
        self.stamps.append(t_ms)
        if not self.running_at_rate:
            self.running_at_rate = self._rate_ok()
            if not self.running_at_rate:
                return
        target = self._target(att)
        if target is None:
            return  # nothing to fly (no setpoint yet, or the vehicle flies its own mode)
        eta_d, thrust = target
        s = self.proxy.status
        following = s is not None and s.armed and s.offboard and self.proxy.on_ground is not True
        if not following:
            # The vehicle does not act on our torque (disarmed, another mode, on the ground):
            # the law restarts every step, so that nothing winds up and the first torque it
            # flies with is zero (DESIGN.md s4: integrators reset on entering offboard).
            self.law.reset()
        controls, tau = self.law.step(t_ms / 1000.0, eta_d, att.euler_enu_flu, att.euler_rates)
        self.steps += 1
        self.last_tau = tau
        self.last_controls = np.array([*controls, thrust])
        if answer:
            self.proxy.send_controls(t_ms, self.last_controls)
            self.sent += 1

    def _rate_ok(self) -> bool:
        rate = self.rate_hz()
        return len(self.stamps) >= 16 and rate >= RATE_OK * self.cfg.rate_hz

    def rate_hz(self) -> float:
        """The attitude stream's rate in vehicle time [Hz] (the loop's rate)."""
        s = self.stamps
        if len(s) < 2 or s[-1] <= s[0]:
            return 0.0
        return (len(s) - 1) * 1000.0 / (s[-1] - s[0])

    def setpoint_age_s(self) -> float | None:
        if self.setpoint_ms is None or self.vehicle_ms is None:
            return None
        return (self.vehicle_ms - self.setpoint_ms) / 1000.0

    # ------------------------------------------------------------------ what to fly
    def _target(self, att: Attitude) -> tuple[Array, float] | None:
        """(eta_d ENU/FLU [rad], thrust 0..1) for this step, moving through the loss phases."""
        cfg = self.cfg
        age = self.setpoint_age_s()
        if self.setpoint is None or age is None:
            return None
        t_ms = att.stamp_ms
        if self.phase == TRACKING and age > cfg.loss_timeout_s:
            self.phase = LEVEL_HOLD
            self.loss_ms = t_ms
            self.hold_yaw = float(att.euler_enu_flu[2])
            self.action_tries = 0
            self.action_failed = False
            self.log(
                f"quadlink companion: no setpoint for {age:.2f} s: level at yaw "
                f"{math.degrees(self.hold_yaw):.0f} deg (ENU) with thrust {cfg.hover_throttle:g} "
                f"for {cfg.hold_s:g} s, then {cfg.loss_action}"
            )
        if self.phase == TRACKING:
            return self.setpoint.euler_enu_flu, self.thrust
        if self.phase == HANDED_OVER:
            return None
        if self.phase == LEVEL_HOLD and t_ms - self.loss_ms >= cfg.hold_s * 1000.0 and not self.action_failed:
            self._start_action(t_ms)
        if self.phase == ACTION_SENT:
            self._follow_action(t_ms)
            if self.phase == HANDED_OVER:
                return None
        return np.array([0.0, 0.0, self.hold_yaw]), cfg.hover_throttle

    def _start_action(self, t_ms: int) -> None:
        if self.cfg.loss_action == "none":
            self.action_failed = True  # nothing to send: hold level until setpoints return
            self.log("quadlink companion: loss action none: holding level until setpoints return")
            return
        self.phase = ACTION_SENT
        self._send_action(t_ms)

    def _send_action(self, t_ms: int) -> None:
        if self.cfg.loss_action == "land":
            self.proxy.land()
        else:
            self.proxy.hold()
        self.action_tries += 1
        self.action_sent_ms = t_ms

    def _action_command(self) -> int:
        return mp.MAV_CMD_NAV_LAND if self.cfg.loss_action == "land" else mp.MAV_CMD_DO_SET_MODE

    def _follow_action(self, t_ms: int) -> None:
        command = self._action_command()
        result = self.proxy.acks.get(command)
        s = self.proxy.status
        if result == mp.MAV_RESULT_ACCEPTED and s is not None:
            mode = (mp.land_custom_mode if self.cfg.loss_action == "land" else mp.hold_custom_mode)(
                s.autopilot
            )
            self.proxy.note_mode(mode)
            self.phase = HANDED_OVER
            self.log(f"quadlink companion: {command_name(command)} accepted: the vehicle flies its own mode")
            return
        if result is not None and result != mp.MAV_RESULT_IN_PROGRESS:
            self._action_gave_up(f"{command_name(command)}: {result_name(result)}")
            return
        if t_ms - self.action_sent_ms >= ACTION_RETRY_S * 1000.0:
            if self.action_tries >= ACTION_TRIES:
                self._action_gave_up(f"{command_name(command)}: no answer after {self.action_tries} tries")
            else:
                self._send_action(t_ms)

    def _action_gave_up(self, why: str) -> None:
        self.phase = LEVEL_HOLD
        self.action_failed = True
        self.log(f"quadlink companion: error: loss action failed ({why}): holding level")

    # ------------------------------------------------------------------ housekeeping
    def _housekeeping(self, wall: float) -> None:
        """The link's chores, on the wall clock (none of them touches the control law)."""
        p = self.proxy
        if p.status is None:
            return
        if wall - self._heartbeat_wall >= HEARTBEAT_EVERY_S:
            self._heartbeat_wall = wall
            p.heartbeat()
        self._keep_stream(wall)
        if not self.cfg.quiet and wall - self._status_wall >= STATUS_EVERY_S:
            self._status_wall = wall
            self.log(self.status_line())

    def _keep_stream(self, wall: float) -> None:
        """Ask for the attitude stream until the vehicle accepts; refuse to go on if it
        refuses; ask again if it later slows down (another client, a reboot)."""
        p = self.proxy
        result = p.acks.get(mp.MAV_CMD_SET_MESSAGE_INTERVAL)
        if result is not None and not self._stream_acked:
            if result != mp.MAV_RESULT_ACCEPTED:
                rate = self.cfg.rate_hz
                raise FlightError(
                    f"{self.cfg.vehicle_url}: the vehicle refused ATTITUDE_QUATERNION at {rate:g} Hz "
                    f"({result_name(result)}): the companion cannot run at --rate {rate:g}"
                )
            self._stream_acked = True
        if not self._stream_acked:
            if self._stream_requested_wall is None or wall - self._stream_requested_wall >= REQUEST_RETRY_S:
                self._stream_requested_wall = wall
                p.request_attitude_stream()
            return
        slow = len(self.stamps) >= 2 and self.rate_hz() < RATE_OK * self.cfg.rate_hz
        if not slow:
            self._slow_since_wall = None
            return
        if self._slow_since_wall is None:
            self._slow_since_wall = wall
        elif wall - self._slow_since_wall >= 2.0:
            self._slow_since_wall = wall
            self.log(
                f"quadlink companion: warning: ATTITUDE_QUATERNION arrives at {self.rate_hz():.0f} Hz "
                f"(vehicle time), the loop needs {self.cfg.rate_hz:g} Hz: asking again"
            )
            p.request_attitude_stream()

    def status_line(self) -> str:
        s = self.proxy.status
        vehicle = f"{s.mode_name} {'armed' if s.armed else 'disarmed'}" if s is not None else "not heard"
        age = self.setpoint_age_s()
        tau = self.last_tau
        t = f"{self.vehicle_ms / 1000.0:.1f} s" if self.vehicle_ms is not None else "-"
        return (
            f"quadlink companion: t {t}  {vehicle}  {self.phase}  loop {self.rate_hz():.0f} Hz  "
            f"setpoint age {'-' if age is None else f'{age:.2f} s'}  torque "
            f"{tau[0]:+.3f} {tau[1]:+.3f} {tau[2]:+.3f} N m (FLU)  thrust {self.last_controls[3]:.2f}  "
            f"forwarded {self.proxy.forwarded_up} up / {self.proxy.forwarded_down} down"
        )


def _warm_up(cfg: CompanionConfig) -> None:
    law = TorqueLaw(cfg.gains, cfg.td, cfg.torque_scale_frd)
    z = np.zeros(3)
    law.step(0.0, z, z, z)
    law.step(1.0 / cfg.rate_hz, z, z, z)


# ---------------------------------------------------------------------- command line
def _inertia(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise QuadlinkError(f"--inertia: expected JX,JY,JZ in kg m^2 (three numbers), got {text!r}") from None
    if len(values) != 3:
        raise QuadlinkError(f"--inertia: expected JX,JY,JZ in kg m^2 (three numbers), got {text!r}")
    return values[0], values[1], values[2]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``quadlink companion``."""
    parser.add_argument(
        "--vehicle", required=True, metavar="URL", help="the vehicle's link, e.g. udpin:0.0.0.0:14540"
    )
    parser.add_argument(
        "--listen",
        required=True,
        metavar="URL",
        help="the client side (quadlink fly, a GCS), e.g. udpout:127.0.0.1:14541",
    )
    parser.add_argument(
        "--rate",
        type=float,
        default=MIN_RATE_HZ,
        metavar="HZ",
        help="loop rate, the attitude stream asked of the vehicle (default %(default)s)",
    )
    parser.add_argument(
        "--gains",
        choices=tuple(GAIN_SETS),
        default="companion-250hz",
        help="attitude RISE gains; checked against --rate and --inertia before the loop runs",
    )
    parser.add_argument(
        "--td-r", type=float, metavar="RAD_S2", help="tracking differentiator r (default: the gain set's)"
    )
    parser.add_argument(
        "--inertia",
        type=str,
        default=",".join(f"{j:g}" for j in DEFAULT_INERTIA),
        metavar="JX,JY,JZ",
        help="the vehicle's inertia [kg m^2], for the gain check only (default: sitl_mock's airframe)",
    )
    parser.add_argument(
        "--torque-scale-rp",
        type=float,
        default=DEFAULT_TORQUE_SCALE_RP,
        metavar="NM",
        help="roll/pitch torque at a normalized 1 [N m] (default: sitl_mock's airframe, 2 x arm x rotor max; "
        "a real vehicle's comes from its airframe)",
    )
    parser.add_argument(
        "--torque-scale-yaw",
        type=float,
        default=DEFAULT_TORQUE_SCALE_YAW,
        metavar="NM",
        help="yaw torque at a normalized 1 [N m] (default: sitl_mock's airframe)",
    )
    parser.add_argument(
        "--hover-throttle",
        type=float,
        default=0.5,
        help="normalized thrust that hovers (held on setpoint loss)",
    )
    parser.add_argument(
        "--loss-timeout",
        type=float,
        default=0.5,
        metavar="S",
        help="vehicle time [s] without a setpoint that counts as lost (default %(default)s)",
    )
    parser.add_argument(
        "--hold-s",
        type=float,
        default=1.0,
        metavar="S",
        help="level hold [s] after a loss, before the action (default %(default)s)",
    )
    parser.add_argument(
        "--loss-action",
        choices=LOSS_ACTIONS,
        default="land",
        help="after the hold: land (MAV_CMD_NAV_LAND), hold (PX4 AUTO.LOITER), or none (keep level); "
        "default %(default)s",
    )
    parser.add_argument(
        "--target-system", type=int, metavar="ID", help="the vehicle's system id (default: the first heard)"
    )
    parser.add_argument("--quiet", action="store_true", help="no status lines")


def config_from_args(args: argparse.Namespace) -> CompanionConfig:
    return CompanionConfig(
        vehicle_url=args.vehicle,
        listen_url=args.listen,
        rate_hz=args.rate,
        gains_name=args.gains,
        td_r=args.td_r,
        inertia=_inertia(args.inertia) if isinstance(args.inertia, str) else tuple(args.inertia),
        torque_scale_rp=args.torque_scale_rp,
        torque_scale_yaw=args.torque_scale_yaw,
        hover_throttle=args.hover_throttle,
        loss_timeout_s=args.loss_timeout,
        hold_s=args.hold_s,
        loss_action=args.loss_action,
        target_system=args.target_system,
        quiet=args.quiet,
    )


def run_from_args(args: argparse.Namespace) -> int:
    """Run until Ctrl-C or SIGTERM; 0 then. User errors raise QuadlinkError."""
    stop = threading.Event()

    def on_signal(_signum: int, _frame: object) -> None:
        stop.set()

    old: dict[int, object] = {}
    if threading.current_thread() is threading.main_thread():
        old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        companion = Companion(config_from_args(args))
        companion.run(stop.is_set)
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)  # type: ignore[arg-type]
    print("quadlink companion: stopped", file=sys.stderr)
    return 0


__all__ = [
    "COMPANION_250HZ",
    "GAIN_SETS",
    "Companion",
    "CompanionConfig",
    "TorqueLaw",
    "add_arguments",
    "check_gains",
    "closed_loop_radius",
    "gains_stable",
    "run_from_args",
]
