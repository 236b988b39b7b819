"""``sitl-mock``: the MAVLink fleet's command line (the fleet itself is the next issue)."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    sys.stderr.write(
        "sitl-mock: the MAVLink-speaking fleet is not built yet; only its plant "
        "(sitl_mock.dynamics) exists. Use `quadlink sim` for the in-process simulation.\n"
    )
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
