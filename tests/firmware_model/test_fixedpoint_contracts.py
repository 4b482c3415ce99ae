"""The operand contract of every fixed-point helper, at its exact edges.

Each helper documents its operand widths ("operands q31 (raises otherwise)").  For every
operand separately: both width limits are accepted, one beyond either limit raises
OverflowError whose one-line message starts with the helper's name.  Written for the survivors
of the mutation run of docs/fixed-point.md (off-by-one limits, ``and`` -> ``or`` in the range
checks, mangled messages); the values themselves are checked against CMSIS-DSP elsewhere
(tests/firmware_model/test_fixedpoint.py).
"""
from __future__ import annotations

import pytest

from firmware_model import fixedpoint as fx

Q15 = (fx.INT16_MIN, fx.INT16_MAX)
Q31 = (fx.INT32_MIN, fx.INT32_MAX)
Q63 = (fx.INT64_MIN, fx.INT64_MAX)

#: helper, the message's first word, args with a valid value each, the width of each checked operand
CASES = [
    (fx.add_q31, "add_q31", (5, -7), {0: Q31, 1: Q31}),
    (fx.sub_q31, "sub_q31", (5, -7), {0: Q31, 1: Q31}),
    (fx.offset_q31, "add_q31", (5, -7), {0: Q31, 1: Q31}),
    (fx.mult_q31, "mult_q31", (5, -7), {0: Q31, 1: Q31}),
    (fx.mult_rnd_q31, "mult_rnd_q31", (5, -7), {0: Q31, 1: Q31}),
    (fx.shift_q31, "shift_q31", (5, 1), {0: Q31}),
    (fx.clip_q31, "clip_q31", (5, -9, 9), {0: Q31}),
    (fx.negate_q31, "negate_q31", (5,), {0: Q31}),
    (fx.abs_q31, "abs_q31", (5,), {0: Q31}),
    (fx.scale_q31, "scale_q31", (5, 7, 0), {0: Q31, 1: Q31}),
    (fx.add_q15, "add_q15", (5, -7), {0: Q15, 1: Q15}),
    (fx.sub_q15, "sub_q15", (5, -7), {0: Q15, 1: Q15}),
    (fx.mult_q15, "mult_q15", (5, -7), {0: Q15, 1: Q15}),
    (fx.shift_q15, "shift_q15", (5, 1), {0: Q15}),
    (fx.clip_q15, "clip_q15", (5, -9, 9), {0: Q15}),
    (fx.negate_q15, "negate_q15", (5,), {0: Q15}),
    (fx.mul_q31_q63, "mul_q31_q63", (5, -7), {0: Q31, 1: Q31}),
    (fx.add_sat_q63, "add_sat_q63", (5, -7), {0: Q63, 1: Q63}),
    (fx.mac_q63, "mac_q63", (5, -7, 3), {0: Q63, 1: Q31, 2: Q31}),
    (fx.mul_shift_rnd_q63, "mul_shift_rnd_q63", (5, -7, 3), {0: Q31, 1: Q31}),
    (fx.asr_q63, "asr_q63", (5, 3), {0: Q63}),
    (fx.rshift_rnd_q63, "rshift_rnd_q63", (5, 3), {0: Q63}),
    (fx.wrap_diff_counts, "wrap_diff_counts", (5, -7, 24), {0: Q31, 1: Q31}),
    (fx.lag_q63, "lag_q63", (5, -7, 3, 9, 4), {0: Q63, 1: Q31, 2: Q31, 3: Q31}),
    (fx.mul_shift_rnd_clip, "mul_shift_rnd_clip", (5, -7, 3, 100), {0: Q31, 1: Q31}),
    (fx.pi_q63, "pi_q63", (5, 0, 7, 40, 3, 1000), {0: Q31, 2: Q63, 4: Q31}),
    (fx.add_mul_shift_rnd_clip, "add_mul_shift_rnd_clip", (5, -7, 3, 4, 100), {0: Q31, 1: Q31, 2: Q31}),
]

EDGES = [(f.__name__, msg, args, pos, width) for f, msg, args, widths in CASES for pos, width in widths.items()]


def _with(args: tuple, pos: int, value: int) -> tuple:
    return args[:pos] + (value,) + args[pos + 1:]


@pytest.mark.parametrize("name, msg, args, pos, width", EDGES,
                         ids=[f"{e[0]}-arg{e[3]}" for e in EDGES])
def test_operand_limits_are_exact_and_checked_one_by_one(name, msg, args, pos, width):
    f = getattr(fx, name)
    lo, hi = width
    f(*args)
    for v in (lo, hi):                                   # both limits are inside
        f(*_with(args, pos, v))
    for v in (lo - 1, hi + 1):                           # one beyond either limit raises, alone
        with pytest.raises(OverflowError, match=rf"^{msg} operand"):
            f(*_with(args, pos, v))


def test_pi_q63_refuses_an_accumulator_whose_rounded_shift_is_not_q31():
    for edge in Q31:                                          # rnd(acc >> 8) = -2^31 and 2^31 - 1: fit
        fx.pi_q63(0, 0, edge << 8, 8, 1, 1 << 62)
    for beyond in (Q31[0] - 1, Q31[1] + 1):
        with pytest.raises(OverflowError, match=r"^pi_q63: rnd\(acc >> n\)"):
            fx.pi_q63(0, 0, beyond << 8, 8, 1, 1 << 62)


def test_pi_q63_saturates_theta_times_2f_at_exactly_2_31():
    """theta 2^f = 2^31 (theta = 2^24, f = 7) is one beyond q31: it saturates to 2^31 - 1 before x is added."""
    v, acc, sv, sx = fx.pi_q63(1 << 24, 7, -(1 << 8), 8, 0, 1 << 40)      # x = rnd(-256 >> 8) = -1
    assert (v, sv) == (fx.INT32_MAX - 1, 0)
    v, acc, sv, sx = fx.pi_q63(-(1 << 24), 7, 1 << 8, 8, 0, 1 << 40)      # -2^31 fits: no saturation
    assert (v, sv) == (fx.INT32_MIN + 1, 0)


def test_saturating_helpers_never_raise_and_hit_both_rails():
    big = 1 << 200
    assert (fx.ssat32(big), fx.ssat32(-big)) == Q31[::-1]
    assert (fx.ssat64(big), fx.ssat64(-big)) == Q63[::-1]
    assert (fx.ssat(big, 16), fx.ssat(-big, 16)) == Q15[::-1]
    assert (fx.ssat32(fx.INT32_MAX), fx.ssat32(fx.INT32_MIN)) == Q31[::-1]
    assert (fx.ssat64(fx.INT64_MAX), fx.ssat64(fx.INT64_MIN)) == Q63[::-1]
    assert (fx.clip_sym(big, 7), fx.clip_sym(-big, 7), fx.clip_sym(7, 7), fx.clip_sym(-7, 7)) == (7, -7, 7, -7)
    assert (fx.clip_int(big, -3, 9), fx.clip_int(-big, -3, 9), fx.clip_int(9, -3, 9)) == (9, -3, 9)
