"""compile_board's formats, coefficient search and report, checked against the documented rules.

docs/fixed-point.md section 1: A = counts * 2^F with the largest F <= 16 for which half a turn + x_max
(+ delta for the biased modes) + 1 count fits q31; every coefficient is q = round(value * 2^s) with the
LARGEST shift s for which q fits q31 and the accumulator sum stays below 2^62; q < 2^10 is refused.
The expected values are computed here from the design (SI units), not read from the code.  Written for
the survivors of the mutation run (docs/fixed-point.md section 8).
"""
from __future__ import annotations

import dataclasses
import math
from fractions import Fraction

import pytest

from firmware_model.board_q import compile_board
from firmware_model.design import ControllerDesign
from hil.params import Params

P = Params()
INT32_MAX = 2 ** 31 - 1
Q15_ONE = 2 ** 15
BIASED = ("bias", "fade", "envfade", "crossfade")

#: (compensator, design changes, encoder bits, speed_word_fullscale, speed_word_max)
CASES = [("cross", {}, 24, 32768, 32767),
         ("bias", {"delta_deg": 0.5}, 14, 32768, 32767),
         ("fade", {"T1": 0.0}, 30, 16384, 30000),
         ("envfade", {"T_f": 0.0, "Ti": 0.5}, 8, 32768, 32767),
         ("crossfade", {"r_f": 0.0, "T2": 0.05}, 20, 1000, 999),
         ("none", {"Kv": 20.0, "delta_deg": 0.0}, 16, 32768, 32767),
         # x_max = 2^21 - 32 counts: the integrator's head room x_max 2^SX + ki_q half < 2^62 binds at SX = 41
         ("cross", {"Kv": 0.25}, 24, 32768, 32767),
         # delta_q = 2^31 - 1, vf_q = 1004: at the largest q31 shift rnd(k_f vf_q >> SF) would be 2^31 (SF = 9)
         ("cross", {"delta_deg": 360.0 * (1 - 2 ** -31), "v_f_deg": math.degrees(1004 / 2 ** 31 * 2 * math.pi)},
          24, 32768, 32767)]


def _compile(comp, changes, bits, fullscale, word_max):
    d = dataclasses.replace(P.controller, compensator=comp, **changes)
    k, rep = compile_board(d, P.plant.gear_ratio, P.plant.omega_rated, bits, speed_word_fullscale=fullscale,
                           speed_word_max=word_max)
    return d, k, rep


@pytest.fixture(params=CASES, ids=[f"{c[0]}-{c[2]}bit-{i}" for i, c in enumerate(CASES)])
def case(request):
    comp, changes, bits, fullscale, word_max = request.param
    d, k, rep = _compile(comp, changes, bits, fullscale, word_max)
    cpr = 2 ** bits / (2 * math.pi)                                   # counts per rad
    omega_max = word_max * P.plant.omega_rated / fullscale           # rad/s at the motor
    x_max = omega_max / (P.plant.gear_ratio * d.Kv) * cpr            # counts
    delta = math.radians(d.delta_deg) * cpr                          # counts
    a_max = 2 ** (bits - 1) + x_max + (delta if comp in BIASED else 0.0) + 1.0
    return dict(d=d, k=k, rep=rep, bits=bits, fullscale=fullscale, word_max=word_max, cpr=cpr,
                omega_max=omega_max, x_max=x_max, delta=delta, a_max=a_max)


def test_angle_format_is_the_largest_fraction_that_holds_the_largest_signal(case):
    k, a_max = case["k"], case["a_max"]
    assert a_max * 2 ** k.frac <= INT32_MAX
    assert k.frac == 16 or a_max * 2 ** (k.frac + 1) > INT32_MAX
    assert abs(case["rep"].lsb["a_max_q"] - math.ceil(a_max * 2 ** k.frac)) <= 1   # the 1-count margin is in


