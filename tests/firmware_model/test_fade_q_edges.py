"""The integer fade / envfade / crossfade paths at their edges: operand limits of the two bias helpers,
the crossfade sign split at one LSB, the saturating |v| at v = -2^31 and the crossfade lag's counters.

Expected values come from the documented equations (board_q's docstring, docs/compensators.md), not
from the model.  Written for the survivors of the mutation run (docs/fixed-point.md section 8).
"""
from __future__ import annotations

import dataclasses

import pytest

from firmware_model import fixedpoint as fx
from firmware_model.board_q import board_init, board_step, crossfade_bias_q31, fade_bias_q31
from hil.equiv.boards import compile_params
from hil.params import Params

Q31_MAX = fx.INT32_MAX


def _coeffs(comp: str):
    return compile_params(Params().replace(controller={"compensator": comp}))[0]


def _with(args: tuple, pos: int, value: int) -> tuple:
    return args[:pos] + (value,) + args[pos + 1:]


#: (a, vf, kf, n): a = |v|, vf, kf non-negative q31
FADE_ARGS = (0, 1000, 77, 8)
FADE_LIMITS = {0: (0, Q31_MAX), 1: (0, Q31_MAX), 2: (0, Q31_MAX)}


@pytest.mark.parametrize("pos", sorted(FADE_LIMITS))
def test_fade_bias_operand_limits_are_exact(pos):
    lo, hi = FADE_LIMITS[pos]
    for v in (lo, hi):
        fade_bias_q31(*_with(FADE_ARGS, pos, v))
    for v in (lo - 1, hi + 1):
        with pytest.raises(OverflowError, match=r"^fade_bias_q31 operands"):
            fade_bias_q31(*_with(FADE_ARGS, pos, v))


#: (a, env, vf, r, rs, delta): r <= 2^rs (r_f <= 1), vf >= 1
CF_ARGS = (0, 0, 1, 0, 4, 0)
CF_LIMITS = {0: (0, Q31_MAX), 1: (0, Q31_MAX), 2: (1, Q31_MAX), 3: (0, 1 << 4), 5: (0, Q31_MAX)}


@pytest.mark.parametrize("pos", sorted(CF_LIMITS))
def test_crossfade_bias_operand_limits_are_exact(pos):
    lo, hi = CF_LIMITS[pos]
    for v in (lo, hi):
        crossfade_bias_q31(*_with(CF_ARGS, pos, v))
    for v in (lo - 1, hi + 1):
        with pytest.raises(OverflowError, match=r"^crossfade_bias_q31 operands"):
            crossfade_bias_q31(*_with(CF_ARGS, pos, v))


def test_bias_helpers_at_their_largest_operands():
    """Nothing saturates: 0 <= b <= delta (crossfade), b = rnd(kf vf >> n) at a = 0 (fade)."""
    assert fade_bias_q31(0, Q31_MAX, Q31_MAX, 62) == ((Q31_MAX * Q31_MAX) >> 62) + (((Q31_MAX * Q31_MAX) >> 61) & 1)
    assert crossfade_bias_q31(0, Q31_MAX, Q31_MAX, 16, 4, Q31_MAX) == Q31_MAX       # a = 0: the full delta
    assert crossfade_bias_q31(Q31_MAX, Q31_MAX, Q31_MAX, 16, 4, Q31_MAX) == 0      # |v| at the width: none


@pytest.mark.parametrize("x", [1, -1, 2, -2, 0, 12345, -12345])
def test_crossfade_channels_sum_to_v_plus_the_lag(x):
    """crossfade: th1 + th2 = p + n + min(y1, 0) + max(y1, 0) = v + y1 for every v, also v = +-1 LSB of A
    (p = max(v, 0), n = min(v, 0): no LSB of v may be dropped by the split)."""
    k = _coeffs("crossfade")
    st = board_init(k)
    st.x_acc = x << k.x_to_a                         # theta = 0: v = x exactly
    board_step(st, k, 0, 0)
    assert st.theta == 0 and st.v == x
    assert st.th1 + st.th2 == x + st.lag1.y


@pytest.mark.parametrize("comp", ["fade", "envfade", "crossfade"])
def test_most_negative_v_has_magnitude_2_31_minus_1(comp):
    """v = -2^31 (x at the q31 rail, theta = 0): |v| saturates to 2^31 - 1 (abs_q31), the step does not raise.

    No input reaches x = -2^31 with the compiled SX (the clamp x_max is far inside q31), so the coefficient
    block is given a smaller integrator shift (x_to_a = 20) under which the q63 accumulator holds x = -2^31.
    """
    k = dataclasses.replace(_coeffs(comp), ki_shift=_coeffs(comp).frac + 20)
    st = board_init(k)
    st.x_acc = fx.INT32_MIN << k.x_to_a
    board_step(st, k, 0, 0)
    assert st.v == fx.INT32_MIN
    assert st.th2 == fx.INT32_MIN and st.w2 == -k.word_max    # v - b, n + max(y1, 0) - b: at the rail
    if comp == "envfade":                                      # the envelope lag's input is |v| = 2^31 - 1
        assert st.lag1.y > 0


@pytest.mark.parametrize("sign", [1, -1])
def test_crossfade_lag_counts_each_saturated_difference(sign):
    """lag1 at the q31 rail, v of the other sign: e = v - y1 is beyond q31 on every step and counted once each."""
    k = _coeffs("crossfade")
    st = board_init(k)
    rail = Q31_MAX if sign > 0 else fx.INT32_MIN
    st.lag1.y, st.lag1.acc = rail, rail << k.a1_shift
    h = 1 << (k.bits - 1)
    for _ in range(3):
        board_step(st, k, -sign * (h - 1), 0)            # v of the opposite sign, |v| about half a turn
    assert st.counters()["e1"] == 3 and st.counters()["acc1"] == 0
