"""What the host saw during one run (:class:`HostRecord`), and the error of a run that could not be
carried out (:class:`BenchError`).  Filled by :class:`hil.bench.host.Host`, read by
:mod:`hil.bench.analysis`."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

__all__ = ["BenchError", "HostRecord", "bus_stamp"]


def bus_stamp(msg) -> float:
    """The frame's bus time stamp, or the receive time where the bus gave none usable (NaN, inf, huge)."""
    t = msg.timestamp
    if isinstance(t, (int, float)) and math.isfinite(t) and 0.0 <= t < 2.0 ** 32:
        return t
    return time.time()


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
    sp_late: dict = field(default_factory=dict)      # realtime: cycle -> periods late its setpoint was sent (>= 8)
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
