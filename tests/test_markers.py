"""Kinds of tests (tests/conftest.py): every test is unit or multiprocess, the tables name
what exists, and a unit test cannot start a process."""
from __future__ import annotations

import ast
import functools
import os
import subprocess
import sys
from pathlib import Path

import pytest

import conftest
from conftest import (FILES, NOT_UNIT_FIXTURES, REALTIME_FILES, REALTIME_TESTS, STARTUP_FILES,
                      STARTUP_TESTS, TESTS)

TESTS_DIR = Path(__file__).resolve().parent
KINDS = ("unit", "multiprocess")


@functools.cache
def _defined(file: str) -> set[str]:
    tree = ast.parse((TESTS_DIR / file).read_text())
    return {n.name for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))}


def test_every_test_file_has_a_kind():
    files = {p.name for p in TESTS_DIR.glob("test_*.py")}
    assert files - set(FILES) == set(), "classify these files in tests/conftest.py FILES"
    assert set(FILES) - files == set(), "FILES names files that are gone"
    assert set(FILES.values()) <= set(KINDS) and set(TESTS.values()) <= set(KINDS)


def test_the_tables_name_tests_that_exist():
    assert REALTIME_FILES <= set(FILES) and STARTUP_FILES <= set(FILES)
    for file, name in set(TESTS) | REALTIME_TESTS | STARTUP_TESTS:
        assert file in FILES and name in _defined(file), (file, name)
    fixtures = set().union(*(_defined(f) for f in [*FILES, "conftest.py"]))
    assert NOT_UNIT_FIXTURES <= fixtures


def test_a_file_in_no_table_fails_the_collection():
    with pytest.raises(pytest.UsageError, match="test_new.py: no kind"):
        conftest.kind_of("test_new.py", "test_anything", [])
    assert conftest.kind_of("test_sweep.py", "test_new", ["done_sweep"]) == "multiprocess"


def test_every_collected_test_has_exactly_one_kind(request):
    for item in request.session.items:
        kinds = [m.name for m in item.iter_markers() if m.name in KINDS]
        assert len(kinds) == 1, (item.nodeid, kinds)


def test_a_unit_test_cannot_start_a_process(request):
    assert request.node.get_closest_marker("unit") is not None
    with pytest.raises(AssertionError, match="marked unit but starts a subprocess"):
        subprocess.run([sys.executable, "-c", "pass"], check=True)
    with pytest.raises(AssertionError, match="marked unit but starts os.fork"):
        os.fork()
