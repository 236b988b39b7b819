"""The longest test files first: the suite runs on two workers, a file each (``--dist
loadfile``), and a long flight file handed out last leaves one worker running it alone."""

from __future__ import annotations

import pytest

# the files of MAVLink flights, longest first (a worker's wall time on 2 cores)
FIRST = (
    "test_fly.py",
    "test_fly_faults.py",
    "test_replay.py",
    "test_fly_autopilots.py",
    "test_fly_signing.py",
    "test_characterize.py",
    "test_onboard_logs.py",
    "test_fuzz.py",
    "test_sweep.py",  # quadlink sweep: its processes, a kill and a flight
    "test_sim_link.py",
    "test_sweep_cluster.py",
    "test_companion.py",
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    def rank(item: pytest.Item) -> int:
        name = item.path.name
        return FIRST.index(name) if name in FIRST else len(FIRST)

    items.sort(key=rank)  # stable: within a file, and among the rest, the order stays
