"""The integer board over a batch axis: numpy int64, bit-identical to :func:`firmware_model.board_q.board_step`.

For equivalence sweeps only (the firmware and the board node use the scalar
step).  Every helper here is the array twin of one scalar helper in
:mod:`firmware_model.fixedpoint`, with the same rounding and saturation:
numpy's int64 arithmetic wraps silently, so each operation that could leave
its width either provably cannot (the ranges :func:`compile_board` guarantees,
stated at the call) or is saturated explicitly (:func:`add_sat_q63_v`).
"""
from __future__ import annotations

import numpy as np

from .board_q import COUNTERS, BoardCoeffs
from .design import COMP_BIAS, COMP_CROSS, COMP_CROSSFADE, COMP_ENVFADE, COMP_FADE

__all__ = ["ssat32_v", "add_sat_q63_v", "rshift_rnd_q63_v", "wrap_diff_counts_v", "BatchStateQ", "batch_init",
           "batch_step", "batch_run"]

_I32_MIN, _I32_MAX = -(1 << 31), (1 << 31) - 1
_I64_MIN, _I64_MAX = np.iinfo(np.int64).min, np.iinfo(np.int64).max
_IDX = {c: i for i, c in enumerate(COUNTERS)}


def ssat32_v(x: np.ndarray) -> np.ndarray:
    """Saturate int64 values to q31 (twin of ``ssat32``)."""
    return np.clip(x, _I32_MIN, _I32_MAX)


