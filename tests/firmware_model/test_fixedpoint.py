"""The integer primitives against the CMSIS-DSP oracle (``cmsisdsp``), bit-exact, and their own contracts."""
from __future__ import annotations

import numpy as np
import pytest

from firmware_model import fixedpoint as fx

dsp = pytest.importorskip("cmsisdsp")

I32_EDGE = [fx.INT32_MIN, fx.INT32_MIN + 1, -(1 << 30), -65536, -2, -1, 0, 1, 2, 65535, 1 << 30,
            fx.INT32_MAX - 1, fx.INT32_MAX]
I16_EDGE = [fx.INT16_MIN, fx.INT16_MIN + 1, -16384, -2, -1, 0, 1, 2, 16384, fx.INT16_MAX - 1, fx.INT16_MAX]


def _pairs32(n=4000, seed=1):
    rng = np.random.default_rng(seed)
    a = list(I32_EDGE) * len(I32_EDGE)
    b = [e for e in I32_EDGE for _ in I32_EDGE]
    a += rng.integers(fx.INT32_MIN, fx.INT32_MAX, n, endpoint=True).tolist()
    b += rng.integers(fx.INT32_MIN, fx.INT32_MAX, n, endpoint=True).tolist()
    # small magnitudes too (the common case on the board)
    a += rng.integers(-70000, 70000, n).tolist()
    b += rng.integers(-70000, 70000, n).tolist()
    return np.array(a, dtype=np.int32), np.array(b, dtype=np.int32)


def _pairs16(n=4000, seed=2):
    rng = np.random.default_rng(seed)
    a = list(I16_EDGE) * len(I16_EDGE)
    b = [e for e in I16_EDGE for _ in I16_EDGE]
    a += rng.integers(fx.INT16_MIN, fx.INT16_MAX, n, endpoint=True).tolist()
    b += rng.integers(fx.INT16_MIN, fx.INT16_MAX, n, endpoint=True).tolist()
    return np.array(a, dtype=np.int16), np.array(b, dtype=np.int16)


def _ours(f, *arrays):
    return np.array([f(*map(int, t)) for t in zip(*arrays)], dtype=np.int64)


@pytest.mark.parametrize("ours,theirs", [(fx.mult_q31, dsp.arm_mult_q31), (fx.add_q31, dsp.arm_add_q31),
                                         (fx.sub_q31, dsp.arm_sub_q31)])
def test_binary_q31_bit_exact(ours, theirs):
    a, b = _pairs32()
    np.testing.assert_array_equal(_ours(ours, a, b), theirs(a, b).astype(np.int64))


@pytest.mark.parametrize("ours,theirs", [(fx.mult_q15, dsp.arm_mult_q15), (fx.add_q15, dsp.arm_add_q15),
                                         (fx.sub_q15, dsp.arm_sub_q15)])
def test_binary_q15_bit_exact(ours, theirs):
    a, b = _pairs16()
    np.testing.assert_array_equal(_ours(ours, a, b), theirs(a, b).astype(np.int64))


@pytest.mark.parametrize("n", [-31, -30, -17, -8, -1, 0, 1, 3, 8, 16, 30, 31])
def test_shift_q31_bit_exact(n):
    a, _ = _pairs32(1000, seed=100 + n)
    np.testing.assert_array_equal(_ours(lambda x: fx.shift_q31(x, n), a), dsp.arm_shift_q31(a, n).astype(np.int64))


@pytest.mark.parametrize("n", [-15, -8, -1, 0, 1, 4, 15])
def test_shift_q15_bit_exact(n):
    a, _ = _pairs16(1000, seed=40 + n)
    np.testing.assert_array_equal(_ours(lambda x: fx.shift_q15(x, n), a), dsp.arm_shift_q15(a, n).astype(np.int64))


@pytest.mark.parametrize("lo,hi", [(-100, 100), (fx.INT32_MIN, fx.INT32_MAX), (0, 0), (-5, 1 << 20)])
def test_clip_q31_bit_exact(lo, hi):
    a, _ = _pairs32(1000, seed=7)
    np.testing.assert_array_equal(_ours(lambda x: fx.clip_q31(x, lo, hi), a),
                                  dsp.arm_clip_q31(a, lo, hi).astype(np.int64))


