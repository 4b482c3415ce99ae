"""The C board under AddressSanitizer + UndefinedBehaviorSanitizer (-fno-sanitize-recover=all).

A sanitizer build cannot be loaded into this pytest process (ASan must be the first library of a
process), so :func:`firmware_model.c_build.run_sanitized` starts a child pytest with libasan
preloaded and ``BACKLASH_C_VARIANT=sanitize``: the child reruns the bit-exact tests of the C
board on the sanitizer build.  A finding aborts the child (nonzero exit, report on stderr).
The canary test shows that a signed overflow in C does fail this way.
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

from firmware_model import c_build

pytestmark = pytest.mark.needs("cc")
ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent


def _child_pytest(*args: str, timeout: float = 600):
    return c_build.run_sanitized([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *args],
                                 env={"BACKLASH_C_VARIANT": "sanitize"}, cwd=ROOT, timeout=timeout)


def test_signed_overflow_aborts_the_sanitized_process(tmp_path):
    src = tmp_path / "ovf.c"
    src.write_text("#include <stdint.h>\nint32_t ovf(int32_t a) { return a + 1; }\n")
    so = c_build.build_shared([src], c_build.SANITIZE_FLAGS, include_dirs=(), name="ovf-sanitize")
    code = f"import ctypes; f = ctypes.CDLL({str(so)!r}).ovf; print(f(1)); print(f(2147483647))"
    r = c_build.run_sanitized([sys.executable, "-c", code], timeout=120)
    assert r.stdout.split()[:1] == ["2"]                    # the library did load and run
    assert r.returncode != 0 and "signed integer overflow" in r.stderr, (r.returncode, r.stderr[-2000:])


def test_sanitizer_build_refuses_to_load_without_the_preload():
    from firmware_model import c_board as cb
    with pytest.raises(c_build.BuildError, match="run_sanitized"):
        cb.CBoard(cb.library_path("sanitize"))


def test_c_board_bit_exact_under_sanitizers():
    """golden vectors, 10^6 random steps per compensator, helpers, the closed loop (cross: the widest path)."""
    r = _child_pytest(str(HERE / "test_c_board.py"), str(HERE / "test_c_fixedpoint.py"),
                      "-k", "not closed_loop or cross")
    tail = (r.stdout[-3000:] + r.stderr[-3000:])
    assert r.returncode == 0, tail
    assert "runtime error" not in r.stderr and "AddressSanitizer" not in r.stderr, tail
    assert " passed" in r.stdout and "failed" not in r.stdout and "skipped" not in r.stdout, tail
