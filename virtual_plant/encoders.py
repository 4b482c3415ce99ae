"""Encoders: quantise angles to the integer counts the board sees.

Pure functions of floats and ints (no numpy, numba-compilable unchanged).
The resolutions are configuration (``hil.params.Interface``) passed in.
"""
from __future__ import annotations

import math

__all__ = ["TWO_PI", "absolute_counts", "incremental_counts"]

TWO_PI = 2.0 * math.pi


def absolute_counts(angle: float, bits: int) -> int:
    """Absolute single-turn encoder: floor(angle / (2 pi / 2^bits)) mod 2^bits, in [0, 2^bits)."""
    m = 1 << bits
    c = int(math.floor(angle * m / TWO_PI))
    return c % m


def incremental_counts(angle: float, counts_per_rev: int) -> int:
    """Incremental encoder (multi-turn, signed, zero at start): floor(angle / (2 pi / counts_per_rev))."""
    return int(math.floor(angle * counts_per_rev / TWO_PI))
