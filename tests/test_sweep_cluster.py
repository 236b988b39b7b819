"""quadlink sweep through a real Dask cluster of two worker processes on this machine gives the
rows a local run gives."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import dask.distributed as distributed  # in the test extra: a missing Dask fails, never skips

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"
ARGS = ["--config", str(PAPER), "--vary", "payload=0.8:1.2", "--vary", "wind_speed_m_s=0:4"]
ARGS += ["--vary", "delay_s=0:0.01:2", "--samples", "6", "--duration", "4", "--quiet", "--no-figures"]


def _rows(out: Path) -> dict[str, dict[str, str]]:
    with (out / "rows.csv").open(encoding="utf-8") as f:
        return {r["sample"]: r for r in csv.DictReader(f)}


def _sweep(*extra: str) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, "-m", "quadlink", "sweep", *ARGS, *extra]
    return subprocess.run(argv, capture_output=True, text=True, timeout=900)


def test_a_two_worker_dask_cluster_gives_the_local_rows(tmp_path: Path) -> None:
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0", scheduler_port=0
    )
    try:
        done = _sweep("--cluster", cluster.scheduler_address, "--out", str(tmp_path / "cluster"))
        assert done.returncode == 0, done.stderr
        assert "on 2 workers" in done.stderr
    finally:
        cluster.close()
    local = _sweep("--workers", "2", "--out", str(tmp_path / "local"))
    assert local.returncode == 0, local.stderr
    a, b = _rows(tmp_path / "cluster"), _rows(tmp_path / "local")
    assert sorted(a) == [str(i) for i in range(6)]
    assert a == b


def test_no_scheduler_there_is_one_line_and_exit_2(tmp_path: Path) -> None:
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    argv = [sys.executable, "-m", "quadlink", "sweep", *ARGS, "--out", str(tmp_path / "x")]
    argv += ["--cluster", f"tcp://127.0.0.1:{port}"]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2
    assert "no Dask scheduler answers" in done.stderr and "Traceback" not in done.stderr
