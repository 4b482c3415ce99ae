"""The fused step-path helpers of fixedpoint.py against the composition of the primitive helpers.

Each fused helper (``pi_q63``, ``lag_q63``, ``add_mul_shift_rnd_clip``, ``mul_shift_rnd_clip``) must
give exactly the value the primitive helpers give in sequence, and a saturation flag that is 1
exactly when the primitive result differs from the exact (unbounded) one.  The saturating add is
also checked bit-exact against cmsisdsp ``arm_add_q31``.
"""
from __future__ import annotations

import numpy as np
import pytest

from firmware_model import fixedpoint as fx

I32 = [fx.INT32_MIN, fx.INT32_MIN + 1, -(1 << 30), -65536, -2, -1, 0, 1, 2, 65535, 1 << 30,
       fx.INT32_MAX - 1, fx.INT32_MAX]
I64 = [fx.INT64_MIN, fx.INT64_MIN + 1, -(1 << 62), -(1 << 40), -1, 0, 1, 1 << 40, 1 << 62,
       fx.INT64_MAX - 1, fx.INT64_MAX]


def _rng_i32(rng, n):
    return rng.integers(fx.INT32_MIN, fx.INT32_MAX, n, endpoint=True).tolist()


def _rng_i64(rng, n):
    return [int(v) for v in rng.integers(fx.INT64_MIN, fx.INT64_MAX, n, dtype=np.int64)]


# ------------------------------------------------------------------ plain references (primitive helpers)
def ref_lag(acc, y, a, x, n):
    e = fx.sub_q31(x, y)
    acc2 = fx.mac_q63(acc, a, e)
    return acc2, fx.ssat32(fx.rshift_rnd_q63(acc2, n)), int(e != x - y), int(acc2 != acc + a * e)


def ref_pi(theta, f, acc, n, ki, lim):
    ta = fx.shift_q31(theta, f)
    x = fx.rshift_rnd_q63(acc, n)
    v = fx.add_q31(ta, x)
    xa = fx.mac_q63(acc, ki, theta)
    xc = fx.clip_int(xa, -lim, lim)
    return v, xc, int(v != ta + x), int(xc != xa)


def ref_out(a, b, g, n, m):
    th = fx.add_q31(a, b)
    u = fx.mul_shift_rnd_q63(g, th, n)
    w = fx.clip_sym(u, m)
    return th, w, int(th != a + b), int(w != u)


# ------------------------------------------------------------------ tests
@pytest.mark.parametrize("n", [1, 8, 31, 40, 62])
def test_lag_q63_equals_the_primitive_composition(n):
    rng = np.random.default_rng(n)
    cases = [(acc, y, a, x) for acc in I64 for y in I32[::3] for a in (1, 10710619, 1 << 30, fx.INT32_MAX)
             for x in I32[::2]]
    cases += list(zip(_rng_i64(rng, 3000), _rng_i32(rng, 3000), _rng_i32(rng, 3000), _rng_i32(rng, 3000)))
    flags = [0, 0]
    for acc, y, a, x in cases:
        got = fx.lag_q63(acc, y, a, x, n)
        assert got == ref_lag(acc, y, a, x, n), (acc, y, a, x, n)
        flags[0] += got[2]
        flags[1] += got[3]
    assert flags[0] > 0 and flags[1] > 0          # both saturations were exercised


