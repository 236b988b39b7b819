"""One vehicle's outer loop on the flight side: the leader's position RISE or a follower's
ISMC, fed with a state predicted to the moment the setpoint will act (DESIGN.md s6).

Positions are world ENU [m], velocities [m/s], accelerations [m/s^2]; angles Euler ZYX
ENU/FLU [rad]; thrust [N] until the thrust profile normalizes it.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from quadlink.model.frames import rot_of_euler
from quadlink.model.mission import Join

from ..control.constants import GRAVITY
from ..control.follower import FollowerIsmc, follower_ismc_outer, formation_error
from ..control.gains import GainSet
from ..control.leader import LeaderRise, Limits

Array = NDArray[np.float64]

MAX_PREDICTION_S = 0.25  # beyond this a prediction is a guess: the state is used as it is


@dataclass
class Kinematics:
    """A vehicle's state at mission time t [s], and the acceleration last commanded."""

    t: float
    pos: Array  # (3,)
    vel: Array  # (3,)
    yaw: float
    yaw_rate: float
    accel_cmd: Array  # (3,)
    accel_bias: Array | None = None  # (3,) what acts besides the setpoints (disturbance estimate)

    def predicted(self, t: float, schedule: Sequence[tuple[float, Array]] = ()) -> Kinematics:
        """Forward (or back) to mission time t [s]; yaw at its reported rate.

        schedule holds (t_acts, accel): when each recent setpoint starts to act on the vehicle
        (the telemetry time it answered plus the loop delay) and the world acceleration it asks
        for, oldest first. Over [self.t, t] the acceleration is piecewise that of the setpoint
        acting at each moment (a Smith predictor on the commanded acceleration): the state the
        telemetry reports was made by older setpoints than the one last sent. Without a
        schedule the last commanded acceleration is held.
        """
        t = min(max(t, self.t - MAX_PREDICTION_S), self.t + MAX_PREDICTION_S)
        if t == self.t:
            return self
        pos, vel = self.pos.copy(), self.vel.copy()
        bias = self.accel_bias if self.accel_bias is not None else 0.0
        if t < self.t or not schedule:
            dt = t - self.t
            pos += vel * dt + 0.5 * (self.accel_cmd + bias) * dt * dt
            vel += (self.accel_cmd + bias) * dt
        else:
            cuts = [self.t, *(ts for ts, _ in schedule if self.t < ts < t), t]
            for a, b in itertools.pairwise(cuts):
                acc = _acting(schedule, a) + bias
                d = b - a
                pos += vel * d + 0.5 * acc * d * d
                vel += acc * d
        dt = t - self.t
        return Kinematics(
            t, pos, vel, self.yaw + self.yaw_rate * dt, self.yaw_rate, self.accel_cmd, self.accel_bias
        )


class BiasObserver:
    """The acceleration the setpoints do not explain (a steady wind, the paper's step, a
    thrust-calibration error): measured acceleration minus the commanded one acting, low-pass
    filtered. Without it a prediction on commanded acceleration alone is biased by exactly
    what the integrators are cancelling."""

    def __init__(self, time_constant_s: float = 0.15) -> None:
        self.tau = time_constant_s
        self.bias = np.zeros(3)
        self._prev: tuple[float, Array] | None = None

    def reset(self) -> None:
        self.bias = np.zeros(3)
        self._prev = None

    def update(self, t: float, vel: Array, schedule: Sequence[tuple[float, Array]]) -> Array:
        prev, self._prev = self._prev, (t, vel.copy())
        if prev is None or not schedule:
            return self.bias
        dt = t - prev[0]
        if not 0.0 < dt < 0.25:
            return self.bias
        measured = (vel - prev[1]) / dt
        commanded = _acting(schedule, 0.5 * (t + prev[0]))
        self.bias += min(1.0, dt / self.tau) * (measured - commanded - self.bias)
        return self.bias


def joining(state: Kinematics, join: Join, t: float) -> Kinematics:
    """A follower's state as its law sees it while it joins its slot: moved by what is left of
    its start error, so that the formation error starts at zero and decays along the join."""
    if join.duration_s <= 0.0 or t >= join.duration_s:
        return state
    off, rate = join.at(np.array([t]))
    return replace(state, pos=state.pos - off[0], vel=state.vel - rate[0])