def test_lsb_sizes_are_the_physical_units(case):
    k, lsb = case["k"], case["rep"].lsb
    assert set(lsb) == {"count_rad", "A_rad", "word_rad_s", "omega_max_rad_s", "a_max_q"}
    assert lsb["count_rad"] == pytest.approx(2 * math.pi / 2 ** case["bits"], rel=1e-12)
    assert lsb["A_rad"] == pytest.approx(2 * math.pi / 2 ** (case["bits"] + k.frac), rel=1e-12)
    assert lsb["word_rad_s"] == pytest.approx(P.plant.omega_rated / case["fullscale"], rel=1e-12)
    assert lsb["omega_max_rad_s"] == pytest.approx(case["omega_max"], rel=1e-12)


def test_formats_name_every_format_and_its_numbers(case):
    k, rep, b = case["k"], case["rep"], case["bits"]
    assert rep.formats == {
        "theta": f"q31 counts, [-2^{b - 1}, 2^{b - 1})",
        "A": f"q31 counts * 2^{k.frac} (v, x, p, n, y1, y2, th1, th2), |.| <= {rep.lsb['a_max_q']}",
        "x_acc": f"q63 counts * 2^{k.ki_shift}, |.| <= {k.x_max_q}",
        "lag acc": f"q63 A * 2^{k.a1_shift} / A * 2^{k.a2_shift}",
        "words": f"int16, +-{case['word_max']}, {case['fullscale']} LSB = omega_rated",
    }


def _lag(T, Ts):
    return 1.0 if T == 0 else 1.0 - math.exp(-Ts / T)


def _T(q, s, Ts):
    a = q / 2 ** s
    return 0.0 if a >= 1 else -Ts / math.log1p(-a)


def _rnd_half_up(x: Fraction) -> int:
    return math.floor(x + Fraction(1, 2))


def test_report_entries_name_unit_requested_realised_and_format(case):
    d, k, rep, cpr = case["d"], case["k"], case["rep"], case["cpr"]
    Ts, F = d.Ts, k.frac
    b0 = _rnd_half_up(Fraction(k.kf_q * k.vf_q, 2 ** k.kf_shift))
    expect = [
        ("ki", "-", Ts / d.Ti, k.ki_q / 2 ** k.ki_shift, f"q31 {k.ki_q} / 2^{k.ki_shift}"),
        ("Ti", "s", d.Ti, Ts * 2 ** k.ki_shift / k.ki_q, "Ts / ki"),
        ("x_max", "counts", case["x_max"], k.x_max_q / 2 ** k.ki_shift, f"q63 {k.x_max_q} / 2^{k.ki_shift}"),
        ("delta", "counts", case["delta"], k.delta_q / 2 ** F, f"q31 {k.delta_q} / 2^{F}"),
        ("a1", "-", _lag(d.T1, Ts), k.a1_q / 2 ** k.a1_shift, f"q31 {k.a1_q} / 2^{k.a1_shift}"),
        ("T1", "s", d.T1, _T(k.a1_q, k.a1_shift, Ts), "-Ts / ln(1 - a1)"),
        ("a2", "-", _lag(d.T2, Ts), k.a2_q / 2 ** k.a2_shift, f"q31 {k.a2_q} / 2^{k.a2_shift}"),
        ("T2", "s", d.T2, _T(k.a2_q, k.a2_shift, Ts), "-Ts / ln(1 - a2)"),
        ("gain", "words/A", P.plant.gear_ratio * d.Kv / (cpr * 2 ** F) / (P.plant.omega_rated / case["fullscale"]),
         k.gain_q / 2 ** k.gain_shift, f"q31 {k.gain_q} / 2^{k.gain_shift}"),
        ("v_f", "counts", math.radians(d.v_f_deg) * cpr, k.vf_q / 2 ** F, f"q31 {k.vf_q} / 2^{F}"),
        ("k_f", "-", d.delta_deg / d.v_f_deg, k.kf_q / 2 ** k.kf_shift, f"q31 {k.kf_q} / 2^{k.kf_shift}"),
        ("delta_f", "counts", case["delta"], b0 / 2 ** F, "rnd(k_f v_f) at v = 0"),
        ("a_f", "-", _lag(d.T_f, Ts), k.af_q / 2 ** k.af_shift, f"q31 {k.af_q} / 2^{k.af_shift}"),
        ("T_f", "s", d.T_f, _T(k.af_q, k.af_shift, Ts), "-Ts / ln(1 - a_f)"),
        ("r_f", "-", d.r_f, k.r_q / 2 ** k.r_shift, f"q31 {k.r_q} / 2^{k.r_shift}"),
        ("a_E", "-", _lag(d.T_E, Ts), k.ae_q / 2 ** k.ae_shift, f"q31 {k.ae_q} / 2^{k.ae_shift}"),
        ("T_E", "s", d.T_E, _T(k.ae_q, k.ae_shift, Ts), "-Ts / ln(1 - a_E)"),
    ]
    assert [e.name for e in rep.entries] == [x[0] for x in expect]
    for e, (name, unit, requested, realised, fmt) in zip(rep.entries, expect):
        assert (e.unit, e.fmt) == (unit, fmt), name
        assert e.requested == pytest.approx(requested, rel=1e-12, abs=1e-300), name
        assert e.realised == pytest.approx(realised, rel=1e-12, abs=1e-300), name
    # the realised bias at rest is delta_q within the quantisation of k_f times vf_q, + 1/2 for the rounding
    # (kf quantised against the realised vf_q and delta_q; one LSB unless SF is held down), and it fits q31
    assert abs(b0 - k.delta_q) <= k.vf_q / 2 ** (k.kf_shift + 1) + 0.5 and b0 <= INT32_MAX


