"""The fault campaign: one lockstep bench run per fault, each judged against the fault-free baseline.

:func:`run_fault` runs one lockstep bench run with a plan (plant, board and harness as
threads: :func:`hil.bench.runner.run_bench` on a :class:`hil.bench.runner.Threads` topology
whose buses are wrapped in :class:`hil.faults.injection.FaultyBus`), samples every node's
counters and the plant's state once per cycle, and :func:`hil.faults.assessment.assess` judges
it: detected (which counter, after how many periods), reported (in the nodes' own status
frames), safe (load and torques in the fault window) and recovered.  :func:`campaign` runs the
default set (:func:`default_campaign`) and :func:`format_table` prints it (``backlash-hil
faults``).  The injection (:mod:`hil.faults.injection`) and the assessment
(:mod:`hil.faults.assessment`) are re-exported here.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

from hil.bench.record import BenchError
from hil.bench.runner import Threads, run_bench
from hil.faults.assessment import FaultRun, Probe, ProbeHook, assess, row_passed, tracking_error
from hil.faults.injection import (KINDS, MESSAGE_KINDS, NODES, Babbler, CycleClock, Fault, FaultArm, FaultPlan,
                                  FaultStats, FaultyBus, fault_report)

__all__ = ["Babbler", "CampaignRow", "CycleClock", "Fault", "FaultArm", "FaultPlan", "FaultRun", "FaultStats",
           "FaultyBus", "KINDS", "MESSAGE_KINDS", "NODES", "Probe", "assess", "campaign", "default_campaign",
           "fault_report", "format_table", "row_passed", "run_fault", "tracking_error"]


def run_fault(params, faults, *, n_cycles: int = 2400, seed: int = 1, out_dir: str | Path | None = None,
              interface: str = "virtual", channel: str | None = None, cmd_timeout: float = 0.05,
              sync_timeout: float = 0.005, board_watchdog: int | None = None,
              plant_watchdog: int | None = None, report: bool = False, lead: int = 4,
              baseline: "FaultRun | None" = None, board_factory=None) -> FaultRun:
    """One lockstep run with ``faults`` (a :class:`FaultPlan` or a list of :class:`Fault`).

    Plant, board and harness run as threads, each on its own bus of ``interface``/``channel``
    (default: a private python-can ``virtual`` channel), wrapped in :class:`FaultyBus`.
    ``cmd_timeout`` [s]: how long the lockstep plant waits for a command before it counts
    it missing (short, so a campaign of lost frames stays quick).  ``board_watchdog`` /
    ``plant_watchdog``: watchdog periods (None: ``params.watchdog``).  ``baseline``: the
    fault-free run of the same parameters, for :func:`assess`.  ``board_factory``: another board
    node (``hil.serial.pil.QemuBoardNode``: the firmware on QEMU, ``faults --board qemu-m4``).
    """
    plan = faults if isinstance(faults, FaultPlan) else FaultPlan(faults, seed=seed)
    clock = CycleClock()
    wrappers: dict = {}

    def wrap(bus, role):
        wrappers[role] = FaultyBus(bus, plan, role, clock)
        return wrappers[role]
    topo = Threads(interface, channel or f"faults-{os.getpid()}-{time.monotonic_ns()}", bus_wrapper=wrap,
                   board_factory=board_factory,
                   plant_kw=dict(cmd_timeout=cmd_timeout, watchdog_periods=plant_watchdog),
                   board_kw=dict(sync_timeout=sync_timeout, watchdog_periods=board_watchdog), switch_interval=None)
    probe = Probe()
    hooks = (FaultArm(plan, wrappers, clock, lambda: topo.open_bus(topo.channel), seed), ProbeHook(probe, clock))
    try:
        res = run_bench(params, topo, out_dir if out_dir is not None else ".", clock="lockstep",
                        n_cycles=n_cycles, lead=lead, record=False, report=False,
                        host_kw=dict(stall_timeout=10.0), hooks=hooks)
    except BenchError:
        raise
    except Exception as e:
        raise RuntimeError(f"a node crashed under faults: {e!r}") from e
    run = FaultRun(plan, res.results, probe, res.record)
    res.results["assessment"] = assess(run, params, baseline)
    if report and out_dir is not None:
        from hil.bench.report import write_report
        write_report(res.results, Path(out_dir))
    return run


# ======================================================================== the campaign
def default_campaign(start: int = 600, length: int = 400) -> list[Fault]:
    """Every fault kind, at a rate inside a window or as a burst (see docs/faults.md)."""
    w = dict(start=start, stop=start + length)

    def burst(n):
        return dict(start=start, stop=start + n)
    return [
        Fault("drop", "PLANT_FEEDBACK", rate=0.05, **w),
        Fault("drop", "BOARD_COMMAND", **burst(50)),
        Fault("delay", "BOARD_COMMAND", rate=0.05, delay=2, **w),
        Fault("delay", "PLANT_FEEDBACK", rate=0.05, delay=1, **w),
        Fault("duplicate", "PLANT_FEEDBACK", rate=0.1, **w),
        Fault("duplicate", "BOARD_COMMAND", rate=0.1, **w),
        Fault("reorder", "PLANT_FEEDBACK", rate=0.05, **w),
        Fault("reorder", "BOARD_COMMAND", rate=0.05, **w),
        Fault("corrupt_crc", "PLANT_FEEDBACK", rate=0.05, **w),
        Fault("corrupt_crc", "PLANT_FEEDBACK", **burst(30)),
        Fault("corrupt_crc", "BOARD_COMMAND", rate=0.05, **w),
        Fault("freeze_counter", "BOARD_COMMAND", **burst(30)),
        Fault("jump_counter", "PLANT_FEEDBACK", rate=0.01, **w),
        Fault("wrong_dlc", "HOST_SETPOINT", rate=0.05, **w),
        Fault("wrong_dlc", "PLANT_FEEDBACK", rate=0.05, **w),
        Fault("babble", per_period=20, **burst(200)),
        Fault("bus_off", "board", **burst(100)),
        Fault("bus_off", "plant", **burst(40)),
    ]


@dataclass
class CampaignRow:
    fault: Fault
    assessment: dict
    results: dict

    def as_dict(self) -> dict:
        from hil.bench.report import clean as _clean
        return {"fault": self.fault.describe(), "rate": self.fault.rate_text(), **_clean(self.assessment),
                "checks": self.results["checks"], "faults": _clean(self.results["faults"])}


def campaign(params, faults: list[Fault] | None = None, *, n_cycles: int = 3000, seed: int = 1,
             progress=None, **run_kw) -> tuple[FaultRun, list[CampaignRow]]:
    """The fault-free baseline, then one run per fault (each judged against the baseline)."""
    faults = default_campaign() if faults is None else list(faults)
    base = run_fault(params, [], n_cycles=n_cycles, seed=seed, **run_kw)
    rows = []
    for i, f in enumerate(faults):
        if progress:
            progress(i, len(faults), f)
        r = run_fault(params, [f], n_cycles=n_cycles, seed=seed + i, baseline=base, **run_kw)
        rows.append(CampaignRow(f, r.assessment, r.results))
    return base, rows


def format_table(rows: list[CampaignRow]) -> str:
    head = ("fault", "rate", "inj", "detected (first counter)", "reaction/T", "watchdog", "safe", "recovered",
            "window err/mdeg (+added)", "worst dev/mdeg")
    lines = []
    for r in rows:
        a = r.assessment
        by = a["detected_by"][0] if a["detected_by"] else "-"
        if a["detected"] and len(a["detected_by"]) > 1:
            by += f" +{len(a['detected_by']) - 1}"
        wd = []
        if a["plant_trip_after"] is not None:
            wd.append(f"plant off at +{a['plant_trip_after']}T")
        if any(e == "trip" for e, _ in a["board_watchdog"]):
            wd.append(f"board zero x{sum(1 for e, _ in a['board_watchdog'] if e == 'trip')}")
        yn = {True: "yes", False: "NO", None: "?"}
        lines.append((r.fault.describe(), r.fault.rate_text(), str(a["injected"]),
                      ("yes: " + by) if a["detected"] else "NO",
                      "-" if a["reaction_periods"] is None else str(a["reaction_periods"]),
                      ", ".join(wd) or "-", yn[a["safe"]], yn[a["recovered"]],
                      f"{a['worst_err_mdeg']:.1f}" + (f" (+{max(a['added_err_mdeg'], 0.0):.1f})"
                                                      if a.get("added_err_mdeg") is not None else ""),
                      "-" if a["worst_dev_mdeg"] is None else f"{a['worst_dev_mdeg']:.1f}"))
    widths = [max(len(h), *(len(l[i]) for l in lines)) if lines else len(h) for i, h in enumerate(head)]
    out = ["  ".join(h.ljust(w) for h, w in zip(head, widths)), "  ".join("-" * w for w in widths)]
    out += ["  ".join(c.ljust(w) for c, w in zip(l, widths)) for l in lines]
    ok = sum(row_passed(r.assessment) for r in rows)
    out.append(f"{ok} of {len(rows)} faults detected, reported, safe and recovered")
    return "\n".join(out)