def _acting(schedule: Sequence[tuple[float, Array]], t: float) -> Array:
    """The acceleration of the setpoint acting at t: the newest that started at or before t
    (the oldest known when all start later)."""
    acc = schedule[0][1]
    for ts, a in schedule:
        if ts > t + 1e-9:
            break
        acc = a
    return acc


@dataclass
class Command:
    """One tick's setpoint and what the law did to make it."""

    eta_d: Array  # (3,) roll, pitch, yaw [rad]
    thrust_n: float
    flags: int  # TILT_LIMITED | THRUST_LIMITED
    accel: Array  # (3,) the world acceleration this setpoint asks for [m/s^2]
    e: Array  # (3,) the error the law saw
    e_dot: Array
    integral: Array  # RISE integral or ISMC adaptive term
    residual: Array  # what the limits cut off (anti-windup)
    v: Array  # (3,) thrust vector before limits [N]


def commanded_accel(eta_d: Array, thrust_n: float, hover_thrust_n: float) -> Array:
    """The world acceleration a thrust and attitude ask for, through the hover calibration."""
    direction = rot_of_euler(float(eta_d[0]), float(eta_d[1]), float(eta_d[2]))[:, 2]
    a = direction * thrust_n * GRAVITY / hover_thrust_n
    a[2] -= GRAVITY
    return a


class OuterLoop:
    """The leader's RISE or a follower's ISMC, with its own clock, for one vehicle."""

    def __init__(self, role: str, gains: GainSet, limits: Limits, hover_thrust_n: float) -> None:
        self.role = role
        self.hover_thrust_n = hover_thrust_n
        self.limits = limits
        self.gains = gains
        self.leader = LeaderRise(gains.position, limits) if role == "leader" else None
        self.follower = (
            FollowerIsmc(gains.formation, limits, np.array([hover_thrust_n])) if role != "leader" else None
        )
        self.last_t = -math.inf

    def warm_up(self) -> None:
        """Run the law once on dummy data, so that its kernels are compiled (or loaded from
        the cache) now and not in the first tick of a lockstep flight."""
        still = Kinematics(0.0, np.zeros(3), np.zeros(3), 0.0, 0.0, np.zeros(3))
        z = np.zeros(3)
        if self.leader is not None:
            self.leader_step(0.0, still, z, z, 0.0)
        else:
            self.follower_step(0.0, still, still, z, z, 0.0)
            self.reset()
            twin = OuterLoop(self.role, self.gains, self.limits, self.hover_thrust_n)
            # the batched path's kernels too (other array shapes)
            followers_step([FollowerTick(loop, 0.0, still, still, z, z, 0.0) for loop in (self, twin)])
        self.reset()

    def reset(self, airborne: bool = False) -> None:
        """On (re)entering offboard: integrators to zero, e2(0) taken again. In the air the
        leader's RISE integral starts at the hover thrust instead: its output is the thrust
        vector itself, zero at its start, which on the ground is the paper's start from rest
        but in a hover would drop the vehicle until the integral has learnt its weight (a
        follower's ISMC adds gravity to its acceleration and needs no such start)."""
        if self.leader is not None:
            self.leader.reset()
            if airborne:
                self.leader.integral[:, 2] = self.hover_thrust_n
        if self.follower is not None:
            self.follower.reset()
        self.last_t = -math.inf

    def _clock(self, t: float) -> float:
        # A shorter measured delay can move the prediction target back a little: the laws
        # are stepped forward only, so such a tick counts as simultaneous with the last.
        self.last_t = max(self.last_t, t)
        return self.last_t

    def leader_step(
        self, t: float, state: Kinematics, ref_pos: Array, ref_vel: Array, yaw_d: float
    ) -> Command:
        assert self.leader is not None
        e1 = (ref_pos - state.pos).reshape(1, 3)
        e1_dot = (ref_vel - state.vel).reshape(1, 3)
        eta_d, u, v, flags = self.leader.update(self._clock(t), e1, e1_dot, np.array([yaw_d]))
        return self._command(eta_d[0], float(u[0]), int(flags[0]), e1[0], e1_dot[0], v[0])

    def follower_step(
        self, t: float, state: Kinematics, leader: Kinematics, offset: Array, offset_rate: Array, yaw_d: float
    ) -> Command:
        assert self.follower is not None
        e, e_dot = formation_error(
            leader.pos.reshape(1, 3),
            leader.vel.reshape(1, 3),
            np.array([leader.yaw]),
            np.array([leader.yaw_rate]),
            offset.reshape(1, 3),
            offset_rate.reshape(1, 3),
            state.pos.reshape(1, 3),
            state.vel.reshape(1, 3),
        )
        eta_d, u, _a, v, flags = self.follower.update(self._clock(t), e, e_dot, np.array([yaw_d]))
        return self._command(eta_d[0], float(u[0]), int(flags[0]), e[0], e_dot[0], v[0])

    def _command(self, eta_d: Array, u: float, flags: int, e: Array, e_dot: Array, v: Array) -> Command:
        law = self.leader if self.leader is not None else self.follower
        integral = law.integral[0] if isinstance(law, LeaderRise) else law.p_hat[0]  # type: ignore[union-attr]
        return Command(
            eta_d=eta_d.copy(),
            thrust_n=u,
            flags=flags,
            accel=commanded_accel(eta_d, u, self.hover_thrust_n),
            e=e.copy(),
            e_dot=e_dot.copy(),
            integral=integral.copy(),
            residual=law.residual[0].copy(),  # type: ignore[union-attr]
            v=v.copy(),
        )


