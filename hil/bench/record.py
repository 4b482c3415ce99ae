"""What the host saw during one run (:class:`HostRecord`), and the error of a run that could not be
carried out (:class:`BenchError`).  Filled by :class:`hil.bench.host.Host`, read by
:mod:`hil.bench.analysis`."""
from __future__ import annotations

import bisect
import math
import time
from dataclasses import dataclass, field

__all__ = ["BenchError", "HostRecord", "bus_stamp", "late_setpoints"]


def bus_stamp(msg) -> float:
    """The frame's bus time stamp, or the receive time where the bus gave none usable (NaN, inf, huge)."""
    t = msg.timestamp
    if isinstance(t, (int, float)) and math.isfinite(t) and 0.0 <= t < 2.0 ** 32:
        return t
    return time.time()


def late_setpoints(fb: dict, sent_at: dict, late_then: dict, min_late: int) -> dict:
    """The setpoints sent ``min_late`` or more periods after their cycle: cycle -> periods late.

    ``late_then``: as the host judged at each send; ``sent_at``: cycle -> time [s] its send returned.
    A setpoint reached the bus before that time, so the feedback frames stamped earlier (``fb``:
    cycle -> (counts, time stamp); the stamp is taken when the frame is sent) bound the plant's cycle
    when it got there from above: the larger of the two judgements is kept."""
    out = dict(late_then)
    if not sent_at or not fb:
        return out
    stamps = sorted((ts, k) for k, (_v, ts) in fb.items())
    ts_sorted = [t for t, _k in stamps]
    k_max, best = [], -1
    for _t, k in stamps:
        best = max(best, k)
        k_max.append(best)
    for c, t in sent_at.items():
        i = bisect.bisect_right(ts_sorted, t)
        late = (k_max[i - 1] - c) if i else -1
        if late >= min_late and late > out.get(c, -1):
            out[c] = late
    return out


class BenchError(RuntimeError):
    """The run could not be carried out (no nodes on the bus, the bus stalled, ...)."""


@dataclass
class HostRecord:
    """What the host saw during one run.

    Cycle indices k are unwrapped from the 4-bit tags and re-anchored on the 16-bit
    ``PS_Cycle`` of ``PLANT_STATUS`` page 0 (see :meth:`hil.bench.host.Host._reanchor`).
    """
    n_cycles: int
    setpoints: list                                  # phi_c counts streamed, index k
    fb: dict = field(default_factory=dict)           # k -> (load counts, bus timestamp)
    cmd: list = field(default_factory=list)          # (k, w1, w2, flags, bus timestamp)
    status: list = field(default_factory=list)       # (k_snap, i1, i2, u1, u2, w_load, tau1, tau2, faults)
    plant_diag: dict = field(default_factory=dict)   # page -> values (latest)
    board_status: dict = field(default_factory=dict)
    rx: dict = field(default_factory=dict)           # the host's own receive counters
    frames: int = 0
    t_start: float = math.nan
    t_end: float = math.nan
    aborted: str | None = None
    sp_skipped: int = 0                              # realtime: setpoints not sent, their cycle had passed
    sp_late: dict = field(default_factory=dict)      # cycle -> periods late its setpoint was sent (>= 8)
    plant_state: int | None = None
    board_state: int | None = None
    # cycles whose streamed setpoint is not the guidance's: after a re-anchor, the setpoints streamed
    # under the lost count (k -> counts the board received for cycle k)
    sp_streamed: dict = field(default_factory=dict)
    reanchors: list = field(default_factory=list)     # (cycle of the gap, cycles lost, at PS_Cycle)
    # commands filed on the latest of several cycles their tag allows (hil.bench.command_cycles.Jump)
    cmd_jumps: list = field(default_factory=list)     # {cycle, moved_back, earlier_candidates}
    reanchors_refused: list = field(default_factory=list)   # (host cycle, cycles claimed, PS_Cycle): no silence
    # watchdog states the nodes reported in their own frames: FAULT heartbeats, PS_Faults amplifiers off
    fault_reports: dict = field(default_factory=lambda: {"plant": 0, "board": 0})
