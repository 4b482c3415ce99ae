"""fixedpoint.h helper by helper against fixedpoint.py (edge and random operands), and the source rules
of the C port (freestanding headers only, no float, no allocation, strict C99 warnings, compile-time checks)."""
from __future__ import annotations

import ctypes as C
import itertools
import random
import re

import pytest

from firmware_model import c_board as cb
from firmware_model import c_build
from firmware_model import fixedpoint as fp

pytestmark = pytest.mark.needs("cc")

I16 = (-(1 << 15), -(1 << 15) + 1, -2, -1, 0, 1, 2, (1 << 15) - 2, (1 << 15) - 1)
I32 = (-(1 << 31), -(1 << 31) + 1, -(1 << 30), -65537, -2, -1, 0, 1, 2, 65535, 1 << 30, (1 << 31) - 2, (1 << 31) - 1)
I64 = (-(1 << 63), -(1 << 63) + 1, -(1 << 62), -(1 << 32), -1, 0, 1, 1 << 32, 1 << 62, (1 << 63) - 2, (1 << 63) - 1)
rng = random.Random(11)


def _r32(n=40):
    return list(I32) + [rng.randint(-(1 << 31), (1 << 31) - 1) for _ in range(n)]


def _r64(n=40):
    return list(I64) + [rng.randint(-(1 << 63), (1 << 63) - 1) for _ in range(n)]


@pytest.fixture(scope="module")
def L():
    lib = cb.lib()
    i16, i32, i64, cint = C.c_int16, C.c_int32, C.c_int64, C.c_int
    sig = {"ssat": (i64, [i64, cint]), "ssat32": (i32, [i64]), "clip_sym": (i64, [i64, i64]),
           "clip_int": (i64, [i64, i64, i64]), "add_q31": (i32, [i32, i32]), "sub_q31": (i32, [i32, i32]),
           "mult_q31": (i32, [i32, i32]), "mult_rnd_q31": (i32, [i32, i32]), "shift_q31": (i32, [i32, cint]),
           "clip_q31": (i32, [i32, i32, i32]), "negate_q31": (i32, [i32]), "abs_q31": (i32, [i32]),
           "offset_q31": (i32, [i32, i32]), "scale_q31": (i32, [i32, i32, cint]), "add_q15": (i16, [i16, i16]),
           "sub_q15": (i16, [i16, i16]), "mult_q15": (i16, [i16, i16]), "shift_q15": (i16, [i16, cint]),
           "clip_q15": (i16, [i16, i16, i16]), "negate_q15": (i16, [i16]), "mul_q31_q63": (i64, [i32, i32]),
           "add_sat_q63": (i64, [i64, i64]), "mac_q63": (i64, [i64, i32, i32]), "asr_q63": (i64, [i64, cint]),
           "rshift_rnd_q63": (i64, [i64, cint]), "mul_shift_rnd_q63": (i64, [i32, i32, cint]),
           "wrap_diff_counts": (i32, [i32, i32, cint]),
           "lag_q63": (None, [i64, i32, i32, i32, cint, C.c_void_p]),
           "mul_shift_rnd_clip": (None, [i32, i32, cint, i32, C.c_void_p]),
           "pi_q63": (None, [i32, cint, i64, cint, i32, i64, C.c_void_p]),
           "add_mul_shift_rnd_clip": (None, [i32, i32, i32, cint, i32, C.c_void_p])}
    for name, (res, args) in sig.items():
        f = getattr(lib, "fx_" + name)
        f.restype, f.argtypes = res, args
    return lib


def _same(L, name, cases):
    f, g = getattr(L, "fx_" + name), getattr(fp, name)
    n = 0
    for args in cases:
        assert f(*args) == g(*args), (name, args)
        n += 1
    assert n > 0


def _tuple(L, name, nout, cases):
    f, g = getattr(L, "fx_" + name), getattr(fp, name)
    for args in cases:
        out = (C.c_int64 * nout)()
        f(*args, out)
        assert tuple(out) == g(*args), (name, args)


def test_saturation_and_q31_helpers(L):
    _same(L, "ssat", [(x, b) for x in _r64() for b in (1, 8, 16, 31, 32, 63)])
    _same(L, "ssat32", [(x,) for x in _r64()])
    _same(L, "clip_sym", [(x, m) for x in _r64() for m in (0, 1, 32767, (1 << 62))])
    _same(L, "clip_int", [(x, lo, hi) for x in _r64(10) for lo, hi in ((-5, 5), (0, (1 << 24) - 1), (-(1 << 63), 0))])
    for name in ("add_q31", "sub_q31", "mult_q31", "mult_rnd_q31", "offset_q31"):
        _same(L, name, itertools.product(_r32(20), _r32(20)))
    for name in ("negate_q31", "abs_q31"):
        _same(L, name, [(a,) for a in _r32()])
    _same(L, "shift_q31", [(a, n) for a in _r32() for n in range(-31, 32)])
    _same(L, "clip_q31", [(a, lo, hi) for a in _r32() for lo, hi in ((-7, 7), (-(1 << 31), 0), (0, (1 << 31) - 1))])
    _same(L, "scale_q31", [(a, s, sh) for a in _r32(10) for s in _r32(10) for sh in (-33, -20, -1, 0, 5, 30)])


