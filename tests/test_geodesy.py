"""WGS-84 geodesy on both sides of the link, against values neither side computed.

quadlink (``quadlink.model.frames``: geodetic -> ECEF -> ENU) and sitl_mock (``sitl_mock.geodesy``:
ENU -> ECEF -> geodetic by Vermeille's closed form) are written apart and by different
methods, and each is held to numbers from GeographicLib (C. F. F. Karney), the reference
implementation of these conversions:

- the examples printed in GeographicLib's CartConvert(1) manual page (EXAMPLES section,
  GeographicLib 2.1.2, Debian package geographiclib-tools): 33.3 44.4 6000 -> ECEF
  3816209.60 3737108.55 3485109.57, and with ``-l 33 44 20`` -> local 37288.97 33374.29
  5783.64 (printed to 1 cm, cut rather than rounded);
- pymap3d's documented test value (geospace-code/pymap3d, src/pymap3d/tests/test_geodetic.py:
  ``lla0 = (42, -82, 200)``, ``xyz0 = (660675.2518247, -4700948.68316, 4245737.66222)``);
- the tables below, computed here with GeographicLib's CartConvert 2.1.2 at 1e-9 m
  (``echo LAT LON H | CartConvert -p 9 -l LAT0 LON0 H0`` for geodetic -> local ENU, and
  ``echo E N U | CartConvert -r -p 9 -l LAT0 LON0 H0`` for the reverse), about 1 km from four
  origins: the default home (47.397742, 8.545594, 488) and latitudes 0, 45 and 80 degrees.

The target is 1 mm over 1 km; both sides agree with GeographicLib to about a nanometre.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from sitl_client import Client

from quadlink.mavlink import codec
from quadlink.model import frames
from sitl_mock import geodesy
from sitl_mock.config import FleetConfig
from sitl_mock.harness import free_base_port, running_fleet

HOME = (47.397742, 8.545594, 488.0)
ORIGINS = [HOME, (0.0, 0.0, 0.0), (45.0, 10.0, 100.0), (80.0, -150.0, 20.0)]

# (origin, (lat deg, lon deg, h m), CartConvert -l: (east, north, up) m)
FORWARD = [
    (HOME, (47.406742, 8.545594, 488.0), (0.0, 1000.684806679, -0.078593623)),
    (HOME, (47.397742, 8.558594, 488.0), (981.441600019, 0.081954829, -0.075367290)),
    (HOME, (47.391742, 8.536594, 538.0), (-679.542019367, -667.088280140, 49.928942121)),
    (HOME, (47.397842, 8.545694, 490.0), (7.549538913, 11.118719787, 1.999985837)),
    (ORIGINS[1], (0.009, 0.0, 0.0), (0.0, 995.168478384, -0.078160350)),
    (ORIGINS[1], (0.0, 0.013, 0.0), (1447.153367896, 0.0, -0.164174343)),
    (ORIGINS[1], (-0.006, -0.009, 50.0), (-1001.883261544, -663.450889729, 49.886574066)),
    (ORIGINS[1], (0.0001, 0.0001, 2.0), (11.131952570, 11.057431073, 1.999980636)),
    (ORIGINS[2], (45.009, 10.0, 100.0), (0.0, 1000.202492037, -0.078555742)),
    (ORIGINS[2], (45.0, 10.013, 100.0), (1025.024891171, 0.082226185, -0.082226185)),
    (ORIGINS[2], (44.994, 9.991, 150.0), (-709.712233387, -666.766604865, 49.925671520)),
    (ORIGINS[2], (45.0001, 10.0001, 102.0), (7.884795676, 11.113360728, 1.999985436)),
    (ORIGINS[3], (80.009, -150.0, 20.0), (0.0, 1004.942873952, -0.078928034)),
    (ORIGINS[3], (80.0, -149.987, 20.0), (252.116097693, 0.028167141, -0.004966627)),
    (ORIGINS[3], (79.994, -150.009, 70.0), (-174.646916782, -669.953342008, 49.962538735)),
    (ORIGINS[3], (80.0001, -149.9999, 22.0), (1.939336028, 11.166034139, 1.999989962)),
]

# (origin, (east, north, up) m, CartConvert -r -l: (lat deg, lon deg, h m))
REVERSE = [
    (HOME, (0, 1000, 0), (47.40673584085164, 8.54559400000000, 488.078486090)),
    (HOME, (1000, 0, 0), (47.39774123477147, 8.55883982089919, 488.078244526)),
    (HOME, (-700, -650, 50), (47.39189566681905, 8.53632302327656, 538.071499672)),
    (HOME, (600, 800, -20), (47.40493682087235, 8.55354259957964, 468.078399365)),
    (HOME, (7.5, 11.1, 2), (47.39784183163770, 8.54569334381507, 490.000014073)),
    (ORIGINS[1], (0, 1000, 0), (0.00904369469464, 0.0, 0.078921124)),
    (ORIGINS[1], (1000, 0, 0), (0.0, 0.00898315276759, 0.078392797)),
    (ORIGINS[1], (-700, -650, 50), (-0.00587835515171, -0.00628815766896, 50.071756082)),
    (ORIGINS[1], (600, 800, -20), (0.00723497858504, 0.00538990859002, -19.921268825)),
    (ORIGINS[2], (0, 1000, 0), (45.00899817783107, 10.0, 100.078523936)),
    (ORIGINS[2], (1000, 0, 0), (44.99999929579968, 10.01268261852772, 100.078260266)),
    (ORIGINS[2], (-700, -650, 50), (44.99415087769130, 9.99112313954426, 150.071523373)),
    (ORIGINS[2], (600, 800, -20), (45.00719831245856, 10.00761054798590, 80.078429254)),
    (ORIGINS[3], (0, 1000, 0), (80.00895573284312, -150.0, 20.078153518)),
    (ORIGINS[3], (1000, 0, 0), (79.99999603135035, -149.94843646836605, 20.078137654)),
    (ORIGINS[3], (-700, -650, 50), (79.99417687307015, -150.03607341397429, 70.071306768)),
    (ORIGINS[3], (600, 800, -20), (80.00716317931239, -149.96903982737388, 0.078148050)),
]

MM = 1e-3


def _metres_apart(lat: float, a: tuple[float, float, float], b: tuple[float, float, float]) -> float:
    """How far apart two nearby geodetic points are [m] (north, east and up, as a local frame
    sees them: 1e-9 deg is 0.1 mm)."""
    r = 6371e3
    north = math.radians(a[0] - b[0]) * r
    east = math.radians(a[1] - b[1]) * r * math.cos(math.radians(lat))
    return math.sqrt(north * north + east * east + (a[2] - b[2]) ** 2)


def test_quadlink_ecef_matches_the_published_examples() -> None:
    # CartConvert(1), EXAMPLES: printed to 1 cm (cut, not rounded: 5783.646616 shows as 5783.64)
    assert frames.geodetic_to_ecef(33.3, 44.4, 6000.0) == pytest.approx(
        [3816209.60, 3737108.55, 3485109.57], abs=0.01
    )
    # pymap3d's test_geodetic.py: printed to 10 um
    assert frames.geodetic_to_ecef(42.0, -82.0, 200.0) == pytest.approx(
        [660675.2518247, -4700948.68316, 4245737.66222], abs=1e-5
    )
    # CartConvert(1), EXAMPLES: -l 33 44 20, 40 km away, printed to 1 cm
    enu = frames.geodetic_to_enu(33.3, 44.4, 6000.0, (33.0, 44.0, 20.0))
    assert enu == pytest.approx([37288.97, 33374.29, 5783.64], abs=0.01)


@pytest.mark.parametrize(("origin", "point", "expected"), FORWARD)
def test_quadlink_geodetic_to_enu_within_a_millimetre(origin, point, expected) -> None:
    enu = frames.geodetic_to_enu(*point, origin)
    assert float(np.linalg.norm(enu - np.array(expected))) < MM


def test_a_sphere_would_fail_these_tables() -> None:
    """The check is sharp: the former spherical flat-earth formula is 1.2 m off at 1 km."""
    origin, point, expected = FORWARD[0]
    lat0 = origin[0]
    north_sphere = math.radians(point[0] - lat0) * 6378137.0
    assert abs(north_sphere - expected[1]) > 1.0


@pytest.mark.parametrize(("origin", "enu", "expected"), REVERSE)
def test_sitl_mock_enu_to_geodetic_within_a_millimetre(origin, enu, expected) -> None:
    got = geodesy.enu_to_geodetic(np.array(enu, dtype=float), origin)
    assert _metres_apart(origin[0], got, expected) < MM


def test_sitl_mock_and_quadlink_invert_each_other() -> None:
    """Two methods, one ellipsoid: sitl_mock's point read back by quadlink, 1 km around each
    origin and at more latitudes, to a micrometre (the two share no code)."""
    rng = np.random.default_rng(3)
    for lat0 in (-89.0, -60.0, -30.0, 0.0, 12.5, 47.397742, 70.0, 85.0):
        origin = (lat0, float(rng.uniform(-180, 180)), float(rng.uniform(-100, 3000)))
        for _ in range(20):
            p = rng.uniform([-1000, -1000, -50], [1000, 1000, 200])
            back = frames.geodetic_to_enu(*geodesy.enu_to_geodetic(p, origin), origin)
            assert float(np.linalg.norm(back - p)) < 1e-6


def test_positions_on_the_wire_place_the_vehicles(tmp_path) -> None:
    """HOME_POSITION and GLOBAL_POSITION_INT from a running fleet over UDP, decoded by
    quadlink's codec and placed in the world as ``flight.preflight.place_in_world`` does
    (against the leader's home): each vehicle lands where it spawned, to the wire's
    resolution (1e-7 deg: 1.1 cm north, 0.75 cm east here; 1 mm of altitude), on both ends."""
    spawn = np.array([[0.0, 0.0, 0.0], [700.0, -650.0, 0.0], [-400.0, 900.0, 0.0]])
    base = free_base_port(len(spawn))
    lat = math.radians(HOME[0])
    step = 0.5e-7 * math.radians(1.0) * 6400e3  # half of 1e-7 deg, on a radius above WGS-84's (6370-6389 km)
    half_step = np.array([step * math.cos(lat), step, 1e-3])  # east, north, altitude (whole mm)
    cfg = FleetConfig(n=len(spawn), base_port=base, speedup=4.0, spawn_enu=spawn, yaw_enu=np.zeros(3))
    with running_fleet(cfg):
        clients = [Client(f"udpin:127.0.0.1:{base + i}", sysid=i + 1) for i in range(len(spawn))]
        try:
            homes = [codec.home_of(c.wait("HOME_POSITION", timeout=20.0)) for c in clients]
            globals_ = [codec.global_of(c.wait("GLOBAL_POSITION_INT", timeout=20.0)) for c in clients]
        finally:
            for c in clients:
                c.close()
    origin = (homes[0].lat_deg, homes[0].lon_deg, homes[0].alt_m)
    for i, (home, where) in enumerate(zip(homes, globals_, strict=True)):
        placed = frames.geodetic_to_enu(home.lat_deg, home.lon_deg, home.alt_m, origin)
        now = frames.geodetic_to_enu(where.lat_deg, where.lon_deg, where.alt_m, origin)
        # the vehicle's and the leader's home are each rounded to the wire's step
        assert np.all(np.abs(placed - spawn[i]) <= 2.0 * half_step + 1e-6), (i, placed - spawn[i])
        assert np.all(np.abs(now - spawn[i]) <= 2.0 * half_step + 0.01), (i, now - spawn[i])
