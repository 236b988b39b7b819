"""The plant (Eq. 6-9), its rotor level and its disturbances (Eq. 67-68)."""

import numpy as np
import pytest

from quadlink.control.inverter import thrust_vector
from quadlink.plant.disturbances import Loads, loads_at
from quadlink.plant.dynamics import GRAVITY, Airframe, mix, plant_params, rk4_quad, thrust_axis_world


def _no_loads(n: int, **kw) -> Loads:
    z = np.zeros((n, 3))
    base = dict(
        step_time=50.0,
        step_amp=z,
        torque_phase=20.0,
        torque_amp=z,
        pulse_centers=np.array([10.0, 60.0]),
        pulse_width=0.1,
        pulse_amp=z,
        wind=z,
    )
    base.update(kw)
    return Loads(**base)


def _params(n: int = 1, **kw):
    return plant_params([Airframe(**kw)] * n)


def test_paper_loads_eq67() -> None:
    amp = np.ones((1, 3))
    d = _no_loads(1, step_amp=2.0 * amp, torque_amp=0.6 * amp, pulse_amp=10.0 * amp)
    f, tq, a = loads_at(49.99, d)
    assert f[0] == pytest.approx([0, 0, 0])
    f, tq, a = loads_at(50.01, d)
    assert f[0] == pytest.approx([2, 2, 2])
    _, tq, _ = loads_at(0.0, d)
    assert tq[0] == pytest.approx(0.6 * (np.sin(20.0) + np.cos(20.0)) * np.ones(3))
    _, _, a = loads_at(10.0, d)
    assert a[0] == pytest.approx(10.0 * (1.0 + np.exp(-0.5 * (50 / 0.1) ** 2)) * np.ones(3))
    _, _, a = loads_at(10.1, d)
    assert a[0, 0] == pytest.approx(10.0 * np.exp(-0.5))


def test_thrust_axis_is_eq10_and_agrees_with_the_controller() -> None:
    """Two independent implementations (plant and controller) of R(eta) e3."""
    rng = np.random.default_rng(3)
    eta = rng.uniform(-1.5, 1.5, (100, 3))
    assert thrust_axis_world(eta) == pytest.approx(thrust_vector(eta, np.ones(100)), abs=1e-12)


def test_frames_roll_right_pitch_forward_in_enu_flu() -> None:
    # Positive roll about x (forward) tips the thrust towards -y (right); positive pitch
    # about y (left) tips it towards +x (forward).
    axis = thrust_axis_world(np.array([[0.1, 0.0, 0.0], [0.0, 0.1, 0.0]]))
    assert axis[0] == pytest.approx([0.0, -np.sin(0.1), np.cos(0.1)])
    assert axis[1] == pytest.approx([np.sin(0.1), 0.0, np.cos(0.1)])


def test_mixer_reproduces_a_feasible_command() -> None:
    p = _params(1)
    u, tau, sat = mix(np.array([6.5]), np.array([[0.1, -0.05, 0.02]]), p)
    assert u[0] == pytest.approx(6.5)
    assert tau[0] == pytest.approx([0.1, -0.05, 0.02])
    assert sat[0] == 0.0


def test_mixer_stays_within_rotor_limits_and_keeps_roll_pitch_first() -> None:
    p = _params(1, airmode=True)  # one-way rotors, 0..10 N, arm 0.2 m
    rng = np.random.default_rng(4)
    thrust = rng.uniform(0.0, 50.0, 500)
    torque = rng.uniform(-3.0, 3.0, (500, 3))
    u, tau, sat = mix(thrust, torque, plant_params([Airframe(airmode=True)] * 500))
    # Recover rotor thrusts from Eq. (7) and check them against the limits.
    d, c = 0.2, 3.1e-7 / 1.5e-6
    m = np.array([[1, 1, 1, 1], [0, d, 0, -d], [-d, 0, d, 0], [-c, c, -c, c]], dtype=float)
    f = np.linalg.solve(m, np.column_stack([u, tau]).T).T
    assert f.min() >= -1e-9
    assert f.max() <= p.rotor_max[0] + 1e-9
    # Within the roll/pitch capacity (2 d fmax / 2 = 2 N m), roll and pitch come through whole.
    ok = np.abs(torque[:, :2]).max(axis=1) < 1.0
    assert tau[ok, :2] == pytest.approx(torque[ok, :2], abs=1e-9)
    assert sat.max() == 1.0


def test_mixer_raises_thrust_to_make_torque_at_idle() -> None:
    # At zero collective, a one-way rotor set can only make torque by adding thrust.
    u, tau, sat = mix(np.array([0.0]), np.array([[0.4, 0.0, 0.0]]), _params(1, airmode=True))
    assert tau[0, 0] == pytest.approx(0.4)
    assert u[0] > 0.0 and sat[0] == 1.0


def test_without_airmode_the_collective_is_kept() -> None:
    # PX4's default: at 1 N collective (0.25 N a rotor) roll gets at most 2 d 0.25 = 0.1 N m.
    u, tau, sat = mix(np.array([1.0, 6.5]), np.array([[0.4, 0.0, 0.0], [0.1, 0.0, 0.0]]), _params(2))
    assert u == pytest.approx([1.0, 6.5])
    assert tau[0] == pytest.approx([0.1, 0.0, 0.0])
    assert tau[1] == pytest.approx([0.1, 0.0, 0.0])
    assert list(sat) == [1.0, 0.0]


def test_reversible_rotors_make_torque_without_thrust() -> None:
    u, tau, _sat = mix(np.array([0.0]), np.array([[0.4, 0.2, 0.1]]), _params(1, reversible=True))
    assert u[0] == pytest.approx(0.0, abs=1e-12)
    assert tau[0] == pytest.approx([0.4, 0.2, 0.1])


def test_hover_is_an_equilibrium() -> None:
    p = _params(2)
    x = np.zeros((2, 12))
    x[1, 0:3] = [1.0, 2.0, 3.0]
    x0 = x.copy()
    u = p.mass * GRAVITY
    for k in range(1000):
        rk4_quad(x, k * 1e-3, 1e-3, u, np.zeros((2, 3)), _no_loads(2), p)
    assert x == pytest.approx(x0, abs=1e-12)


def test_free_fall_and_spin_up_match_closed_form() -> None:
    p = _params(1, drag_linear=(0.0, 0.0, 0.0), drag_angular=(0.0, 0.0, 0.0))
    x = np.zeros((1, 12))
    tau = np.array([[0.01, 0.0, 0.0]])
    for k in range(500):
        rk4_quad(x, k * 1e-3, 1e-3, np.zeros(1), tau, _no_loads(1), p)
    t = 0.5
    assert x[0, 2] == pytest.approx(-0.5 * GRAVITY * t**2, rel=1e-9)
    assert x[0, 6] == pytest.approx(0.5 * 0.01 / 7.5e-3 * t**2, rel=1e-9)


def test_step_load_pushes_the_vehicle() -> None:
    p = _params(1, drag_linear=(0.0, 0.0, 0.0))
    x = np.zeros((1, 12))
    d = _no_loads(1, step_time=-1.0, step_amp=np.array([[1.3, 0.0, 0.0]]))
    for k in range(1000):
        rk4_quad(x, k * 1e-3, 1e-3, p.mass * GRAVITY, np.zeros((1, 3)), d, p)
    assert x[0, 0] == pytest.approx(0.5 * (1.3 / 0.65) * 1.0**2, rel=1e-6)
