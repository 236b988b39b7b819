"""``quadlink companion``: the tracking differentiator and the attitude RISE (paper Eq. 12-14,
42-51) as their own loop beside one vehicle (DESIGN.md s1, s5).

It sits between a client and the vehicle as a MAVLink proxy (``quadlink.mavlink.proxy``): the
client's SET_ATTITUDE_TARGET stream is its setpoint, everything else passes through. It asks
the vehicle for ATTITUDE_QUATERNION at the loop rate and runs one control step per sample,
clocked by the sample's time_boot_ms (never the wall clock), answering each with one
SET_ACTUATOR_CONTROL_TARGET (group 0): roll, pitch, yaw torque normalized in FRD, and
thrust 0..1.

On setpoint loss (none for ``--loss-timeout`` of vehicle time) it does what an autopilot does
on offboard loss: level at the current yaw with hover thrust for ``--hold-s``, then the
``--loss-action`` (land, hold, none).
"""

from __future__ import annotations

import contextlib
import math
import select
import sys
import time
from collections import deque
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from quadlink.errors import FlightError
from quadlink.mavlink import proxy as mp
from quadlink.mavlink.codec import Attitude
from quadlink.mavlink.link import command_name, result_name

from .config import CompanionConfig
from .law import TorqueLaw, check_gains

Array = NDArray[np.float64]
Log = Callable[[str], None]

STATUS_EVERY_S = 3.0  # wall clock: a status line for the operator, nothing to do with control
HEARTBEAT_EVERY_S = 1.0
REQUEST_RETRY_S = 1.0
ACTION_RETRY_S = 0.5  # vehicle time, as MAVSDK retries a command ...
ACTION_TRIES = 4  # ... 4 times in all
GAP_RESTART_S = 0.1  # a hole this long in the attitude stream restarts the law
RATE_WINDOW = 64  # samples the measured loop rate is taken over
RATE_OK = 0.8  # the stream must run at >= 80 % of --rate before torque is sent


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


__all__ = ["Companion"]
