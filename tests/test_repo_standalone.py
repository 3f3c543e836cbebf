"""The repository stands alone: everything it points at is inside it.

Checked on every tracked (and new, not ignored) text file: no pointer outside the
repository or to design notes it does not carry; every ``docs/...`` file named
exists; every "docs/<name>.md section N" cited is a numbered (or lettered) heading
of that file; every repository path named in the text (``sil/vehicle/plant.py``,
``configs/vehicles/sirene.toml``, ...) exists.
"""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# built from pieces, so that this file does not match itself
FORBIDDEN = ("../" + "shared", "shared" + "/reference", "/work/" + "shared", "DESIGN" + ".md")
_SKIP_DIRS = {".git", ".venv", "runs", "__pycache__", ".pytest_cache", "build"}

DOCS_FILE = re.compile(r"(?<![\w./-])docs/[\w./-]*\w\.[A-Za-z0-9]+")
_ID = r"(?:[0-9]+|[A-Z])"
CITATION = re.compile(rf"(?<![\w./-])docs/([\w.-]+\.md),?[\s#]+sections?[\s#]+"
                      rf"({_ID}(?:(?:\s*,\s*|[\s#]+and[\s#]+){_ID})*)\b")
REPO_PATH = re.compile(r"(?<![\w./-])(?:autopilot|comms|sil|runtime|cpf|configs|tools|tests|docs)"
                       r"/[\w./-]*\w\.(?:py|toml|md)\b")
HEADING = re.compile(rf"^#{{1,6}}\s+({_ID})\.\s", re.MULTILINE)


def repository_files() -> list[Path]:
    """Tracked and new (not ignored) files; the whole tree when this is no git checkout."""
    try:
        out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"],
                             cwd=ROOT, capture_output=True, text=True, timeout=30, check=True)
        names = sorted(set(out.stdout.splitlines()))
        return [ROOT / n for n in names if (ROOT / n).is_file()]
    except (OSError, subprocess.SubprocessError):
        return sorted(p for p in ROOT.rglob("*") if p.is_file()
                      and not _SKIP_DIRS & set(p.relative_to(ROOT).parts))


def texts() -> dict[str, str]:
    out = {}
    for path in repository_files():
        try:
            out[str(path.relative_to(ROOT))] = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:   # a binary file points at nothing
            continue
    return out


TEXTS = texts()


def _line(text: str, pos: int) -> int:
    return text.count("\n", 0, pos) + 1


def test_the_checks_see_the_repository():
    assert "README.md" in TEXTS and "docs/design.md" in TEXTS and "docs/vehicles.md" in TEXTS
    assert any(CITATION.search(t) for t in TEXTS.values())   # docstrings do cite the notes


@pytest.mark.parametrize("needle", FORBIDDEN)
def test_nothing_points_outside_the_repository(needle):
    hits = [f"{name}:{_line(text, m.start())}" for name, text in TEXTS.items()
            for m in re.finditer(re.escape(needle), text)]
    assert not hits, f"{needle!r} is not in this repository; found in {hits}"


def test_every_docs_file_named_exists():
    missing = sorted({f"{name}:{_line(text, m.start())}: {m.group(0)}"
                      for name, text in TEXTS.items() for m in DOCS_FILE.finditer(text)
                      if not (ROOT / m.group(0)).exists()})
    assert not missing, f"docs files named but absent: {missing}"


def test_every_cited_section_is_a_heading():
    headings: dict[str, set[str]] = {}
    bad = []
    for name, text in TEXTS.items():
        for m in CITATION.finditer(text):
            doc = ROOT / "docs" / m.group(1)
            if not doc.is_file():
                bad.append(f"{name}:{_line(text, m.start())}: docs/{m.group(1)} does not exist")
                continue
            have = headings.setdefault(m.group(1), set(HEADING.findall(doc.read_text())))
            for ident in re.findall(_ID, m.group(2)):
                if ident not in have:
                    bad.append(f"{name}:{_line(text, m.start())}: docs/{m.group(1)} has no "
                               f"section {ident} (headings: {sorted(have)})")
    assert not bad, "\n".join(bad)


def test_every_repository_path_named_exists():
    missing = sorted({f"{name}:{_line(text, m.start())}: {m.group(0)}"
                      for name, text in TEXTS.items() for m in REPO_PATH.finditer(text)
                      if not (ROOT / m.group(0)).exists()})
    assert not missing, f"paths named but not in the repository: {missing}"


@pytest.mark.parametrize("text, cited", [
    ("(docs/design.md section 5)", [("design.md", "5")]),
    ("docs/design.md\n    section 12).", [("design.md", "12")]),
    ("# see docs/vehicles.md, section A", [("vehicles.md", "A")]),
    ("(docs/design.md sections 2 and 7)", [("design.md", "2 and 7")]),
    ("docs/vehicles.md sections A, C and D", [("vehicles.md", "A, C and D")]),
    ("docs/design.md describes it", []),
])
def test_citation_pattern(text, cited):
    assert [(m.group(1), m.group(2)) for m in CITATION.finditer(text)] == cited
