"""Static range analysis of the integer board: interval propagation through every operation of ``board_step``.

For the declared input ranges (guidance: any q31; load encoder: any q31, clipped
to [0, 2^b - 1]) each operation's result interval is computed from its operands'
intervals and checked against the width of its C type.  A row either *fits* or
names the counter of the saturation that handles it.  States enter with their
invariants:

* integrator ``x_acc`` in [-x_max_q, x_max_q] (the clamp after every update);
* lag outputs: y1 in [min(n), 0] and y2 in [0, max(p)].  Lemma (docs/fixed-point.md):
  with the exact accumulation ``acc += a_q (x - y)``, ``y = rnd(acc >> s)`` and
  0 < a_q <= 2^s, the output moves monotonically toward its input and never
  passes it, so y stays within the hull of 0 and the inputs seen so far.
"""
from __future__ import annotations

from dataclasses import dataclass

from firmware_model.board_q import BoardCoeffs
from firmware_model.design import COMP_BIAS, COMP_CROSS, COMP_CROSSFADE, COMP_ENVFADE, COMP_FADE
from firmware_model.fixedpoint import INT16_MAX, INT32_MAX, INT32_MIN, INT64_MAX, INT64_MIN

__all__ = ["WIDTH", "Row", "analyse", "summary"]

WIDTH = {"q31": (INT32_MIN, INT32_MAX), "q63": (INT64_MIN, INT64_MAX), "int16": (-INT16_MAX - 1, INT16_MAX)}


@dataclass(frozen=True)
class Row:
    op: str            # the C expression
    lo: int
    hi: int
    width: str         # q31 / q63 / int16 / "mod 2^32" (unsigned wrap by design)
    handled: str = ""  # "" = must fit; else the saturation (and its counter) that handles an excess
    bounds: tuple | None = None   # explicit limits when the width is not a C type

    @property
    def fits(self) -> bool:
        lo, hi = self.bounds or WIDTH[self.width]
        return lo <= self.lo and self.hi <= hi

    @property
    def ok(self) -> bool:
        return self.fits or bool(self.handled)

    def line(self) -> str:
        st = "fits" if self.fits else (f"EXCEEDS -> {self.handled}" if self.handled else "OVERFLOW")
        return f"{self.op:<34} [{self.lo}, {self.hi}]  {self.width:<8} {st}"


def _mul(a, b):
    ps = [a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1]]
    return min(ps), max(ps)


def _rnd(x, n):
    return (x >> n) + ((x >> (n - 1)) & 1)


