"""The integer fade / envfade / crossfade paths at their edges: operand limits of the two bias helpers,
the crossfade sign split at one LSB, the saturating |v| at v = -2^31 and the crossfade lag's counters.

Expected values come from the documented equations (board_q's docstring, docs/compensators.md), not
from the model.  Written for the survivors of the mutation run (docs/fixed-point.md section 8).
"""
from __future__ import annotations

import dataclasses
import math
from fractions import Fraction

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


@pytest.mark.parametrize("comp", ["envfade", "crossfade"])
@pytest.mark.parametrize("counter", ["acc1", "e1"])
def test_fade_family_lag_counts_each_forced_saturation_once(comp, counter):
    """The envelope lag (envfade) and the cross lag (crossfade) live in lag1: each step whose accumulator
    (acc1: acc at the q63 rail, y = 0, |v| > 0 pushes it beyond) or difference (e1: y at -2^31, v >= 0 so
    v - y > 2^31 - 1) saturates is counted once.  The state is forced again before every step."""
    k = _coeffs(comp)
    st = board_init(k)
    for step in range(1, 3):
        if counter == "acc1":
            st.lag1.acc, st.lag1.y = fx.INT64_MAX, 0
        else:
            st.lag1.acc, st.lag1.y = 0, fx.INT32_MIN
        board_step(st, k, 1000, 0)                       # theta = 1000 counts: v > 0, |v| > 0
        counts = st.counters()
        assert counts[counter] == step, (step, counts)
        assert counts["acc1" if counter == "e1" else "e1"] == 0


@pytest.mark.parametrize("a, env, r, rs, vf, delta", [
    (2, 6, 3, 2, 1, 1000),            # r env / 2^rs = 4.5: w = 5 (half up), not 4
    (1, 7, 1, 1, 1, 999),             # 3.5 -> 4
    (3, 25, 1, 1, 2, 4096),           # 12.5 -> 13
    (5, 9, 1, 1, 6, 777),             # 4.5 -> 5 < vf: w = vf = 6
])
def test_crossfade_width_is_rnd_half_up_of_r_env(a, env, r, rs, vf, delta):
    """w = max(vf, rnd(r env >> rs)) (round half up), then for 15-bit w: u = floor((w - min(a, w)) 2^16 / w),
    b = rnd(delta u >> 16).  Computed here with exact fractions."""
    w = max(vf, math.floor(Fraction(r * env, 2 ** rs) + Fraction(1, 2)))
    u = math.floor(Fraction((w - min(a, w)) * 2 ** 16, w))
    b = math.floor(Fraction(delta * u, 2 ** 16) + Fraction(1, 2))
    assert crossfade_bias_q31(a, env, vf, r, rs, delta) == b


@pytest.mark.parametrize("sign", [1, -1])
def test_envfade_channel_saturation_is_counted_each_step(sign):
    """envfade with a slow envelope (T_f = 1000 s, its bound) and v one LSB inside a rail: the envelope is still far
    below v_f, so b is about delta and v +- b leaves q31; th1 (sign +) or th2 (sign -) saturates once per
    step.  v is put there through the integrator (forced x_acc, the coefficient block's SX lowered as in
    the test above), forced again before every step (the clamp pulls it back to x_max)."""
    k0 = compile_params(Params().replace(controller={"compensator": "envfade", "T_f": 1000.0}))[0]
    k = dataclasses.replace(k0, ki_shift=k0.frac + 20)
    st = board_init(k)
    x = Q31_MAX - 1 if sign > 0 else fx.INT32_MIN + 1
    for step in range(1, 4):
        st.x_acc = x << k.x_to_a
        board_step(st, k, 0, 0)
        assert st.v == x and st.lag1.y < k.vf_q
        th, other = ("th1", "th2") if sign > 0 else ("th2", "th1")
        assert st.counters()[th] == step and st.counters()[other] == 0
        assert getattr(st, th) == (Q31_MAX if sign > 0 else fx.INT32_MIN)


