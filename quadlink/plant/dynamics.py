"""The plant: the paper's quadrotor, Eq. (6)-(9), batched over a fleet.

State of each vehicle, one row of X (n, 12), world ENU (z up) and Euler ZYX as in the paper:
    [x, y, z, vx, vy, vz, phi, theta, psi, phi_dot, theta_dot, psi_dot]   [m, m/s, rad, rad/s]

    m  xi''  = -K_xi (xi' - wind) + u R(eta) e3 - m g e3 + d_xi + m d_F   (8), v = u R e3 (10)
    J  eta'' = -K_eta eta'        + tau                + d_eta          (9)

The rotor level, Eq. (6)-(7), sits in front: ``mix`` turns a commanded thrust and torque
into four rotor thrusts within [0, rotor_max] and back, so a command the rotors cannot
produce is saturated the way a real mixer does (roll and pitch first, then collective thrust,
yaw last). This module keeps its own small rotation code on purpose; it must not share the
controller's frame helpers (a frame bug would cancel itself out).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..control import kernel
from ..control.constants import GRAVITY
from .disturbances import Loads, load_factors

Array = NDArray[np.float64]


class Airframe(NamedTuple):
    """One vehicle's physical parameters (defaults: the paper's Section 4).

    thrust_coeff (K_T) and rotor_speed_max are not given by the paper: they are chosen so
    that the rotors can reject its disturbances: a rotor gives up to 10 N, so roll and pitch
    have 2 N m against the paper's 0.85 N m torque disturbance. That torque on all three
    axes at once needs 3.1 N of differential thrust a rotor, twice the 1.6 N a rotor gives
    at hover: with one-way rotors the mixer must raise collective thrust to 2 g to reject it.
    ``reversible`` (3D) rotors, f = K_T w |w|, make the paper's scenario flyable as printed.
    """

    mass: float = 0.65
    inertia: tuple[float, float, float] = (7.5e-3, 7.5e-3, 1.3e-2)
    drag_linear: tuple[float, float, float] = (0.01, 0.01, 0.01)
    drag_angular: tuple[float, float, float] = (0.1, 0.1, 0.1)
    arm: float = 0.2
    torque_coeff: float = 3.1e-7
    thrust_coeff: float = 1.5e-6
    rotor_speed_max: float = 2582.0
    reversible: bool = False
    airmode: bool = False

    @property
    def rotor_thrust_max(self) -> float:
        """Eq. (6) at full rotor speed [N]."""
        return self.thrust_coeff * self.rotor_speed_max**2

    @property
    def rotor_thrust_min(self) -> float:
        """0, or -rotor_thrust_max for reversible (3D) rotors, f = K_T w |w|."""
        return -self.rotor_thrust_max if self.reversible else 0.0


class PlantParams(NamedTuple):
    """Per-vehicle parameter arrays for a fleet of n (the batched form of ``Airframe``)."""

    mass: Array  # (n,) kg
    inertia: Array  # (n, 3) kg m^2
    drag_linear: Array  # (n, 3) N s/m
    drag_angular: Array  # (n, 3) kg m^2/s
    arm: Array  # (n,) m
    yaw_per_thrust: Array  # (n,) m: k_c / K_T, yaw torque per newton of rotor thrust
    rotor_min: Array  # (n,) N
    rotor_max: Array  # (n,) N
    airmode: Array  # (n,) 1.0: collective thrust may move to make room for torque


def plant_params(
    airframes: list[Airframe],
    mass_scale: Array | None = None,
    inertia_scale: Array | None = None,
) -> PlantParams:
    """Stack airframes into fleet arrays, optionally scaling mass and inertia per vehicle."""
    n = len(airframes)
    ms = np.ones(n) if mass_scale is None else np.asarray(mass_scale, dtype=np.float64)
    js = np.ones(n) if inertia_scale is None else np.asarray(inertia_scale, dtype=np.float64)
    return PlantParams(
        mass=np.array([a.mass for a in airframes]) * ms,
        inertia=np.array([a.inertia for a in airframes]) * js[:, None],
        drag_linear=np.array([a.drag_linear for a in airframes], dtype=np.float64),
        drag_angular=np.array([a.drag_angular for a in airframes], dtype=np.float64),
        arm=np.array([a.arm for a in airframes], dtype=np.float64),
        yaw_per_thrust=np.array([a.torque_coeff / a.thrust_coeff for a in airframes]),
        rotor_min=np.array([a.rotor_thrust_min for a in airframes]),
        rotor_max=np.array([a.rotor_thrust_max for a in airframes]),
        airmode=np.array([1.0 if a.airmode else 0.0 for a in airframes]),
    )


@kernel
def thrust_axis_world(eta: Array) -> Array:
    """R(eta) e3 (n, 3): body z in the world, from Eq. (4)'s third column."""
    phi = eta[:, 0]
    theta = eta[:, 1]
    psi = eta[:, 2]
    out = np.empty((eta.shape[0], 3))
    out[:, 0] = np.cos(phi) * np.sin(theta) * np.cos(psi) + np.sin(phi) * np.sin(psi)
    out[:, 1] = np.cos(phi) * np.sin(theta) * np.sin(psi) - np.sin(phi) * np.cos(psi)
    out[:, 2] = np.cos(phi) * np.cos(theta)
    return out


