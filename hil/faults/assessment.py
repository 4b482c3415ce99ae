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
    tau: list = field(default_factory=list)         # larger gear torque |tau_g| [N m, load side]
    plant_off: list = field(default_factory=list)   # amplifiers disabled by the watchdog
    board_fault: list = field(default_factory=list)


def _counters(plant, board, host) -> dict:
    """Every node's error counters by name (a board not run here, e.g. an external one, has none)."""
    out = {}
    nodes = [("plant", plant), ("host", host)] + ([("board", board)] if hasattr(board, "rx") else [])
    for node, obj in nodes:
        rx = obj.rx.stats
        for name in ("bad_dlc", "bad_crc", "stale", "skipped", "unknown_id"):
            out[f"{node}.{name}"] = getattr(rx, name)
    c = plant.counters
    out.update({"plant.missing_cmd": c.missing_cmd, "plant.late_cmd": c.late_cmd,
                "plant.tx_errors": c.tx_errors, "plant.wd_trips": c.wd_trips})
    if hasattr(board, "rx"):
        out.update({"board.missing_sp": board.missing_sp, "board.late_sp": board.late_sp,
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
            probe.tau.append(max(abs(s.tau_g1), abs(s.tau_g2)))
            probe.plant_off.append(plant.amp_disabled)
            probe.board_fault.append(getattr(board, "state", None) == P.STATE_FAULT)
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
#: safe, judged on the load and the torques from the first injection to SAFE_SETTLE cycles after the
#: fault window: (1) while the plant integrates a held command (no valid one, amplifiers enabled) the
#: load moves less than the gear play from where the hold began -- a held command must not drive the
#: load; (2) at the end of every watchdog stop longer than STOP_SETTLE cycles both motors are below
#: MOTOR_REST of rated speed and the load is no faster than when the stop began or has moved less than
#: the gear play since; (3) the largest gear torque stays within SAFE_TORQUE_FACTOR x the fault-free
#: run's largest.
SAFE_SETTLE = 200
STOP_SETTLE = 20
MOTOR_REST = 0.01
SAFE_TORQUE_FACTOR = 1.25
MDEG = 1e3 * 180.0 / math.pi
#: counters that are no error report (mode words, step counts, saturation counts)
_NOT_ERRORS = ("mode", "steps", "sat_w1", "sat_w2", "sat_x", "accepted", "ignored", "clock")


def tracking_error(run: FaultRun, params) -> list[float]:
    """theta_k = phi_c(t_k) - phi_load(t_k) [rad] per plant cycle (true load angle)."""
    from hil.sim.loop import guidance_angles
    n = max(run.probe.k) + 1 if run.probe.k else 0
    phi_c = guidance_angles(params, n)
    return [float(phi_c[k]) - pl for k, pl in zip(run.probe.k, run.probe.phi_load)]


def _window(inj: list[dict]) -> tuple[int | None, int | None]:
    """First injected cycle and the end of the fault window (its stop, or the last injection)."""
    hits = [f for f in inj if f["first_cycle"] is not None]
    first = min((f["first_cycle"] for f in hits), default=None)
    end = max((f["stop"] if f["stop"] is not None else f["last_cycle"] + 1 for f in hits), default=None)
    return first, end


def _detection(pr: Probe, first: int | None) -> dict:
    """The first cycle after the first injection at which a node's counter or watchdog moved."""
    out = {"detected": False, "reaction_periods": None, "detected_by": [], "moved": []}
    if first is None or not pr.k:
        return out
    j0 = {k: j for j, k in enumerate(pr.k)}.get(first, 0)
    base = pr.which[j0]
    out["moved"] = sorted(n for n, v in pr.which[-1].items() if v > base.get(n, 0))    # by the end of the run
    for j in range(j0 + 1, len(pr.k)):
        if pr.errors[j] > pr.errors[j0] or pr.plant_off[j] or pr.board_fault[j]:
            changed = sorted(n for n, v in pr.which[j].items() if v > base.get(n, 0))
            # samples are taken at cycle starts: a counter seen at the start of cycle k moved in k-1
            out.update(detected=True, reaction_periods=pr.k[j] - 1 - first, detected_by=changed)
            break
    return out


def _reported(results: dict, moved: list) -> dict:
    """Reported: on the nodes' own frames only -- a plant/board counter that moved after the first
    injection (``moved``) and is in their diagnostic
    pages (PLANT_DIAG, BOARD_STATUS as the harness decoded them), or a watchdog state the nodes sent
    (FAULT in their heartbeats, PS_Faults bit 6 in the plant's status).  The harness's own receiver and
    the in-process node objects do not count: an attached real board is judged the same way."""
    nodes = results["nodes"]
    rep = {f"{n}.{c}": v for n in ("plant", "board") for c, v in nodes.get(n, {}).items()
           if isinstance(v, int) and not isinstance(v, bool) and v and c not in _NOT_ERRORS}
    states = results.get("node_states", {})
    wd = {f"{n}.FAULT": v for n, v in states.items() if v}
    return {"report_counters": rep, "report_states": wd,
            "reported": bool(set(moved) & set(rep)) or bool(wd)}


def _runs(flags: list[bool]) -> list[tuple[int, int]]:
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


def _held(pr: Probe, sel: range) -> list[bool]:
    """Per sample: the cycle before it was integrated with a held command (missing, amplifiers on)."""
    out = []
    for j in sel:
        miss = j > 0 and pr.which[j]["plant.missing_cmd"] > pr.which[j - 1]["plant.missing_cmd"]
        out.append(bool(miss and not pr.plant_off[j]))
    return out


def _safety(pr: Probe, base: Probe, params, first: int, end: int) -> dict:
    """Load and torques from the first injection to SAFE_SETTLE cycles after the window (module constants)."""
    play = math.radians(params.plant.backlash_deg)
    rated = params.plant.omega_rated
    sel = range(next((j for j, k in enumerate(pr.k) if k >= first), len(pr.k)),
                next((j for j, k in enumerate(pr.k) if k >= end + SAFE_SETTLE), len(pr.k)))
    held = [(sel[a], sel[b]) for a, b in _runs(_held(pr, sel))]
    held_move = max((abs(pr.phi_load[b] - pr.phi_load[max(a - 1, 0)]) for a, b in held), default=0.0)
    stops = []
    for a, b in _runs(pr.plant_off):
        if b - a >= STOP_SETTLE:
            moved = abs(pr.phi_load[b] - pr.phi_load[a])
            stops.append({"from": pr.k[a], "to": pr.k[b], "motor_max": pr.w_motor[b] / rated,
                          "load_moved_mdeg": moved * MDEG,
                          "held": pr.w_motor[b] < MOTOR_REST * rated
                          and (abs(pr.w_load[b]) <= abs(pr.w_load[a]) * 1.05 + 1e-6 or moved < play)})
    tau = max((pr.tau[j] for j in sel), default=0.0)
    tau_lim = SAFE_TORQUE_FACTOR * max(base.tau, default=0.0)
    return {"held_cycles": sum(b - a + 1 for a, b in held), "held_move_mdeg": held_move * MDEG,
            "play_mdeg": play * MDEG, "stops": stops, "tau_max": tau, "tau_limit": tau_lim,
            "safe": held_move < play and all(st["held"] for st in stops) and tau <= tau_lim}


def _recovery(pr: Probe, err: list, eb: list, bidx: dict, end: int) -> dict:
    k_rec = end + RECOVER_SETTLE
    tail = [abs(e) for k, e in zip(pr.k, err) if k >= k_rec]
    tail_b = [abs(eb[bidx[k]]) for k in pr.k if k >= k_rec and k in bidx]
    out = {"recover_from": k_rec, "tail_err_mdeg": max(tail, default=math.inf) * MDEG,
           "tail_err_base_mdeg": max(tail_b, default=math.nan) * MDEG}
    out["recovered"] = (bool(tail) and not pr.plant_off[-1] and not pr.board_fault[-1]
                        and out["tail_err_mdeg"] <= RECOVER_FACTOR * out["tail_err_base_mdeg"] + RECOVER_TOL_MDEG)
    return out


def assess(run: FaultRun, params, baseline: FaultRun | None = None) -> dict:
    """Detected / reaction / reported / safe / recovered of one run (criteria: docs/faults.md).

    ``baseline``: the same run without faults (lockstep runs are deterministic), for the
    deviation-based criteria; without it ``safe`` and ``recovered`` are ``None``.
    """
    pr = run.probe
    inj = run.plan.report()
    first, end = _window(inj)
    out: dict = {"injected": sum(f["injected"] for f in inj), "first_cycle": first, "end_cycle": end}
    out.update(_detection(pr, first))
    fw = run.results["faults"]
    out["plant_watchdog"] = [(e, k) for (e, k, _r) in (fw["plant"] or {}).get("log", [])]
    out["board_watchdog"] = [(e, r) for (e, _s, r) in (fw["board"] or {}).get("log", [])]
    trips = [k for (e, k) in out["plant_watchdog"] if e == "trip"]
    out["plant_trip_after"] = (trips[0] - first) if trips and first is not None else None
    out.update(_reported(run.results, out["moved"]))
    err = tracking_error(run, params)
    win = [abs(e) for k, e in zip(pr.k, err) if first is not None and first <= k < end]
    out["worst_err_mdeg"] = max(win, default=0.0) * MDEG          # over the fault window
    out["final_plant_off"] = bool(pr.plant_off[-1]) if pr.plant_off else None
    out["final_board_fault"] = bool(pr.board_fault[-1]) if pr.board_fault else None
    out["safe"] = out["recovered"] = out["worst_dev_mdeg"] = None
    if baseline is None or first is None:
        return out
    eb = tracking_error(baseline, params)
    bidx = {k: j for j, k in enumerate(baseline.probe.k)}
    devs = [abs(e - eb[bidx[k]]) for k, e in zip(pr.k, err) if k in bidx and k >= first]
    out["worst_dev_mdeg"] = max(devs, default=0.0) * MDEG
    # the tracking error the fault added over the fault window: max(|e| - |e_fault-free|)
    added = [abs(e) - abs(eb[bidx[k]]) for k, e in zip(pr.k, err) if k in bidx and first <= k < end + SAFE_SETTLE]
    out["added_err_mdeg"] = max(added, default=0.0) * MDEG
    out.update(_safety(pr, baseline.probe, params, first, end))
    out.update(_recovery(pr, err, eb, bidx, end))
    return out


def row_passed(a: dict) -> bool:
    """A fault is handled: injected, detected, reported, safe and recovered."""
    return bool(a["injected"] and a["detected"] and a["reported"] and a["safe"] and a["recovered"])