@pytest.mark.parametrize("sign", [1, -1])
def test_crossfade_channel_saturation_is_counted_each_step(sign):
    """The 15-bit ratio of crossfade_bias_q31 can round (w - |v|) / w up to 1: with delta_q = 2^31 - 1 (a forged
    block: compile_board keeps delta far smaller), w = 2^31 - 1 (r_f = 1, the envelope forced to the rail)
    and |v| = 2, b = delta, so th1 = p + b or th2 = n - b leaves q31; the saturating add clips it and counts
    each step once."""
    k0 = _coeffs("crossfade")
    k = dataclasses.replace(k0, delta_q=Q31_MAX, r_q=1 << k0.r_shift)
    st = board_init(k)
    for step in range(1, 4):
        st.x_acc = (2 * sign) << k.x_to_a                   # theta = 0: v = +-2
        st.lag1.acc = st.lag1.y = 0
        st.lag2.acc, st.lag2.y = Q31_MAX << k.ae_shift, Q31_MAX
        board_step(st, k, 0, 0)
        assert st.v == 2 * sign
        th, other = ("th1", "th2") if sign > 0 else ("th2", "th1")
        assert getattr(st, th) == (Q31_MAX if sign > 0 else fx.INT32_MIN)
        assert st.counters()[th] == step and st.counters()[other] == 0


def test_crossfade_peak_envelope_decays_to_exactly_zero_at_rest():
    """E <- max(|v|, E + a_E (0 - E)): at rest (v = 0) the q63 lag reaches its input 0 exactly and stays there
    (T_E = 10 ms: a_E = 0.095, about 1000 steps from E = 10^6 A)."""
    k = compile_params(Params().replace(controller={"compensator": "crossfade", "T_E": 0.01}))[0]
    st = board_init(k)
    st.lag2.acc, st.lag2.y = 10 ** 6 << k.ae_shift, 10 ** 6
    seen = []
    for _ in range(3000):
        board_step(st, k, 0, 0)
        seen.append(st.lag2.y)
    assert st.v == 0 and seen[-1] == 0 and seen[-1000:] == [0] * 1000
    assert all(a >= b for a, b in zip(seen, seen[1:]))               # monotone decay, never below 0


def test_crossfade_envelope_keeps_its_accumulator_when_v_equals_it():
    """E <- max(|v|, E + a_E (0 - E)) in a q63 accumulator acc = E 2^SE: the max takes |v| (and re-bases
    acc = |v| 2^SE) only when |v| is LARGER than the decayed E; when they are equal, acc keeps its fraction.
    Here the decayed acc is just above E - 1/2 LSB (it rounds up to E = |v|), so the next decay at rest
    rounds down to E - 1; a re-based accumulator would still round to E.  Expected values from the
    documented arithmetic (round half up), not from the model."""
    k = _coeffs("crossfade")
    st = board_init(k)
    a, s, ae = 1000, k.ae_shift, k.ae_q
    assert 2 <= ae * a < 1 << (s - 1)
    acc1 = (a << s) - (1 << (s - 1)) + 1                   # the accumulator after the first decay step
    st.lag2.acc, st.lag2.y = acc1 + ae * a, a              # so that acc + a_E (0 - E) = acc1 (y = rnd(acc) = a)
    st.x_acc = a << k.x_to_a                               # theta = 0: v = |v| = a
    board_step(st, k, 0, 0)
    e1 = (acc1 >> s) + ((acc1 >> (s - 1)) & 1)
    assert st.v == a and e1 == a and st.lag2.y == a and st.lag2.acc == acc1
    st.x_acc = 0                                           # at rest: v = 0
    board_step(st, k, 0, 0)
    acc2 = acc1 - ae * e1
    assert st.v == 0 and st.lag2.y == (acc2 >> s) + ((acc2 >> (s - 1)) & 1) == a - 1
