"""Tests and the architecture document say what the code does and why, not which issue asked for
it: an issue number means nothing to a reader without the tracker, and goes stale when the
behaviour changes. This check finds one and names its file and line."""

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ISSUE_NUMBER = re.compile(r"\b[Ii]ssue #?\d+")
"""An issue cited by number: the word, then its number (with or without "#")."""
SCANNED = ("tests", "docs/architecture.md")
"""Every text file under tests/ (its data included), and the architecture document."""


def issue_numbers(paths) -> list[str]:
    """`path:line: text` of every line of the text files in `paths` (folders walked, bytecode
    caches left out) that cites an issue by number; a file that is not UTF-8 text is skipped."""
    files = sorted(f for p in paths for f in ([p] if p.is_file() else p.rglob("*"))
                   if f.is_file() and "__pycache__" not in f.parts)
    hits = []
    for f in files:
        try:
            text = f.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue
        name = f.relative_to(REPO) if f.is_relative_to(REPO) else f
        hits += [f"{name}:{n}: {line.strip()}" for n, line in enumerate(text.splitlines(), 1) if ISSUE_NUMBER.search(line)]
    return hits


def test_no_test_or_architecture_text_cites_an_issue_number():
    hits = issue_numbers([REPO / p for p in SCANNED])
    assert not hits, "say the behaviour and why, not the issue:\n" + "\n".join(hits)


def test_the_check_finds_an_issue_number_and_names_its_file_and_line(tmp_path):
    """A check that cannot fail proves nothing: a planted citation is found, on its line, and
    the same words without a number, or in a file that is not text, are not."""
    cited = "Fixes " + "Issue" + " 12: the timer."  # built, so this file cites nothing itself
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "t.py").write_text(f'x = 1\n"""{cited}"""\n')
    (tmp_path / "sub" / "__pycache__").mkdir()
    (tmp_path / "sub" / "__pycache__" / "t.pyc").write_text(cited)
    (tmp_path / "clean.md").write_text("Each test names the issue it checks in words, and its numbers: 12 ms.\n")
    (tmp_path / "blob.bin").write_bytes(b"\xff\xfe " + cited.encode())
    assert issue_numbers([tmp_path]) == [f"{tmp_path / 'sub' / 't.py'}:2: \"\"\"{cited}\"\"\""]
    assert issue_numbers([tmp_path / "clean.md"]) == []