def add_sat_q63_v(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """q63 + q63 saturated (twin of ``add_sat_q63``): detects the wrap of numpy's int64 add."""
    with np.errstate(over="ignore"):
        s = a + b
    ovf = ((a ^ s) & (b ^ s)) < 0
    if ovf.any():
        s = np.where(ovf, np.where(a < 0, _I64_MIN, _I64_MAX), s)
    return s


def rshift_rnd_q63_v(x: np.ndarray, n: int) -> np.ndarray:
    """Round half up right shift, ``(x >> n) + ((x >> (n-1)) & 1)`` (twin of ``rshift_rnd_q63``)."""
    return (x >> n) + ((x >> (n - 1)) & 1)


def wrap_diff_counts_v(a: np.ndarray, b: np.ndarray, bits: int) -> np.ndarray:
    """(a - b) mod 2^bits in [-2^(bits-1), 2^(bits-1)) for q31 operands (twin of ``wrap_diff_counts``)."""
    h = 1 << (bits - 1)
    return ((a - b + h) & ((1 << bits) - 1)) - h


class BatchStateQ:
    """States of B boards (int64 arrays of shape (B,)) and counters (B, len(COUNTERS))."""

    def __init__(self, batch: int):
        z = lambda: np.zeros(batch, dtype=np.int64)      # noqa: E731
        self.x_acc, self.acc1, self.acc2, self.y1, self.y2 = z(), z(), z(), z(), z()
        self.theta, self.v, self.th1, self.th2 = z(), z(), z(), z()
        self.counters = np.zeros((batch, len(COUNTERS)), dtype=np.int64)

    def counter(self, name: str) -> np.ndarray:
        return self.counters[:, _IDX[name]]


def batch_init(coeffs: BoardCoeffs, batch: int) -> BatchStateQ:
    """B boards at rest."""
    return BatchStateQ(batch)


def _lag_v(acc, y, a_q, shift, x):
    e = x - y                                   # |e| <= a_max_q (sign structure): no q31 saturation possible
    e_s = ssat32_v(e)
    acc_n = add_sat_q63_v(acc, a_q * e_s)       # |a_q e| <= 2^62
    y_n = ssat32_v(rshift_rnd_q63_v(acc_n, shift))
    return acc_n, y_n, (e_s != e), (acc_n != acc + a_q * e_s)


def _bitlen_v(w: np.ndarray) -> np.ndarray:
    """int.bit_length of non-negative int64 values < 2^62 (exact: by comparison, not through floats)."""
    n = np.zeros_like(w)
    for j in range(62):
        n += (w >> j) > 0
    return n


def _crossfade_v(st: BatchStateQ, k: BoardCoeffs, v: np.ndarray, cnt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """crossfade (twin of board_q._crossfade): lag1 on v, the peak envelope in lag2, the adaptive-width bias."""
    a = np.minimum(np.abs(v), _I32_MAX)
    st.acc1, st.y1, es, as_ = _lag_v(st.acc1, st.y1, k.a1_q, k.a1_shift, v)
    cnt[:, _IDX["e1"]] += es
    cnt[:, _IDX["acc1"]] += as_
    acc2, e, _, _ = _lag_v(st.acc2, st.y2, k.ae_q, k.ae_shift, np.zeros_like(v))
    up = a > e
    st.acc2 = np.where(up, a << k.ae_shift, acc2)
    st.y2 = np.where(up, a, e)
    w = np.maximum(rshift_rnd_q63_v(k.r_q * st.y2, k.r_shift), k.vf_q)          # r_q y2 < 2^62
    s = np.maximum(_bitlen_v(w) - 15, 0)
    u = (((w - np.minimum(a, w)) >> s) << 16) // (w >> s)                       # [0, 2^16], all >= 0
    b = rshift_rnd_q63_v(k.delta_q * u, 16)
    s1 = np.maximum(v, 0) + np.minimum(st.y1, 0)
    s2 = np.minimum(v, 0) + np.maximum(st.y1, 0)
    return s1 + b, s2 - b


def batch_step(st: BatchStateQ, k: BoardCoeffs, phi_c: np.ndarray, phi_l: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One period of B boards; int64 arrays in (any values), int64 speed words out."""
    phi_c = np.asarray(phi_c, dtype=np.int64)
    phi_l = np.asarray(phi_l, dtype=np.int64)
    cnt = st.counters
    c = ssat32_v(phi_c)
    cnt[:, _IDX["phi_c"]] += c != phi_c
    l = np.clip(phi_l, 0, k.enc_max)
    cnt[:, _IDX["phi_l"]] += l != phi_l
    theta = wrap_diff_counts_v(c, l, k.bits)
    x = rshift_rnd_q63_v(st.x_acc, k.x_to_a)
    ta = ssat32_v(theta << k.frac)
    u = ta + x
    v = ssat32_v(u)
    cnt[:, _IDX["v"]] += v != u
    xa = add_sat_q63_v(st.x_acc, k.ki_q * theta)
    xc = np.clip(xa, -k.x_max_q, k.x_max_q)
    cnt[:, _IDX["x"]] += xc != xa
    st.x_acc = xc
    if k.mode == COMP_CROSS:
        p = np.maximum(v, 0)
        n = np.minimum(v, 0)
        st.acc1, st.y1, es, as_ = _lag_v(st.acc1, st.y1, k.a1_q, k.a1_shift, n)
        cnt[:, _IDX["e1"]] += es
        cnt[:, _IDX["acc1"]] += as_
        st.acc2, st.y2, es, as_ = _lag_v(st.acc2, st.y2, k.a2_q, k.a2_shift, p)
        cnt[:, _IDX["e2"]] += es
        cnt[:, _IDX["acc2"]] += as_
        u1, u2 = p + st.y1, n + st.y2
    elif k.mode == COMP_BIAS:
        u1, u2 = v + k.delta_q, v - k.delta_q
    elif k.mode in (COMP_FADE, COMP_ENVFADE):
        a = np.minimum(np.abs(v), _I32_MAX)                  # abs_q31 (saturating)
        if k.mode == COMP_ENVFADE:
            st.acc1, st.y1, es, as_ = _lag_v(st.acc1, st.y1, k.af_q, k.af_shift, a)
            cnt[:, _IDX["e1"]] += es
            cnt[:, _IDX["acc1"]] += as_
            a = st.y1
        b = rshift_rnd_q63_v(k.kf_q * (k.vf_q - np.minimum(a, k.vf_q)), k.kf_shift)   # 0 <= kf_q vf_q < 2^62
        u1, u2 = v + b, v - b
    elif k.mode == COMP_CROSSFADE:
        u1, u2 = _crossfade_v(st, k, v, cnt)
    else:
        u1 = u2 = v
    th1, th2 = ssat32_v(u1), ssat32_v(u2)
    if k.mode != 0:
        cnt[:, _IDX["th1"]] += th1 != u1
        cnt[:, _IDX["th2"]] += th2 != u2
    r1 = rshift_rnd_q63_v(k.gain_q * th1, k.gain_shift)      # |gain_q th| < 2^62
    r2 = rshift_rnd_q63_v(k.gain_q * th2, k.gain_shift)
    w1 = np.clip(r1, -k.word_max, k.word_max)
    w2 = np.clip(r2, -k.word_max, k.word_max)
    cnt[:, _IDX["w1"]] += w1 != r1
    cnt[:, _IDX["w2"]] += w2 != r2
    st.theta, st.v, st.th1, st.th2 = theta, v, th1, th2
    return w1, w2


def batch_run(coeffs: BoardCoeffs, phi_c: np.ndarray, phi_l: np.ndarray, record=("w1", "w2")) -> dict:
    """Run B boards from init over (n, B) input arrays; returns the recorded signals as (n, B) arrays."""
    phi_c = np.asarray(phi_c, dtype=np.int64)
    phi_l = np.asarray(phi_l, dtype=np.int64)
    if phi_c.ndim == 1:
        phi_c, phi_l = phi_c[:, None], phi_l[:, None]
    n, B = phi_c.shape
    st = batch_init(coeffs, B)
    out = {r: np.empty((n, B), dtype=np.int64) for r in record}
    for i in range(n):
        w1, w2 = batch_step(st, coeffs, phi_c[i], phi_l[i])
        for r in record:
            out[r][i] = w1 if r == "w1" else w2 if r == "w2" else getattr(st, r)
    out["state"] = st
    return out
