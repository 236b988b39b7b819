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
            # quadlink.config.yamlfile: the project's one YAML reader (bounded: sizes, aliases, keys)
            if n.startswith("quadlink")
            and not n.startswith(
                ("quadlink.control", "quadlink.plant", "quadlink.errors", "quadlink.config.yamlfile")
            )
        ]
        assert not bad, f"{mod} imports {bad}"


def test_only_the_composition_root_imports_sitl_mock() -> None:
    """No package cycle: sitl_mock flies quadlink's plant and laws, and quadlink reaches
    sitl_mock only where the command line joins the two."""
    roots = ("quadlink/cli/",)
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


# DESIGN.md s2, bottom to top: a package imports only packages of lower layers (and itself).
# Packages in one layer do not import each other.
LAYERS: list[tuple[str, ...]] = [
    ("errors",),
    ("control",),  # the laws: numpy only
    ("plant", "model"),  # the paper's quadrotor; frames, references, formation, mission joins
    ("mavlink",),  # links, codec, modes, session, proxy
    ("logs",),  # the log model, tlog writer and reader, ULog, dataflash
    ("config",),  # schema and loading
    ("report", "view"),  # metrics, figures, html, progress; the fleet's web view
    ("companion", "fly", "sim"),  # the attitude loop beside a vehicle; quadlink fly; quadlink sim
    ("replay", "sweep"),  # a flight rebuilt with fly's own record and laws; studies of many sims
    ("cli",),  # the composition root
    ("__main__",),
]


def _package(mod: str) -> str | None:
    """quadlink/fly/run.py -> fly; quadlink/cli/main.py -> cli; a name quadlink.fly.run -> fly."""
    parts = mod.removesuffix(".py").replace("/", ".").split(".")
    return parts[1] if parts[0] == "quadlink" and len(parts) > 1 else None


def test_the_layers_are_known() -> None:
    known = {p for layer in LAYERS for p in layer}
    found = {_package(m) for m in _modules("quadlink")} - {"__init__"}
    assert found == known, f"packages not in LAYERS: {found - known}; gone: {known - found}"


def test_nothing_imports_its_own_layer_or_above() -> None:
    level = {p: i for i, layer in enumerate(LAYERS) for p in layer}
    for mod, names in _modules("quadlink").items():
        mine = _package(mod)
        if mine == "__init__":
            continue
        assert mine is not None
        for n in names:
            theirs = _package(n)
            if theirs is None or theirs == mine or theirs not in level:
                continue
            assert level[theirs] < level[mine], (
                f"{mod} imports {n}: {theirs} is not below {mine} (DESIGN.md s2)"
            )


def _module_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports (a from-import of a submodule counts)."""
    mods: dict[str, set[str]] = {}
    files = [*(ROOT / "quadlink").rglob("*.py"), *(ROOT / "sitl_mock").rglob("*.py")]
    names = {".".join(f.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__") for f in files}
    for f in files:
        me = ".".join(f.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        pkg = me if f.name == "__init__.py" else me.rpartition(".")[0]
        tree = ast.parse(f.read_text())
        out: set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                out.update(a.name for a in node.names if a.name in names)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    base = ".".join([*up, node.module] if node.module else up)
                for a in node.names:
                    sub = f"{base}.{a.name}"
                    out.add(sub if sub in names else base)
        mods[me] = {m for m in out if m in names and m != me}
    return mods


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle, or None (iterative depth-first search)."""
    state: dict[str, int] = {}  # 1 on the path, 2 done
    for root in sorted(graph):
        if state.get(root):
            continue
        path, stack = [root], [iter(sorted(graph[root]))]
        state[root] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                return [*path[path.index(nxt) :], nxt]
            elif not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(graph.get(nxt, ()))))
    return None


def test_no_import_cycles() -> None:
    cycle = _cycle(_module_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])
    # and the search does find one
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


def test_only_the_mavlink_facing_packages_touch_pymavlink() -> None:
    facing = ("quadlink/mavlink/", "quadlink/logs/", "sitl_mock/")
    for mod, names in {**_modules("quadlink"), **_modules("sitl_mock")}.items():
        if any(n.startswith(("pymavlink", "pyulog")) for n in names):
            assert mod.startswith(facing), f"{mod} imports pymavlink"


def test_the_web_library_stays_out_of_the_flight_process() -> None:
    """aiohttp is imported by the view's server alone, and nothing the flight loop imports
    (its sender, ``view.publisher``, included) reaches it: the server runs in its own process."""
    for mod, names in {**_modules("quadlink"), **_modules("sitl_mock")}.items():
        if any(n.startswith("aiohttp") for n in names):
            assert mod == "quadlink/view/server.py", f"{mod} imports aiohttp"
    graph = _module_graph()
    seen, todo = set(), ["quadlink.fly.mission", "quadlink.view.publisher"]
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo.extend(graph.get(m, ()))
    assert "quadlink.view.server" not in seen and "quadlink.view.hub" not in seen


