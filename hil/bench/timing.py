"""Timing samples of the realtime plant and their summaries (min / mean / p99 / max)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["PlantTiming", "summary"]


@dataclass
class PlantTiming:
    """Raw realtime timing samples [s] (perf_counter)."""
    fb_t: list = field(default_factory=list)        # FB send times
    lateness: list = field(default_factory=list)    # FB send time - scheduled t_k
    turnaround: list = field(default_factory=list)  # command arrival - FB send of its cycle


def summary(values, scale: float = 1e6) -> dict:
    """min/mean/p99/max of ``values`` times ``scale`` (default: s -> us); empty -> NaNs."""
    if not values:
        return {"n": 0, "min": math.nan, "mean": math.nan, "p99": math.nan, "max": math.nan}
    v = sorted(values)
    n = len(v)
    p99 = v[min(n - 1, int(math.ceil(0.99 * n)) - 1)]
    return {"n": n, "min": v[0] * scale, "mean": sum(v) / n * scale, "p99": p99 * scale, "max": v[-1] * scale}