def analyse(k: BoardCoeffs, phi_c=(INT32_MIN, INT32_MAX), phi_l=(INT32_MIN, INT32_MAX)) -> list[Row]:
    """Interval of every intermediate of board_step for the declared input ranges."""
    rows: list[Row] = []

    def row(op, iv, width, handled="", bounds=None):
        rows.append(Row(op, int(iv[0]), int(iv[1]), width, handled, bounds))
        return iv
    b, F = k.bits, k.frac
    h = 1 << (b - 1)
    row("phi_c (input)", phi_c, "q31", "ssat32, counter phi_c")
    c = (max(phi_c[0], INT32_MIN), min(phi_c[1], INT32_MAX))
    row("phi_l (input) vs [0, 2^b-1]", phi_l, f"[0,2^{b}-1]", "clip to [0, 2^b-1], counter phi_l",
        (0, k.enc_max))
    l = (max(min(phi_l[0], k.enc_max), 0), min(max(phi_l[1], 0), k.enc_max))
    row("(uint32)c - (uint32)l + h", (c[0] - l[1] + h, c[1] - l[0] + h), "uint32",
        "unsigned wrap by design (exact mod 2^b, 2^b | 2^32)", (INT32_MIN, INT32_MAX))
    theta = row("theta = (... & mask) - h", (-h, h - 1), "q31")
    xacc = row("x_acc (state, clamped)", (-k.x_max_q, k.x_max_q), "q63")
    x = row("x = rnd(x_acc >> (SX-F))", (_rnd(xacc[0], k.x_to_a), _rnd(xacc[1], k.x_to_a)), "q31")
    ta = row("theta << F", (theta[0] << F, theta[1] << F), "q31", "shift_q31 saturates, counter v")
    v = row("v = theta<<F + x", (ta[0] + x[0], ta[1] + x[1]), "q31", "add_q31 saturates, counter v")
    v = (max(v[0], INT32_MIN), min(v[1], INT32_MAX))
    pr = row("ki_q * theta", _mul((k.ki_q, k.ki_q), theta), "q63")
    xs = row("x_acc + ki_q * theta", (xacc[0] + pr[0], xacc[1] + pr[1]), "q63", "mac_q63 saturates")
    row("clamp to +-x_max_q", xs, "q63", "integrator clamp (anti-windup), counter x", (-k.x_max_q, k.x_max_q))
    if k.mode == COMP_CROSS:
        p = row("p = max(v, 0)", (0, max(v[1], 0)), "q31")
        n = row("n = min(v, 0)", (min(v[0], 0), 0), "q31")
        for i, (a_q, s, inp, yiv) in enumerate(((k.a1_q, k.a1_shift, n, (n[0], 0)),
                                                (k.a2_q, k.a2_shift, p, (0, p[1]))), start=1):
            y = row(f"y{i} (state, lemma)", yiv, "q31")
            e = row(f"e{i} = in - y{i}", (inp[0] - y[1], inp[1] - y[0]), "q31", f"sub_q31 saturates, counter e{i}")
            acc = row(f"acc{i} (state)", ((y[0] << s) - (1 << (s - 1)), (y[1] << s) + (1 << (s - 1))), "q63")
            inc = row(f"a{i}_q * e{i}", _mul((a_q, a_q), e), "q63")
            row(f"acc{i} + a{i}_q * e{i}", (acc[0] + inc[0], acc[1] + inc[1]), "q63",
                f"mac_q63 saturates, counter acc{i}")
        th1 = row("th1 = p + y1", (p[0] + n[0], p[1]), "q31", "add_q31 saturates, counter th1")
        th2 = row("th2 = n + y2", (n[0], n[1] + p[1]), "q31", "add_q31 saturates, counter th2")
    elif k.mode == COMP_BIAS:
        th1 = row("th1 = v + delta", (v[0] + k.delta_q, v[1] + k.delta_q), "q31", "add_q31 saturates, counter th1")
        th2 = row("th2 = v - delta", (v[0] - k.delta_q, v[1] - k.delta_q), "q31", "sub_q31 saturates, counter th2")
    elif k.mode in (COMP_FADE, COMP_ENVFADE):
        th1, th2 = _fade_rows(k, v, row)
    elif k.mode == COMP_CROSSFADE:
        th1, th2 = _crossfade_rows(k, v, row)
    else:
        th1 = th2 = v
    for i, th in ((1, th1), (2, th2)):
        th = (max(th[0], INT32_MIN), min(th[1], INT32_MAX))
        g = row(f"gain_q * th{i}", _mul((k.gain_q, k.gain_q), th), "q63")
        u = row(f"u{i} = rnd(gain_q*th{i} >> SG)", (_rnd(g[0], k.gain_shift), _rnd(g[1], k.gain_shift)), "int16",
                f"clip to +-{k.word_max}, counter w{i}")
        row(f"w{i} = clip(u{i})", (max(u[0], -k.word_max), min(u[1], k.word_max)), "int16")
    return rows


def _fade_rows(k: BoardCoeffs, v, row):
    """fade / envfade: a = |v| (abs_q31), envelope lag (envfade), b = rnd(kf (vf - min(a, vf)) >> SF), th = v +- b."""
    a = row("a = |v|", (0 if v[0] <= 0 <= v[1] else min(abs(v[0]), abs(v[1])), max(abs(v[0]), abs(v[1]))),
            "q31", "abs_q31 saturates |-2^31| to 2^31-1 (v already counted)")
    a = (a[0], min(a[1], INT32_MAX))
    if k.mode == COMP_ENVFADE:
        s = k.af_shift
        y = row("y1 = envelope (state, lemma)", (0, a[1]), "q31")
        e = row("e1 = a - y1", (a[0] - y[1], a[1] - y[0]), "q31", "sub_q31 saturates, counter e1")
        acc = row("acc1 (state)", ((y[0] << s) - (1 << (s - 1)), (y[1] << s) + (1 << (s - 1))), "q63")
        inc = row("af_q * e1", _mul((k.af_q, k.af_q), e), "q63")
        row("acc1 + af_q * e1", (acc[0] + inc[0], acc[1] + inc[1]), "q63", "mac_q63 saturates, counter acc1")
        a = y
    m = row("vf - min(a, vf)", (k.vf_q - min(a[1], k.vf_q), k.vf_q - min(a[0], k.vf_q)), "q31")
    p = row("kf_q * (vf - min(a, vf))", _mul((k.kf_q, k.kf_q), m), "q63")
    b = row("b = rnd(... >> SF)", (_rnd(p[0], k.kf_shift), _rnd(p[1], k.kf_shift)), "q31")
    th1 = row("th1 = v + b", (v[0] + b[0], v[1] + b[1]), "q31", "add_q31 saturates, counter th1")
    th2 = row("th2 = v - b", (v[0] - b[1], v[1] - b[0]), "q31", "add_q31 saturates, counter th2")
    return th1, th2


