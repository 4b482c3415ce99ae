"""The docs give commands that work from any clone: no path of the machine they were written on."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: an absolute interpreter path (``/x/venv/bin/python``) or a path under this workplace's folders
MACHINE_PATH = re.compile(r"(^|[\s`(])(/[^\s`]*/bin/python\S*|/work/\S+|/root/\S+)")


@pytest.mark.parametrize("doc", DOCS, ids=[d.name for d in DOCS])
def test_no_machine_specific_paths(doc):
    bad = [f"{doc.name}:{i}: {m.group(2)}" for i, line in enumerate(doc.read_text().splitlines(), 1)
           for m in [MACHINE_PATH.search(line)] if m]
    assert not bad, "use commands relative to the repo with the venv activated:\n" + "\n".join(bad)


def test_the_check_catches_a_venv_path():
    assert MACHINE_PATH.search("run `/home/me/venv/bin/python benchmarks/bench_sim.py`")
    assert not MACHINE_PATH.search("run `python benchmarks/bench_sim.py` from the repo")
