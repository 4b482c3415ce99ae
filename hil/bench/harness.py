"""The harness's entry points: a run in one process, with processes, or attached to a bus.

Each is a short call of the one runner :func:`hil.bench.runner.run_bench`:

- :func:`run_in_process`: all three nodes as threads on python-can's ``virtual`` bus (the demo);
- :func:`run_subprocesses`: plant and board as ``backlash-hil plant/board`` processes over a
  loopback transport (``udp_loopback`` by default, or the python-can-remote hub);
- :func:`run_attached`: nodes or a real board already on a bus.

The pieces live in their own modules and are re-exported here: the host node
(:mod:`hil.bench.host`), the analysis and verdict (:mod:`hil.bench.analysis`) and the runner
(:mod:`hil.bench.runner`).
"""
from __future__ import annotations

import threading
from pathlib import Path

from hil.bench.analysis import RX_ERRORS, analyze, bus_timing, node_counters, shadow_check, status_trace
from hil.bench.host import Host
from hil.bench.record import BenchError, HostRecord
from hil.bench.runner import (TRANSPORTS, Attached, BenchResult, Processes, Threads, node_command, read_stats,
                              run_bench)
from hil.params import Params

__all__ = ["BenchError", "BenchResult", "Host", "HostRecord", "RX_ERRORS", "TRANSPORTS", "analyze", "bus_timing",
           "node_command", "node_counters", "read_stats", "run_attached", "run_in_process", "run_subprocesses",
           "shadow_check", "status_trace"]


def run_in_process(params: Params, out_dir: str | Path = ".", *, clock: str = "lockstep",
                   n_cycles: int | None = None, lead: int = 4, record: bool = True, report: bool = True,
                   channel: str | None = None, status_every: int | None = None,
                   stop_event: threading.Event | None = None, max_miss_rate: float = 1e-3,
                   interface: str = "virtual", bus_kwargs: dict | None = None,
                   bus_wrapper=None, board_factory=None, rt_priority: int | None = None,
                   poll_s: float | None = None, progress=None, log_files=None, secoc_key=None) -> BenchResult:
    """All three nodes as threads of this process on one python-can bus (default ``virtual``).

    Hooks for fault injection: ``bus_wrapper(bus, role)`` may wrap each node's bus
    (role "plant", "board" or "host") in anything with python-can's send/recv/shutdown;
    ``board_factory(bus, params, **kw)`` replaces :class:`hil.bench.board_node.BoardNode` (a faulty board).
    ``secoc_key``: a :class:`hil.wire.secoc.KeyFile`: authenticated run control on all three nodes.
    """
    node_kw = (lambda: {"secoc": secoc_key.secoc()}) if secoc_key is not None else dict
    topo = Threads(interface, channel, bus_kwargs, bus_wrapper=bus_wrapper, board_factory=board_factory,
                   rt_priority=rt_priority, status_every=status_every, plant_kw=node_kw(), board_kw=node_kw())
    return run_bench(params, topo, out_dir, clock=clock, n_cycles=n_cycles, lead=lead, record=record,
                     report=report, stop_event=stop_event, max_miss_rate=max_miss_rate, poll_s=poll_s,
                     progress=progress, log_files=log_files, host_kw=_secoc_host_kw(secoc_key))


def run_attached(bus, params: Params, out_dir: str | Path = ".", *, clock: str = "lockstep",
                 n_cycles: int | None = None, lead: int = 4, record: bool = True, report: bool = True,
                 stop_event: threading.Event | None = None, plant_stats_path: str | Path | None = None,
                 max_miss_rate: float = 1e-3, start_timeout: float = 20.0, progress=None,
                 log_files=None, secoc_key=None) -> BenchResult:
    """Drive nodes already on ``bus`` (any python-can bus; a real board too).  ``secoc_key``: a
    :class:`hil.wire.secoc.KeyFile`, the host then sends authenticated run control."""
    topo = Attached(bus, plant_stats_path=plant_stats_path, start_timeout=start_timeout)
    return run_bench(params, topo, out_dir, clock=clock, n_cycles=n_cycles, lead=lead, record=record,
                     report=report, stop_event=stop_event, max_miss_rate=max_miss_rate, progress=progress,
                     log_files=log_files, host_kw=_secoc_host_kw(secoc_key))


def _secoc_host_kw(secoc_key) -> dict | None:
    return {"secoc": secoc_key.secoc()} if secoc_key is not None else None


def run_subprocesses(params: Params, out_dir: str | Path = ".", *, clock: str = "lockstep",
                     n_cycles: int | None = None, lead: int = 4, record: bool = True, report: bool = True,
                     stop_event: threading.Event | None = None, max_miss_rate: float = 1e-3,
                     status_every: int | None = None, hub_url: str | None = None,
                     rt_priority: int | None = None, transport: str = "udp", progress=None,
                     log_files=None, secoc_key=None) -> BenchResult:
    """Plant and board as separate processes, on a loopback transport (127.0.0.1 only).

    ``transport="udp"``: the hub-less ``udp_loopback`` bus (fastest); ``"hub"``: the
    python-can-remote hub (started here unless ``hub_url`` is given).  Node logs go to
    ``out_dir/plant.log`` and ``out_dir/board.log``; the children die with this process.
    ``secoc_key``: a :class:`hil.wire.secoc.KeyFile`; its path goes to the children (``--secoc-key``).
    """
    topo = Processes(transport, hub_url=hub_url, rt_priority=rt_priority, status_every=status_every,
                     secoc_key_file=secoc_key.path if secoc_key is not None else None)
    return run_bench(params, topo, out_dir, clock=clock, n_cycles=n_cycles, lead=lead, record=record,
                     report=report, stop_event=stop_event, max_miss_rate=max_miss_rate, progress=progress,
                     log_files=log_files, host_kw=_secoc_host_kw(secoc_key))
