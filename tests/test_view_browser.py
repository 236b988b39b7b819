"""The fleet view in a real browser: Debian's headless Chromium, driven by Playwright, watching
an embedded 7-vehicle ``quadlink fly`` (one follower's link cut), then the same flight's log in
``quadlink replay --view``. Every wait is on the mission time the page itself shows; the wall
clock only guards against a hang. Screenshots go to test-artifacts/."""

from __future__ import annotations

import contextlib
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from flyhelp import formation_config

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = Path(os.environ.get("QUADLINK_TEST_ARTIFACTS", ROOT / "test-artifacts"))
NAMES = ["leader", *(f"follower{k}" for k in range(1, 7))]
HANG_MS = 600_000  # only against a hang: a first run compiles the kernels for minutes
CUT = "@3:cut=5-7"  # follower3's link, 5-7 s of the scenario's clock


def _chromium() -> str:
    found = os.environ.get("QUADLINK_CHROMIUM") or shutil.which("chromium")
    if not found:
        pytest.fail("the view's tests need Debian's chromium: apt-get install chromium (.ci/run does)")
    return found


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=_chromium(), args=["--no-sandbox"])
        try:
            yield b
        finally:
            b.close()


class Command:
    """A quadlink command in the background, its stderr read line by line."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "quadlink", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.said: list[str] = []
        assert self.proc.stderr is not None
        err = self.proc.stderr
        threading.Thread(target=lambda: [self.lines.put(x) for x in err], daemon=True).start()

    def wait_line(self, part: str) -> str:
        while True:
            line = self.lines.get(timeout=HANG_MS / 1000)
            self.said.append(line)
            if part in line:
                return line

    def url(self) -> str:
        line = self.wait_line(" view at http")
        return line.split(" view at ", 1)[1].split()[0]

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()


def _mission_time(page: Any) -> float:
    return float(page.locator("#clock").get_attribute("data-t") or "nan")


def _wait_mission(page: Any, t: float) -> None:
    page.wait_for_function(
        f"() => {{ const t = document.querySelector('#clock').dataset.t; return t !== '' && +t >= {t}; }}",
        timeout=HANG_MS,
    )


def _positions(page: Any) -> dict[str, tuple[float, ...]]:
    """Each drawn vehicle's world position, as the map's element for it carries it."""
    drawn = page.locator("#map g.vehicle")
    out = {}
    for k in range(drawn.count()):
        g = drawn.nth(k)
        out[g.get_attribute("data-vehicle")] = tuple(float(g.get_attribute(f"data-{c}")) for c in "xyz")
    return out


def _errors(page: Any) -> dict[str, str]:
    return {n: page.locator(f'#vehicles tr[data-vehicle="{n}"] td[data-col="e"]').inner_text() for n in NAMES}


def _raw_errors(page: Any) -> list[float | None]:
    """The newest frame's errors as the page holds them (the table shows them to the mm: a
    steady formation can show the same millimetres two seconds apart)."""
    newest = "() => { const f = window.quadlinkView.frames; return f[f.length - 1].v.map(x => x.e); }"
    return page.evaluate(newest)  # type: ignore[no-any-return]


def _screenshot(page: Any, name: str) -> None:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / name), full_page=True)


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory, browser: Any) -> Iterator[dict[str, Any]]:
    """The live flight watched by two pages; what they saw, and the flight's folder."""
    tmp = tmp_path_factory.mktemp("view")
    cfg = formation_config(tmp, sim={"faults": CUT})
    out = tmp / "run"
    fly = Command(
        "fly", "--config", str(cfg), "--out", str(out), "--view", "0", "--quiet", "--duration", "12"
    )
    seen: dict[str, Any] = {"out": out, "cfg": cfg}
    try:
        url = fly.url()
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(url)
        _wait_mission(page, 2.0)
        seen["drawn"] = _positions(page)
        seen["alt"] = page.locator("#alt rect.altmark").count()
        seen["rows"] = page.locator("#vehicles tbody tr").count()
        seen["modes"] = {
            page.locator(f'#vehicles tr[data-vehicle="{n}"] td[data-col="mode"]').inner_text() for n in NAMES
        }
        seen["a"] = (_mission_time(page), _positions(page), _errors(page), _raw_errors(page))
        _wait_mission(page, 4.0)
        seen["b"] = (_mission_time(page), _positions(page), _errors(page), _raw_errors(page))
        second = browser.new_page()
        second.goto(url)
        _wait_mission(second, 4.5)
        seen["second"] = _positions(second)
        _wait_mission(page, 9.0)
        seen["events"] = page.locator('#events li[data-kind="failsafe"]').all_inner_texts()
        _screenshot(page, "view-live.png")
        page.reload()
        # The catch-up is several messages and the page may draw between them: the clock can
        # show the history's end before the events that follow it are in. A frame newer than
        # the first time drawn was sent after them (one websocket, in order).
        _wait_mission(page, 0.0)
        _wait_mission(page, max(10.0, _mission_time(page) + 0.05))
        seen["after reload"] = (
            _positions(page),
            page.evaluate("() => window.quadlinkView.frames.length"),
            page.locator('#events li[data-kind="failsafe"]').count(),
        )
        seen["page errors"] = errors
        assert fly.proc.stdout is not None  # stderr is the reader thread's: not communicate()
        seen["stdout"] = fly.proc.stdout.read()
        seen["code"] = fly.proc.wait(timeout=HANG_MS / 1000)
        page.close()
        second.close()
        yield seen
    finally:
        fly.stop()