@pytest.mark.parametrize("f,n", [(0, 1), (7, 34), (16, 30), (3, 62)])
def test_pi_q63_equals_the_primitive_composition(f, n):
    rng = np.random.default_rng(100 + n)
    lims = [0, 1, 384295440078252672, (1 << 62), fx.INT64_MAX - 1]
    cases = [(t, acc, ki, lim) for t in I32[::2] for acc in I64 for ki in (0, 1099511628, fx.INT32_MIN, fx.INT32_MAX)
             for lim in lims]
    cases += [(t, acc, ki, lims[i % len(lims)]) for i, (t, acc, ki) in
              enumerate(zip(_rng_i32(rng, 3000), _rng_i64(rng, 3000), _rng_i32(rng, 3000)))]
    # accumulators whose rounded shift fits q31 (the board's case), near the lims too
    small = [fx.ssat64((q >> 1) * (1 << n) + r) for q, r in zip(_rng_i32(rng, 3000), _rng_i32(rng, 3000))]
    cases += [(t, acc, ki, lims[i % len(lims)]) for i, (t, acc, ki) in
              enumerate(zip(_rng_i32(rng, 3000), small, _rng_i32(rng, 3000)))]
    flags = [0, 0]
    n_checked = 0
    for t, acc, ki, lim in cases:
        try:
            want = ref_pi(t, f, acc, n, ki, lim)
        except OverflowError:                  # rnd(acc >> n) not q31: the fused helper must refuse it too
            with pytest.raises(OverflowError):
                fx.pi_q63(t, f, acc, n, ki, lim)
            continue
        got = fx.pi_q63(t, f, acc, n, ki, lim)
        assert got == want, (t, f, acc, n, ki, lim)
        flags[0] += got[2]
        flags[1] += got[3]
        n_checked += 1
    assert n_checked > 1000 and flags[0] > 0 and flags[1] > 0


@pytest.mark.parametrize("n,m", [(1, 32767), (40, 32767), (31, 0), (60, 1), (20, fx.INT32_MAX)])
def test_output_helpers_equal_the_primitive_composition(n, m):
    rng = np.random.default_rng(200 + n)
    cases = [(a, b, g) for a in I32 for b in I32[::2] for g in (1610612736, 1, -1, fx.INT32_MIN, fx.INT32_MAX)]
    cases += list(zip(_rng_i32(rng, 3000), _rng_i32(rng, 3000), _rng_i32(rng, 3000)))
    cases += list(zip(rng.integers(-70000, 70000, 1000).tolist(), rng.integers(-70000, 70000, 1000).tolist(),
                      [1610612736] * 1000))
    flags = [0, 0, 0]
    for a, b, g in cases:
        got = fx.add_mul_shift_rnd_clip(a, b, g, n, m)
        assert got == ref_out(a, b, g, n, m), (a, b, g, n, m)
        u = fx.mul_shift_rnd_q63(g, a, n)
        w, sat = fx.mul_shift_rnd_clip(g, a, n, m)
        assert (w, sat) == (fx.clip_sym(u, m), int(fx.clip_sym(u, m) != u)), (g, a, n, m)
        flags[0] += got[2]
        flags[1] += got[3]
        flags[2] += 1 - got[3]
    assert all(flags)                              # saturated and unsaturated cases both exercised


def test_fused_add_is_bit_exact_against_cmsis():
    dsp = pytest.importorskip("cmsisdsp")
    rng = np.random.default_rng(7)
    a = np.array(I32 * len(I32) + _rng_i32(rng, 4000), dtype=np.int32)
    b = np.array([e for e in I32 for _ in I32] + _rng_i32(rng, 4000), dtype=np.int32)
    want = dsp.arm_add_q31(a, b).astype(np.int64)
    got = np.array([fx.add_mul_shift_rnd_clip(int(x), int(y), 1, 1, 0)[0] for x, y in zip(a, b)], dtype=np.int64)
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("f,args", [
    (fx.lag_q63, (1 << 63, 0, 1, 0, 31)), (fx.lag_q63, (0, 1 << 31, 1, 0, 31)),
    (fx.lag_q63, (0, 0, 1 << 31, 0, 31)), (fx.lag_q63, (0, 0, 1, -(1 << 31) - 1, 31)),
    (fx.pi_q63, (1 << 31, 7, 0, 34, 1, 10)), (fx.pi_q63, (0, 7, -(1 << 63) - 1, 34, 1, 10)),
    (fx.pi_q63, (0, 7, 0, 34, 1 << 31, 10)), (fx.pi_q63, (0, 0, 1 << 40, 1, 1, 10)),
    (fx.add_mul_shift_rnd_clip, (1 << 31, 0, 1, 1, 5)), (fx.add_mul_shift_rnd_clip, (0, 0, 1 << 31, 1, 5)),
    (fx.mul_shift_rnd_clip, (1 << 31, 0, 1, 5)), (fx.mul_shift_rnd_clip, (0, -(1 << 31) - 1, 1, 5))])
def test_fused_helpers_refuse_operands_wider_than_their_c_type(f, args):
    with pytest.raises(OverflowError):
        f(*args)