@pytest.mark.parametrize("lo,hi", [(-100, 100), (fx.INT16_MIN, fx.INT16_MAX), (-5, 1000)])
def test_clip_q15_bit_exact(lo, hi):
    a, _ = _pairs16(1000, seed=8)
    np.testing.assert_array_equal(_ours(lambda x: fx.clip_q15(x, lo, hi), a),
                                  dsp.arm_clip_q15(a, lo, hi).astype(np.int64))


@pytest.mark.parametrize("ours,theirs", [(fx.negate_q31, dsp.arm_negate_q31), (fx.abs_q31, dsp.arm_abs_q31)])
def test_unary_q31_bit_exact(ours, theirs):
    a, _ = _pairs32(2000, seed=9)
    np.testing.assert_array_equal(_ours(ours, a), theirs(a).astype(np.int64))


def test_negate_q15_bit_exact():
    a, _ = _pairs16(2000, seed=10)
    np.testing.assert_array_equal(_ours(fx.negate_q15, a), dsp.arm_negate_q15(a).astype(np.int64))


@pytest.mark.parametrize("off", [fx.INT32_MIN, -1, 0, 1, 12345, fx.INT32_MAX])
def test_offset_q31_bit_exact(off):
    a, _ = _pairs32(1000, seed=11)
    np.testing.assert_array_equal(_ours(lambda x: fx.offset_q31(x, off), a),
                                  dsp.arm_offset_q31(a, off).astype(np.int64))


@pytest.mark.parametrize("scale,shift", [(1 << 30, 0), (1 << 30, 1), (fx.INT32_MAX, -1), (fx.INT32_MIN, 0),
                                         (-(1 << 29), 3), (12345678, -5), (1 << 30, -31), (1 << 30, 30)])
def test_scale_q31_bit_exact(scale, shift):
    a, _ = _pairs32(1000, seed=12)
    np.testing.assert_array_equal(_ours(lambda x: fx.scale_q31(x, scale, shift), a),
                                  dsp.arm_scale_q31(a, scale, shift).astype(np.int64))


# ------------------------------------------------------------------ our own helpers (no CMSIS twin)
def test_mult_rnd_q31_differs_from_cmsis_by_rounding():
    a, b = _pairs32(2000, seed=13)
    for x, y in zip(a.tolist(), b.tolist()):
        exact = x * y / 2 ** 31
        r = fx.mult_rnd_q31(x, y)
        if -2 ** 31 <= exact < 2 ** 31 - 1:
            assert abs(r - exact) <= 0.5
            assert r - exact != -0.5          # ties go up
    assert fx.mult_rnd_q31(-2 ** 31, -2 ** 31) == fx.INT32_MAX
    assert fx.mult_q31(-1, -1) == 0 and fx.mult_rnd_q31(-(1 << 16), 1 << 15) == -(1 << 0)


@pytest.mark.parametrize("n", [1, 2, 7, 31, 34, 40, 62])
def test_rshift_rnd_q63_is_round_half_up(n):
    rng = np.random.default_rng(n)
    xs = [fx.INT64_MIN, fx.INT64_MIN + 1, -1, 0, 1, fx.INT64_MAX, fx.INT64_MAX - 1,
          (1 << (n - 1)), -(1 << (n - 1)), 3 << (n - 1), -(3 << (n - 1))]
    xs += [int(v) for v in rng.integers(fx.INT64_MIN, fx.INT64_MAX, 500, dtype=np.int64)]
    for x in xs:
        r = fx.rshift_rnd_q63(x, n)
        # exact reference with Python rationals: floor(x / 2^n + 1/2)
        assert r == (2 * x + (1 << n)) // (1 << (n + 1)), (x, n)


