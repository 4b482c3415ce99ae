"""Judging one fault run against the fault-free baseline: detected, reported, safe, recovered.

A :class:`Probe` samples every node's counters and the plant's true state at the start of
every cycle (in the plant's thread); :func:`assess` turns a :class:`FaultRun` into the
verdicts (criteria: docs/faults.md) and :func:`row_passed` says whether a fault was handled.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from hil.faults.injection import FaultPlan
from hil.wire import protocol as P

__all__ = ["FaultRun", "Probe", "ProbeHook", "assess", "row_passed", "tracking_error"]


@dataclass
class Probe:
    """Per-cycle samples taken at the start of every cycle (in the plant's thread)."""
    k: list = field(default_factory=list)
    errors: list = field(default_factory=list)      # sum of every node's error counters
    which: list = field(default_factory=list)       # the counters, by name (for attribution)
    phi_load: list = field(default_factory=list)    # true load angle [rad]
    w_load: list = field(default_factory=list)      # true load speed [rad/s]
    w_ref: list = field(default_factory=list)       # larger applied speed reference |w| [rad/s, motor]
    w_motor: list = field(default_factory=list)     # larger motor speed |w_m| [rad/s]
    plant_off: list = field(default_factory=list)   # amplifiers disabled by the watchdog
    board_fault: list = field(default_factory=list)


def _counters(plant, board, host) -> dict:
    out = {}
    for node, rx in (("plant", plant.rx.stats), ("board", board.rx.stats), ("host", host.rx.stats)):
        for name in ("bad_dlc", "bad_crc", "stale", "skipped", "unknown_id"):
            out[f"{node}.{name}"] = getattr(rx, name)
    c = plant.counters
    out.update({"plant.missing_cmd": c.missing_cmd, "plant.late_cmd": c.late_cmd,
                "plant.tx_errors": c.tx_errors, "plant.wd_trips": c.wd_trips,
                "board.missing_sp": board.missing_sp, "board.late_sp": board.late_sp,
                "board.tx_errors": board.tx_errors, "board.wd_trips": board.wd_trips})
    return out


@dataclass
class FaultRun:
    plan: FaultPlan
    results: dict            # hil.bench.harness.analyze(...) plus "faults" and "assessment"
    probe: Probe
    record: object

    @property
    def assessment(self) -> dict:
        return self.results["assessment"]


class ProbeHook:
    """A :func:`hil.bench.runner.run_bench` hook: the probe samples at every cycle start of the plant."""

    def __init__(self, probe: Probe, clock):
        self.probe, self.clock = probe, clock

    def start(self, started) -> None:
        plant, board, host, probe = started.plant, started.board, started.host, self.probe

        def sample(k, msg):
            s = plant.plant.sample()
            c = _counters(plant, board, host)
            probe.k.append(k)
            probe.which.append(c)
            probe.errors.append(sum(c.values()))
            probe.phi_load.append(s.phi_load)
            probe.w_load.append(s.w_load)
            w = plant.plant.w_ref
            probe.w_ref.append(max(abs(w[0]), abs(w[1])))
            probe.w_motor.append(max(abs(s.w_m1), abs(s.w_m2)))
            probe.plant_off.append(plant.amp_disabled)
            probe.board_fault.append(board.state == P.STATE_FAULT)
        self.clock.probe = sample

    def stop(self) -> None:
        self.clock.probe = None


#: recovered: from RECOVER_SETTLE cycles after the fault window to the end of the run, the largest
#: tracking error is within RECOVER_FACTOR x the fault-free run's largest over the same cycles plus
#: RECOVER_TOL_MDEG, and neither watchdog holds.  (Not cycle by cycle: the fault-free loop itself
#: limit-cycles in the backlash, and a fault shifts the phase of that oscillation for good.)
RECOVER_SETTLE = 1200
RECOVER_FACTOR = 1.1
RECOVER_TOL_MDEG = 2.0
#: safe: the applied speed references never exceed the fault-free run's largest by more than this factor
RUNAWAY_FACTOR = 1.25
#: safe: at the end of every watchdog stop longer than STOP_SETTLE cycles both motors are below
#: MOTOR_REST of rated speed, and the load is either no faster than when the stop began (nothing
#: drives it: the antenna's inertia coasts on, braked by friction and the stopped motors) or has moved
#: less than the gear play since (elastic energy in the gears may still nudge it)
STOP_SETTLE = 20
MOTOR_REST = 0.01
MDEG = 1e3 * 180.0 / math.pi


def tracking_error(run: FaultRun, params) -> list[float]:
    """theta_k = phi_c(t_k) - phi_load(t_k) [rad] per plant cycle (true load angle)."""
    from hil.sim.loop import guidance_angles
    n = max(run.probe.k) + 1 if run.probe.k else 0
    phi_c = guidance_angles(params, n)
    return [float(phi_c[k]) - pl for k, pl in zip(run.probe.k, run.probe.phi_load)]


def _stops(flags: list[bool]) -> list[tuple[int, int]]:
    """(first, last) sample indices of each run of True."""
    out, start = [], None
    for j, f in enumerate(flags):
        if f and start is None:
            start = j
        elif not f and start is not None:
            out.append((start, j - 1))
            start = None
    if start is not None:
        out.append((start, len(flags) - 1))
    return out


def assess(run: FaultRun, params, baseline: FaultRun | None = None) -> dict:
    """Detected / reaction / reported / safe / recovered of one run (criteria: docs/faults.md).

    ``baseline``: the same run without faults (lockstep runs are deterministic), for the
    deviation-based criteria; without it ``safe`` and ``recovered`` are ``None``.
    """
    pr = run.probe
    inj = run.plan.report()
    hits = [f for f in inj if f["first_cycle"] is not None]
    first = min((f["first_cycle"] for f in hits), default=None)
    end_fault = max((f["stop"] if f["stop"] is not None else f["last_cycle"] for f in hits), default=None)
    out: dict = {"injected": sum(f["injected"] for f in inj), "first_cycle": first, "end_cycle": end_fault,
                 "detected": False, "reaction_periods": None, "detected_by": []}
    idx = {k: j for j, k in enumerate(pr.k)}
    j0 = idx.get(first, 0) if first is not None else 0
    if first is not None:
        base = pr.which[j0]
        for j in range(j0 + 1, len(pr.k)):
            if pr.errors[j] > pr.errors[j0] or pr.plant_off[j] or pr.board_fault[j]:
                changed = sorted(n for n, v in pr.which[j].items() if v > base.get(n, 0))
                # samples are taken at cycle starts: a counter seen at the start of cycle k moved in k-1
                out.update(detected=True, reaction_periods=pr.k[j] - 1 - first, detected_by=changed)
                break
    fw = run.results["faults"]
    out["plant_watchdog"] = [(e, k) for (e, k, _r) in fw["plant"]["log"]]
    out["board_watchdog"] = [(e, r) for (e, _s, r) in fw["board"]["log"]]
    trips = [k for (e, k) in out["plant_watchdog"] if e == "trip"]
    out["plant_trip_after"] = (trips[0] - first) if trips and first is not None else None
    # reported: the detecting counters are in the harness report (the nodes' diagnostic frames as
    # the harness decoded them, results["nodes"]), or a watchdog event is (results["faults"])
    nodes = run.results["nodes"]
    rep = {f"{n}.{c}": v for n, d in nodes.items() for c, v in d.items()
           if isinstance(v, int) and not isinstance(v, bool) and v
           and c not in ("mode", "steps", "sat_w1", "sat_w2", "sat_x", "accepted", "ignored")}
    out["report_counters"] = rep
    out["reported"] = bool(set(out["detected_by"]) & set(rep)) or bool(fw["plant"]["log"] or fw["board"]["log"])
    err = tracking_error(run, params)
    after = [abs(e) for e in err[j0:]] or [0.0]
    out["worst_err_mdeg"] = max(after) * MDEG
    out["final_plant_off"] = bool(pr.plant_off[-1]) if pr.plant_off else None
    out["final_board_fault"] = bool(pr.board_fault[-1]) if pr.board_fault else None
    # the watchdog stops: motors at rest, load within the backlash
    omega_rated = params.plant.omega_rated
    backlash = math.radians(params.plant.backlash_deg)
    stops = []
    for a, b in _stops(pr.plant_off):
        if b - a >= STOP_SETTLE:
            stops.append({"from": pr.k[a], "to": pr.k[b], "motor_max": pr.w_motor[b] / omega_rated,
                          "load_moved_mdeg": abs(pr.phi_load[b] - pr.phi_load[a]) * MDEG,
                          "w_load_start": pr.w_load[a], "w_load_end": pr.w_load[b],
                          "held": pr.w_motor[b] < MOTOR_REST * omega_rated
                          and (abs(pr.w_load[b]) <= abs(pr.w_load[a]) * 1.05 + 1e-6
                               or abs(pr.phi_load[b] - pr.phi_load[a]) < backlash)})
    out["stops"] = stops
    out["w_ref_max"] = max(pr.w_ref[j0:], default=0.0)
    out["safe"] = out["recovered"] = out["worst_dev_mdeg"] = None
    if baseline is not None:
        eb = tracking_error(baseline, params)
        bidx = {k: j for j, k in enumerate(baseline.probe.k)}
        devs = [abs(e - eb[bidx[k]]) for k, e in zip(pr.k, err) if k in bidx and k >= (first or 0)]
        out["worst_dev_mdeg"] = max(devs, default=0.0) * MDEG
        wb = max(baseline.probe.w_ref[j0:], default=0.0)
        out["safe"] = out["w_ref_max"] <= RUNAWAY_FACTOR * wb and all(s["held"] for s in stops)
        k_rec = (end_fault or 0) + RECOVER_SETTLE
        tail = [abs(e) for k, e in zip(pr.k, err) if k >= k_rec]
        tail_b = [abs(eb[bidx[k]]) for k in pr.k if k >= k_rec and k in bidx]
        out["recover_from"] = k_rec
        out["tail_err_mdeg"] = max(tail, default=math.inf) * MDEG
        out["tail_err_base_mdeg"] = max(tail_b, default=math.nan) * MDEG
        out["recovered"] = (bool(tail) and not out["final_plant_off"] and not out["final_board_fault"]
                            and out["tail_err_mdeg"] <= RECOVER_FACTOR * out["tail_err_base_mdeg"]
                            + RECOVER_TOL_MDEG)
    return out


def row_passed(a: dict) -> bool:
    """A fault is handled: injected, detected, reported, safe and recovered."""
    return bool(a["injected"] and a["detected"] and a["reported"] and a["safe"] and a["recovered"])
