"""Import rules of docs/design.md section 11, checked on the source (no import side effects)."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PURE_ALLOWED = {"math", "dataclasses", "typing", "bisect", "collections", "numpy", "filterpy",
                "__future__", "runtime.vehicle", "runtime.errors", "autopilot.core",
                "sil.dynamics"}


def imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def modules(package: str):
    return sorted((ROOT / package).rglob("*.py"))


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def test_autopilot_never_imports_sil():
    for path in modules("autopilot"):
        bad = [n for n in imports(path) if _under(n, "sil")]
        assert not bad, f"{path.relative_to(ROOT)} imports {bad}"


@pytest.mark.parametrize("path", [p for p in modules("sil") if p.name != "__init__.py"
                                  and ("dynamics" in p.parts or p.name in {"plant.py", "build.py"})],
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_plant_and_dynamics_never_import_autopilot(path):
    bad = [n for n in imports(path) if _under(n, "autopilot")]
    assert not bad, f"{path.relative_to(ROOT)} imports {bad}"


@pytest.mark.parametrize("path", modules("autopilot/core") + modules("sil/dynamics"),
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_pure_math_imports_only_math(path):
    bad = [n for n in imports(path)
           if not any(_under(n, ok) for ok in PURE_ALLOWED)]
    assert not bad, f"{path.relative_to(ROOT)} imports {bad}: no I/O, clock or transport here"


def test_only_comms_imports_pymavlink_and_zenoh():
    for package in ("autopilot", "sil", "runtime", "tools"):
        for path in modules(package):
            bad = [n for n in imports(path) if _under(n, "pymavlink") or _under(n, "zenoh")]
            assert not bad, f"{path.relative_to(ROOT)} imports {bad}"
