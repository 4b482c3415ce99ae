"""The pytest plugin's ``board = "qemu-m4"`` mode: a user's own bench test against the firmware."""
from __future__ import annotations

import pytest

pytestmark = [pytest.mark.needs("arm-gcc"), pytest.mark.needs("qemu-arm")]

USER_TEST = '''
def test_firmware_tracks_the_harmonic_guidance(hil_harness, hil_board):
    res = hil_harness.run("harmonic", cycles=600)
    assert res.passed, hil_harness.explain(res)
    assert res.results["shadow"]["integer_exact_mismatches"] == 0
    assert type(hil_board).__name__ == "QemuBoardNode"
'''


def test_plugin_runs_a_user_test_against_the_firmware(pytester):
    pytester.makepyfile(test_user_bench=USER_TEST)
    r = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider", "--hil-board", "qemu-m4")
    r.assert_outcomes(passed=1)


def test_plugin_qemu_m4_fails_when_the_firmware_is_wrong(pytester):
    """The mode can fail: a firmware built for another compensator than the shadow's is caught bit-exactly."""
    pytester.makepyfile(test_user_bench='''
import pytest
from hil.serial import pil

class WrongImage(pil.QemuBoardNode):
    def __init__(self, bus, params, **kw):
        other = "bias" if params.controller.compensator != "bias" else "none"
        super().__init__(bus, params.replace(controller={"compensator": other}), **kw)

def test_wrong_firmware(hil_harness, monkeypatch):
    res = hil_harness.run("harmonic", cycles=300)
    assert res.passed, hil_harness.explain(res)

@pytest.fixture(autouse=True)
def _swap(monkeypatch):
    monkeypatch.setattr(pil, "QemuBoardNode", WrongImage)
''')
    r = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider", "--hil-board", "qemu-m4")
    r.assert_outcomes(failed=1)
    assert "bit-exact" in r.stdout.str()


def test_plugin_qemu_m4_with_a_secoc_key_puts_the_bridge_under_it(pytester):
    """--hil-secoc-key with the firmware: the bridge is the board's CAN end and checks run control."""
    pytester.makepyfile(test_user_bench='''
def test_secured(hil_harness, hil_board):
    res = hil_harness.run("harmonic", cycles=400)
    assert res.passed, hil_harness.explain(res)
    assert res.results["shadow"]["integer_exact_mismatches"] == 0
    assert hil_board.bridge.gate is not None and hil_board.bridge.gate.secoc.stats.accepted > 0
''')
    key = pytester.path / "bench.key"
    key.write_text("000102030405060708090a0b0c0d0e0f\n")
    r = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider", "--hil-board", "qemu-m4",
                                      "--hil-secoc-key", str(key))
    r.assert_outcomes(passed=1)