def _largest_shift(value, q, s, max_shift, headroom_ok):
    """q = round(value 2^s), q31, >= 2^10 significant, and s + 1 would break q31 or the head-room rule."""
    assert q == round(value * 2 ** s) and 2 ** 10 <= q <= INT32_MAX and 1 <= s <= max_shift
    assert headroom_ok(s, q)
    q1 = round(value * 2 ** (s + 1))
    assert s == max_shift or q1 > INT32_MAX or not headroom_ok(s + 1, q1), (value, q, s)


def test_every_shift_is_the_largest_that_fits(case):
    d, k, rep = case["d"], case["k"], case["rep"]
    a_max_q, half = rep.lsb["a_max_q"], 2 ** (case["bits"] - 1)

    def lag_room(s, q):                              # lag accumulator in A * 2^s: |acc| + q |e| < 2^62
        return a_max_q * 2 ** s + q * a_max_q < 2 ** 62

    def pi_room(s, q):                               # integrator in counts * 2^s, s > F: x_max + q * half < 2^62
        return s > k.frac and case["x_max"] * 2 ** s + q * half < 2 ** 62

    def fade_room(s, q):                             # the bias at rest rnd(kf vf >> s) fits q31
        return q * k.vf_q / 2 ** s < INT32_MAX

    _largest_shift(d.Ts / d.Ti, k.ki_q, k.ki_shift, 62, pi_room)
    if d.Kv == 0.25:                                 # the head-room case: q31 alone would allow SX = 42
        assert k.ki_shift == 40 and round(d.Ts / d.Ti * 2 ** 41) <= INT32_MAX
    if k.vf_q == 1004:                               # the b0 < 2^31 - 1 case: q31 alone would allow SF = 9
        assert k.delta_q == INT32_MAX and k.kf_shift == 8 and round(k.delta_q / k.vf_q * 2 ** 9) <= INT32_MAX
    for q, s, T in ((k.a1_q, k.a1_shift, d.T1), (k.a2_q, k.a2_shift, d.T2), (k.af_q, k.af_shift, d.T_f),
                    (k.ae_q, k.ae_shift, d.T_E)):
        _largest_shift(_lag(T, d.Ts), q, s, 62, lag_room)
    _largest_shift(rep["gain"].requested, k.gain_q, k.gain_shift, 62, lambda s, q: True)
    if d.delta_deg:
        _largest_shift(k.delta_q / k.vf_q, k.kf_q, k.kf_shift, 62, fade_room)
    if d.r_f:
        _largest_shift(d.r_f, k.r_q, k.r_shift, 30, lambda s, q: True)
    assert k.x_max_q == round(case["x_max"] * 2 ** k.ki_shift)
    assert k.delta_q == round(case["delta"] * 2 ** k.frac)
    assert k.vf_q == round(math.radians(d.v_f_deg) * case["cpr"] * 2 ** k.frac)