def test_the_live_view_draws_every_vehicle(flown: dict[str, Any]) -> None:
    assert sorted(flown["drawn"]) == sorted(NAMES)
    assert flown["alt"] == 7 and flown["rows"] == 7 and flown["modes"] == {"OFFBOARD"}
    assert sorted(flown["second"]) == sorted(NAMES)  # a second browser at once
    assert flown["page errors"] == []


def test_the_live_view_moves_with_the_flight(flown: dict[str, Any]) -> None:
    (ta, pa, ea, ra), (tb, pb, eb, rb) = flown["a"], flown["b"]
    assert 2.0 <= ta < tb and tb >= 4.0
    moved = [n for n in NAMES if pa[n] != pb[n]]
    assert len(moved) == 7, moved
    assert all(e != "-" for e in (*ea.values(), *eb.values())), (ea, eb)  # the table shows them
    assert None not in ra and None not in rb and ra != rb, (ra, rb)  # ... and they are new ones


def test_a_link_cut_shows_as_a_failsafe_event(flown: dict[str, Any]) -> None:
    events = flown["events"]
    assert any("follower3" in e and "lost" in e for e in events), events


def test_a_reload_catches_up(flown: dict[str, Any]) -> None:
    drawn, frames, failsafes = flown["after reload"]
    assert sorted(drawn) == sorted(NAMES)
    assert frames >= 50  # 10 s of history at 10 frames a second, at least half of it
    assert failsafes >= 1  # the events are sent again


def test_the_flight_ends_with_its_report(flown: dict[str, Any]) -> None:
    out = flown["out"]
    assert flown["code"] == 1  # a lost vehicle: the flight did not meet its limits
    assert (out / "report" / "index.html").is_file() and (out / "report" / "errors.png").is_file()
    assert f"report {out / 'report' / 'index.html'}" in flown["stdout"]


def test_the_replay_view_slider_moves_the_vehicles(flown: dict[str, Any], browser: Any) -> None:
    log = flown["out"] / "flight.tlog"
    replay = Command(
        "replay", str(log), "--config", str(flown["cfg"]), "--view", "0", "--out", str(flown["out"] / "r")
    )
    try:
        url = replay.url()
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        page.goto(url)
        page.wait_for_function(
            "() => window.quadlinkView.hello && window.quadlinkView.frames.length > 50", timeout=HANG_MS
        )
        assert page.locator("#replay").is_visible()

        def at(t: float) -> tuple[float, dict[str, tuple[float, ...]]]:
            page.evaluate(
                f"() => {{ const s = document.querySelector('#slider'); s.value = {t};"
                " s.dispatchEvent(new Event('input')); }"
            )
            page.wait_for_function(
                f"() => Math.abs(+document.querySelector('#clock').dataset.t - {t}) < 0.15"
            )
            return _mission_time(page), _positions(page)

        t1, p1 = at(2.0)
        t2, p2 = at(9.0)
        assert abs(t1 - 2.0) < 0.15 and abs(t2 - 9.0) < 0.15
        assert sorted(p1) == sorted(NAMES) and all(p1[n] != p2[n] for n in NAMES)
        _screenshot(page, "view-replay.png")
        at(3.0)
        page.click("#play")
        _wait_mission(page, 3.5)  # playing moves the clock on
        assert page.locator("#play").inner_text() == "Pause"
        page.close()
        replay.proc.send_signal(signal.SIGTERM)  # a service manager's stop, as Ctrl-C's
        replay.proc.wait(timeout=60)
        assert replay.proc.returncode == 0 and "view stopped" in replay.wait_line("view stopped")
    finally:
        with contextlib.suppress(Exception):
            replay.stop()
