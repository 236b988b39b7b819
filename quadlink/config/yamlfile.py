"""The one way the project reads a YAML file (configs, what-if gains, sitl_mock scenarios).

A YAML file is input from outside: ``read_yaml`` bounds what it can cost before anything
else looks at it, and every refusal is one ``QuadlinkError`` line naming the file, the key
(or line) and what was expected:

- size: at most ``MAX_BYTES`` are read (a config is a few kilobytes; the parser runs at
  about half a megabyte a second, so this keeps a refusal or a load well under a second);
- text: UTF-8 without NUL bytes (a binary file is refused, not decoded into noise);
- nesting: at most ``MAX_DEPTH`` levels (the deepest config key is 5 levels down);
- aliases: YAML shares an anchored node wherever it is aliased, so a few lines can stand for
  a billion values ("billion laughs"); whoever walks the data (a reader, an error message's
  repr) pays for every one. The expanded document may hold at most ``MAX_NODES`` values, and
  a node may not contain itself;
- keys: text only (``yes:``/``on:``/``1:`` are not key names) and each key once per mapping
  (PyYAML lets the last one win silently).

Plain floats written without a dot (``1e6``, ``3e-7``) are read as numbers, as YAML 1.2 and
most people read them (YAML 1.1, PyYAML's default, reads them as text).
"""

from __future__ import annotations

import os
import re
import stat
from pathlib import Path
from typing import Any

import yaml

from quadlink.errors import QuadlinkError

MAX_BYTES = 128 * 1024
MAX_DEPTH = 16
MAX_NODES = 100_000

_FLOAT_WITHOUT_DOT = re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$")
_MERGE_TAG = "tag:yaml.org,2002:merge"
_STR_TAG = "tag:yaml.org,2002:str"


class _Resolver(yaml.resolver.Resolver):
    pass


_Resolver.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_WITHOUT_DOT, list("-+0123456789"))

if yaml.__with_libyaml__:  # libyaml: about 5x faster, and it caps flow nesting itself
    from yaml.cyaml import CParser

    class _Loader(CParser, yaml.constructor.SafeConstructor, _Resolver):  # type: ignore[misc]
        def __init__(self, stream: str) -> None:
            CParser.__init__(self, stream)
            yaml.constructor.SafeConstructor.__init__(self)
            _Resolver.__init__(self)

else:  # pragma: no cover - PyYAML built without libyaml

    class _Loader(  # type: ignore[no-redef]
        yaml.reader.Reader,
        yaml.scanner.Scanner,
        yaml.parser.Parser,
        yaml.composer.Composer,
        yaml.constructor.SafeConstructor,
        _Resolver,
    ):
        def __init__(self, stream: str) -> None:
            yaml.reader.Reader.__init__(self, stream)
            yaml.scanner.Scanner.__init__(self)
            yaml.parser.Parser.__init__(self)
            yaml.composer.Composer.__init__(self)
            yaml.constructor.SafeConstructor.__init__(self)
            _Resolver.__init__(self)


def read_yaml(path: str | Path, what: str = "file") -> Any:
    """The data of the YAML file at path (None if it is empty); ``what`` names the file's role
    in the "cannot read" message (config, scenario, gains file)."""
    source = str(path)
    text = _read_text(path, source, what)
    loader = _Loader(text)
    try:
        try:
            node = loader.get_single_node()
        except RecursionError:  # the pure-Python composer recurses per level
            raise QuadlinkError(f"{source}: nested too deeply: expected at most {MAX_DEPTH} levels") from None
        except yaml.YAMLError as exc:
            raise QuadlinkError(f"{source}: {_yaml_problem(exc)}") from None
        if node is None:
            return None
        _check_graph(node, source)
        try:
            return loader.construct_document(node)
        except yaml.YAMLError as exc:
            raise QuadlinkError(f"{source}: {_yaml_problem(exc)}") from None
    finally:
        loader.dispose()


def _read_text(path: str | Path, source: str, what: str) -> str:
    try:
        info = os.stat(path)
        # A FIFO would block the open and a terminal the read; an endless device (/dev/zero)
        # is cut at MAX_BYTES like any file.
        if not (stat.S_ISREG(info.st_mode) or stat.S_ISCHR(info.st_mode)):
            raise QuadlinkError(f"{source}: cannot read the {what}: not a regular file")
        with open(path, "rb") as f:
            if os.isatty(f.fileno()):
                raise QuadlinkError(f"{source}: cannot read the {what}: a terminal, not a file")
            raw = f.read(MAX_BYTES + 1)
    except OSError as exc:
        raise QuadlinkError(f"{source}: cannot read the {what}: {exc.strerror or exc}") from None
    if len(raw) > MAX_BYTES:
        raise QuadlinkError(
            f"{source}: larger than {MAX_BYTES // 1024} KiB: expected a YAML {what} "
            "(a config is a few kilobytes)"
        )
    nul = raw.find(b"\0")
    if nul >= 0:
        raise QuadlinkError(f"{source}: not a text file (a NUL byte at offset {nul}): expected a YAML {what}")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise QuadlinkError(
            f"{source}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start}): "
            f"expected a YAML {what}"
        ) from None


