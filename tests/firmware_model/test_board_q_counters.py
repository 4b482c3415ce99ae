"""The integer board's saturation counters and reset, counted exactly.

The counters go out in the BOARD_STATUS pages and the equivalence report, so they must count
every saturated sample once: no more, no less.  Expected counts come from the documented
arithmetic (the input ranges, the integrator clamp x_max, the word limit), not from the model.
Written for the survivors of the mutation run of docs/fixed-point.md.
"""
from __future__ import annotations

import pytest

from firmware_model import fixedpoint as fx
from firmware_model.board_q import (COUNTERS, BoardStateQ, LagStateQ, board_init, board_reset, board_step,
                                    lag_step_q31)
from hil.equiv.boards import compile_params
from hil.params import Params


@pytest.fixture(scope="module", params=["none", "bias", "cross"])
def coeffs(request):
    return compile_params(Params().replace(controller={"compensator": request.param}))[0]


def _counts(st: BoardStateQ) -> dict:
    return {k: v for k, v in st.counters().items() if v}


def _run(coeffs, inputs):
    st = board_init(coeffs)
    words = [board_step(st, coeffs, c, l) for c, l in inputs]
    return st, words


def test_guidance_saturates_exactly_beyond_q31_and_counts_each_sample(coeffs):
    l = 12345
    for c in (fx.INT32_MAX, fx.INT32_MIN):
        st, _ = _run(coeffs, [(c, l)])
        assert st.sat_phi_c == 0
    for wide, edge in ((fx.INT32_MAX + 1, fx.INT32_MAX), (fx.INT32_MIN - 1, fx.INT32_MIN), (1 << 40, fx.INT32_MAX)):
        st, words = _run(coeffs, [(wide, l)] * 3)
        assert st.sat_phi_c == 3, wide
        assert words == _run(coeffs, [(edge, l)] * 3)[1]              # the saturated value, nothing else


def test_load_encoder_is_clipped_exactly_outside_its_range_and_counted(coeffs):
    c = 777
    for l in (0, coeffs.enc_max):
        assert _run(coeffs, [(c, l)])[0].sat_phi_l == 0
    for wide, edge in ((-1, 0), (coeffs.enc_max + 1, coeffs.enc_max), (-(1 << 40), 0)):
        st, words = _run(coeffs, [(c, wide)] * 3)
        assert st.sat_phi_l == 3, wide
        assert words == _run(coeffs, [(c, edge)] * 3)[1]


@pytest.mark.parametrize("sign", [1, -1])
def test_integrator_clamp_counts_every_clamped_step(coeffs, sign):
    """Constant theta: x_acc grows by ki_q theta per step and is clamped at +-x_max_q; the step j
    (1-based) is clamped iff j ki_q |theta| > x_max_q."""
    theta = sign * ((1 << (coeffs.bits - 1)) - 1)
    free = coeffs.x_max_q // (coeffs.ki_q * abs(theta))               # steps before the clamp bites
    assert 5 < free < 1000
    K = free + 25
    st, _ = _run(coeffs, [(theta, 0)] * K)                              # theta = c - l (mod 2^b) = c
    assert st.theta == theta
    assert st.x_acc == sign * coeffs.x_max_q
    assert st.sat_x == K - free


def test_word_clip_counts_every_clipped_sample(coeffs):
    H = 1 << (coeffs.bits - 1)
    st, words = _run(coeffs, [(H - 1, 0)] * 7)                          # half a turn: channel 1 clips at once
    assert all(abs(w1) == coeffs.word_max for w1, _ in words)
    assert st.sat_w1 == 7
    assert st.sat_w2 == sum(abs(w2) == coeffs.word_max for _, w2 in words)   # (cross: w2 follows its lag)
    if coeffs.mode != 2:
        assert st.sat_w2 == 7
    st, words = _run(coeffs, [(1, 0)] * 7)                              # a one-count error clips nothing
    assert (st.sat_w1, st.sat_w2) == (0, 0) and all(abs(w) < coeffs.word_max for ws in words for w in ws)


def test_reset_returns_every_state_signal_and_counter_to_init(coeffs):
    H = 1 << (coeffs.bits - 1)
    st, _ = _run(coeffs, [(H - 1, -5), (1 << 40, 3), (-(H - 1), coeffs.enc_max + 9)] * 30)
    assert st.n_steps == 90 and sum(st.counters().values()) > 0 and st.x_acc != 0
    board_reset(st)
    fresh = board_init(coeffs)
    for name in BoardStateQ.__slots__:
        a, b = getattr(st, name), getattr(fresh, name)
        if isinstance(b, LagStateQ):
            assert [getattr(a, f) for f in LagStateQ.__slots__] == [0] * len(LagStateQ.__slots__), name
        else:
            assert type(a) is int and a == b == 0, name
    assert st.counters() == {n: 0 for n in COUNTERS}


def test_lag_counts_a_saturated_difference_and_a_saturated_accumulator():
    s = LagStateQ()
    for _ in range(2):
        s.y, s.acc = fx.INT32_MIN, fx.INT32_MIN << 4                   # x - y = 2^32 - 1: beyond q31
        lag_step_q31(s, 1 << 20, 4, fx.INT32_MAX)
    assert (s.sat_e, s.sat_acc) == (2, 0)
    s = LagStateQ()
    s.y, s.acc = 0, fx.INT64_MAX - 5                                    # acc + a e beyond q63
    lag_step_q31(s, fx.INT32_MAX, 62, fx.INT32_MAX)
    assert s.acc == fx.INT64_MAX
    lag_step_q31(s, fx.INT32_MAX, 62, fx.INT32_MAX)
    assert (s.sat_e, s.sat_acc) == (0, 2)


def test_cross_lag_counters_count_in_the_step():
    """A lag state beyond what the inputs can reach (corrupted memory) is counted, never raises."""
    k = compile_params(Params().replace(controller={"compensator": "cross"}))[0]
    st = board_init(k)
    H = 1 << (k.bits - 1)
    st.lag1.y, st.lag1.acc = fx.INT32_MAX, fx.INT64_MAX                 # lag 1 follows n <= 0: y1 > 0 is foreign
    st.lag2.y, st.lag2.acc = fx.INT32_MIN, fx.INT64_MIN
    for _ in range(2):
        board_step(st, k, -(H - 1), 0)                                  # n very negative: n - y1 < -2^31
    c = st.counters()
    assert c["e1"] == 2 and c["acc1"] == 0
    for _ in range(3):
        board_step(st, k, H - 1, 0)                                     # p very positive: p - y2 > 2^31 - 1
    c = st.counters()
    assert c["e2"] >= 1


def test_compile_report_lookup_and_lines():
    _, rep = compile_params(Params())
    assert rep["ki"].name == "ki"
    with pytest.raises(KeyError, match="no_such_coefficient"):
        rep["no_such_coefficient"]
    lines = rep.lines()
    assert len(lines) == len(rep.formats) + len(rep.entries)
    assert lines[0].startswith("format ") and lines[-1] == rep.entries[-1].line()