def test_frames_change_only_in_quadlink_frames() -> None:
    """The idioms of a hand-made frame change (the x/y swap with z flipped, the quarter-turn of
    yaw, the FRD sign flips) appear in quadlink/model/frames.py and nowhere else in quadlink."""
    import re

    idioms = [
        re.compile(r"\[\s*1\s*,\s*0\s*,\s*2\s*\]"),  # index swap x <-> y
        re.compile(r"\b(\w+)\.v?y\s*,\s*\1\.v?x\s*,\s*-\s*\1\.v?z"),  # m.y, m.x, -m.z
        re.compile(r"pi\s*/\s*2(\.0)?\s*-\s*\w*yaw"),  # yaw_enu = pi/2 - yaw_ned
        re.compile(r"diag\(\s*\[\s*1(\.0)?\s*,\s*-1"),  # FLU <-> FRD matrix
    ]
    for mod in _modules("quadlink"):
        if mod == "quadlink/model/frames.py":
            continue
        text = (ROOT / mod).read_text()
        for idiom in idioms:
            assert not idiom.search(text), (
                f"{mod} changes frames by hand ({idiom.pattern}): use quadlink.model.frames"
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


def test_the_flight_core_does_no_io_and_the_status_view_never_reads_the_mission() -> None:
    """DESIGN.md s2: the fleet clock, the tick planner and the failsafe decisions are pure
    functions of snapshots (tests/test_failsafe.py runs them without sockets): nothing below
    them opens a socket, reads a clock or touches a link. The status view draws the snapshot it
    is handed, never the mission object."""
    io = (
        "socket",
        "select",
        "time",
        "threading",
        "subprocess",
        "pymavlink",
        "quadlink.mavlink",
        "quadlink.logs",
        "quadlink.fly.io",
        "quadlink.fly.vehicle",
        "quadlink.fly.watch",
        "quadlink.fly.setpoints",
        "quadlink.fly.mission",
    )
    for name in ("clock", "tick", "failsafe", "states"):
        names = _imports(ROOT / "quadlink" / "fly" / f"{name}.py")
        bad = [n for n in names if any(n == x or n.startswith(x + ".") for x in io)]
        assert not bad, f"quadlink/fly/{name}.py imports {bad}"
    assert "quadlink.fly.mission" not in _imports(ROOT / "quadlink" / "fly" / "status.py")


def test_no_import_cycle_in_fly() -> None:
    """Between fly's modules (type-checking imports too): the loop calls down, nothing calls up."""
    mods = {p.stem: _imports(p) for p in (ROOT / "quadlink" / "fly").glob("*.py")}
    deps = {
        m: {n.rsplit(".", 1)[-1] for n in names if n.startswith("quadlink.fly.")} for m, names in mods.items()
    }

    def reach(start: str) -> set[str]:
        seen: set[str] = set()
        todo = list(deps.get(start, ()))
        while todo:
            m = todo.pop()
            if m not in seen:
                seen.add(m)
                todo += deps.get(m, ())
        return seen

    cycles = [m for m in deps if m in reach(m)]
    assert not cycles, f"import cycles through {sorted(cycles)}"


def _readme_rows(header: str) -> list[list[str]]:
    """The rows of the README table whose header line is ``header``, split into cells."""
    lines = (ROOT / "README.md").read_text().splitlines()
    start = lines.index(header) + 2
    rows = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


def _py_modules(folder: Path) -> set[str]:
    return {p.stem for p in folder.glob("*.py") if p.stem != "__init__"}


def test_the_readme_map_names_every_module_of_the_tree() -> None:
    import re

    rows = _readme_rows("| package | modules | what it holds |")
    listed = {r[0].split("`")[1]: set(re.findall(r"`([\w]+)`", r[1])) for r in rows}
    packages = {"quadlink/": _py_modules(ROOT / "quadlink")} | {
        f"quadlink/{d.name}/": _py_modules(d)
        for d in (ROOT / "quadlink").iterdir()
        if (d / "__init__.py").exists()
    }
    assert set(listed) - {"sitl_mock/"} == set(packages), "README map: packages"
    for pkg, modules in packages.items():
        assert listed[pkg] == modules, f"README map, {pkg}: {listed[pkg] ^ modules}"
    files = " ".join(" ".join(r) for r in _readme_rows("| file | what it holds |"))
    named = set(re.findall(r"(\w+)\.py", files)) | set(re.findall(r"`(\w+)`", files))
    sitl = _py_modules(ROOT / "sitl_mock") - {"__main__"}
    assert sitl <= named, f"README's sitl_mock table misses {sitl - named}"
    assert _py_modules(ROOT / "sitl_mock" / "onboardlog") <= named