def test_zero_width_share_and_zero_time_constants_are_accepted():
    """r_f = 0 (crossfade width = v_f), T1 = T2 = T_f = 0 (unity lags) are valid designs, not refusals."""
    k, rep = _compile("crossfade", {"r_f": 0.0, "T1": 0.0, "T2": 0.0, "T_f": 0.0}, 24, 32768, 32767)[1:]
    assert k.r_q == 0 and rep["r_f"].realised == 0.0
    for q, s in ((k.a1_q, k.a1_shift), (k.a2_q, k.a2_shift), (k.af_q, k.af_shift)):
        assert q == 1 << s


def test_full_width_share_is_accepted():
    """r_f = 1 (the width follows the whole envelope) is the upper end of [0, 1]: r_q = 2^SR exactly."""
    k = _compile("crossfade", {"r_f": 1.0}, 24, 32768, 32767)[1]
    assert k.r_q == 1 << k.r_shift


def test_a_gain_that_needs_shift_1_is_found():
    """g = N Kv / (counts/rad 2^F) / word_lsb in [2^29, 2^30): only s = 1 holds it in q31 with 11+ bits."""
    bits, w_rated, N = 8, 1e-3, 1000.0
    F = 16                                          # (2^7 + x_max + 1) * 2^16 fits q31 for a tiny x_max
    g_target = 2 ** 29.5
    Kv = g_target * (2 ** bits / (2 * math.pi) * 2 ** F) * (w_rated / 2 ** 15) / N
    d = ControllerDesign(Kv=Kv, compensator="none")
    k, rep = compile_board(d, N, w_rated, bits)
    assert k.frac == F
    assert k.gain_shift == 1 and k.gain_q == round(rep["gain"].requested * 2)
    assert rep["gain"].requested == pytest.approx(g_target, rel=1e-9)


def _forged(**values):
    d = ControllerDesign()
    for name, v in values.items():
        object.__setattr__(d, name, v)
    return d


N, W, B = P.plant.gear_ratio, P.plant.omega_rated, P.interface.load_encoder_bits


@pytest.mark.parametrize("args, kwargs, message", [
    (("no design", N, W, B), {}, "design = 'str' must be a ControllerDesign"),
    ((_forged(T1=-1.0), N, W, B), {}, "controller.T1 [s] = -1.0 must be >= 0"),
    ((_forged(T2=-1.0), N, W, B), {}, "controller.T2 [s] = -1.0 must be >= 0"),
    ((_forged(Ti=0.0), N, W, B), {}, "controller.Ti [s] = 0.0 must be > 0"),
    ((_forged(delta_deg=-0.5), N, W, B), {}, "controller.delta_deg [deg] = -0.5 must be >= 0"),
    ((ControllerDesign(), N, W, 7), {}, "load_encoder_bits = 7 must be an integer in 8..30 (theta is q31 counts)"),
    ((ControllerDesign(), N, W, B), {"speed_word_fullscale": 0},
     "speed_word_fullscale = 0 must be an integer in 1..2^15 (speed words are int16)"),
    ((ControllerDesign(), N, W, B), {"speed_word_max": 32768}, "speed_word_max = 32768 does not fit int16 (max 32767)"),
    ((ControllerDesign(), N, W, B), {"speed_word_fullscale": True},
     "speed_word_fullscale = True must be an integer in 1..2^15 (speed words are int16)"),
    ((ControllerDesign(), N, W, B), {"speed_word_max": 1000.0},
     "speed_word_max = 1000.0 must be an integer in 1..2^15 (speed words are int16)"),
    ((ControllerDesign(), N, W, True), {},
     "load_encoder_bits = True must be an integer in 8..30 (theta is q31 counts)"),
    ((_forged(r_f=1.5), N, W, B), {}, "controller.r_f = 1.5 must be <= 1 (the fade width never exceeds the "
                                      "envelope: q31)"),
    ((_forged(r_f=-0.5), N, W, B), {}, "controller.r_f [-] = -0.5 must be >= 0"),
    ((_forged(T_E=0.0), N, W, B), {}, "controller.T_E [s] = 0.0 must be > 0"),
    ((_forged(v_f_deg=1e-9), N, W, B), {}, "controller.v_f_deg = 1e-09 does not fit q31 in format A = counts * 2^7 "
                                           "(needs 1 <= v_f * 2^7 counts <= 2^31 - 1)"),
    ((_forged(T_f=-1.0), N, W, B), {}, "controller.T_f [s] = -1.0 must be >= 0"),
    ((_forged(v_f_deg=-1.0), N, W, B), {}, "controller.v_f_deg [deg] = -1.0 must be > 0"),
])
def test_refusals_name_the_value_and_the_rule_in_one_line(args, kwargs, message):
    with pytest.raises(ValueError) as e:
        compile_board(*args, **kwargs)
    assert str(e.value) == "compile_board: " + message


