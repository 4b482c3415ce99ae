"""The import direction of the rooms, as written in pyproject.toml ([tool.importlinter]).

``test_contracts_kept`` runs import-linter on the checkout.  The other tests copy the
three packages (``*.py`` only) and the contracts to a temporary folder, add ONE module
that imports against one contract, and run import-linter on the copy limited to that
contract: it must report it broken (and the untouched copy must pass), so a contract that
cannot fail (a misspelled module, a layer that matches nothing) is caught here.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("hil", "firmware_model", "virtual_plant")

#: contract id -> (probe module path, its one back-import)
BACK_IMPORTS = {
    "bench-stack": ("hil/wire/_arch_probe.py", "import hil.bench.harness"),
    "sim-stack": ("hil/sim/_arch_probe.py", "from hil.equiv import equivalence"),
    "sim-knows-no-bench": ("hil/study/_arch_probe.py", "import hil.wire.protocol"),
    "core-knows-no-hil": ("virtual_plant/_arch_probe.py", "from hil.params import Params"),
    "core-independent": ("firmware_model/_arch_probe.py", "import virtual_plant.plant"),
}


def lint(cwd: Path, *contracts: str) -> subprocess.CompletedProcess:
    """Run import-linter in ``cwd`` (its pyproject.toml, its packages first on sys.path)."""
    code = ("import sys; from importlinter.cli import lint_imports; "
            f"sys.exit(lint_imports(limit_to_contracts={contracts!r}, no_cache=True, no_logo=True))")
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True,
                          timeout=120)


@pytest.fixture(scope="module")
def tree_copy(tmp_path_factory) -> Path:
    dst = tmp_path_factory.mktemp("arch")
    keep_py = shutil.ignore_patterns("__pycache__", "*.pyc", "*.so", "*.o", "*.elf", "build*")
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, dst / pkg, ignore=keep_py)
    shutil.copy(ROOT / "pyproject.toml", dst / "pyproject.toml")
    return dst


def test_contracts_kept():
    r = lint(ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    assert {c["id"] for c in contracts} == set(BACK_IMPORTS)    # every contract is probed below


def test_copy_is_clean(tree_copy):
    r = lint(tree_copy)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"{len(BACK_IMPORTS)} kept, 0 broken" in r.stdout, r.stdout


@pytest.mark.parametrize("contract", sorted(BACK_IMPORTS))
def test_back_import_breaks_contract(tree_copy, contract):
    rel, line = BACK_IMPORTS[contract]
    probe = tree_copy / rel
    probe.write_text(f'"""Deliberate back-import (tests/test_architecture.py)."""\n{line}\n')
    try:
        r = lint(tree_copy, contract)
    finally:
        probe.unlink()
    assert r.returncode == 1, r.stdout + r.stderr
    assert "1 broken" in r.stdout, r.stdout
    assert "_arch_probe" in r.stdout, r.stdout            # the report names the offending module
