"""The typed reader every config section is read with: a ``Node`` is one YAML mapping with its
file and key path; its accessors check one key each, and every problem is one
``QuadlinkError`` line naming file, key path and what was expected::

    configs/x.yaml: flight.sim.speedup: expected a number > 0, got 'fast'

A section reader takes a node, reads each of its keys with an accessor (``number``,
``optional_number``, ``integer``, ``boolean``, ``choice``, ``string``, ``vector``, ``listing``,
``child``, ``name_or_child``), checks what spans keys with ``fail``, and ends with ``finish``,
which refuses any key it did not read (naming the ones it knows)."""

from __future__ import annotations

import math
import re
import reprlib
from collections.abc import Callable, Mapping
from typing import Any

from quadlink.errors import QuadlinkError

Vec3 = tuple[float, float, float]

# No config value means anything past this; bigger ones only overflow what is computed from
# them (a position of 1e300 m squares to inf).
MAGNITUDE = 1e9
MAX_MESSAGE = 300  # characters of one error line, before the file name

# What YAML 1.1 reads as text although it is plainly a number (no dot: 3e-7, 1e6). read_yaml
# reads these as numbers already; a mapping built by other code may still carry them.
_FLOAT_TEXT = re.compile(r"^[-+]?[0-9]+(?:\.[0-9]*)?[eE][-+]?[0-9]+$")

# A repr that stops early: the value shown in a message may be huge or nested.
_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxtuple, _REPR.maxdict = 2, 4, 4, 3
_REPR.maxstring, _REPR.maxother, _REPR.maxlong = 40, 40, 40