def test_x_max_refusal_names_the_cause_and_the_value():
    d = ControllerDesign(Kv=1e-6)
    x_max = P.plant.omega_rated * 32767 / 32768 / (N * d.Kv) * 2 ** B / (2 * math.pi)     # counts
    with pytest.raises(ValueError) as e:
        compile_board(d, N, W, B)
    head, tail = "compile_board: x_max = omega_max/(N Kv) = ", " counts does not fit q31 counts: Kv * N too small"
    msg = str(e.value)
    assert msg.startswith(head) and msg.endswith(tail), msg
    assert float(msg[len(head):-len(tail)]) == pytest.approx(x_max, rel=1e-12)


def _v_f_deg_for(vf_q: int, frac: int) -> float:
    """The fade width [deg] whose A value is vf_q (A = counts * 2^frac, 24-bit encoder)."""
    return math.degrees(vf_q / (2 ** B / (2 * math.pi) * 2 ** frac))


def test_fade_width_limit_2_31_minus_1_is_inclusive():
    """'needs 1 <= v_f * 2^F counts <= 2^31 - 1': both ends are accepted, one beyond is refused.  A width
    beyond 90 deg only passes a forged design (ControllerDesign refuses it), so the upper end is forged."""
    frac = compile_board(ControllerDesign(), N, W, B)[0].frac
    for vf_q in (1, INT32_MAX):
        k, _ = compile_board(_forged(v_f_deg=_v_f_deg_for(vf_q, frac)), N, W, B)
        assert k.vf_q == vf_q
    for vf_q in (0, INT32_MAX + 1):
        with pytest.raises(ValueError, match=r"^compile_board: controller\.v_f_deg = .* does not fit q31"):
            compile_board(_forged(v_f_deg=_v_f_deg_for(vf_q, frac) if vf_q else 1e-12), N, W, B)


LAG_FMT = "q31 / 2^SL, accumulator q63 A * 2^SL"


@pytest.mark.parametrize("design, name, fmt, max_shift", [
    (dict(Ti=1e12), "Ts/Ti", "q31 / 2^SX, accumulator q63 counts * 2^SX", 62),
    (dict(T1=1e12), "lag coefficient a1 = 1-exp(-Ts/T1)", LAG_FMT, 62),
    (dict(T2=1e12), "lag coefficient a2 = 1-exp(-Ts/T2)", LAG_FMT, 62),
    (dict(T_E=1e12, compensator="crossfade"), "peak-envelope decay a_E = 1-exp(-Ts/T_E)", LAG_FMT, 62),
    (dict(T_f=1e12, compensator="envfade"), "envelope lag coefficient a_f = 1-exp(-Ts/T_f)", LAG_FMT, 62),
    (dict(r_f=1e-7, compensator="crossfade"), "crossfade width share r_f", "q31 / 2^SR, product q63", 30),
])
def test_coefficient_refusal_names_the_coefficient_and_its_format(design, name, fmt, max_shift):
    with pytest.raises(ValueError) as e:
        compile_board(dataclasses.replace(P.controller, **design), N, W, B)
    msg = str(e.value)
    assert msg.startswith(f"compile_board: {name} = "), msg
    assert float(msg[len(f"compile_board: {name} = "):msg.index(" does not fit")]) > 0, msg     # the value itself
    assert msg.endswith(f" does not fit its format ({fmt}): it needs at least 11 significant bits in a q31 "
                        f"coefficient with a shift <= {max_shift}"), msg


