"""``quadlink sweep --check-fly N``: a few of the sweep's samples flown again by ``quadlink fly``
over sitl_mock with the same payload, wind, disturbances and link faults, and the two compared.

The in-process engine models the link and the vehicles the way fly meets them; this check says
whether it does, for the user's own config. Compared: the leader's steady error and the
followers' first disturbance peak (the median over the followers: with loss, which packets go
differs between the two runs, and single followers scatter). They agree when each is within
``AGREE`` of fly's.
"""

from __future__ import annotations

import json
import math
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

import yaml

from quadlink.config.scenario import Scenario
from quadlink.errors import QuadlinkError

from .keys import LINK_KEYS, config_part, data_with, variation_of

AGREE = 0.2


def pick(samples: list[tuple[int, dict[str, float]]], n: int) -> list[int]:
    """n sample numbers spread along the first key (the ends and between)."""
    if not samples or n <= 0:
        return []
    order = sorted(samples, key=lambda s: next(iter(s[1].values())) if s[1] else 0.0)
    if n == 1:
        return [order[len(order) // 2][0]]
    idx = sorted({round(k * (len(order) - 1) / (n - 1)) for k in range(n)})
    return [order[i][0] for i in idx]


def flight_config(
    data: dict[str, Any], base: Scenario, values: dict[str, float], duration_s: float | None
) -> dict[str, Any]:
    """The sweep's config with one sample's values written in as fly and sitl_mock read them."""
    out = data_with(data, base, config_part(values))
    v = variation_of(values)
    d = out.setdefault("disturbances", {})
    d["mass_scale"] = float(d.get("mass_scale", 1.0)) * v.mass_scale
    d["inertia_scale"] = float(d.get("inertia_scale", 1.0)) * (v.inertia_scale or 1.0)
    base_wind = d.get("wind_enu_m_s", [0.0, 0.0, 0.0])
    d["wind_enu_m_s"] = [float(a) + b for a, b in zip(base_wind, v.wind_enu_m_s, strict=True)]
    bd = base.disturbances
    for name, key, given, configured in (
        ("leader_step", "amplitude_n", v.step_n, bd.step_amplitude_n),
        ("leader_torque", "amplitude_nm", v.torque_nm, bd.torque_amplitude_nm),
        ("follower_pulse", "amplitude_m_s2", v.pulse_m_s2, bd.pulse_amplitude_m_s2),
    ):
        if given is not None or v.disturbance_scale != 1.0:
            section = d.setdefault(name, {})
            if given is not None:
                section["enabled"] = True
            section[key] = (configured if given is None else given) * v.disturbance_scale
    link = {k: values[k] for k in LINK_KEYS if k in values}
    if link:
        loss, delay, jitter = (link.get(k, 0.0) for k in ("loss", "delay_s", "jitter_s"))
        up, down = link.get("delay_up_s", delay), link.get("delay_down_s", delay)
        faults = f"loss={loss:g},jitter={jitter:g},up.delay={up:g},down.delay={down:g}"
        out.setdefault("sim", {})["faults"] = faults
    if duration_s is not None:
        out["duration_s"] = duration_s
    return out


def figures(doc: dict[str, Any]) -> dict[str, float]:
    vs = doc["vehicles"]
    leader = [
        v["steady_mean_norm_m"] for v in vs.values() if v["role"] == "leader" and "steady_mean_norm_m" in v
    ]
    peaks = [
        v["events"][0]["peak_norm_m"] for v in vs.values() if v["role"] == "follower" and v.get("events")
    ]
    return {
        "leader_steady_m": max(leader) if leader else math.nan,
        "follower_peak_m": statistics.median(peaks) if peaks else math.nan,
    }


def check_fly(
    out: Path,
    data: dict[str, Any],
    base: Scenario,
    samples: dict[int, dict[str, float]],
    docs: dict[int, dict[str, Any]],
    duration_s: float | None,
    quiet: bool,
) -> list[dict[str, Any]]:
    """Fly each chosen sample; a list of comparisons (also written to check_fly.json)."""
    folder = out / "check_fly"
    folder.mkdir(exist_ok=True)
    results = []
    for number, values in samples.items():
        cfg = folder / f"sample_{number}.yaml"
        cfg.write_text(
            yaml.safe_dump(flight_config(data, base, values, duration_s), sort_keys=False), encoding="utf-8"
        )
        run = folder / f"sample_{number}"
        argv = [
            sys.executable,
            "-m",
            "quadlink",
            "fly",
            "--config",
            str(cfg),
            "--out",
            str(run),
            "--no-report",
            "--quiet",
        ]
        if not quiet:
            print(f"  check-fly: sample {number}: quadlink fly over sitl_mock ...", file=sys.stderr)
        proc = subprocess.run(argv, capture_output=True, text=True)
        metrics = run / "metrics.json"
        if not metrics.exists():
            tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
            raise QuadlinkError(
                f"--check-fly: sample {number}: quadlink fly failed (exit {proc.returncode}): {tail}"
            )
        flown = figures(json.loads(metrics.read_text(encoding="utf-8")))
        engine = figures(docs[number])
        ratio = {k: engine[k] / flown[k] if flown[k] else math.nan for k in flown}
        agree = all(math.isfinite(r) and abs(r - 1.0) <= AGREE for r in ratio.values())
        results.append(
            {
                "sample": number,
                **values,
                "engine": engine,
                "fly": flown,
                "ratio": ratio,
                "agree": agree,
                "fly_exit": proc.returncode,
            }
        )
    (out / "check_fly.json").write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")
    return results
