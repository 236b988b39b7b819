"""The replay's report page: one self-contained ``index.html`` beside its figures.

Inline CSS, no JavaScript, no network: the page opens from a USB stick in the field.
Every text that came from the log (names, mode strings, problems) is escaped.
"""

from __future__ import annotations

import html
import os
from collections.abc import Sequence
from pathlib import Path
from urllib.parse import quote

from quadlink.report.replay_result import Replay

CAPTIONS = {
    "trajectory_3d": "World ENU track of every vehicle; the leader bold, o at the start, s at the end.",
    "position": "Position x/y/z (world ENU) against time.",
    "errors": "Leader tracking error xi_d - xi and the followers' formation errors, per axis.",
    "attitude": "Roll, pitch, yaw reported (solid) and setpoints sent (dashed), per vehicle.",
    "thrust": "Normalized thrust setpoints sent to each vehicle.",
    "modes": "Flight modes over time, one row per vehicle.",
    "whatif": "Setpoints as flown and as re-computed, and their difference.",
}

CSS = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 1.5em auto; max-width: 1200px;
       padding: 0 1em; color: #222; }
h1 { font-size: 1.5em; margin-bottom: 0.1em; word-break: break-all; }
h2 { font-size: 1.15em; margin-top: 1.6em; border-bottom: 1px solid #ddd; }
.sub { color: #666; margin-top: 0; }
table { border-collapse: collapse; margin: 0.4em 0; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: left; }
th { background: #f0f0f0; }
tbody tr:nth-child(even) { background: #fafafa; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
.warn { background: #fff4e5; border: 1px solid #f0a030; border-left: 6px solid #f0a030;
        padding: 0.5em 1em; margin: 1em 0; }
.warn h2 { border: none; margin-top: 0.2em; }
figure { margin: 1.2em 0; }
figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { color: #555; font-size: 0.9em; }
"""


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def _is_number(cell: str) -> bool:
    """A cell that reads as a number (units after it allowed), so it is right-aligned."""
    head = cell.strip().split(" ")[0].rstrip("%")
    try:
        float(head)
    except ValueError:
        return False
    return True


def _cell(text: str) -> str:
    return f'<td class="num">{_e(text)}</td>' if _is_number(text) else f"<td>{_e(text)}</td>"


def _table(rows: Sequence[Sequence[str]]) -> str:
    """rows[0] is the header; an empty table gives no markup."""
    if not rows:
        return ""
    head = "".join(f"<th>{_e(c)}</th>" for c in rows[0])
    body = ["<tr>" + "".join(_cell(str(c)) for c in r) + "</tr>" for r in rows[1:]]
    return f"<table>\n<thead><tr>{head}</tr></thead>\n<tbody>\n" + "\n".join(body) + "\n</tbody>\n</table>"


def _problems(problems: Sequence[str]) -> str:
    if not problems:
        return ""
    items = "\n".join(f"<li>{_e(p)}</li>" for p in problems)
    heading = f"<h2>Problems found in the log ({len(problems)})</h2>"
    return f'<div class="warn">\n{heading}\n<ul>\n{items}\n</ul>\n</div>'


def _src(out: Path, fig: Path) -> str:
    """The figure's address relative to the page (its bare name when it lies elsewhere)."""
    try:
        rel = Path(os.path.relpath(fig.resolve(), out.resolve()))
    except ValueError:  # another drive on Windows
        rel = Path(fig.name)
    if rel.parts and rel.parts[0] == "..":
        rel = Path(fig.name)
    return quote(rel.as_posix())


def _figure(out: Path, fig: Path) -> str:
    caption = CAPTIONS.get(fig.stem, fig.stem.replace("_", " "))
    return (
        f'<figure>\n<img src="{_e(_src(out, fig))}" alt="{_e(caption)}">\n'
        f"<figcaption>{_e(fig.name)}: {_e(caption)}</figcaption>\n</figure>"
    )


def write_index(
    out: Path,
    replay: Replay,
    table: list[list[str]],
    figures: list[Path],
    extra_tables: dict[str, list[list[str]]] | None = None,
) -> Path:
    """Write ``out/index.html``: title, problems (if any), the summary table (table[0] is its
    header), each extra table under its heading, then the figures with captions."""
    out.mkdir(parents=True, exist_ok=True)
    names = ", ".join(v.name for v in replay.vehicles) or "none"
    sub = f"{len(replay.vehicles)} vehicle(s): {names}; times are {replay.time_label}"
    parts = [
        f"<h1>{_e(replay.title)}</h1>",
        f'<p class="sub">{_e(sub)}</p>',
        _problems(replay.problems),
        "<h2>Summary</h2>\n" + (_table(table) or "<p>No summary.</p>"),
    ]
    parts += [
        f"<h2>{_e(h)}</h2>\n" + (_table(t) or "<p>No data.</p>") for h, t in (extra_tables or {}).items()
    ]
    if figures:
        parts.append("<h2>Figures</h2>")
        parts += [_figure(out, f) for f in figures]
    page = (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{_e(replay.title)} - quadlink replay</title>\n<style>{CSS}</style>\n</head>\n<body>\n"
        + "\n".join(p for p in parts if p)
        + "\n</body>\n</html>\n"
    )
    path = out / "index.html"
    path.write_text(page, encoding="utf-8")
    return path
