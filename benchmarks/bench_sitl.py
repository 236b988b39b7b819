"""Speed of sitl_mock (issue 3's targets). Run: python benchmarks/bench_sitl.py [--attitude companion]

Real-time factor of 7 vehicles (2 kHz physics, the autopilot's attitude path by default or the
companion attitude RISE, telemetry at 50 Hz), free-running and in lockstep with a minimal
client in another process, and the largest fleet that keeps real time on one core. The
vehicles are ready at boot (``ready_after_s = 0``): a lockstep client answers their position.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time

from pymavlink.dialects.v20 import ardupilotmega as mav

from sitl_mock.config import FleetConfig
from sitl_mock.fleet import Fleet
from sitl_mock.harness import free_base_port

ATTITUDE = "autopilot"


def free_running(n: int, seconds: float) -> float:
    cfg = FleetConfig(n=n, base_port=free_base_port(n), speedup=1e9, attitude=ATTITUDE, ready_after_s=0.0)
    fleet = Fleet(cfg, log=lambda _s: None)
    try:
        t0 = time.perf_counter()
        fleet.run(lambda: False, duration_s=seconds)
        return seconds / (time.perf_counter() - t0)
    finally:
        fleet.close()


def _client(base: int, n: int, ready: mp.synchronize.Event, stop: mp.synchronize.Event) -> None:
    import socket

    socks = []
    for i in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", base + i))
        s.settimeout(0.2)
        socks.append(s)
    ready.set()
    codecs = [mav.MAVLink(None, srcSystem=255, srcComponent=190) for _ in range(n)]
    enc = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    while not stop.is_set():
        for i, s in enumerate(socks):
            try:
                data, addr = s.recvfrom(65535)
            except TimeoutError:
                continue
            for m in codecs[i].parse_buffer(data) or []:
                if m.get_type() == "LOCAL_POSITION_NED":
                    out = enc.set_attitude_target_encode(
                        m.time_boot_ms, i + 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5
                    )
                    s.sendto(out.pack(enc), addr)


def lockstep(n: int, seconds: float) -> float:
    base = free_base_port(n)
    ready, stop = mp.Event(), mp.Event()
    proc = mp.Process(target=_client, args=(base, n, ready, stop), daemon=True)
    proc.start()
    ready.wait(10)
    cfg = FleetConfig(
        n=n, base_port=base, lockstep=True, lockstep_hz=50.0, attitude=ATTITUDE, ready_after_s=0.0
    )
    fleet = Fleet(cfg, log=lambda _s: None)
    try:
        fleet.run(lambda: False, duration_s=0.5)  # contact: the first answers
        t0 = time.perf_counter()
        t_sim0 = fleet.t
        fleet.run(lambda: False, duration_s=t_sim0 + seconds)
        return (fleet.t - t_sim0) / (time.perf_counter() - t0)
    finally:
        stop.set()
        proc.join(5)
        fleet.close()


def largest_real_time(seconds: float) -> tuple[int, float]:
    lo, hi = 7, 400
    best = (7, free_running(7, seconds))
    while hi - lo > max(5, lo // 10):
        mid = (lo + hi) // 2
        rtf = free_running(mid, seconds)
        if rtf >= 1.0:
            lo, best = mid, (mid, rtf)
        else:
            hi = mid
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds a case")
    ap.add_argument("--attitude", choices=("autopilot", "companion"), default="autopilot")
    args = ap.parse_args()
    global ATTITUDE
    ATTITUDE = args.attitude
    rows = [["case", "real-time factor", "target"]]
    rows.append(["7 vehicles, free-running", f"{free_running(7, args.seconds):.1f}x", ">= 10x"])
    rows.append(["7 vehicles, lockstep at 50 Hz, minimal client", f"{lockstep(7, args.seconds):.1f}x", ""])
    n, rtf = largest_real_time(min(args.seconds, 5.0))
    rows.append([f"largest fleet in real time: {n} vehicles", f"{rtf:.2f}x", ">= 100 vehicles"])
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    for k, r in enumerate(rows):
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))
        if k == 0:
            print("  ".join("-" * w for w in widths))


if __name__ == "__main__":
    main()