def test_q15_helpers(L):
    r16 = list(I16) + [rng.randint(-(1 << 15), (1 << 15) - 1) for _ in range(30)]
    for name in ("add_q15", "sub_q15", "mult_q15"):
        _same(L, name, itertools.product(r16, r16))
    _same(L, "negate_q15", [(a,) for a in r16])
    _same(L, "shift_q15", [(a, n) for a in r16 for n in range(-15, 16)])
    _same(L, "clip_q15", [(a, -300, 300) for a in r16])


def test_q63_and_modular_helpers(L):
    _same(L, "mul_q31_q63", itertools.product(_r32(20), _r32(20)))
    _same(L, "add_sat_q63", itertools.product(_r64(20), _r64(20)))
    _same(L, "mac_q63", [(acc, a, b) for acc in _r64(10) for a in _r32(8) for b in _r32(8)])
    _same(L, "asr_q63", [(x, n) for x in _r64() for n in range(0, 64)])
    _same(L, "rshift_rnd_q63", [(x, n) for x in _r64() for n in range(1, 63)])
    _same(L, "mul_shift_rnd_q63", [(a, b, n) for a in _r32(8) for b in _r32(8) for n in (1, 2, 15, 31, 40, 62)])
    _same(L, "wrap_diff_counts", [(a, b, bits) for a in _r32(10) for b in _r32(10) for bits in (1, 8, 24, 30, 31)])


def test_fused_helpers(L):
    accs = [a for a in _r64(20)]
    _tuple(L, "lag_q63", 4, [(acc, y, a, x, n) for acc in accs for y in _r32(4) for a in (0, 1, 10710619, 1 << 30, -(1 << 31), (1 << 31) - 1)
                             for x in _r32(4) for n in (1, 31, 62)])
    _tuple(L, "mul_shift_rnd_clip", 2, [(a, b, n, m) for a in _r32(10) for b in _r32(10) for n in (1, 30, 40, 62)
                                        for m in (0, 32767)])
    lims = (0, 384295440078252672, (1 << 62), (1 << 63) - 2)
    cases = []
    for theta in _r32(6):
        for f in (0, 7, 16):
            for acc in (0, 1, -1, 12345678901234, -(1 << 40)):
                for n in (1, 34, 62):
                    for ki in (0, 1099511628, -(1 << 31), (1 << 31) - 1):
                        for lim in lims:
                            if -(1 << 31) <= fp.rshift_rnd_q63(acc, n) < (1 << 31):   # Python raises beyond (C: init refuses)
                                cases.append((theta, f, acc, n, ki, lim))
    _tuple(L, "pi_q63", 4, cases)
    _tuple(L, "add_mul_shift_rnd_clip", 4, [(a, b, g, n, m) for a in _r32(6) for b in _r32(6)
                                            for g in (1610612736, -(1 << 31), (1 << 31) - 1, 1)
                                            for n in (1, 40, 62) for m in (0, 32767)])


# ------------------------------------------------------------------ source rules
SOURCES = sorted(c_build.SRC_DIR.glob("*.[ch]")) + sorted((c_build.SRC_DIR / "host").glob("*.[ch]"))


def _code(path) -> str:
    """The source without comments."""
    return re.sub(r"/\*.*?\*/|//[^\n]*", " ", path.read_text(), flags=re.S)


def test_sources_are_freestanding_integer_only_c():
    assert {p.name for p in SOURCES} >= {"board.c", "board.h", "fixedpoint.h", "board_host.c"}
    for p in SOURCES:
        code = _code(p)
        for inc in re.findall(r'#include\s+[<"]([^>"]+)[>"]', code):
            assert inc in ("stdint.h", "stdbool.h", "stddef.h", "fixedpoint.h", "board.h", "board_host.h"), (p, inc)
        for bad in (r"\bfloat\b", r"\bdouble\b", r"\bmalloc\b", r"\bcalloc\b", r"\bfree\b", r"\bmemcpy\b",
                    r"\bmemset\b", r"\bprintf\b", r"\d\.\d", r"\d[eE][+-]?\d", r"\s/\s|\s/=", r"\s%\s"):
            assert not re.search(bad, code), (p.name, bad)


def test_no_function_calls_itself():
    seen = 0
    for p in SOURCES:
        code = _code(p)
        for m in re.finditer(r"^\w[^;{}]*?\b(\w+)\s*\([^;{}]*\)\s*\{", code, flags=re.M):
            name = m.group(1)
            depth, i = 1, m.end()
            while depth:
                depth += {"{": 1, "}": -1}.get(code[i], 0)
                i += 1
            assert not re.search(rf"\b{name}\s*\(", code[m.end():i]), f"{p.name}: {name} is recursive"
            seen += 1
    assert seen > 40                              # the pattern does find the function definitions


def test_compile_time_checks_reject_a_false_condition(tmp_path):
    src = tmp_path / "bad.c"
    src.write_text('#include "fixedpoint.h"\nFP_STATIC_ASSERT(1 == 2, must_fail);\nint f(void) { return 0; }\n')
    with pytest.raises(c_build.BuildError):
        c_build.build_shared([src], name="bad")
    src.write_text('#include "fixedpoint.h"\nFP_STATIC_ASSERT(1 == 1, must_pass);\nint f(void) { return 0; }\n')
    assert c_build.build_shared([src], name="good").exists()


def test_the_strict_warnings_are_errors(tmp_path):
    """The build flags do reject an implicit narrowing (-Wconversion -Werror)."""
    src = tmp_path / "narrow.c"
    src.write_text("#include <stdint.h>\nint32_t f(int64_t x) { return x; }\n")
    with pytest.raises(c_build.BuildError, match="conversion"):
        c_build.build_shared([src], name="narrow", include_dirs=())
