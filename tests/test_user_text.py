"""User-facing text speaks of the product only: no issue numbers, branch names or working notes.

Scanned: every .py, .md and .toml file under src/ (docstrings and comments included), every
file under docs/, and README.md; CHANGELOG.md and benchmarks/ are not scanned.  The help of
the commands that print claims and reports is checked the same way.
"""

import re
from pathlib import Path

import pytest

from idapbc.cli import main

ROOT = Path(__file__).resolve().parents[1]
# The pattern `issue[- ]?[0-9]+|another branch|outside my files|was not available in this
# session|my files` (case-insensitive), with any run of whitespace (a line break included)
# where it has a space, so that a phrase wrapped over two lines is found too.
PATTERN = re.compile(r"issue(?:-|\s+)?[0-9]+|another\s+branch|outside\s+my\s+files"
                     r"|was\s+not\s+available\s+in\s+this\s+session|my\s+files", re.I)
SRC_SUFFIXES = {".py", ".md", ".toml"}


def _scanned() -> list[Path]:
    files = [p for p in (ROOT / "src").rglob("*") if p.suffix in SRC_SUFFIXES and p.is_file()]
    files += [p for p in (ROOT / "docs").rglob("*") if p.is_file()]
    files.append(ROOT / "README.md")
    return sorted(p for p in files if p.name != "CHANGELOG.md" and "benchmarks" not in p.relative_to(ROOT).parts)


def _hits(text: str) -> list[tuple[int, str]]:
    out = []
    for m in PATTERN.finditer(text):
        line = text.count("\n", 0, m.start()) + 1
        out.append((line, " ".join(m.group(0).split())))
    return out


def test_the_scan_covers_sources_docs_and_readme():
    files = {p.relative_to(ROOT).as_posix() for p in _scanned()}
    assert "README.md" in files and "docs/paper-notes.md" in files
    assert "src/idapbc/cli/simulate.py" in files and "src/idapbc/data/acrobot.toml" in files


def test_no_issue_numbers_branches_or_working_notes_in_user_text():
    found = []
    for path in _scanned():
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:  # a binary file under docs/ (a figure): no text to check
            continue
        found += [f"{path.relative_to(ROOT).as_posix()}:{line}: {hit!r}" for line, hit in _hits(text)]
    assert not found, "user-facing text names issues, branches or working notes:\n" + "\n".join(found)


def _help(capsys, command: str) -> str:
    try:
        main([command, "--help"])
    except SystemExit:
        pass
    out = capsys.readouterr().out
    assert out.startswith("usage:"), out[:200]
    return out


@pytest.mark.parametrize("command", ["reproduce", "simulate", "export"])
def test_command_help_has_no_working_notes(capsys, command):
    text = _help(capsys, command)
    assert not _hits(text), _hits(text)


@pytest.mark.parametrize("command", ["simulate", "export"])
def test_command_help_lists_every_registered_system(capsys, command):
    from idapbc.core.registry import systems

    # argparse wraps long help at hyphens ("inertia-\n wheel"): undo that before looking
    text = re.sub(r"-\s+", "-", _help(capsys, command))
    missing = [name for name in systems() if name not in text]
    assert not missing, f"{command} --help does not name {missing}"
