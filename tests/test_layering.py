"""The house's layers (docs/design.md section 11), checked on the source by parsing, not
importing: every import counts, those inside functions included.

- every module belongs to one unit of ``ALLOWED``, and imports only its own unit and
  the units ``ALLOWED`` lists for it (which form no cycle: the order below);
- no import cycle between modules;
- the pure laws import only math; only comms imports pymavlink and zenoh.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# Each unit (a package, or a subpackage with a role of its own) and the units it may
# import, from the ground up; a unit's own modules may import each other (without a
# cycle). A module belongs to the longest unit its name starts with.
ALLOWED: dict[str, set[str]] = {
    # the flight controller's parameter declaration: pure data (stdlib only) that the
    # scenario schema and the firmware both read
    "sil.vehicle.firmware.parameters": set(),
    # the acoustic modems' profiles: pure data (stdlib only) that the scenario schema
    # ([channel.acoustic]) and the acoustic medium both read
    "comms.modem_profiles": set(),
    "autopilot.core": set(),                                  # pure laws of the paper
    "runtime": {"autopilot.core",                             # ground: schema, clocks, files
                "sil.vehicle.firmware.parameters", "comms.modem_profiles"},
    "sil.dynamics": {"runtime"},                              # pure vehicle model
    "comms": {"runtime", "comms.modem_profiles"},             # codecs and transports
    "autopilot": {"autopilot.core", "comms", "runtime"},      # the autopilot node
    "sil.vehicle": {"sil.dynamics", "comms", "runtime",       # the simulated vehicle
                    "sil.vehicle.firmware.parameters"},
    "sil.results": {"autopilot", "autopilot.core", "runtime"},
    "sil.figures": {"sil.results", "autopilot", "autopilot.core", "runtime"},
    "sil.runner": {"sil.vehicle", "sil.results", "sil.dynamics", "autopilot",
                   "autopilot.core", "comms", "runtime"},
    "sil.sweeps": {"sil.results", "runtime"},
    "cpf": {"sil.runner", "sil.sweeps", "sil.figures", "sil.results", "sil.vehicle",
            "sil.dynamics", "autopilot", "autopilot.core", "comms", "runtime"},
    "tools": {"sil.runner", "sil.sweeps", "sil.figures", "sil.results", "sil.vehicle",
              "sil.dynamics", "autopilot", "autopilot.core", "comms", "runtime"},
}
PACKAGES = ("autopilot", "comms", "runtime", "sil", "cpf", "tools")
PURE_ALLOWED = {"math", "dataclasses", "typing", "bisect", "collections", "numpy", "filterpy",
                "__future__", "runtime.vehicle", "runtime.errors", "autopilot.core",
                "sil.dynamics"}


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def imported_names(path: Path, root: Path = ROOT) -> set[str]:
    """Every name an import statement of ``path`` names (relative ones resolved), with
    ``from a import b`` giving both ``a`` and ``a.b``."""
    here = module_name(path, root).split(".")
    package = here if path.name == "__init__.py" else here[:-1]
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package[:len(package) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            names.add(base)
            names.update(f"{base}.{a.name}" for a in node.names)
    return names


def project_imports(path: Path, modules: dict[str, Path] = MODULES,
                    root: Path = ROOT) -> set[str]:
    """The project modules ``path`` imports (a name resolved to its longest module)."""
    out = set()
    me = module_name(path, root)
    for name in imported_names(path, root):
        while name and name not in modules:
            name = name.rpartition(".")[0]
        if name and name != me:
            out.add(name)
    return out


def unit_of(module: str) -> str | None:
    best = [u for u in ALLOWED if _under(module, u)]
    return max(best, key=len) if best else None


def test_the_order_has_no_cycle():
    """ALLOWED is a partial order: a topological sort uses every unit."""
    left, order = dict(ALLOWED), []
    while left:
        free = [u for u, deps in left.items() if not deps - set(order)]
        assert free, f"the allowed imports form a cycle among {sorted(left)}"
        order += sorted(free)
        for u in free:
            del left[u]
    assert all(dep in ALLOWED for deps in ALLOWED.values() for dep in deps)


def test_every_module_has_a_unit():
    homeless = [m for m in MODULES if unit_of(m) is None and m not in ("sil",)]
    assert not homeless, f"modules outside every unit of ALLOWED: {homeless}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_follow_the_order(module):
    mine = unit_of(module)
    if mine is None:
        return
    bad = sorted(f"{dep} ({unit_of(dep)})" for dep in project_imports(MODULES[module])
                 if unit_of(dep) not in ALLOWED[mine] | {mine, None})
    assert not bad, f"{module} ({mine}) may import only {sorted(ALLOWED[mine])}; imports {bad}"


def test_nothing_imports_the_command_line():
    bad = [m for m in MODULES if unit_of(m) != "cpf"
           and any(unit_of(d) == "cpf" for d in project_imports(MODULES[m]))]
    assert not bad, f"the command line is the roof; imported by {bad}"


def import_cycles(modules: dict[str, Path], root: Path = ROOT) -> list[list[str]]:
    """The import cycles among ``modules``: Tarjan's strongly connected components of
    more than one module (iterative), each sorted."""
    graph = {m: sorted(project_imports(p, modules, root)) for m, p in modules.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def enter(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)

    for start in sorted(graph):
        if start in index:
            continue
        enter(start)
        work = [(start, iter(graph[start]))]
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    enter(child)
                    work.append((child, iter(graph[child])))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == node:
                        break
                if len(comp) > 1:
                    cycles.append(sorted(comp))
    return cycles


def test_no_import_cycle_between_modules():
    assert not import_cycles(MODULES), f"import cycles: {import_cycles(MODULES)}"


def test_the_cycle_check_finds_cycles(tmp_path):
    """The checker itself: a cycle through an import inside a function and a relative
    one, and a longer cycle; a module that only imports is in none."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    files = {"__init__.py": "", "a.py": "from pkg import b\n",
             "b.py": "def f():\n    from .a import x\n",
             "c.py": "import pkg.d\n", "d.py": "from pkg.e import y\n", "e.py": "import pkg.c\n",
             "f.py": "from pkg import a\nimport math\n"}
    for name, text in files.items():
        (pkg / name).write_text(text)
    modules = {module_name(p, tmp_path): p for p in sorted(pkg.glob("*.py"))}
    assert sorted(import_cycles(modules, tmp_path)) == [["pkg.a", "pkg.b"], ["pkg.c", "pkg.d", "pkg.e"]]