def test_round_half_up_not_half_even():
    # Python round() would give 0 and 2 for 0.5 and 2.5; the firmware's rule gives 1 and 3, and -0.5 -> 0
    assert [fx.rshift_rnd_q63(v, 1) for v in (1, 5, -1, -3)] == [1, 3, 0, -1]
    assert [round(v / 2) for v in (1, 5)] == [0, 2]


def test_asr_is_floor_not_truncation():
    assert fx.asr_q63(-1, 3) == -1 and fx.asr_q63(-9, 3) == -2 and fx.asr_q63(9, 3) == 1
    assert int(-9 / 8) == -1  # what a C99 '/' would give: the port must not use '/' for this


def test_mac_and_rounded_q_multiply():
    assert fx.mac_q63(fx.INT64_MAX - 5, 3, 2) == fx.INT64_MAX
    assert fx.mac_q63(fx.INT64_MIN + 1, fx.INT32_MAX, -2) == fx.INT64_MIN
    assert fx.mac_q63(10, -3, 4) == -2
    rng = np.random.default_rng(5)
    for a, b in rng.integers(fx.INT32_MIN, fx.INT32_MAX, (500, 2), endpoint=True).tolist():
        for n in (1, 31, 40):
            assert fx.mul_shift_rnd_q63(a, b, n) == (2 * a * b + (1 << n)) // (1 << (n + 1))
    with pytest.raises(OverflowError):
        fx.mac_q63(0, 1 << 31, 1)
    with pytest.raises(OverflowError):
        fx.mul_shift_rnd_q63(-(1 << 31) - 1, 1, 3)


def test_saturating_q63_add_and_exact_product():
    assert fx.add_sat_q63(fx.INT64_MAX, 1) == fx.INT64_MAX
    assert fx.add_sat_q63(fx.INT64_MIN, -1) == fx.INT64_MIN
    assert fx.add_sat_q63(5, -7) == -2
    assert fx.mul_q31_q63(fx.INT32_MIN, fx.INT32_MIN) == 1 << 62
    assert fx.ssat(1 << 40, 16) == fx.INT16_MAX and fx.ssat(-(1 << 40), 16) == fx.INT16_MIN
    assert fx.ssat32(1 << 40) == fx.INT32_MAX and fx.ssat64(-(1 << 70)) == fx.INT64_MIN
    assert fx.clip_sym(-40000, 32767) == -32767 and fx.clip_sym(40000, 32767) == 32767


@pytest.mark.parametrize("f,args", [(fx.mul_q31_q63, (1 << 31, 1)), (fx.add_q31, (0, -(1 << 31) - 1)),
                                    (fx.mult_q31, (1 << 31, 0)), (fx.add_sat_q63, (1 << 63, 0)),
                                    (fx.rshift_rnd_q63, (1 << 63, 3)), (fx.mult_q15, (1 << 15, 0)),
                                    (fx.wrap_diff_counts, (1 << 31, 0, 24))])
def test_helpers_refuse_operands_wider_than_their_c_type(f, args):
    with pytest.raises(OverflowError):
        f(*args)


@pytest.mark.parametrize("bits", [8, 16, 24, 30, 31])
def test_wrap_diff_counts_matches_exact_modular_arithmetic(bits):
    rng = np.random.default_rng(bits)
    m, h = 1 << bits, 1 << (bits - 1)
    a = I32_EDGE + rng.integers(fx.INT32_MIN, fx.INT32_MAX, 2000, endpoint=True).tolist()
    b = [0, m - 1, h, h - 1, 1] * (len(a) // 5 + 1)
    for x, y in zip(a, b):
        d = fx.wrap_diff_counts(x, y, bits)
        assert -h <= d < h
        assert (d - (x - y)) % m == 0
        # the C recipe on uint32
        u = ((x - y) % (1 << 32) + h) % (1 << 32) & (m - 1)
        assert d == u - h


def test_literal_limits_in_hot_helpers_equal_the_named_widths():
    assert (fx.INT32_MIN, fx.INT32_MAX) == (-2147483648, 2147483647)
    assert (fx.INT64_MIN, fx.INT64_MAX) == (-9223372036854775808, 9223372036854775807)