class Node:
    """A mapping being read: remembers its file and key path and which keys were used."""

    def __init__(self, data: Any, source: str, path: str) -> None:
        self.source = source
        self.path = path
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            self.fail(path, f"expected a mapping, got {show(data)}")
        self.data: Mapping[str, Any] = data
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def fail(self, key: str, msg: str) -> None:
        if len(msg) > MAX_MESSAGE:
            msg = msg[: MAX_MESSAGE - 3] + "..."
        raise QuadlinkError(f"{self.source}: {key or '(top level)'}: {msg}")

    def has(self, name: str) -> bool:
        """Whether an optional key is given; either way it is one this node knows (every caller
        reads it when it is there), so an error about a misspelt key lists it."""
        self.used.add(name)
        return name in self.data

    def raw(self, name: str, default: Any = None) -> Any:
        self.used.add(name)
        return self.data.get(name, default)

    def child(self, name: str) -> Node:
        return Node(self.raw(name), self.source, self.key(name))

    def number(
        self,
        name: str,
        default: float | None = None,
        *,
        minimum: float | None = None,
        maximum: float | None = None,
        positive: bool = False,
    ) -> float:
        value = self.raw(name, default)
        if value is None:
            self.fail(self.key(name), "required: expected a number")
        if isinstance(value, str) and _FLOAT_TEXT.match(value):
            value = float(value)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            self.fail(self.key(name), f"expected a finite number, got {show(value)}")
        if positive and not value > 0:
            self.fail(self.key(name), f"expected a number > 0, got {show(value)}")
        if minimum is not None and value < minimum:
            self.fail(self.key(name), f"expected a number >= {minimum:g}, got {show(value)}")
        top = MAGNITUDE if maximum is None else maximum
        if value > top or value < -MAGNITUDE:
            bound = f"<= {top:g}" if maximum is not None else f"of magnitude <= {MAGNITUDE:g}"
            self.fail(self.key(name), f"expected a number {bound}, got {show(value)}")
        return float(value)

    def optional_number(
        self,
        name: str,
        *,
        minimum: float | None = None,
        maximum: float | None = None,
        positive: bool = False,
    ) -> float | None:
        """A number, or None when the key is absent or null."""
        if self.raw(name) is None:
            return None
        return self.number(name, minimum=minimum, maximum=maximum, positive=positive)

    def integer(self, name: str, default: int, *, minimum: int = 0, maximum: int = 2**31 - 1) -> int:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int) or not minimum <= value <= maximum:
            upper = f" and <= {maximum}" if maximum != 2**31 - 1 else ""
            self.fail(self.key(name), f"expected a whole number >= {minimum}{upper}, got {show(value)}")
        return int(value)

    def boolean(self, name: str, default: bool) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            self.fail(self.key(name), f"expected true or false, got {show(value)}")
        return bool(value)

    def choice(self, name: str, default: str, options: tuple[str, ...]) -> str:
        value = self.raw(name, default)
        if value not in options:
            self.fail(self.key(name), f"expected one of {', '.join(options)}, got {show(value)}")
        return str(value)

    def string(self, name: str, default: str | None = None, *, max_len: int = 200) -> str:
        """Text that goes into file names, logs and one-line messages: printable, bounded."""
        value = self.raw(name, default)
        if not isinstance(value, str) or not value or not value.isprintable() or len(value) > max_len:
            self.fail(
                self.key(name), f"expected printable text of 1 to {max_len} characters, got {show(value)}"
            )
        return str(value)

    def vector(
        self, name: str, default: Vec3 | None = None, *, positive: bool = False, minimum: float | None = None
    ) -> Vec3:
        value = self.raw(name, default)
        return vec3(value, self, self.key(name), positive=positive, minimum=minimum)

    def name_or_child(
        self, name: str, default: str | None, names: tuple[str, ...], expected: str
    ) -> str | Node:
        """A section given either by name (one of names) or as a mapping (its node)."""
        value = self.raw(name, default)
        if isinstance(value, str):
            if value not in names:
                self.fail(self.key(name), f"expected {expected}, got {show(value)}")
            return value
        return self.child(name)

    def listing(
        self, name: str, default: list[Any] | None, ok: Callable[[list[Any]], bool], expected: str
    ) -> list[Any]:
        """A list for which ok(list) holds."""
        value = self.raw(name, default)
        if not isinstance(value, list) or not ok(value):
            self.fail(self.key(name), f"expected {expected}, got {show(value)}")
        return value

    def vectors(self, name: str, count: tuple[int, int], what: str) -> tuple[Vec3, ...]:
        """A list of count[0] to count[1] 3-vectors (``what``: what they are, plural)."""
        lo, hi = count
        items = self.listing(
            name, None, lambda v: lo <= len(v) <= hi, f"a list of {lo} to {hi} {what} [x, y, z]"
        )
        return tuple(vec3(p, self, f"{self.key(name)}[{i}]") for i, p in enumerate(items))

    def entry(self, name: str, index: int, item: Any, expected: str) -> Node:
        """The node of one mapping in the list at name (``expected``: what an entry that is
        no mapping should have been; null is not an empty entry)."""
        key = f"{self.key(name)}[{index}]"
        if not isinstance(item, Mapping):
            self.fail(key, f"expected {expected}, got {show(item)}")
        return Node(item, self.source, key)

    def refuse(self, name: str, why: str) -> None:
        """Fail if the key is given: one that looks right but must not be (it stays unknown)."""
        if name in self.data:
            self.fail(self.key(name), why)

    def finish(self) -> None:
        unknown = sorted((str(k) for k in self.data if k not in self.used), key=str)
        if unknown:
            known = ", ".join(sorted(self.used))
            self.fail(self.key(show_key(unknown[0])), f"unknown key (known here: {known})")


def show(value: Any) -> str:
    """A value for a message: at most about 60 characters, however large the value."""
    text = _REPR.repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def show_key(name: str) -> str:
    """A key as given, if it is a plain name; else quoted and cut (it goes into one line)."""
    return name if name.isidentifier() and len(name) <= 40 else show(name)


def vec3(value: Any, node: Node, key: str, *, positive: bool = False, minimum: float | None = None) -> Vec3:
    ok = (
        isinstance(value, (list, tuple))
        and len(value) == 3
        and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in value)
    )
    if not ok:
        node.fail(key, f"expected a list of 3 numbers, got {show(value)}")
    if positive and not all(x > 0 for x in value):
        node.fail(key, f"expected 3 numbers > 0, got {show(value)}")
    if minimum is not None and not all(x >= minimum for x in value):
        node.fail(key, f"expected 3 numbers >= {minimum:g}, got {show(value)}")
    if not all(abs(x) <= MAGNITUDE for x in value):
        node.fail(key, f"expected 3 numbers of magnitude <= {MAGNITUDE:g}, got {show(value)}")
    return (float(value[0]), float(value[1]), float(value[2]))
