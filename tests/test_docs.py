"""BENCHMARKS.md is a page of what holds today: its generated tables match the committed results,
it stays short, and no heading tells the document's own history (a date, a session, a round).

The tables between ``<!-- summarize:NAME -->`` markers are made by ``benchmarks/summarize.py
--write BENCHMARKS.md`` from ``benchmarks/results/``; ``--check`` exits 1 naming a stale block."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SUMMARIZE = ROOT / "benchmarks" / "summarize.py"
BENCHMARKS = ROOT / "BENCHMARKS.md"
FINDINGS = ROOT / "docs" / "findings.md"
#: A heading that dates itself or counts the work that made it.
HISTORY = re.compile(r"20\d\d-\d\d-\d\d|\bsessions?\b|\brounds?\b|\bissues? #\d+", re.IGNORECASE)


def check(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SUMMARIZE), "--check", str(path)], capture_output=True,
                          text=True, cwd=ROOT, timeout=60)


def test_the_generated_tables_match_the_committed_results():
    done = check(BENCHMARKS)
    assert done.returncode == 0, (done.stdout + done.stderr
                                  + "\nrun `.venv/bin/python benchmarks/summarize.py --write BENCHMARKS.md`")
    assert re.search(r"\b[1-9]\d* generated block", done.stdout), done.stdout


def test_every_block_the_summarizer_knows_is_in_the_page():
    sys.path.insert(0, str(SUMMARIZE.parent))
    try:
        import summarize
    finally:
        sys.path.remove(str(SUMMARIZE.parent))
    text = BENCHMARKS.read_text()
    missing = [name for name in summarize.BLOCKS if f"<!-- summarize:{name} -->" not in text]
    assert not missing, f"blocks BENCHMARKS.md does not embed: {missing}"


def test_a_number_edited_inside_a_block_fails_the_check(tmp_path):
    text = BENCHMARKS.read_text()
    block = re.search(r"<!-- summarize:(?P<name>[\w-]+) -->\n(?P<body>.*?)<!-- /summarize:(?P=name) -->",
                      text, re.DOTALL)
    assert block, "BENCHMARKS.md has no generated block"
    number = re.search(r"\d+\.\d+", block.group("body"))
    start = block.start("body") + number.start()
    edited = text[:start] + ("9" if text[start] != "9" else "8") + text[start + 1:]
    copy = tmp_path / "BENCHMARKS.md"
    copy.write_text(edited)
    done = check(copy)
    assert done.returncode == 1, done.stdout + done.stderr
    assert block.group("name") in done.stderr


def test_an_unknown_or_unclosed_block_is_an_error(tmp_path):
    copy = tmp_path / "BENCHMARKS.md"
    copy.write_text("<!-- summarize:no-such-table -->\n| a |\n<!-- /summarize:no-such-table -->\n")
    assert check(copy).returncode == 2
    copy.write_text("<!-- summarize:farm-speed -->\n| a |\n")
    assert check(copy).returncode == 2


def test_benchmarks_md_is_at_most_400_lines():
    lines = len(BENCHMARKS.read_text().splitlines())
    assert lines <= 400, f"BENCHMARKS.md has {lines} lines: keep what holds today, findings in docs/findings.md"


@pytest.mark.parametrize("path", [BENCHMARKS, FINDINGS], ids=lambda p: p.name)
def test_no_heading_tells_the_documents_history(path):
    dated = [line for line in path.read_text().splitlines()
             if line.startswith("#") and HISTORY.search(line)]
    assert not dated, f"{path.name}: headings by date, session, round or issue: {dated}"
