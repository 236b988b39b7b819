"""The laws applied one element (or one row) at a time, as the simulator's fused loop applies
them, give the array kernels' results bit for bit: one definition, two ways of calling it."""

import numpy as np

from quadlink.control.differentiator import td_law, td_step, wrap_angle, wrap_pi
from quadlink.control.follower import formation_error, formation_error_row
from quadlink.control.gains import PAPER
from quadlink.control.inverter import invert, invert_row, limit_row, limit_thrust_vector
from quadlink.control.ismc import ismc_law, ismc_step
from quadlink.control.rise import rise_law, rise_step

RNG = np.random.default_rng(7)


def _bits(a: object) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.int64)


def test_wrap_angle_is_wrap_pi_bit_for_bit() -> None:
    pi = np.pi
    edges = [0.0, -0.0, pi, -pi, 2 * pi, -2 * pi, 3 * pi, 1e-300, -1e-17, 1e300, -1e300]
    edges += [np.nextafter(pi, 0.0), np.nextafter(-pi, 0.0), np.nextafter(pi, 4.0), np.nextafter(-pi, -4.0)]
    a = np.concatenate([edges, RNG.uniform(-20.0, 20.0, 2000), pi + RNG.normal(0.0, 1e-15, 200)])
    one_by_one = np.array([wrap_angle(float(x)) for x in a])
    assert np.array_equal(_bits(one_by_one), _bits(wrap_pi(a)))


def test_rise_ismc_and_differentiator_element_by_element() -> None:
    n = 5
    e, e_dot, res = (RNG.normal(0.0, 1.0, (n, 3)) for _ in range(3))
    res[RNG.uniform(size=(n, 3)) < 0.5] = 0.0
    g, f = PAPER.position, PAPER.formation
    integral, e2_0, p_hat = RNG.normal(0.0, 1.0, (3, n, 3))
    x1, x2, target = RNG.normal(0.0, 3.0, (3, n, 3))
    rise = [rise_law(integral[i, j], e2_0[i, j], e[i, j], e_dot[i, j], 0.01, g.lam[j], g.sigma[j],
                     g.ks[j], g.beta[j], res[i, j]) for i in range(n) for j in range(3)]  # fmt: skip
    ismc = [ismc_law(p_hat[i, j], e[i, j], e_dot[i, j], 0.01 * f.adapt[j], f.mu[j], f.k[j], f.c[j],
                     f.eps[j], res[i, j]) for i in range(n) for j in range(3)]  # fmt: skip
    td = [td_law(x1[i, j], x2[i, j], wrap_angle(x1[i, j] - target[i, j]), 5.0, 0.01)
          for i in range(n) for j in range(3)]  # fmt: skip
    out = rise_step(integral, e2_0, e, e_dot, 0.01, g.lam, g.sigma, g.ks, g.beta, res)
    assert np.array_equal(_bits([r[1] for r in rise]), _bits(out.ravel()))
    assert np.array_equal(_bits([r[0] for r in rise]), _bits(integral.ravel()))
    out = ismc_step(p_hat, e, e_dot, 0.01 * f.adapt, f.mu, f.k, f.c, f.eps, res)
    assert np.array_equal(_bits([r[1] for r in ismc]), _bits(out.ravel()))
    assert np.array_equal(_bits([r[0] for r in ismc]), _bits(p_hat.ravel()))
    accel = td_step(x1, x2, target, 5.0, 0.01)
    assert np.array_equal(_bits([r[2] for r in td]), _bits(accel.ravel()))
    assert np.array_equal(_bits([r[0] for r in td]), _bits(x1.ravel()))
    assert np.array_equal(_bits([r[1] for r in td]), _bits(x2.ravel()))


def test_limits_inverter_and_formation_row_by_row() -> None:
    n = 40
    v = RNG.normal(0.0, 8.0, (n, 3)) + np.array([0.0, 0.0, 6.0])
    u_min, u_max = RNG.uniform(0.5, 3.0, n), RNG.uniform(8.0, 20.0, n)
    tilt = np.radians(40.0)
    lim, flags = limit_thrust_vector(v, tilt, u_min, u_max)
    rows = [limit_row(tuple(v[i]), tilt, np.sin(tilt), np.cos(tilt), u_min[i], u_max[i]) for i in range(n)]
    assert np.array_equal(_bits([r[0] for r in rows]), _bits(lim))
    assert np.array_equal(flags, [r[1] for r in rows])
    assert {0.0, 1.0, 2.0} <= set(flags.tolist())  # each limit path was taken
    yaw = RNG.uniform(-3.0, 3.0, n)
    eta, u = invert(lim, yaw)
    inv = [invert_row(tuple(lim[i]), yaw[i]) for i in range(n)]
    assert np.array_equal(_bits([(a, b) for a, b, _ in inv]), _bits(eta[:, :2]))
    assert np.array_equal(_bits([c for _, _, c in inv]), _bits(u))
    args = [RNG.normal(0.0, 2.0, (n, 3)) for _ in range(2)] + [yaw, RNG.normal(0.0, 0.3, n)]
    args += [RNG.normal(0.0, 2.0, (n, 3)) for _ in range(4)]
    e, e_dot = formation_error(*args)
    rows_e = [formation_error_row(*(tuple(a[i]) if a.ndim == 2 else a[i] for a in args)) for i in range(n)]
    assert np.array_equal(_bits([r[0] for r in rows_e]), _bits(e))
    assert np.array_equal(_bits([r[1] for r in rows_e]), _bits(e_dot))
