"""The dependency direction of DESIGN.md s2, read from the imports."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    pkg = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                found.add(".".join([*base, node.module] if node.module else base))
            elif node.module:
                found.add(node.module)
    return found


def _modules(folder: str) -> dict[str, set[str]]:
    return {str(p.relative_to(ROOT)): _imports(p) for p in (ROOT / folder).rglob("*.py")}


def test_control_imports_only_numpy_and_itself() -> None:
    allowed = (
        "numpy",
        "quadlink.control",
        "numba",
        "__future__",
        "dataclasses",
        "typing",
        "collections",
        "os",
        "hashlib",
        "pathlib",
        "shutil",
    )
    for mod, names in _modules("quadlink/control").items():
        bad = [n for n in names if not n.startswith(allowed)]
        assert not bad, f"{mod} imports {bad}"


def test_sitl_mock_uses_only_quadlink_control() -> None:
    for mod, names in _modules("sitl_mock").items():
        bad = [
            n
            for n in names
            if n.startswith("quadlink") and not n.startswith(("quadlink.control", "quadlink.errors"))
        ]
        assert not bad, f"{mod} imports {bad}"


def test_only_composition_roots_import_sitl_mock() -> None:
    roots = ("quadlink/cli.py", "quadlink/sim/")
    for mod, names in _modules("quadlink").items():
        if any(n.startswith("sitl_mock") for n in names):
            assert mod.startswith(roots), f"{mod} imports sitl_mock"


def test_bottom_layer_imports_nothing_above_it() -> None:
    bottom = ("quadlink/control", "quadlink/formation.py", "quadlink/trajectory.py")
    upper = ("quadlink.sim", "quadlink.cli", "quadlink.config", "quadlink.plots", "quadlink.metrics")
    for mod, names in _modules("quadlink").items():
        if mod.startswith(bottom):
            assert not [n for n in names if n.startswith(upper)], mod


def test_only_the_mavlink_package_touches_pymavlink() -> None:
    for mod, names in _modules("quadlink").items():
        if any(n.startswith("pymavlink") for n in names):
            assert mod.startswith("quadlink/mavlink/"), f"{mod} imports pymavlink"


def test_frames_change_only_in_quadlink_frames() -> None:
    """No module but frames (and the codec's hand-inlined NED->ENU swap) builds rotations."""
    for mod in _modules("quadlink"):
        if mod in ("quadlink/frames.py", "quadlink/mavlink/codec.py"):
            continue
        text = (ROOT / mod).read_text()
        for marker in ("ned_to_enu(", "enu_to_ned(", "frd_to_flu("):
            assert f"def {marker}" not in text, f"{mod} defines {marker}"