def test_autopilot_never_imports_sil():
    for m, path in MODULES.items():
        if _under(m, "autopilot"):
            bad = [n for n in imported_names(path) if _under(n, "sil")]
            assert not bad, f"{m} imports {bad}"


@pytest.mark.parametrize("module", [m for m in MODULES if _under(m, "sil.vehicle")
                                    or _under(m, "sil.dynamics")])
def test_the_simulated_vehicle_never_imports_autopilot(module):
    bad = [n for n in imported_names(MODULES[module]) if _under(n, "autopilot")]
    assert not bad, f"{module} imports {bad}"


@pytest.mark.parametrize("module", [m for m in MODULES if _under(m, "autopilot.core")
                                    or _under(m, "sil.dynamics")])
def test_pure_math_imports_only_math(module):
    bad = [n for n in imported_names(MODULES[module])
           if not any(_under(n, ok) for ok in PURE_ALLOWED)]
    assert not bad, f"{module} imports {bad}: no I/O, clock or transport here"


def test_the_parameter_declaration_is_pure_data():
    """sil/vehicle/firmware/parameters.py: read by the schema and the firmware alike, it
    imports no project module and nothing of the standard library but data types."""
    names = imported_names(MODULES["sil.vehicle.firmware.parameters"])
    bad = sorted(n for n in names if n.split(".")[0] not in {"__future__", "dataclasses", "typing"})
    assert not bad, f"the parameter declaration imports {bad}: it is data"


def test_only_comms_imports_pymavlink_and_zenoh():
    for m, path in MODULES.items():
        if not _under(m, "comms"):
            bad = [n for n in imported_names(path) if _under(n, "pymavlink") or _under(n, "zenoh")]
            assert not bad, f"{m} imports {bad}"
