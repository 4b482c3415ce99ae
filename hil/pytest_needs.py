"""pytest plugin ``backlash_hil_needs``: ``@pytest.mark.needs("NAME", ...)`` for system requirements.

Installed with the package (entry point ``pytest11``), so it serves this project's suite and a
user's own bench tests alike.  The names and their detection live in :mod:`hil.sysdeps`.

- A test whose requirement is missing is **skipped** with the reason and the install command.
- The end of the run prints one block: each missing requirement, the tests it skipped, and the
  one command that installs all of it.
- With ``BACKLASH_HIL_REQUIRE=all`` (or ``=name1,name2``) a missing requirement **fails** the
  test instead: CI sets it, so a skip can never hide that something did not run.
"""
from __future__ import annotations

import pytest

from hil import sysdeps

__all__: list[str] = []

_missing_cache: dict[str, list[str]] = {}
_SKIPPED_KEY = pytest.StashKey[dict]()


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "needs(*names): the test needs system requirements that pip cannot install "
                   f"({', '.join(sysdeps.REQUIREMENTS)}); skipped with the install command where "
                   f"missing, failed instead when {sysdeps.REQUIRE_ENV} names them")
    config.stash[_SKIPPED_KEY] = {}


def _missing(name: str) -> list[str]:
    if name not in _missing_cache:
        _missing_cache[name] = sysdeps.missing(name)
    return _missing_cache[name]


def pytest_runtest_setup(item):
    names = [n for m in item.iter_markers("needs") for n in m.args]
    if not names:
        return
    try:
        required = sysdeps.required_names()
        absent = {n: _missing(n) for n in names}
    except ValueError as e:
        error = str(e)
    else:
        error = None
    if error:
        pytest.fail(error, pytrace=False)
    absent = {n: m for n, m in absent.items() if m}
    if not absent:
        return
    hard = [n for n in absent if n in required]
    if hard:
        pytest.fail(f"{sysdeps.REQUIRE_ENV} requires " + "; ".join(
            sysdeps.install_hint(n) for n in hard), pytrace=False)
    skipped = item.config.stash[_SKIPPED_KEY]
    for n in absent:
        skipped.setdefault(n, []).append(item.nodeid)
    pytest.skip("; ".join(sysdeps.install_hint(n) for n in absent))


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    skipped = config.stash.get(_SKIPPED_KEY, {})
    if not skipped:
        return
    tr = terminalreporter
    tr.section("skipped: system requirements missing on this machine", sep="=", yellow=True)
    for name, ids in skipped.items():
        r = sysdeps.REQUIREMENTS[name]
        tr.write_line(f"{name}: {len(ids)} test(s) skipped ({r.purpose}; {'; '.join(_missing(name))})")
    tr.write_line("install all of it with:")
    tr.write_line("  " + sysdeps.install_command(skipped))
    tr.write_line(f"CI sets {sysdeps.REQUIRE_ENV}=all, which turns these skips into failures.")