def test_a_bias_beyond_q31_is_refused_naming_it():
    """cross does not add delta to the largest signal (F = 7 stays), so delta = 360 deg = 2^31 in A is refused."""
    with pytest.raises(ValueError) as e:
        compile_board(dataclasses.replace(P.controller, compensator="cross", delta_deg=360.0), N, W, B)
    assert str(e.value) == "compile_board: controller.delta_deg = 360.0 does not fit q31 in format A = counts * 2^7"


def test_a_gain_beyond_q31_at_shift_1_is_refused_naming_it():
    """g >= 2^30.5 words per A LSB: round(g 2) > 2^31 - 1 at the smallest shift, no format holds it."""
    bits, w_rated, Nr = 8, 1e-3, 1000.0
    Kv = 2 ** 31.5 * (2 ** bits / (2 * math.pi) * 2 ** 16) * (w_rated / 2 ** 15) / Nr
    with pytest.raises(ValueError) as e:
        compile_board(ControllerDesign(Kv=Kv, compensator="none"), Nr, w_rated, bits)
    msg = str(e.value)
    assert msg.startswith("compile_board: output gain N*Kv [words per A LSB] = "), msg
    assert " does not fit its format (q31 / 2^SG): " in msg, msg


@pytest.mark.parametrize("fullscale, word_max", [(1, 1), (Q15_ONE, 1), (Q15_ONE, Q15_ONE - 1)])
def test_speed_word_scaling_limits_are_inclusive(fullscale, word_max):
    """1..2^15 LSB for the full scale, 1..2^15 - 1 for the clip (int16)."""
    k, rep = compile_board(ControllerDesign(), N, W, B, speed_word_fullscale=fullscale, speed_word_max=word_max)
    assert k.word_max == word_max
    assert rep.lsb["word_rad_s"] == pytest.approx(W / fullscale, rel=1e-12)


def test_a_fade_slope_beyond_q31_at_shift_1_is_refused_naming_it():
    """k_f = delta_q / vf_q >= 2^30.5 (v_f of one A LSB, delta 300 deg): round(k_f 2) > 2^31 - 1, no format holds it."""
    frac = compile_board(ControllerDesign(), N, W, B)[0].frac
    d = dataclasses.replace(P.controller, compensator="cross", delta_deg=300.0, v_f_deg=_v_f_deg_for(1, frac))
    with pytest.raises(ValueError) as e:
        compile_board(d, N, W, B)
    msg = str(e.value)
    assert msg.startswith("compile_board: fade slope k_f = delta / v_f = "), msg
    assert msg.endswith(" does not fit its format (q31 / 2^SF, product q63): it needs at least 11 significant bits "
                        "in a q31 coefficient with a shift <= 62"), msg


def test_an_angle_format_beyond_q31_is_refused_naming_the_signal():
    """30-bit encoder, bias 1000 deg: half a turn + x_max + delta > 2^31 - 1 counts even at F = 0."""
    d = dataclasses.replace(P.controller, compensator="bias", delta_deg=1000.0)
    with pytest.raises(ValueError) as e:
        compile_board(d, N, W, 30)
    head = "compile_board: largest angle signal = "
    tail = " counts does not fit q31 (angle format A = counts * 2^0): reduce load_encoder_bits or delta"
    msg = str(e.value)
    assert msg.startswith(head) and msg.endswith(tail), msg
    x_max = W * 32767 / 32768 / (N * d.Kv) * 2 ** 30 / (2 * math.pi)
    expected = 2 ** 29 + x_max + math.radians(1000.0) * 2 ** 30 / (2 * math.pi) + 1
    assert float(msg[len(head):-len(tail)]) == pytest.approx(expected, rel=1e-12)