@kernel
def mix(thrust: Array, torque: Array, p: PlantParams) -> tuple[Array, Array, Array]:
    """Eq. (7) inverted, saturated to [rotor_min, rotor_max] and applied again: what the
    rotors produce for a command, (u (n,), tau (n, 3), saturated (n,) as 0/1).

    Rotor order as in Eq. (7): tau1 = d (f2 - f4), tau2 = d (f3 - f1),
    tau3 = c (-f1 + f2 - f3 + f4). Roll and pitch come first, yaw gets what is left. With
    ``airmode`` the collective thrust moves (within the rotors' range) so that the torques
    fit; without it the collective is kept and the torques are scaled into the room left.
    """
    n = thrust.shape[0]
    u_out = np.empty(n)
    tau_out = np.empty((n, 3))
    sat = np.zeros(n)
    f = np.empty(4)
    for i in range(n):
        fmin = p.rotor_min[i]
        fmax = p.rotor_max[i]
        d = p.arm[i]
        c = p.yaw_per_thrust[i]
        a = torque[i, 0] / (2.0 * d)
        b = torque[i, 1] / (2.0 * d)
        y = torque[i, 2] / (4.0 * c)
        spread = max(abs(a), abs(b))
        want = min(max(thrust[i] / 4.0, fmin), fmax)
        # Airmode moves the collective to make room for torque; without it (PX4's default)
        # the collective stays as commanded and roll/pitch get what room it leaves.
        room = fmax - fmin if p.airmode[i] else 2.0 * min(want - fmin, fmax - want)
        rp_whole = 2.0 * spread <= room
        if not rp_whole:
            k = room / (2.0 * spread)
            a *= k
            b *= k
            spread *= k
        # Rotor offsets from the collective: f_j = base + o_j.
        o1, o2, o3, o4 = -b - y, a + y, b - y, -a + y
        lo = fmin - min(min(o1, o2), min(o3, o4))
        hi = fmax - max(max(o1, o2), max(o3, o4))
        if not p.airmode[i]:
            base = want
        elif lo <= hi:
            base = min(max(want, lo), hi)
        else:
            # Yaw cannot fit whole: centre the collective between the two yaw bounds, which
            # gives yaw the most room and meets the branch above continuously at lo = hi.
            base = min(max(0.5 * (lo + hi), fmin + spread), fmax - spread)
        f[0] = base - b
        f[1] = base + a
        f[2] = base + b
        f[3] = base - a
        up = min(min(fmax - f[1], fmax - f[3]), min(f[0], f[2]) - fmin)
        down = min(min(f[1], f[3]) - fmin, min(fmax - f[0], fmax - f[2]))
        y_sat = min(max(y, -down), up)
        f[0] -= y_sat
        f[1] += y_sat
        f[2] -= y_sat
        f[3] += y_sat
        # What came through whole is passed on exactly: recomputing it from f would add
        # rounding noise that the controllers' anti-windup would read as saturation.
        thrust_whole = base == thrust[i] / 4.0
        yaw_whole = y_sat == y
        sat[i] = 0.0 if (rp_whole and thrust_whole and yaw_whole) else 1.0
        u_out[i] = thrust[i] if thrust_whole else f[0] + f[1] + f[2] + f[3]
        tau_out[i, 0] = torque[i, 0] if rp_whole else d * (f[1] - f[3])
        tau_out[i, 1] = torque[i, 1] if rp_whole else d * (f[2] - f[0])
        tau_out[i, 2] = torque[i, 2] if yaw_whole else c * (-f[0] + f[1] - f[2] + f[3])
    return u_out, tau_out, sat


