"""Range analysis and property tests at the range limits: the model never raises, never leaves the
analysed intervals, and only the saturations the analysis names ever happen."""
from __future__ import annotations

import math

from hypothesis import HealthCheck, assume, given, settings, strategies as st

from firmware_model.board_q import board_init, board_step, compile_board
from firmware_model.design import ControllerDesign
from firmware_model.fixedpoint import INT32_MAX, INT32_MIN
from hil.equiv.equivalence import compile_params
from hil.params import SPEED_WORD_MAX, Params
from hil.equiv.range_analysis import analyse, summary

I32 = st.one_of(st.sampled_from([INT32_MIN, INT32_MIN + 1, -1, 0, 1, INT32_MAX - 1, INT32_MAX]),
                st.integers(INT32_MIN, INT32_MAX))


def test_default_designs_fit_except_the_named_saturations():
    for comp in ("none", "bias", "cross"):
        k, _ = compile_params(Params().replace(controller={"compensator": comp}))
        s = summary(analyse(k))
        assert s["ok"]
        exceeding = {e["op"] for e in s["exceeding"]}
        # what can exceed: the raw load encoder (clipped), the unsigned wrap (by design), the integrator
        # (clamped), the unclipped speed words (clipped); nothing in v, the lags or th1/th2
        assert exceeding == {"phi_l (input) vs [0, 2^b-1]", "(uint32)c - (uint32)l + h", "clamp to +-x_max_q",
                             "u1 = rnd(gain_q*th1 >> SG)", "u2 = rnd(gain_q*th2 >> SG)"}, exceeding


def _bounds(rows):
    return {r.op: (r.lo, r.hi) for r in rows}


designs = st.builds(
    dict, Kv=st.floats(0.5, 20), Ti=st.floats(0.05, 100), T1=st.one_of(st.just(0.0), st.floats(0.002, 5)),
    T2=st.one_of(st.just(0.0), st.floats(0.002, 5)), delta_deg=st.floats(0, 1),
    compensator=st.sampled_from(["none", "bias", "cross"]), Ts=st.sampled_from([2.5e-4, 1e-3, 5e-3]))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(design=designs, bits=st.integers(8, 30), N=st.floats(10, 1000),
       seq=st.lists(st.tuples(I32, st.one_of(I32, st.integers(-5, 5)), st.integers(1, 400)), min_size=1, max_size=12))
def test_model_stays_inside_the_analysed_ranges(design, bits, N, seq):
    try:
        k, _ = compile_board(ControllerDesign(**design), N, 750 * 2 * math.pi / 60, bits)
    except ValueError:
        assume(False)
    rows = analyse(k)
    assert summary(rows)["ok"]
    b = _bounds(rows)
    s = board_init(k)
    for c, l, rep in seq:
        l = l if abs(l) > 5 else (l % (1 << bits))           # small values: inside the encoder range
        for _ in range(rep):
            w1, w2 = board_step(s, k, c, l)
            assert -SPEED_WORD_MAX <= w1 <= SPEED_WORD_MAX and -SPEED_WORD_MAX <= w2 <= SPEED_WORD_MAX
            assert b["theta = (... & mask) - h"][0] <= s.theta <= b["theta = (... & mask) - h"][1]
            assert b["v = theta<<F + x"][0] <= s.v <= b["v = theta<<F + x"][1]
            assert -k.x_max_q <= s.x_acc <= k.x_max_q
            if k.mode == 2:
                assert b["y1 (state, lemma)"][0] <= s.lag1.y <= 0 <= s.lag2.y <= b["y2 (state, lemma)"][1]
                assert b["acc1 (state)"][0] <= s.lag1.acc <= b["acc1 (state)"][1]
                assert b["acc2 (state)"][0] <= s.lag2.acc <= b["acc2 (state)"][1]
                assert b["th1 = p + y1"][0] <= s.th1 <= b["th1 = p + y1"][1]
    cnt = s.counters()
    for name in ("v", "e1", "e2", "acc1", "acc2", "th1", "th2", "phi_c"):
        assert cnt[name] == 0, (name, cnt)


@settings(max_examples=200, deadline=None)
@given(c=st.integers(-2 ** 40, 2 ** 40), l=st.integers(-2 ** 40, 2 ** 40))
def test_never_raises_for_any_integer_input_and_counts_the_excess(c, l):
    k, _ = compile_params(Params())
    s = board_init(k)
    board_step(s, k, c, l)
    cnt = s.counters()
    assert cnt["phi_c"] == (not INT32_MIN <= c <= INT32_MAX)
    assert cnt["phi_l"] == (not 0 <= l <= k.enc_max)