def _lag_rows(row, i: int, a_q: int, s: int, inp, yiv):
    y = row(f"y{i} (state, lemma)", yiv, "q31")
    e = row(f"e{i} = in - y{i}", (inp[0] - y[1], inp[1] - y[0]), "q31", f"sub_q31 saturates, counter e{i}")
    acc = row(f"acc{i} (state)", ((y[0] << s) - (1 << (s - 1)), (y[1] << s) + (1 << (s - 1))), "q63")
    inc = row(f"a{i}_q * e{i}", _mul((a_q, a_q), (max(e[0], INT32_MIN), min(e[1], INT32_MAX))), "q63")
    row(f"acc{i} + a{i}_q * e{i}", (acc[0] + inc[0], acc[1] + inc[1]), "q63", f"mac_q63 saturates, counter acc{i}")
    return y


def _crossfade_rows(k: BoardCoeffs, v, row):
    """crossfade: lag1 on v, the peak envelope E of |v| in lag2 (decay toward 0, reset to |v|), the bias
    b = (delta (w - min(a, w)) + w/2) / w with w = max(vf, rnd(r E >> SR)), th = p + min(y1, 0) + b, n + max(y1, 0) - b."""
    a = row("a = |v|", (0 if v[0] <= 0 <= v[1] else min(abs(v[0]), abs(v[1])), max(abs(v[0]), abs(v[1]))),
            "q31", "abs_q31 saturates |-2^31| to 2^31-1 (v already counted)")
    a = (a[0], min(a[1], INT32_MAX))
    y1 = _lag_rows(row, 1, k.a1_q, k.a1_shift, v, v)
    env = _lag_rows(row, 2, k.ae_q, k.ae_shift, (0, 0), (0, a[1]))
    row("acc2 = a << SE (peak reset)", (0, a[1] << k.ae_shift), "q63")
    rw = row("r_q * E", _mul((k.r_q, k.r_q), env), "q63")
    w = row("w = max(vf, rnd(r_q E >> SR))", (max(k.vf_q, _rnd(rw[0], k.r_shift)), max(k.vf_q, _rnd(rw[1], k.r_shift))),
            "q31")
    row("delta_q * (w - min(a, w)) + w/2", (0, k.delta_q * w[1] + (w[1] >> 1)), "q63")
    b = row("b = num / w (unsigned)", (0, k.delta_q), "q31")
    s1 = row("p + min(y1, 0)", (min(y1[0], 0), max(v[1], 0)), "q31")
    s2 = row("n + max(y1, 0)", (min(v[0], 0), max(y1[1], 0)), "q31")
    th1 = row("th1 = p + min(y1, 0) + b", (s1[0], s1[1] + b[1]), "q31", "add_q31 saturates, counter th1")
    th2 = row("th2 = n + max(y1, 0) - b", (s2[0] - b[1], s2[1]), "q31", "add_q31 saturates, counter th2")
    return th1, th2


def summary(rows: list[Row]) -> dict:
    """JSON-ready result: every row, which ones can exceed their width, and whether all are handled."""
    return {"ok": all(r.ok for r in rows),
            "exceeding": [{"op": r.op, "handled_by": r.handled} for r in rows if not r.fits],
            "rows": [{"op": r.op, "lo": r.lo, "hi": r.hi, "width": r.width, "fits": r.fits,
                      "handled_by": r.handled} for r in rows]}