@dataclass
class FollowerTick:
    """One follower's tick, waiting to be stepped with the others of its pass."""

    loop: OuterLoop
    t: float
    state: Kinematics
    leader: Kinematics
    offset: Array
    offset_rate: Array
    yaw_d: float


def followers_step(ticks: Sequence[FollowerTick]) -> list[Command]:
    """The ISMC of every follower of one pass in one kernel call per gain set (a fleet's
    telemetry arrives in bursts: one call for the burst instead of one per vehicle). Each
    vehicle keeps its own state and clock; rows are gathered, stepped and scattered back."""
    groups: dict[int, list[int]] = {}
    for i, k in enumerate(ticks):
        law = k.loop.follower
        assert law is not None
        groups.setdefault(id(law.gains), []).append(i)
    out: list[Command | None] = [None] * len(ticks)
    for rows in groups.values():
        for i, cmd in zip(rows, _same_gains_step([ticks[i] for i in rows]), strict=True):
            out[i] = cmd
    return [c for c in out if c is not None]


def _same_gains_step(ticks: Sequence[FollowerTick]) -> list[Command]:
    if len(ticks) == 1:
        k = ticks[0]
        return [k.loop.follower_step(k.t, k.state, k.leader, k.offset, k.offset_rate, k.yaw_d)]
    laws = [k.loop.follower for k in ticks]
    assert all(law is not None for law in laws)
    n = len(ticks)
    g = laws[0].gains  # type: ignore[union-attr]
    p_hat = np.vstack([law.p_hat for law in laws])  # type: ignore[union-attr]
    residual = np.vstack([law.residual for law in laws])  # type: ignore[union-attr]
    dt = np.array([[law.clock.step(k.loop._clock(k.t)) or 0.0] for law, k in zip(laws, ticks, strict=True)])  # type: ignore[union-attr]
    e, e_dot = formation_error(
        np.array([k.leader.pos for k in ticks]),
        np.array([k.leader.vel for k in ticks]),
        np.array([k.leader.yaw for k in ticks]),
        np.array([k.leader.yaw_rate for k in ticks]),
        np.array([k.offset for k in ticks]),
        np.array([k.offset_rate for k in ticks]),
        np.array([k.state.pos for k in ticks]),
        np.array([k.state.vel for k in ticks]),
    )
    lim = [law.limits for law in laws]  # type: ignore[union-attr]
    eta_d, u, _a, v, flags = follower_ismc_outer(
        p_hat,
        residual,
        e,
        e_dot,
        np.array([k.yaw_d for k in ticks]),
        np.array([k.loop.hover_thrust_n for k in ticks]),
        g.adapt_dt(dt),
        g.mu,
        g.k,
        g.c,
        g.eps,
        lim[0].tilt_max,
        np.array([x.thrust_min for x in lim]),
        np.array([x.thrust_max for x in lim]),
    )
    out = []
    for i in range(n):
        law = laws[i]
        law.p_hat[0] = p_hat[i]  # type: ignore[union-attr]
        law.residual[0] = residual[i]  # type: ignore[union-attr]
        out.append(ticks[i].loop._command(eta_d[i], float(u[i]), int(flags[i]), e[i], e_dot[i], v[i]))
    return out
