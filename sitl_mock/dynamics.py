"""The plant: the paper's quadrotor, Eq. (6)-(9), batched over a fleet.

State of each vehicle, one row of X (n, 12), world ENU (z up) and Euler ZYX as in the paper:
    [x, y, z, vx, vy, vz, phi, theta, psi, phi_dot, theta_dot, psi_dot]   [m, m/s, rad, rad/s]

    m  xi''  = -K_xi (xi' - wind) + u R(eta) e3 - m g e3 + f_ext      (8), v = u R e3 as (10)
    J  eta'' = -K_eta eta'        + tau                + tau_ext       (9)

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

from quadlink.control import kernel

Array = NDArray[np.float64]

GRAVITY = 9.81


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
def rotor_thrusts(thrust: Array, torque: Array, p: PlantParams) -> tuple[Array, Array]:
    """Eq. (7) inverted and saturated to [rotor_min, rotor_max]: rotor thrusts f (n, 4) and a
    saturation flag (n,).

    Rotor order as in Eq. (7): tau1 = d (f2 - f4), tau2 = d (f3 - f1),
    tau3 = c (-f1 + f2 - f3 + f4). Like an airmode mixer, collective thrust moves (within
    [0, 4 rotor_max]) so that all three torques fit; where they cannot, roll and pitch are
    kept first (scaled down only if no thrust makes them fit) and yaw gets what is left.
    """
    n = thrust.shape[0]
    fmin = p.rotor_min
    fmax = p.rotor_max
    span = fmax - fmin
    a = torque[:, 0] / (2.0 * p.arm)
    b = torque[:, 1] / (2.0 * p.arm)
    y = torque[:, 2] / (4.0 * p.yaw_per_thrust)
    spread = np.maximum(np.abs(a), np.abs(b))
    scale_rp = np.where(2.0 * spread > span, span / np.maximum(2.0 * spread, 1e-300), 1.0)
    a = a * scale_rp
    b = b * scale_rp
    spread = spread * scale_rp
    # Rotor offsets from the collective: f_i = base + off_i.
    o1 = -b - y
    o2 = a + y
    o3 = b - y
    o4 = -a + y
    lo = fmin - np.minimum(np.minimum(o1, o2), np.minimum(o3, o4))
    hi = fmax - np.maximum(np.maximum(o1, o2), np.maximum(o3, o4))
    fits = lo <= hi
    base_all = np.minimum(np.maximum(thrust / 4.0, lo), hi)
    base_rp = np.minimum(np.maximum(thrust / 4.0, fmin + spread), fmax - spread)
    base = np.where(fits, base_all, base_rp)
    f = np.empty((n, 4))
    f[:, 0] = base - b
    f[:, 1] = base + a
    f[:, 2] = base + b
    f[:, 3] = base - a
    up = np.minimum(np.minimum(fmax - f[:, 1], fmax - f[:, 3]), np.minimum(f[:, 0], f[:, 2]) - fmin)
    down = np.minimum(np.minimum(f[:, 1], f[:, 3]) - fmin, np.minimum(fmax - f[:, 0], fmax - f[:, 2]))
    y_sat = np.minimum(np.maximum(y, -down), up)
    f[:, 0] -= y_sat
    f[:, 1] += y_sat
    f[:, 2] -= y_sat
    f[:, 3] += y_sat
    saturated = (scale_rp < 1.0) | (np.abs(base - thrust / 4.0) > 1e-9 * fmax) | (y_sat != y)
    return f, saturated.astype(np.float64)


@kernel
def mix(thrust: Array, torque: Array, p: PlantParams) -> tuple[Array, Array, Array]:
    """What the rotors actually produce for a command: (u (n,), tau (n, 3), saturated (n,))."""
    f, saturated = rotor_thrusts(thrust, torque, p)
    u = f[:, 0] + f[:, 1] + f[:, 2] + f[:, 3]
    tau = np.empty((thrust.shape[0], 3))
    tau[:, 0] = p.arm * (f[:, 1] - f[:, 3])
    tau[:, 1] = p.arm * (f[:, 2] - f[:, 0])
    tau[:, 2] = p.yaw_per_thrust * (-f[:, 0] + f[:, 1] - f[:, 2] + f[:, 3])
    return u, tau, saturated


@kernel
def quad_rhs(
    x: Array, u: Array, tau: Array, force: Array, torque: Array, wind: Array, p: PlantParams
) -> Array:
    """dX/dt (n, 12) of Eq. (8)-(9). force/torque (n, 3) are external loads [N, N m]."""
    dx = np.empty_like(x)
    axis = thrust_axis_world(x[:, 6:9])
    dx[:, 0:3] = x[:, 3:6]
    for j in range(3):
        dx[:, 3 + j] = (
            -p.drag_linear[:, j] * (x[:, 3 + j] - wind[:, j]) + u * axis[:, j] + force[:, j]
        ) / p.mass
        dx[:, 9 + j] = (-p.drag_angular[:, j] * x[:, 9 + j] + tau[:, j] + torque[:, j]) / p.inertia[:, j]
    dx[:, 5] -= GRAVITY
    dx[:, 6:9] = x[:, 9:12]
    return dx


@kernel
def point_mass_rhs(x: Array, accel: Array, accel_ext: Array) -> Array:
    """Eq. (52), the followers' double integrator: P'' = u_F + d_F. Attitude rows stay still."""
    dx = np.zeros_like(x)
    dx[:, 0:3] = x[:, 3:6]
    dx[:, 3:6] = accel + accel_ext
    return dx


@kernel
def rk4_quad(
    x: Array,
    h: float,
    u: Array,
    tau: Array,
    loads_force: Array,
    loads_torque: Array,
    wind: Array,
    p: PlantParams,
) -> None:
    """One RK4 step of length h [s], in place. Inputs are held (zero-order hold);
    loads_force/loads_torque (3, n, 3) are the external loads at t, t + h/2 and t + h."""
    k1 = quad_rhs(x, u, tau, loads_force[0], loads_torque[0], wind, p)
    k2 = quad_rhs(x + 0.5 * h * k1, u, tau, loads_force[1], loads_torque[1], wind, p)
    k3 = quad_rhs(x + 0.5 * h * k2, u, tau, loads_force[1], loads_torque[1], wind, p)
    k4 = quad_rhs(x + h * k3, u, tau, loads_force[2], loads_torque[2], wind, p)
    x += (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@kernel
def rk4_point_mass(x: Array, h: float, accel: Array, loads_accel: Array) -> None:
    """One RK4 step of Eq. (52), in place; loads_accel (3, n, 3) at t, t + h/2, t + h."""
    k1 = point_mass_rhs(x, accel, loads_accel[0])
    k2 = point_mass_rhs(x + 0.5 * h * k1, accel, loads_accel[1])
    k3 = point_mass_rhs(x + 0.5 * h * k2, accel, loads_accel[1])
    k4 = point_mass_rhs(x + h * k3, accel, loads_accel[2])
    x += (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
