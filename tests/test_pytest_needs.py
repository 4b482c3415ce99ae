"""The ``needs`` marker (hil/pytest_needs.py, registry hil/sysdeps.py): skip with the install
command where a system requirement is missing, fail instead under BACKLASH_HIL_REQUIRE."""
from __future__ import annotations

import pytest

from hil import sysdeps

CONFTEST = '''
from hil import sysdeps
sysdeps.REQUIREMENTS["fake-absent"] = sysdeps.Requirement(
    "fake-absent", "a tool this machine lacks", ("fake-pkg-a", "fake-pkg-b"), lambda: ["`fake` not on PATH"])
sysdeps.REQUIREMENTS["fake-present"] = sysdeps.Requirement(
    "fake-present", "a tool this machine has", ("fake-pkg-c",), lambda: [])
'''
TESTS = '''
import pytest

@pytest.mark.needs("fake-absent")
def test_needs_absent():
    pass

@pytest.mark.needs("fake-present")
def test_needs_present():
    pass
'''


@pytest.fixture
def suite(pytester):
    pytester.makeconftest(CONFTEST)
    pytester.makepyfile(test_env=TESTS)
    return pytester


def test_missing_requirement_skips_with_the_install_command(suite, monkeypatch):
    monkeypatch.delenv(sysdeps.REQUIRE_ENV, raising=False)
    r = suite.runpytest_subprocess("-rs")
    r.assert_outcomes(passed=1, skipped=1)
    out = r.stdout.str()
    assert "skipped: system requirements missing on this machine" in out
    assert "fake-absent: 1 test(s) skipped" in out
    assert "apt-get install -y --no-install-recommends fake-pkg-a fake-pkg-b" in out
    assert "fake-present" not in out.split("skipped: system requirements")[1]


def test_require_all_turns_the_skip_into_a_failure(suite, monkeypatch):
    monkeypatch.setenv(sysdeps.REQUIRE_ENV, "all")
    r = suite.runpytest_subprocess()
    r.assert_outcomes(passed=1, errors=1)   # a setup failure: the run fails
    r.stdout.fnmatch_lines(["*BACKLASH_HIL_REQUIRE requires needs fake-absent*fake-pkg-a fake-pkg-b*"])


def test_require_a_named_list_fails_only_those(suite, monkeypatch):
    monkeypatch.setenv(sysdeps.REQUIRE_ENV, "fake-present")
    suite.runpytest_subprocess().assert_outcomes(passed=1, skipped=1)


def test_unknown_requirement_name_fails_with_a_message(pytester, monkeypatch):
    monkeypatch.delenv(sysdeps.REQUIRE_ENV, raising=False)
    pytester.makepyfile("import pytest\n@pytest.mark.needs('no-such-thing')\ndef test_x():\n    pass\n")
    r = pytester.runpytest_subprocess()
    r.assert_outcomes(errors=1)
    r.stdout.fnmatch_lines(["*unknown system requirement 'no-such-thing'*"])


def test_registry_install_command_merges_packages():
    cmd = sysdeps.install_command(["arm-gcc", "qemu-arm", "arm-gcc"])
    assert cmd.endswith("gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm")


def test_required_names_parses_the_switch():
    assert sysdeps.required_names({}) == set()
    assert sysdeps.required_names({sysdeps.REQUIRE_ENV: "all"}) == set(sysdeps.REQUIREMENTS)
    assert sysdeps.required_names({sysdeps.REQUIRE_ENV: " cc , qemu-arm"}) == {"cc", "qemu-arm"}
    with pytest.raises(ValueError, match="unknown system requirement 'nope'"):
        sysdeps.required_names({sysdeps.REQUIRE_ENV: "nope"})