@kernel
def _quad_deriv(
    x: Array,
    u: Array,
    tau: Array,
    fs: float,
    ft: float,
    fp: float,
    d: Loads,
    p: PlantParams,
    out: Array,
) -> None:
    """dX/dt of Eq. (8)-(9) into out (n, 12); fs, ft, fp are the load shapes at this time."""
    for i in range(x.shape[0]):
        cphi, sphi = np.cos(x[i, 6]), np.sin(x[i, 6])
        cth, sth = np.cos(x[i, 7]), np.sin(x[i, 7])
        cpsi, spsi = np.cos(x[i, 8]), np.sin(x[i, 8])
        axis0 = cphi * sth * cpsi + sphi * spsi
        axis1 = cphi * sth * spsi - sphi * cpsi
        axis2 = cphi * cth
        m = p.mass[i]
        for j in range(3):
            out[i, j] = x[i, 3 + j]
            out[i, 6 + j] = x[i, 9 + j]
            force = d.step_amp[i, j] * fs + m * d.pulse_amp[i, j] * fp
            drag = -p.drag_linear[i, j] * (x[i, 3 + j] - d.wind[i, j])
            axis = axis0 if j == 0 else (axis1 if j == 1 else axis2)
            out[i, 3 + j] = (drag + u[i] * axis + force) / m
            torque = d.torque_amp[i, j] * ft
            out[i, 9 + j] = (-p.drag_angular[i, j] * x[i, 9 + j] + tau[i, j] + torque) / p.inertia[i, j]
        out[i, 5] -= GRAVITY


@kernel
def _pm_deriv(x: Array, accel: Array, fp: float, d: Loads, out: Array) -> None:
    """Eq. (52), P'' = u_F + d_F, into out (n, 12); attitude rows stay still."""
    for i in range(x.shape[0]):
        for j in range(3):
            out[i, j] = x[i, 3 + j]
            out[i, 3 + j] = accel[i, j] + d.pulse_amp[i, j] * fp
            out[i, 6 + j] = 0.0
            out[i, 9 + j] = 0.0


@kernel
def _rk4_combine(x: Array, h: float, k: Array) -> None:
    for i in range(x.shape[0]):
        for j in range(x.shape[1]):
            x[i, j] += (h / 6.0) * (k[0, i, j] + 2.0 * k[1, i, j] + 2.0 * k[2, i, j] + k[3, i, j])


@kernel
def _stage(x: Array, k: Array, s: int, a: float, xs: Array) -> None:
    for i in range(x.shape[0]):
        for j in range(x.shape[1]):
            xs[i, j] = x[i, j] + a * k[s, i, j]


@kernel
def rk4_quad(x: Array, t: float, h: float, u: Array, tau: Array, d: Loads, p: PlantParams) -> None:
    """One RK4 step of Eq. (8)-(9) from time t [s] over h [s], in place, with thrust u (n,)
    and torque tau (n, 3) held (zero-order hold) and the loads of ``d`` applied."""
    n = x.shape[0]
    k = np.empty((4, n, 12))
    xs = np.empty((n, 12))
    fs0, ft0, fp0 = load_factors(t, d)
    fs1, ft1, fp1 = load_factors(t + 0.5 * h, d)
    fs2, ft2, fp2 = load_factors(t + h, d)
    _quad_deriv(x, u, tau, fs0, ft0, fp0, d, p, k[0])
    _stage(x, k, 0, 0.5 * h, xs)
    _quad_deriv(xs, u, tau, fs1, ft1, fp1, d, p, k[1])
    _stage(x, k, 1, 0.5 * h, xs)
    _quad_deriv(xs, u, tau, fs1, ft1, fp1, d, p, k[2])
    _stage(x, k, 2, h, xs)
    _quad_deriv(xs, u, tau, fs2, ft2, fp2, d, p, k[3])
    _rk4_combine(x, h, k)


@kernel
def rk4_point_mass(x: Array, t: float, h: float, accel: Array, d: Loads) -> None:
    """One RK4 step of Eq. (52) for point-mass followers, in place, accel (n, 3) held."""
    n = x.shape[0]
    k = np.empty((4, n, 12))
    xs = np.empty((n, 12))
    fp0 = load_factors(t, d)[2]
    fp1 = load_factors(t + 0.5 * h, d)[2]
    fp2 = load_factors(t + h, d)[2]
    _pm_deriv(x, accel, fp0, d, k[0])
    _stage(x, k, 0, 0.5 * h, xs)
    _pm_deriv(xs, accel, fp1, d, k[1])
    _stage(x, k, 1, 0.5 * h, xs)
    _pm_deriv(xs, accel, fp1, d, k[2])
    _stage(x, k, 2, h, xs)
    _pm_deriv(xs, accel, fp2, d, k[3])
    _rk4_combine(x, h, k)