def _yaml_problem(exc: yaml.YAMLError) -> str:
    mark = getattr(exc, "problem_mark", None)
    where = f"line {mark.line + 1}: " if mark is not None else ""
    problem = " ".join(str(getattr(exc, "problem", None) or exc).split())
    if "nesting depth" in problem:  # libyaml's own cap (1000 levels), hit before our walk
        return f"{where}nested too deeply: expected at most {MAX_DEPTH} levels"
    return f"{where}not valid YAML ({problem[:120]})"


def _children(node: yaml.Node) -> list[yaml.Node]:
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    return []


def _line(node: yaml.Node) -> int:
    return int(node.start_mark.line) + 1


def _check_graph(root: yaml.Node, source: str) -> None:
    """Refuse alias bombs and cycles without expanding them, then walk the (now bounded)
    expanded tree for its depth and its keys."""
    paths = _first_paths(root)
    _check_expansion(root, source, paths)
    stack: list[tuple[yaml.Node, str, int]] = [(root, "", 0)]
    while stack:
        node, path, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise QuadlinkError(
                f"{source}: {_short(path)} (line {_line(node)}): nested more than {MAX_DEPTH} levels deep: "
                f"expected at most {MAX_DEPTH}"
            )
        if isinstance(node, yaml.SequenceNode):
            stack.extend((item, f"{path}[{i}]", depth + 1) for i, item in enumerate(node.value))
        elif isinstance(node, yaml.MappingNode):
            seen: dict[str, int] = {}
            for key, value in node.value:
                if key.tag == _MERGE_TAG:
                    stack.append((value, path, depth + 1))
                    continue
                name = _key_name(key, path, source)
                where = f"{path}.{name}" if path else name
                if name in seen:
                    raise QuadlinkError(
                        f"{source}: {_short(where)}: given twice (lines {seen[name]} and {_line(key)}): "
                        "expected each key once"
                    )
                seen[name] = _line(key)
                stack.append((value, where, depth + 1))


def _key_name(key: yaml.Node, path: str, source: str) -> str:
    if isinstance(key, yaml.ScalarNode) and key.tag == _STR_TAG:
        return str(key.value)
    shown = key.value if isinstance(key, yaml.ScalarNode) else type(key).__name__
    raise QuadlinkError(
        f"{source}: {_short(path) or '(top level)'} (line {_line(key)}): key {str(shown)[:40]!r} is not "
        "text: expected a key name (YAML reads yes/no/on/off as true/false and ~ as null: quote it)"
    )


def _first_paths(root: yaml.Node) -> dict[int, str]:
    """The key path of each distinct node where it is first met (for messages), each once."""
    paths: dict[int, str] = {id(root): ""}
    stack = [root]
    while stack:
        node = stack.pop()
        path = paths[id(node)]
        items: list[tuple[yaml.Node, str]] = []
        if isinstance(node, yaml.SequenceNode):
            items = [(item, f"{path}[{i}]") for i, item in enumerate(node.value)]
        elif isinstance(node, yaml.MappingNode):
            for key, value in node.value:
                name = str(key.value) if isinstance(key, yaml.ScalarNode) else "?"
                items.append((value, f"{path}.{name}" if path else name))
        for child, child_path in items:
            if id(child) not in paths:
                paths[id(child)] = child_path
                stack.append(child)
    return paths


def _check_expansion(root: yaml.Node, source: str, paths: dict[int, str]) -> None:
    """Count the values the document stands for with every alias expanded, memoized per
    distinct node (so the count costs the file's size, not the expansion's)."""
    size: dict[int, int] = {}
    open_nodes: set[int] = set()
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, finished = stack.pop()
        nid = id(node)
        if finished:
            open_nodes.discard(nid)
            size[nid] = 1 + sum(size[id(c)] for c in _children(node))
            if size[nid] > MAX_NODES:
                where = _short(paths.get(nid, "")) or "(top level)"
                raise QuadlinkError(
                    f"{source}: {where} (line {_line(node)}): its aliases expand to more than "
                    f"{MAX_NODES} values: expected a config without alias bombs"
                )
            continue
        if nid in size:
            continue
        if nid in open_nodes:
            raise QuadlinkError(
                f"{source}: {_short(paths.get(nid, '')) or '(top level)'} (line {_line(node)}): an alias "
                "inside the node it names: expected no recursive aliases"
            )
        open_nodes.add(nid)
        stack.append((node, True))
        stack.extend((c, False) for c in _children(node) if id(c) not in size)


def _short(path: str, limit: int = 80) -> str:
    return path if len(path) <= limit else "..." + path[-(limit - 3) :]
