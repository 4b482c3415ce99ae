"""Integer-only model of the board: compile (floats, once) + init + step (integers only).

This is the porting reference for the C firmware of a 32-bit MCU without FPU:
:func:`board_step` is meant to be translated line by line.  It implements the
SAME discretisation as the float reference (:mod:`firmware_model.reference`)::

    theta  = wrap(phi_c - phi_L)                 [counts, exact modular difference]
    v      = theta + x                           [A = counts * 2^F]
    x     <- clamp(x + ki * theta, +-x_max)      [q63 accumulator, counts * 2^SX]
    BCD none : th1 = th2 = v
        bias : th1 = v + delta, th2 = v - delta
        cross: p = max(v, 0), n = min(v, 0)
               y1 <- y1 + a1 (n - y1),  y2 <- y2 + a2 (p - y2)   [q63 acc, A * 2^SL]
               th1 = p + y1,  th2 = n + y2
        fade : b = rnd(kf (vf - min(|v|, vf)) >> SF),  th1 = v + b, th2 = v - b
        envfade: y1 <- y1 + af (|v| - y1)  [q63 acc, A * 2^SE],  b from y1 as in fade
        crossfade: y1 <- y1 + a1 (v - y1);  y2 <- max(|v|, y2 + ae (0 - y2));  w = max(vf, rnd(r y2 >> SR))
                   b = (delta (w - min(|v|, w)) + w/2) / w;  th1 = p + min(y1, 0) + b,  th2 = n + max(y1, 0) - b
    w_i    = clip(round(G * th_i), +-SPEED_WORD_MAX)            [speed words]

Formats (all chosen by :func:`compile_board`, documented in docs/fixed-point.md):

* signals are q31 (``int32_t``): theta in counts, v/p/n/x/y/th in the angle
  format A = counts * 2^F, with F the largest fraction (<= 16) for which the
  largest angle signal (half a turn + x_max [+ delta]) fits q31;
* the integrator and the two lags are q63 accumulators (``int64_t``) of exact
  q31 x q31 products, as in CMSIS-DSP's ``arm_biquad_cas_df1_32x64_q31``: no
  rounding on the accumulation at all, so a lag reaches a constant input exactly;
* coefficients are q31 integers with a per-coefficient shift.

Nothing here imports numpy, python-can or anything that does I/O; math and floats
appear only at compile time (:func:`compile_board` and its ``_compile_*`` / input-check helpers),
never in the step.  The step never raises for any int32 input: out-of-range inputs saturate
and are counted in the state.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from .design import (COMP_BIAS, COMP_CROSS, COMP_CROSSFADE, COMP_ENVFADE, COMP_FADE, COMP_NONE, ControllerDesign,
                     compensator_code)
from .fixedpoint import (INT32_MAX, INT32_MIN, INT64_MAX, Q15_MAX, Q15_ONE, add_mul_shift_rnd_clip, as_int, clip_int,
                         lag_q63, mul_shift_rnd_clip, pi_q63, ssat32, wrap_diff_counts)

__all__ = ["F_MAX", "COEFF_MIN_Q", "COUNTERS", "BoardCoeffs", "CoeffReport", "CompileReport", "compile_board",
           "fade_bias_q31", "crossfade_bias_q31", "LagStateQ", "lag_init_q31", "lag_step_q31", "BoardStateQ",
           "board_init", "board_reset", "board_step"]

#: largest fraction of the angle format A (more buys nothing: G * 2^-16 is far below a speed-word LSB)
F_MAX = 16
#: a coefficient needs at least this many significant bits (q >= 2^10: realised within 2^-11 relative)
COEFF_MIN_Q = 1 << 10
#: names of the saturation / overflow counters kept in :class:`BoardStateQ`
COUNTERS = ("phi_c", "phi_l", "v", "x", "e1", "e2", "acc1", "acc2", "th1", "th2", "w1", "w2")


# ======================================================================== compile (floats)
@dataclass(frozen=True, slots=True)
class BoardCoeffs:
    """Integer coefficients and formats of the board (the firmware's ``const`` block).

    Angle format A = counts * 2^frac.  ``ki_q / 2^ki_shift`` = Ts/Ti; ``x_max_q`` in
    counts * 2^ki_shift; ``a*_q / 2^a*_shift`` = lag coefficients; ``delta_q`` in A;
    ``gain_q / 2^gain_shift`` = speed words per A LSB.
    """
    bits: int               # load encoder bits b (counts per turn = 2^b)
    mode: int               # COMP_NONE / COMP_BIAS / COMP_CROSS
    frac: int               # F: fraction bits of the angle format A
    ki_q: int
    ki_shift: int           # SX
    x_max_q: int            # integrator clamp, counts * 2^SX (q63)
    delta_q: int            # bias displacement in A
    a1_q: int
    a1_shift: int
    a2_q: int
    a2_shift: int
    gain_q: int
    gain_shift: int
    word_max: int           # symmetric clip of the speed words (SPEED_WORD_MAX)
    # fade / envfade (docs/compensators.md): b = rnd(kf_q (vf_q - min(|v| or y1, vf_q)) >> kf_shift)
    vf_q: int = 0           # fade width v_f in A
    kf_q: int = 0           # fade slope delta / v_f: kf_q / 2^kf_shift
    kf_shift: int = 1
    af_q: int = 0           # envfade: envelope lag coefficient af_q / 2^af_shift (state: lag1)
    af_shift: int = 1
    r_q: int = 0            # crossfade: width share r_f = r_q / 2^r_shift (<= 1)
    r_shift: int = 1
    ae_q: int = 0           # crossfade: peak-envelope decay ae_q / 2^ae_shift (state: lag2)
    ae_shift: int = 1
    # derived constants (kept so that the step does no arithmetic on coefficients)
    enc_max: int = field(init=False)
    x_to_a: int = field(init=False)
    neg_delta_q: int = field(init=False)    # -delta_q: th2 = v + (-delta) (delta_q >= 0 by compile_board)

    def __post_init__(self) -> None:
        object.__setattr__(self, "enc_max", (1 << self.bits) - 1)
        object.__setattr__(self, "x_to_a", self.ki_shift - self.frac)
        object.__setattr__(self, "neg_delta_q", -self.delta_q)


@dataclass(frozen=True)
class CoeffReport:
    """One realised coefficient against its requested (float) value."""
    name: str
    unit: str
    requested: float
    realised: float
    fmt: str                # e.g. "q31 / 2^41"

    @property
    def abs_error(self) -> float:
        return self.realised - self.requested

    @property
    def rel_error(self) -> float:
        return self.abs_error / self.requested if self.requested else (0.0 if self.realised == 0 else float("inf"))

    def line(self) -> str:
        return (f"{self.name:<8} requested {self.requested:.12g} {self.unit}, realised {self.realised:.12g} "
                f"{self.unit} ({self.fmt}), error {self.abs_error:.3g} ({self.rel_error:.3g} rel)")


@dataclass(frozen=True)
class CompileReport:
    """What :func:`compile_board` realised: formats, coefficients, quantisation errors."""
    entries: tuple
    formats: dict
    lsb: dict               # physical size of one LSB of each format

    def __getitem__(self, name: str) -> CoeffReport:
        for e in self.entries:
            if e.name == name:
                return e
        raise KeyError(name)

    def lines(self) -> list[str]:
        out = [f"format {k}: {v}" for k, v in self.formats.items()]
        out += [e.line() for e in self.entries]
        return out


def _bad(name: str, value, msg: str) -> ValueError:
    return ValueError(f"compile_board: {name} = {value!r} {msg}")


def _finite_pos(name: str, v, allow_zero: bool = False) -> float:
    import math
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _bad(name, v, "must be a finite number")
    if v < 0 or (v == 0 and not allow_zero):
        raise _bad(name, v, "must be >= 0" if allow_zero else "must be > 0")
    return float(v)


def _quantise(name: str, value: float, fmt_hint: str, max_shift: int, q_max: int = INT32_MAX,
              range_ok=lambda s, q: True) -> tuple[int, int]:
    """Largest shift 1 <= s <= max_shift with q = round(value * 2^s) <= q_max and range_ok(s, q)."""
    for s in range(max_shift, 0, -1):
        q = int(round(value * 2.0 ** s))          # compile time only: half-even is irrelevant here
        if q <= q_max and range_ok(s, q):
            if value > 0 and q < COEFF_MIN_Q:
                break
            return q, s
    raise _bad(name, value, f"does not fit its format ({fmt_hint}): it needs at least "
                            f"{COEFF_MIN_Q.bit_length()} significant bits in a q31 coefficient "
                            f"with a shift <= {max_shift}")


def compile_board(design: ControllerDesign, gear_ratio: float, omega_rated: float, load_encoder_bits: int, *,
                  speed_word_fullscale: int = Q15_ONE, speed_word_max: int = Q15_MAX
                  ) -> tuple[BoardCoeffs, CompileReport]:
    """Turn design values into integer coefficients and formats (the ONLY place with floats).

    Args: design (Ts, Kv, Ti, compensator, delta_deg, T1, T2); gear_ratio N [-];
    omega_rated [rad/s at the motor] = the speed of ``speed_word_fullscale`` LSB;
    load_encoder_bits b (2^b counts per output turn); ``speed_word_fullscale`` /
    ``speed_word_max``: the wire scaling (pass ``hil.params.SPEED_WORD_FULLSCALE`` /
    ``SPEED_WORD_MAX``; the defaults are the Q15 format facts and equal them).

    The speed limit of both the outputs and the integrator clamp is the clip
    speed ``omega_max = speed_word_max * omega_rated / speed_word_fullscale``, and
    ``x_max = omega_max / (N Kv)`` as in the float reference.

    Returns (coeffs, report).  Raises ValueError naming the value and the
    format when a design value is invalid or a coefficient does not fit (the checks run in
    the order of the steps below, so the first bad value is the one named).
    """
    sc = _board_scales(design, gear_ratio, omega_rated, load_encoder_bits, speed_word_fullscale, speed_word_max)
    frac, a_max_q = _angle_format(sc)
    ki_q, sx, x_max_q, rep_pi = _compile_integrator(sc, frac)
    delta_q, rep_delta = _compile_delta(sc, frac)
    a1_q, a1_s, a2_q, a2_s, rep_lags = _compile_cross_lags(sc, a_max_q)
    vf_q, kf_q, kf_s, af_q, af_s, rep_fade = _compile_fade(design, sc, frac, delta_q, a_max_q)
    r_q, r_s, ae_q, ae_s, rep_crossfade = _compile_crossfade(design, sc.Ts, a_max_q)
    gain_q, gain_s, rep_gain = _compile_gain(sc, frac)
    coeffs = BoardCoeffs(bits=sc.bits, mode=sc.mode, frac=frac, ki_q=ki_q, ki_shift=sx, x_max_q=x_max_q,
                         delta_q=delta_q, a1_q=a1_q, a1_shift=a1_s, a2_q=a2_q, a2_shift=a2_s,
                         gain_q=gain_q, gain_shift=gain_s, word_max=speed_word_max,
                         vf_q=vf_q, kf_q=kf_q, kf_shift=kf_s, af_q=af_q, af_shift=af_s,
                         r_q=r_q, r_shift=r_s, ae_q=ae_q, ae_shift=ae_s)
    entries = (*rep_pi, *rep_delta, *rep_lags, *rep_gain, *rep_fade, *rep_crossfade)
    return coeffs, CompileReport(entries=entries, formats=_formats(coeffs, a_max_q, speed_word_fullscale),
                                 lsb=_lsbs(sc, frac, a_max_q))


@dataclass(frozen=True, slots=True)
class _Scales:
    """A checked design in the board's units (compile time only, floats): what every format derives from."""
    Ts: float               # control period [s]
    Ti: float               # integral time [s]
    T1: float               # cross lag time constants [s] (0: unity)
    T2: float
    delta_deg: float        # bias displacement [deg, output side]
    mode: int               # COMP_*
    bits: int               # load encoder bits b
    counts_per_rad: float   # load counts per output rad, 2^b / (2 pi)
    half: int               # half a turn [counts], 2^(b-1)
    word_lsb: float         # motor speed of one speed word [rad/s]
    omega_max: float        # clip speed speed_word_max * word_lsb [rad/s]
    gain: float             # N Kv [1/s]
    x_max_counts: float     # integrator clamp omega_max / (N Kv) [counts]
    delta_counts: float     # bias displacement [counts]


def _check_wire(load_encoder_bits, speed_word_fullscale, speed_word_max) -> None:
    """Refuse an encoder width outside 8..30 bits and a speed-word scaling that is not an int16 fact."""
    b = load_encoder_bits
    if isinstance(b, bool) or not isinstance(b, int) or not 8 <= b <= 30:
        raise _bad("load_encoder_bits", b, "must be an integer in 8..30 (theta is q31 counts)")
    for nm, v in (("speed_word_fullscale", speed_word_fullscale), ("speed_word_max", speed_word_max)):
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= Q15_ONE:
            raise _bad(nm, v, "must be an integer in 1..2^15 (speed words are int16)")
    if speed_word_max > Q15_MAX:
        raise _bad("speed_word_max", speed_word_max, f"does not fit int16 (max {Q15_MAX})")


def _board_scales(design: ControllerDesign, gear_ratio: float, omega_rated: float, load_encoder_bits: int,
                  speed_word_fullscale: int, speed_word_max: int) -> _Scales:
    """Check the design and the interface facts (ValueError naming the value) and express them in counts."""
    import math
    if not isinstance(design, ControllerDesign):
        raise _bad("design", type(design).__name__, "must be a ControllerDesign")
    Ts = _finite_pos("controller.Ts [s]", design.Ts)
    Kv = _finite_pos("controller.Kv [1/s]", design.Kv)
    Ti = _finite_pos("controller.Ti [s]", design.Ti)
    T1 = _finite_pos("controller.T1 [s]", design.T1, allow_zero=True)
    T2 = _finite_pos("controller.T2 [s]", design.T2, allow_zero=True)
    delta_deg = _finite_pos("controller.delta_deg [deg]", design.delta_deg, allow_zero=True)
    N = _finite_pos("gear_ratio", gear_ratio)
    w_rated = _finite_pos("omega_rated [rad/s]", omega_rated)
    _check_wire(load_encoder_bits, speed_word_fullscale, speed_word_max)
    mode = compensator_code(design.compensator)
    b = load_encoder_bits
    counts_per_rad = (1 << b) / (2.0 * math.pi)
    word_lsb = w_rated / speed_word_fullscale
    omega_max = speed_word_max * word_lsb
    gain = N * Kv
    x_max_counts = omega_max / gain * counts_per_rad
    if x_max_counts >= INT32_MAX:
        raise _bad("x_max = omega_max/(N Kv)", x_max_counts, "counts does not fit q31 counts: Kv * N too small")
    return _Scales(Ts=Ts, Ti=Ti, T1=T1, T2=T2, delta_deg=delta_deg, mode=mode, bits=b, counts_per_rad=counts_per_rad,
                   half=1 << (b - 1), word_lsb=word_lsb, omega_max=omega_max, gain=gain, x_max_counts=x_max_counts,
                   delta_counts=math.radians(delta_deg) * counts_per_rad)


def _angle_format(sc: _Scales) -> tuple[int, int]:
    """Angle format A = counts * 2^F: (F, a_max_q), F the largest fraction <= F_MAX for which the largest
    angle signal, half a turn + x_max (+ delta in the biased modes) + a margin of 1 count, fits q31;
    a_max_q is that signal in A, rounded up."""
    import math
    biased = sc.mode in (COMP_BIAS, COMP_FADE, COMP_ENVFADE, COMP_CROSSFADE)
    a_max_counts = sc.half + sc.x_max_counts + (sc.delta_counts if biased else 0.0) + 1.0
    for f in range(F_MAX, -1, -1):
        if a_max_counts * 2.0 ** f <= INT32_MAX:
            return f, int(math.ceil(a_max_counts * 2.0 ** f))
    raise _bad("largest angle signal", a_max_counts, "counts does not fit q31 (angle format A = counts * 2^0):"
               " reduce load_encoder_bits or delta")


def _realised_T(q: int, s: int, Ts: float) -> float:
    """Time constant [s] realised by the lag coefficient q / 2^s at period Ts [s] (0 for unity)."""
    import math
    a = q / 2.0 ** s
    return 0.0 if a >= 1.0 else -Ts / math.log1p(-a)


def _compile_integrator(sc: _Scales, frac: int) -> tuple[int, int, int, list]:
    """Integrator: ki = Ts/Ti as ki_q / 2^SX (SX > F), the clamp x_max_q [counts * 2^SX]; and their reports.

    The q63 accumulator holds x_max + ki_q * half a turn below 2^62 (its increment is q31 x q31).
    """
    ki = sc.Ts / sc.Ti
    ki_q, sx = _quantise("Ts/Ti", ki, "q31 / 2^SX, accumulator q63 counts * 2^SX", 62,
                         range_ok=lambda s, q: s > frac and sc.x_max_counts * 2.0 ** s + q * sc.half < 2.0 ** 62)
    x_max_q = int(round(sc.x_max_counts * 2.0 ** sx))
    return ki_q, sx, x_max_q, [
        CoeffReport("ki", "-", ki, ki_q / 2.0 ** sx, f"q31 {ki_q} / 2^{sx}"),
        CoeffReport("Ti", "s", sc.Ti, sc.Ts * 2.0 ** sx / ki_q, "Ts / ki"),
        CoeffReport("x_max", "counts", sc.x_max_counts, x_max_q / 2.0 ** sx, f"q63 {x_max_q} / 2^{sx}")]


def _compile_delta(sc: _Scales, frac: int) -> tuple[int, list]:
    """Bias displacement delta_q [A] (q31) and its report."""
    delta_q = int(round(sc.delta_counts * 2.0 ** frac))
    if delta_q > INT32_MAX:
        raise _bad("controller.delta_deg", sc.delta_deg, f"does not fit q31 in format A = counts * 2^{frac}")
    return delta_q, [CoeffReport("delta", "counts", sc.delta_counts, delta_q / 2.0 ** frac,
                                 f"q31 {delta_q} / 2^{frac}")]


def _quantise_lag(name: str, T: float, Ts: float, a_max_q: int) -> tuple[int, int, float]:
    """Lag coefficient a = 1 - exp(-Ts/T) (1 for T = 0; T, Ts [s]) as (a_q, SL, a).

    The q63 accumulator in A * 2^SL holds a_max_q + a_q * a_max_q below 2^62 (increment a_q * e, |e| <= a_max_q).
    """
    import math
    a = 1.0 if T == 0.0 else 1.0 - math.exp(-Ts / T)
    q, s = _quantise(name, a, "q31 / 2^SL, accumulator q63 A * 2^SL", 62,
                     range_ok=lambda s, q: a_max_q * 2.0 ** s + q * a_max_q < 2.0 ** 62)
    return q, s, a


def _compile_cross_lags(sc: _Scales, a_max_q: int) -> tuple[int, int, int, int, list]:
    """The two lags of the cross scheme (T1, T2; crossfade uses lag 1): (a1_q, SL1, a2_q, SL2) and their reports."""
    a1_q, a1_s, a1 = _quantise_lag("lag coefficient a1 = 1-exp(-Ts/T1)", sc.T1, sc.Ts, a_max_q)
    a2_q, a2_s, a2 = _quantise_lag("lag coefficient a2 = 1-exp(-Ts/T2)", sc.T2, sc.Ts, a_max_q)
    return a1_q, a1_s, a2_q, a2_s, [
        CoeffReport("a1", "-", a1, a1_q / 2.0 ** a1_s, f"q31 {a1_q} / 2^{a1_s}"),
        CoeffReport("T1", "s", sc.T1, _realised_T(a1_q, a1_s, sc.Ts), "-Ts / ln(1 - a1)"),
        CoeffReport("a2", "-", a2, a2_q / 2.0 ** a2_s, f"q31 {a2_q} / 2^{a2_s}"),
        CoeffReport("T2", "s", sc.T2, _realised_T(a2_q, a2_s, sc.Ts), "-Ts / ln(1 - a2)")]


def _compile_fade(design: ControllerDesign, sc: _Scales, frac: int, delta_q: int, a_max_q: int):
    """Fade coefficients: vf_q (A), kf_q / 2^SF = delta / v_f, the envelope lag af (T_f); and their reports.

    kf is quantised against the realised vf_q and delta_q (kf = delta_q / vf_q), so that the bias
    at v = 0, b0 = rnd(kf_q vf_q >> SF), is delta_q within vf_q / 2^(SF+1) + 1/2 (one LSB, unless the
    head room b0 < 2^31 - 1 holds SF down: delta_q near 2^31); kf_q * vf_q < 2^62 (q63 product).
    """
    import math
    v_f = _finite_pos("controller.v_f_deg [deg]", design.v_f_deg)
    T_f = _finite_pos("controller.T_f [s]", design.T_f, allow_zero=True)
    vf_q = int(round(math.radians(v_f) * sc.counts_per_rad * 2.0 ** frac))
    if not 1 <= vf_q <= INT32_MAX:
        raise _bad("controller.v_f_deg", design.v_f_deg, f"does not fit q31 in format A = counts * 2^{frac} "
                                                       f"(needs 1 <= v_f * 2^{frac} counts <= 2^31 - 1)")
    kf = delta_q / vf_q
    kf_q, kf_s = _quantise("fade slope k_f = delta / v_f", kf, "q31 / 2^SF, product q63", 62,
                           range_ok=lambda s, q: q * vf_q < 2.0 ** 62 and (q * vf_q) / 2.0 ** s < INT32_MAX)
    af_q, af_s, af = _quantise_lag("envelope lag coefficient a_f = 1-exp(-Ts/T_f)", T_f, sc.Ts, a_max_q)
    lsb = 1.0 / 2.0 ** frac
    b0 = ((kf_q * vf_q) >> kf_s) + (((kf_q * vf_q) >> (kf_s - 1)) & 1)
    return vf_q, kf_q, kf_s, af_q, af_s, [
        CoeffReport("v_f", "counts", math.radians(v_f) * sc.counts_per_rad, vf_q * lsb, f"q31 {vf_q} / 2^{frac}"),
        CoeffReport("k_f", "-", design.delta_deg / v_f, kf_q / 2.0 ** kf_s, f"q31 {kf_q} / 2^{kf_s}"),
        CoeffReport("delta_f", "counts", math.radians(design.delta_deg) * sc.counts_per_rad, b0 * lsb,
                    "rnd(k_f v_f) at v = 0"),
        CoeffReport("a_f", "-", af, af_q / 2.0 ** af_s, f"q31 {af_q} / 2^{af_s}"),
        CoeffReport("T_f", "s", T_f, _realised_T(af_q, af_s, sc.Ts), "-Ts / ln(1 - a_f)")]


def _compile_crossfade(design: ControllerDesign, Ts: float, a_max_q: int) -> tuple[int, int, int, int, list]:
    """Crossfade: the width share r_f = r_q / 2^SR (<= 1), the peak-envelope decay a_E (T_E [s]); their reports."""
    r_f = _finite_pos("controller.r_f [-]", design.r_f, allow_zero=True)
    if r_f > 1:
        raise _bad("controller.r_f", r_f, "must be <= 1 (the fade width never exceeds the envelope: q31)")
    r_q, r_s = _quantise("crossfade width share r_f", r_f, "q31 / 2^SR, product q63", 30)
    T_E = _finite_pos("controller.T_E [s]", design.T_E)
    ae_q, ae_s, ae = _quantise_lag("peak-envelope decay a_E = 1-exp(-Ts/T_E)", T_E, Ts, a_max_q)
    return r_q, r_s, ae_q, ae_s, [
        CoeffReport("r_f", "-", r_f, r_q / 2.0 ** r_s, f"q31 {r_q} / 2^{r_s}"),
        CoeffReport("a_E", "-", ae, ae_q / 2.0 ** ae_s, f"q31 {ae_q} / 2^{ae_s}"),
        CoeffReport("T_E", "s", design.T_E, _realised_T(ae_q, ae_s, Ts), "-Ts / ln(1 - a_E)")]


def _compile_gain(sc: _Scales, frac: int) -> tuple[int, int, list]:
    """Output gain N Kv in speed words per A LSB as gain_q / 2^SG, and its report."""
    g = sc.gain / (sc.counts_per_rad * 2.0 ** frac) / sc.word_lsb
    gain_q, gain_s = _quantise("output gain N*Kv [words per A LSB]", g, "q31 / 2^SG", 62)
    return gain_q, gain_s, [CoeffReport("gain", "words/A", g, gain_q / 2.0 ** gain_s, f"q31 {gain_q} / 2^{gain_s}")]


def _formats(k: BoardCoeffs, a_max_q: int, speed_word_fullscale: int) -> dict:
    """The report's formats of the signals and accumulators, by name."""
    b = k.bits
    return {
        "theta": f"q31 counts, [-2^{b - 1}, 2^{b - 1})",
        "A": f"q31 counts * 2^{k.frac} (v, x, p, n, y1, y2, th1, th2), |.| <= {a_max_q}",
        "x_acc": f"q63 counts * 2^{k.ki_shift}, |.| <= {k.x_max_q}",
        "lag acc": f"q63 A * 2^{k.a1_shift} / A * 2^{k.a2_shift}",
        "words": f"int16, +-{k.word_max}, {speed_word_fullscale} LSB = omega_rated",
    }


def _lsbs(sc: _Scales, frac: int, a_max_q: int) -> dict:
    """The physical size of one LSB of each format [rad, rad/s] and the largest angle signal a_max_q [A]."""
    return {"count_rad": 1.0 / sc.counts_per_rad, "A_rad": 1.0 / (sc.counts_per_rad * 2.0 ** frac),
            "word_rad_s": sc.word_lsb, "omega_max_rad_s": sc.omega_max, "a_max_q": a_max_q}


def fade_bias_q31(a: int, vf: int, kf: int, n: int) -> int:
    """Fade bias b = rnd(kf * (vf - min(a, vf)) >> n), round half up; a >= 0, vf, kf >= 0 q31, 1 <= n <= 62.

    0 <= b <= rnd(kf vf >> n) <= 2^31 - 1 (compile_board), so nothing saturates: no flag.
    """
    if not (0 <= a <= 2147483647 and 0 <= vf <= 2147483647 and 0 <= kf <= 2147483647):
        raise OverflowError(f"fade_bias_q31 operands {a}, {vf}, {kf} are not non-negative q31")
    p = kf * (vf - (a if a < vf else vf))
    return (p >> n) + ((p >> (n - 1)) & 1)


def crossfade_bias_q31(a: int, env: int, vf: int, r: int, rs: int, delta: int) -> int:
    """Crossfade bias b = delta (w - min(a, w)) / w with w = max(vf, rnd(r env >> rs)), by one 32/32 division:

        s = max(0, bitlen(w) - 15);  w' = w >> s;  d' = (w - min(a, w)) >> s     (w' < 2^15, d' <= w')
        u = (d' << 16) / w'  (unsigned, floor; u in [0, 2^16]);   b = rnd(delta u >> 16)  (half up)

    a = |v|, env, vf >= 1, delta >= 0 q31, r <= 2^rs (r_f <= 1, so w <= 2^31 - 1), 1 <= rs <= 62;
    0 <= b <= delta: nothing saturates.  The ratio is realised to 2^-14 relative (docs/compensators.md).
    C: ``__builtin_clz`` and the hardware UDIV on ARMv7-M, else 17 restoring steps (no library division).
    """
    if not (0 <= a <= 2147483647 and 0 <= env <= 2147483647 and 1 <= vf <= 2147483647 and 0 <= delta <= 2147483647
            and 0 <= r <= (1 << rs)):
        raise OverflowError(f"crossfade_bias_q31 operands {a}, {env}, {vf}, {r}, {delta} out of range")
    p = r * env
    w = (p >> rs) + ((p >> (rs - 1)) & 1)
    if w < vf:
        w = vf
    s = w.bit_length() - 15
    if s < 0:
        s = 0
    u = (((w - (a if a < w else w)) >> s) << 16) // (w >> s)
    p = delta * u
    return (p >> 16) + ((p >> 15) & 1)


# ======================================================================== state (integers)
class LagStateQ:
    """First-order lag y <- y + a (x - y): q63 accumulator ``acc`` = y * 2^shift, output ``y`` (q31),
    and its two saturation counters ``sat_e`` (x - y beyond q31) and ``sat_acc`` (acc beyond q63)."""
    __slots__ = ("acc", "y", "sat_e", "sat_acc")

    def __init__(self) -> None:
        lag_init_q31(self)


def lag_init_q31(s: LagStateQ) -> None:
    """Reset a lag to rest (acc = y = 0) and clear its counters."""
    s.acc = 0
    s.y = 0
    s.sat_e = 0
    s.sat_acc = 0


def lag_step_q31(s: LagStateQ, a_q: int, shift: int, x: int) -> int:
    """One lag step; x, a_q q31.  acc += a_q * (x - y) exactly (q63, saturating); y = rnd(acc >> shift).

    The increment is exact (no rounding): the fixed point is y == x, so a constant
    input is reached exactly from both sides and ``y`` never overshoots its input
    (docs/fixed-point.md).  Saturations are counted in ``s``.  Never raises for q31 x.
    The arithmetic is :func:`~firmware_model.fixedpoint.lag_q63`.
    """
    acc, y, se, sa = lag_q63(s.acc, s.y, a_q, x, shift)
    s.acc = acc
    s.y = y
    if se:
        s.sat_e += 1
    if sa:
        s.sat_acc += 1
    return y


class BoardStateQ:
    """Everything the board keeps between samples, plus signals of the last step and the counters.

    States: ``x_acc`` (q63 integrator, counts * 2^SX), ``lag1``/``lag2``.
    Last signals (for tests and traces): ``theta`` (counts), ``v``, ``th1``, ``th2`` (A), ``w1``, ``w2``.
    Counters ``sat_<name>``: how many samples saturated that signal (``e1``, ``acc1``, ``e2``,
    ``acc2`` live in the lags); :meth:`counters` returns all of :data:`COUNTERS` by name.
    """
    __slots__ = ("x_acc", "lag1", "lag2", "theta", "v", "th1", "th2", "w1", "w2", "n_steps",
                 "sat_phi_c", "sat_phi_l", "sat_v", "sat_x", "sat_th1", "sat_th2", "sat_w1", "sat_w2")

    def counters(self) -> dict:
        """The saturation counters by signal name."""
        return {"phi_c": self.sat_phi_c, "phi_l": self.sat_phi_l, "v": self.sat_v, "x": self.sat_x,
                "e1": self.lag1.sat_e, "e2": self.lag2.sat_e, "acc1": self.lag1.sat_acc,
                "acc2": self.lag2.sat_acc, "th1": self.sat_th1, "th2": self.sat_th2,
                "w1": self.sat_w1, "w2": self.sat_w2}


def board_init(coeffs: BoardCoeffs) -> BoardStateQ:
    """New board state at rest: integrator and lags zero, counters zero."""
    st = BoardStateQ()
    board_reset(st)
    return st


def board_reset(st: BoardStateQ) -> None:
    """Reset every state, signal and counter to zero (the firmware's ``init``)."""
    st.x_acc = 0
    st.lag1 = LagStateQ()
    st.lag2 = LagStateQ()
    st.theta = st.v = st.th1 = st.th2 = st.w1 = st.w2 = 0
    st.n_steps = 0
    st.sat_phi_c = st.sat_phi_l = st.sat_v = st.sat_x = st.sat_th1 = st.sat_th2 = st.sat_w1 = st.sat_w2 = 0


def _crossfade(st: BoardStateQ, k: BoardCoeffs, v: int) -> tuple[int, int, int, int, int, int]:
    """crossfade BCD: one cross lag on v (lag1), the peak envelope of |v| (lag2), the adaptive-width bias."""
    a = v if v >= 0 else (2147483647 if v == -2147483648 else -v)        # abs_q31 (saturating)
    lag = st.lag1                                              # y1 <- y1 + a1 (v - y1)
    lag.acc, y1, sat_e, sat_acc = lag_q63(lag.acc, lag.y, k.a1_q, v, k.a1_shift)
    lag.y = y1
    if sat_e:
        lag.sat_e += 1
    if sat_acc:
        lag.sat_acc += 1
    env = st.lag2                                              # E <- max(|v|, E + ae (0 - E)): no saturation
    env.acc, e, _, _ = lag_q63(env.acc, env.y, k.ae_q, 0, k.ae_shift)
    if a > e:
        e = a
        env.acc = a << k.ae_shift
    env.y = e
    b = crossfade_bias_q31(a, e, k.vf_q, k.r_q, k.r_shift, k.delta_q)
    p = v if v > 0 else 0
    n = v if v < 0 else 0
    s1 = p + (y1 if y1 < 0 else 0)                             # opposite signs: fits q31
    s2 = n + (y1 if y1 > 0 else 0)
    g, sg, wm = k.gain_q, k.gain_shift, k.word_max
    th1, w1, sat_th1, sat_w1 = add_mul_shift_rnd_clip(s1, b, g, sg, wm)          # th1 = p + min(y1, 0) + b
    th2, w2, sat_th2, sat_w2 = add_mul_shift_rnd_clip(s2, -b, g, sg, wm)         # th2 = n + max(y1, 0) - b
    if sat_th1:
        st.sat_th1 += 1
    if sat_th2:
        st.sat_th2 += 1
    return th1, th2, w1, w2, sat_w1, sat_w2


def board_step(st: BoardStateQ, k: BoardCoeffs, phi_c_counts: int, phi_l_counts: int) -> tuple[int, int]:
    """One control period: guidance and load-encoder counts in, two speed words out.

    phi_c_counts: multi-turn guidance, q31 counts (wider values saturate, counted ``phi_c``);
    phi_l_counts: absolute single-turn load encoder in [0, 2^b) (outside: clipped, counted ``phi_l``).
    Returns (w1, w2): int16 speed words, clipped to +-word_max (counted ``w1``/``w2``).
    Never raises for integer inputs; numpy integers are converted to int (no wrap), anything
    else raises TypeError naming the argument.
    """
    # ---- inputs (the range checks only decide whether to call the saturating helper)
    c = phi_c_counts
    if type(c) is not int:                                     # numpy ints would wrap silently: convert
        c = as_int(c, "board_step phi_c_counts")
    if not -2147483648 <= c <= 2147483647:
        c = ssat32(c)
        st.sat_phi_c += 1
    l = phi_l_counts
    if type(l) is not int:
        l = as_int(l, "board_step phi_l_counts")
    enc_max = k.enc_max
    if not 0 <= l <= enc_max:
        l = clip_int(l, 0, enc_max)
        st.sat_phi_l += 1
    # ---- position error and PI (theta exact; v uses the integrator before its update)
    theta = wrap_diff_counts(c, l, k.bits)                     # counts, [-2^(b-1), 2^(b-1))
    # v = theta * 2^F (exact by the choice of F) + rnd(x_acc / 2^(SX-F))  [A];  x_acc += ki theta, clamped
    v, x_acc, sat_v, sat_x = pi_q63(theta, k.frac, st.x_acc, k.x_to_a, k.ki_q, k.x_max_q)
    st.x_acc = x_acc
    if sat_v:
        st.sat_v += 1
    if sat_x:
        st.sat_x += 1
    # ---- BCD and output scaling: th_i = a_i + b_i (saturating), w_i = clip(rnd(G th_i), +-word_max)
    g = k.gain_q
    sg = k.gain_shift
    wm = k.word_max
    mode = k.mode
    if mode == 2:                                              # COMP_CROSS
        p = v if v > 0 else 0
        n = v if v < 0 else 0
        lag = st.lag1                                          # y1 <- y1 + a1 (n - y1)
        lag.acc, y1, sat_e, sat_acc = lag_q63(lag.acc, lag.y, k.a1_q, n, k.a1_shift)
        lag.y = y1
        if sat_e:
            lag.sat_e += 1
        if sat_acc:
            lag.sat_acc += 1
        lag = st.lag2                                          # y2 <- y2 + a2 (p - y2)
        lag.acc, y2, sat_e, sat_acc = lag_q63(lag.acc, lag.y, k.a2_q, p, k.a2_shift)
        lag.y = y2
        if sat_e:
            lag.sat_e += 1
        if sat_acc:
            lag.sat_acc += 1
        th1, w1, sat_th1, sat_w1 = add_mul_shift_rnd_clip(p, y1, g, sg, wm)      # th1 = p + y1
        th2, w2, sat_th2, sat_w2 = add_mul_shift_rnd_clip(n, y2, g, sg, wm)      # th2 = n + y2
        if sat_th1:
            st.sat_th1 += 1
        if sat_th2:
            st.sat_th2 += 1
    elif mode == 1:                                            # COMP_BIAS
        th1, w1, sat_th1, sat_w1 = add_mul_shift_rnd_clip(v, k.delta_q, g, sg, wm)      # th1 = v + delta
        th2, w2, sat_th2, sat_w2 = add_mul_shift_rnd_clip(v, k.neg_delta_q, g, sg, wm)  # th2 = v - delta
        if sat_th1:
            st.sat_th1 += 1
        if sat_th2:
            st.sat_th2 += 1
    elif mode == 3 or mode == 4:                               # COMP_FADE, COMP_ENVFADE
        a = v if v >= 0 else (2147483647 if v == -2147483648 else -v)    # abs_q31 (saturating)
        if mode == 4:                                          # envelope y1 <- y1 + af (|v| - y1)
            lag = st.lag1
            lag.acc, a, sat_e, sat_acc = lag_q63(lag.acc, lag.y, k.af_q, a, k.af_shift)
            lag.y = a
            if sat_e:
                lag.sat_e += 1
            if sat_acc:
                lag.sat_acc += 1
        b = fade_bias_q31(a, k.vf_q, k.kf_q, k.kf_shift)
        th1, w1, sat_th1, sat_w1 = add_mul_shift_rnd_clip(v, b, g, sg, wm)       # th1 = v + b
        th2, w2, sat_th2, sat_w2 = add_mul_shift_rnd_clip(v, -b, g, sg, wm)      # th2 = v - b
        if sat_th1:
            st.sat_th1 += 1
        if sat_th2:
            st.sat_th2 += 1
    elif mode == 5:                                            # COMP_CROSSFADE
        th1, th2, w1, w2, sat_w1, sat_w2 = _crossfade(st, k, v)
    else:                                                      # COMP_NONE: th1 = th2 = v
        th1 = th2 = v
        w1, sat_w1 = mul_shift_rnd_clip(g, v, sg, wm)
        w2 = w1
        sat_w2 = sat_w1
    if sat_w1:
        st.sat_w1 += 1
    if sat_w2:
        st.sat_w2 += 1
    st.theta = theta
    st.v = v
    st.th1 = th1
    st.th2 = th2
    st.w1 = w1
    st.w2 = w2
    st.n_steps += 1
    return w1, w2


assert (COMP_NONE, COMP_BIAS, COMP_CROSS, COMP_FADE, COMP_ENVFADE, COMP_CROSSFADE) == (0, 1, 2, 3, 4, 5)
assert INT64_MAX == 9223372036854775807 and INT32_MIN < 0
