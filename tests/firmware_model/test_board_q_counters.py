"""The integer board's saturation counters and reset, counted exactly.

The counters go out in the BOARD_STATUS pages and the equivalence report, so they must count
every saturated sample once: no more, no less.  Expected counts come from the documented
arithmetic (the input ranges, the integrator clamp x_max, the word limit), not from the model.
Written for the survivors of the mutation run of docs/fixed-point.md.
"""
from __future__ import annotations

import dataclasses

import pytest

from firmware_model import fixedpoint as fx
from firmware_model.board_q import (COUNTERS, BoardStateQ, LagStateQ, board_init, board_reset, board_step,
                                    compile_board, lag_step_q31)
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


def _cross():
    return compile_params(Params().replace(controller={"compensator": "cross"}))[0]


@pytest.mark.parametrize("lag, field, y, acc, sign, counter", [
    ("lag1", "e", fx.INT32_MAX, 0, -1, "e1"),                # lag 1 follows n <= 0: n - y1 < -2^31
    ("lag1", "acc", 0, fx.INT64_MIN + 1, -1, "acc1"),        # acc1 + a1 n below q63
    ("lag2", "e", fx.INT32_MIN, 0, 1, "e2"),                 # lag 2 follows p >= 0: p - y2 > 2^31 - 1
    ("lag2", "acc", 0, fx.INT64_MAX - 1, 1, "acc2"),         # acc2 + a2 p above q63
])
def test_cross_lag_counters_count_each_saturated_step(lag, field, y, acc, sign, counter):
    """A lag state the inputs cannot reach (corrupted memory) is counted once per step, never raises."""
    k = _cross()
    st = board_init(k)
    H = 1 << (k.bits - 1)
    for _ in range(3):
        s = getattr(st, lag)
        s.y, s.acc = y, acc
        board_step(st, k, sign * (H - 1), 0)
    assert _counts(st).get(counter) == 3, _counts(st)


def test_pi_output_saturation_is_counted_each_step():
    """v = theta 2^F + rnd(x) beyond q31.  Compiled designs cannot get there (F is chosen so that half a
    turn + x_max fits); a coefficient block with a smaller integrator shift can: it is counted, never raises."""
    k0 = _cross()
    k = dataclasses.replace(k0, ki_shift=k0.frac + 1)
    assert k.x_to_a == 1                                                # integrator shift
    st = board_init(k)
    for _ in range(3):
        st.x_acc = fx.INT32_MAX << k.x_to_a                   # rnd(x_acc >> x_to_a) = 2^31 - 1
        board_step(st, k, 1000, 0)
        assert st.v == fx.INT32_MAX
    assert st.sat_v == 3


@pytest.mark.parametrize("comp", ["bias", "cross"])
@pytest.mark.parametrize("sign", [1, -1])
def test_channel_saturation_is_counted_each_step(comp, sign):
    """th1 / th2 beyond q31: bias with v at the rail (integrator shift 1, x at the rail), cross with a
    lag state at the rail (both unreachable from compiled coefficients and valid inputs)."""
    k0 = compile_params(Params().replace(controller={"compensator": comp}))[0]
    k = dataclasses.replace(k0, ki_shift=k0.frac + 1) if comp == "bias" else k0
    st = board_init(k)
    H = 1 << (k.bits - 1)
    rail = fx.INT32_MAX if sign > 0 else fx.INT32_MIN
    for _ in range(3):
        if comp == "bias":
            st.x_acc = rail << k.x_to_a
        else:
            lag = st.lag1 if sign > 0 else st.lag2               # th1 = p + y1, th2 = n + y2
            lag.y, lag.acc = rail, rail << (k.a1_shift if sign > 0 else k.a2_shift)
        words = board_step(st, k, sign * (H - 1), 0)
        assert (st.w1, st.w2) == words
    th = "th1" if sign > 0 else "th2"                          # v + delta / p + y1 up, v - delta / n + y2 down
    assert _counts(st).get(th) == 3, (th, _counts(st))


@pytest.mark.parametrize("x_lsb", [1, -1])
def test_one_lsb_of_v_goes_to_its_own_channel(x_lsb):
    """cross: p = max(v, 0), n = min(v, 0); v = +-1 LSB of A (theta = 0, x = +-1) is not lost."""
    k = _cross()
    st = board_init(k)
    st.x_acc = x_lsb << k.x_to_a
    board_step(st, k, 0, 0)
    assert st.theta == 0 and st.v == x_lsb
    if x_lsb > 0:
        assert st.th1 == 1 + st.lag1.y and st.lag1.y == 0      # p = 1, n = 0
    else:
        assert st.th2 == -1 + st.lag2.y and st.lag2.y == 0     # n = -1, p = 0


@pytest.mark.parametrize("name, value", [("gear_ratio", True), ("gear_ratio", float("nan")),
                                         ("omega_rated", float("inf"))])
def test_compile_refuses_non_numbers_with_one_exact_line(name, value):
    p = Params()
    args = {"gear_ratio": p.plant.gear_ratio, "omega_rated": p.plant.omega_rated, name: value}
    label = {"gear_ratio": "gear_ratio", "omega_rated": r"omega_rated \[rad/s\]"}[name]
    with pytest.raises(ValueError, match=rf"^compile_board: {label} = {value!r} must be a finite number$"):
        compile_board(p.controller, args["gear_ratio"], args["omega_rated"], p.interface.load_encoder_bits)


def test_compile_report_lookup_and_lines():
    _, rep = compile_params(Params())
    assert rep["ki"].name == "ki"
    with pytest.raises(KeyError, match="no_such_coefficient"):
        rep["no_such_coefficient"]
    lines = rep.lines()
    assert len(lines) == len(rep.formats) + len(rep.entries)
    assert lines[0].startswith("format ") and lines[-1] == rep.entries[-1].line()
