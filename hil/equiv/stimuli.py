"""Open-loop stimuli: the input sequences both boards are fed in the open-loop equivalence.

A stimulus is a guidance sequence c (multi-turn int32 counts, wrapping like the host's int32)
and a load-encoder sequence l (raw counts, ``bits`` wide), built from a chosen dynamic error
theta as l = (c - theta) mod 2^b (:func:`from_error`).  :func:`open_loop_stimuli` covers
harmonics, steps, ramps, a chirp, reversal-heavy random walks and values near every range limit.
The golden vectors (:mod:`hil.equiv.vectors`) are built from the same sequences.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.params import Params

__all__ = ["Stimulus", "int32_wrap", "from_error", "open_loop_stimuli", "LEVEL_STEPS"]

#: samples per stimulus for each level
LEVEL_STEPS = {"quick": 1500, "default": 4000, "full": 20000}


@dataclass
class Stimulus:
    """Open-loop input sequences: guidance c (multi-turn int32 counts) and load encoder l (raw counts)."""
    name: str
    c: np.ndarray
    l: np.ndarray


def int32_wrap(x: np.ndarray) -> np.ndarray:
    """Multi-turn guidance as the host sends it: an int32 that wraps around (2^b divides 2^32)."""
    return ((np.asarray(x, dtype=np.int64) + (1 << 31)) % (1 << 32)) - (1 << 31)


def from_error(name: str, c: np.ndarray, theta: np.ndarray, bits: int) -> Stimulus:
    """The stimulus with guidance c and dynamic error theta [counts]: l = (c - theta) mod 2^bits.

    Raises ValueError if |theta| > 2^(bits-1) - 1 (the exact half-turn tie is excluded).
    """
    c = int32_wrap(c)
    theta = np.asarray(theta, dtype=np.int64)
    half = 1 << (bits - 1)
    if np.any(theta < -half + 1) or np.any(theta > half - 1):
        raise ValueError(f"stimulus {name}: theta beyond +-(2^{bits - 1} - 1) (the exact half-turn tie is "
                         f"excluded: its float wrap is ill-conditioned, see docs/fixed-point.md)")
    l = (c - theta) % (1 << bits)
    return Stimulus(name, c, l)


def open_loop_stimuli(params: Params, level: str = "default", seed: int = 1) -> list[Stimulus]:
    """Harmonics (several amplitudes x frequencies), steps, ramps, chirps, reversal-heavy random
    walks and values near every range limit.  ``level`` in quick | default | full sets the length."""
    bits = params.interface.load_encoder_bits
    n = LEVEL_STEPS[level]
    t = np.arange(n) * params.controller.Ts
    cpr = (1 << bits) / (2 * math.pi)
    rng = np.random.default_rng(seed)
    g = params.guidance
    guid = np.round(g.amplitude * np.sin(g.omega_rad_s * t) * cpr).astype(np.int64)
    return (_harmonics(guid, t, bits, level) + _shapes(guid, t, params.controller.Ts, bits)
            + _random_walks(guid, n, bits, rng, 1 if level == "quick" else 3) + _limits(n, bits))


def _harmonics(guid: np.ndarray, t: np.ndarray, bits: int, level: str) -> list[Stimulus]:
    """theta = A sin(w t) for A in counts, w in rad/s, on the guidance three turns up."""
    amps = (500, 5000, 50000) if level != "quick" else (500, 50000)
    freqs = (0.2, 5.0, 50.0) if level != "quick" else (0.2, 50.0)
    out = []
    for A in amps:
        for w in freqs:
            th = np.round(A * np.sin(w * t)).astype(np.int64)
            out.append(from_error(f"harmonic A={A} w={w}", guid + 3 * (1 << bits), th, bits))
    return out


def _shapes(guid: np.ndarray, t: np.ndarray, Ts: float, bits: int) -> list[Stimulus]:
    """Steps (both signs, small and large, through zero), a triangle ramp of +-60000 counts, a chirp."""
    n = len(t)
    seq = np.array([0, 1000, -1000, 50000, -50000, 7, -7, 0, 200000, -200000])
    out = [from_error("steps", guid, seq[(np.arange(n) * len(seq)) // n], bits)]
    tri = 60000 * (2 * np.abs(2 * (t / (n * Ts / 3) % 1.0) - 1.0) - 1.0)
    out.append(from_error("ramps", guid - 5 * (1 << bits), np.round(tri).astype(np.int64), bits))
    w0, w1 = 0.1, 100.0                                          # chirp 0.1 .. 100 rad/s
    ph = w0 * t + (w1 - w0) * t ** 2 / (2 * t[-1])
    out.append(from_error("chirp", guid, np.round(5000 * np.sin(ph)).astype(np.int64), bits))
    return out


def _random_walks(guid: np.ndarray, n: int, bits: int, rng, count: int) -> list[Stimulus]:
    """Reversal-heavy random walks: the error's velocity flips sign at random (telegraph)."""
    out = []
    for j in range(count):
        flips = rng.random(n) < 0.02
        sign = np.where(np.cumsum(flips) % 2 == 0, 1, -1)
        vel = sign * rng.integers(0, 400, n)
        th = np.clip(np.cumsum(vel), -80000, 80000)
        out.append(from_error(f"random walk {j}", guid + rng.integers(-100, 100) * (1 << bits), th, bits))
    return out


def _limits(n: int, bits: int) -> list[Stimulus]:
    """Near every range limit: |theta| at half a turn - 1, guidance across the int32 wrap, load
    encoder at 0 and 2^b - 1, alternating sign (output clip, integrator clamp both ways)."""
    M, H = 1 << bits, 1 << (bits - 1)
    lim = np.array([H - 1, -(H - 1), H - 2, -(H - 2), 1, -1, 0, H // 2, -(H // 2)])
    th = lim[(np.arange(n) * len(lim)) // n]
    c_wrap = (1 << 31) - 1 - n // 2 + np.arange(n) * 1         # crosses INT32_MAX -> INT32_MIN
    out = [from_error("limits: half turn, int32 wrap", c_wrap, th, bits)]
    c0 = np.where(np.arange(n) % 2 == 0, 0, M - 1)             # guidance such that l = 0 / 2^b-1 exactly
    out.append(from_error("limits: encoder 0 and 2^b-1", c0 + (np.arange(n) % 3 - 1), np.arange(n) % 3 - 1, bits))
    return out
