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
            # quadlink.yamlfile: the project's one YAML reader (bounded: sizes, aliases, keys)
            if n.startswith("quadlink")
            and not n.startswith(
                ("quadlink.control", "quadlink.plant", "quadlink.errors", "quadlink.yamlfile")
            )
        ]
        assert not bad, f"{mod} imports {bad}"


def test_only_the_composition_root_imports_sitl_mock() -> None:
    """No package cycle: sitl_mock flies quadlink's plant and laws, and quadlink reaches
    sitl_mock only where the command line joins the two."""
    roots = ("quadlink/cli.py",)
    for mod, names in _modules("quadlink").items():
        if any(n.startswith("sitl_mock") for n in names):
            assert mod.startswith(roots), f"{mod} imports sitl_mock"


def test_the_plant_imports_only_numpy_and_the_control_kernels() -> None:
    for mod, names in _modules("quadlink/plant").items():
        bad = [
            n
            for n in names
            if not n.startswith(("numpy", "quadlink.control", "quadlink.plant", "__future__", "typing"))
        ]
        assert not bad, f"{mod} imports {bad}"


def test_bottom_layer_imports_nothing_above_it() -> None:
    bottom = ("quadlink/control", "quadlink/plant", "quadlink/formation.py", "quadlink/trajectory.py")
    upper = ("quadlink.sim", "quadlink.cli", "quadlink.config", "quadlink.plots", "quadlink.metrics")
    for mod, names in _modules("quadlink").items():
        if mod.startswith(bottom):
            assert not [n for n in names if n.startswith(upper)], mod


def test_only_the_mavlink_package_touches_pymavlink() -> None:
    for mod, names in _modules("quadlink").items():
        if any(n.startswith("pymavlink") for n in names):
            assert mod.startswith("quadlink/mavlink/"), f"{mod} imports pymavlink"


def test_frames_change_only_in_quadlink_frames() -> None:
    """The idioms of a hand-made frame change (the x/y swap with z flipped, the quarter-turn of
    yaw, the FRD sign flips) appear in quadlink/frames.py and nowhere else in quadlink."""
    import re

    idioms = [
        re.compile(r"\[\s*1\s*,\s*0\s*,\s*2\s*\]"),  # index swap x <-> y
        re.compile(r"\b(\w+)\.v?y\s*,\s*\1\.v?x\s*,\s*-\s*\1\.v?z"),  # m.y, m.x, -m.z
        re.compile(r"pi\s*/\s*2(\.0)?\s*-\s*\w*yaw"),  # yaw_enu = pi/2 - yaw_ned
        re.compile(r"diag\(\s*\[\s*1(\.0)?\s*,\s*-1"),  # FLU <-> FRD matrix
    ]
    for mod in _modules("quadlink"):
        if mod == "quadlink/frames.py":
            continue
        text = (ROOT / mod).read_text()
        for idiom in idioms:
            assert not idiom.search(text), (
                f"{mod} changes frames by hand ({idiom.pattern}): use quadlink.frames"
            )
    # and the patterns do catch what they are for
    bad = [
        "v[..., [1, 0, 2]]",
        "np.array([m.y, m.x, -m.z])",
        "math.pi / 2.0 - yaw",
        "np.diag([1.0, -1.0, -1.0])",
    ]
    assert all(idiom.search(b) for idiom, b in zip(idioms, bad, strict=True))


def test_onboard_logs_read_snapshots_not_the_fleet() -> None:
    """The onboard logs take the fleet's per-tick snapshots (sitl_mock.snapshot) and reach
    nothing else of the fleet: no cycle between the fleet and its logs."""
    allowed = ("sitl_mock.onboardlog", "sitl_mock.snapshot", "sitl_mock.frames")
    for path in (ROOT / "sitl_mock" / "onboardlog").rglob("*.py"):
        pkg = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1]).split(".")
        names: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                base = pkg[: len(pkg) - node.level + 1] if node.level else []
                module = [*base, *(node.module.split(".") if node.module else [])]
                names.update(".".join([*module, a.name]) for a in node.names)  # the module or a name in it
        bad = [n for n in names if n.startswith("sitl_mock") and not n.startswith(allowed)]
        assert not bad, f"{path.relative_to(ROOT)} imports {bad}"
