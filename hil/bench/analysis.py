"""Analysis of one run: the shadows, the drive metrics, the bus timing, the counters and the verdict.

:func:`analyze` turns a :class:`hil.bench.record.HostRecord` into results: the cycle-by-cycle check
of the board's commands against the integer model (exact) and the float reference
(equivalence tolerance), both replayed by :func:`hil.equiv.replay.replay` on exactly the
inputs the board received (the load counts of the feedback a command answers, the setpoint
streamed for that cycle or, when the command says the board held it, the previous one; a
watchdog zero command is replayed as the documented frozen step, a setpoint the host sent late
where the board took it, :func:`late_setpoint_uses`), drive metrics from the
``PLANT_STATUS`` snapshots, bus-observed timing, every node's error counters, and the
verdict (criteria: docs/hil-bench.md).
"""
from __future__ import annotations

import math

import numpy as np

from hil.bench.record import HostRecord
from hil.bench.timing import summary
from hil.params import Params
from hil.sim.loop import SIGNALS, Trace
from hil.wire import protocol as P

__all__ = ["analyze", "board_inputs", "bus_timing", "late_setpoint_uses", "node_counters", "shadow_check", "status_trace",
           "LATE_REACH", "MAX_LATE_USES", "RX_ERRORS"]

#: CMD_Flags bit 3: the board's watchdog zero command (the controller did not step)
CMD_FLAG_WATCHDOG = P.CMD_FLAG_WATCHDOG
RX_ERRORS = ("bad_dlc", "bad_crc", "stale", "skipped", "unknown_id")


def _signed_counts(c: int, bits: int) -> int:
    half = 1 << (bits - 1)
    return c - (1 << bits) if c >= half else c


def board_inputs(rec: HostRecord, late_used: dict | None = None) -> dict:
    """What the board received for each command it sent, in order (duplicates and commands without a
    recorded feedback left out): cycles, setpoints, load counts, watchdog flags and the words.
    ``late_used``: cycle u -> cycle c, the board took the setpoint of c (sent late) for u
    (:func:`late_setpoint_uses`)."""
    cc, sps, fb = rec.setpoints, rec.sp_streamed, rec.fb
    late_used = late_used or {}
    held = 0
    out = {"k": [], "phi_c": [], "phi_l": [], "frozen": [], "w1": [], "w2": [],
           "unverifiable": 0, "first_unverifiable": None, "setpoint_held": 0, "watchdog_zero": 0, "gaps": 0,
           "last_k": -1}
    last_k = -1
    for (k, w1, w2, flags, _ts) in rec.cmd:
        if k <= last_k:
            continue                      # duplicate (cannot happen on a reliable bus; counted by rx)
        if k != last_k + 1:
            out["gaps"] += k - last_k - 1
        last_k = k
        f = fb.get(k)
        if f is None:
            out["unverifiable"] += 1
            if out["first_unverifiable"] is None:
                out["first_unverifiable"] = k
            continue
        frozen = bool(flags & CMD_FLAG_WATCHDOG)
        if frozen:
            phi_c = held                  # the board did not step: its held setpoint is unchanged
            out["watchdog_zero"] += 1
        elif flags & P.CMD_FLAG_SP_HELD:
            phi_c = held
            out["setpoint_held"] += 1
        else:
            ks = late_used.get(k, k)
            phi_c = sps[ks] if ks in sps else (cc[ks] if ks < len(cc) else held)
            held = phi_c
        for key, v in (("k", k), ("phi_c", phi_c), ("phi_l", f[0]), ("frozen", frozen), ("w1", w1), ("w2", w2)):
            out[key].append(v)
    out["last_k"] = last_k
    return out


#: at most this many cycles are replayed with a late setpoint (each costs an integer replay)
MAX_LATE_USES = 16
#: a late setpoint is tried for the cycles 16, 32, 48 and 64 after its own (its lateness is an estimate;
#: a try is kept only where it removes the mismatch)
LATE_REACH = 64


def _first_mismatch(rec: HostRecord, params: Params, coeffs, late_used: dict) -> int | None:
    """The cycle of the first integer-model mismatch with ``late_used`` (None: none)."""
    from hil.equiv.replay import replay
    inp = board_inputs(rec, late_used)
    rp = replay(params, inp["phi_c"], inp["phi_l"], frozen=inp["frozen"], coeffs=coeffs, reference=False)
    bad = np.nonzero((rp.integer[:, 0] != np.asarray(inp["w1"])) | (rp.integer[:, 1] != np.asarray(inp["w2"])))[0]
    return int(inp["k"][bad[0]]) if len(bad) else None


def late_setpoint_uses(rec: HostRecord, params: Params, coeffs) -> dict:
    """The cycles for which the board took a setpoint the host sent late (``rec.sp_late``).

    A setpoint that reached the bus L >= 9 periods after its cycle c passes the board's 4-bit late check
    when L mod 16 is 9..15 and is taken, as documented, for the next cycle u with its tag (c + 16 n,
    n >= 1).  The host records every setpoint it sent 8 or more periods late (judged at the send in
    realtime, and against the feedback time stamps in either clock); for a mismatch at u = c + 16 n (u - c <= :data:`LATE_REACH`), the replay with the
    setpoint of c is tried, and kept if the mismatch is gone there (the next one, if any, is later).
    Returns {u: c}; empty without late sends.
    """
    late, used = rec.sp_late, {}
    if not late:
        return used
    k0 = _first_mismatch(rec, params, coeffs, used)
    while k0 is not None and len(used) < MAX_LATE_USES:
        for c in sorted((c for c in late if 16 <= k0 - c <= LATE_REACH and (k0 - c) % 16 == 0), reverse=True):
            k1 = _first_mismatch(rec, params, coeffs, {**used, k0: c})
            if k1 is None or k1 > k0:
                used[k0] = c
                k0 = k1
                break
        else:
            break
    return used


def _float_check(kk, board: dict, ref: dict, spec: dict) -> dict:
    """Per sample and channel: |board - reference| against tol = max(abs_tol, rel_tol |ref|) words."""
    viol, worst, dev_max, first = 0, 0.0, 0.0, None
    for name in ("w1", "w2"):
        b_, f_ = board[name], ref[name]
        if len(b_) == 0:
            continue
        dev = np.abs(b_ - f_)
        ratio = dev / spec[name].of(f_)
        bad = ratio > 1.0
        viol += int(np.sum(bad))
        worst = max(worst, float(ratio.max()))
        dev_max = max(dev_max, float(dev.max()))
        if bad.any():
            j = int(np.argmax(bad))
            cand = {"cycle": int(kk[j]), "channel": name, "board": float(b_[j]), "reference": float(f_[j]),
                    "tolerance": float(spec[name].of(f_[j:j + 1])[0])}
            if first is None or cand["cycle"] < first["cycle"]:
                first = cand
    return {"float_dev_words_max": dev_max, "float_worst_ratio": worst, "float_violations": viol,
            "first_float_violation": first}


def shadow_check(rec: HostRecord, params: Params) -> dict:
    """Replay the integer model and the float reference on the inputs the board received.

    The integer model must reproduce the board's words exactly.  The float reference
    (fed the load count unwrapped with the board's theta, :func:`hil.equiv.replay.replay`) is
    judged per sample and channel against the equivalence tolerance specification
    :func:`hil.equiv.equivalence.tolerance_spec` (tol = max(abs_tol, rel_tol |ref|) words).
    Watchdog zero commands (``CMD_FLAG_WATCHDOG``) are replayed as the board documents them: no
    step (the controller state frozen), both words zero.
    """
    from hil.equiv.boards import compile_params
    from hil.equiv.tolerance import tolerance_spec
    from hil.equiv.replay import replay
    coeffs, report = compile_params(params)
    late_used = late_setpoint_uses(rec, params, coeffs)
    inp = board_inputs(rec, late_used)
    rp = replay(params, inp["phi_c"], inp["phi_l"], frozen=inp["frozen"], coeffs=coeffs)
    kk = np.asarray(inp["k"], dtype=np.int64)
    board = {"w1": np.asarray(inp["w1"], dtype=float), "w2": np.asarray(inp["w2"], dtype=float)}
    wlsb = params.speed_word_lsb
    ref = {"w1": rp.reference[:, 0] / wlsb, "w2": rp.reference[:, 1] / wlsb}
    bad = np.nonzero((rp.integer[:, 0] != board["w1"]) | (rp.integer[:, 1] != board["w2"]))[0]
    first_mismatch = None
    if len(bad):
        j = int(bad[0])
        first_mismatch = {"cycle": int(kk[j]), "board": [int(board["w1"][j]), int(board["w2"][j])],
                          "integer_model": [int(rp.integer[j, 0]), int(rp.integer[j, 1])]}
    c_max = int(max((abs(c) for c in rec.setpoints), default=0))
    spec = tolerance_spec(coeffs, report, max(rec.n_cycles, 1), c_max)
    out = {
        "commands": len(rec.cmd), "checked": len(kk), "expected": rec.n_cycles,
        "missing_commands": max(0, rec.n_cycles - (inp["last_k"] + 1)) + inp["gaps"],
        "unverifiable": inp["unverifiable"], "first_unverifiable": inp["first_unverifiable"],
        "setpoint_held": inp["setpoint_held"],
        "watchdog_zero": inp["watchdog_zero"],
        "setpoints_sent_late": len(rec.sp_late),
        "late_setpoints_used": {int(u): int(c) for u, c in sorted(late_used.items())},
        "integer_exact_mismatches": int(len(bad)), "first_mismatch": first_mismatch,
        "float_tolerance": {n: {"abs_tol": spec[n].abs_tol, "rel_tol": spec[n].rel_tol} for n in ("w1", "w2")},
    }
    out.update(_float_check(kk, board, ref, spec))
    out["_series"] = {"k": kk, "w1": board["w1"], "w2": board["w2"], "r1": ref["w1"] * wlsb, "r2": ref["w2"] * wlsb}
    return out


#: trace column (:data:`hil.sim.loop.SIGNALS`) <- PLANT_STATUS field, the one table of what the status
#: snapshot carries; phi_c, phi_load and the speed references come from the setpoints, feedback and
#: commands, the motor speeds are not on the bus (NaN)
STATUS_COLUMNS = {"w_load": "PS_WLoad", "i1": "PS_I1", "i2": "PS_I2", "u1": "PS_U1", "u2": "PS_U2",
                  "tau_g1": "PS_TauG1", "tau_g2": "PS_TauG2"}


def _snapshot_columns(proto) -> dict:
    """Column of each PLANT_STATUS field in a ``HostRecord.status`` row: the host stores the cycle k,
    then the fields of pages 0, 1, 2 in their DBC order, PS_Cycle (which became k) left out."""
    names = ["k"] + [f for p in (0, 1, 2) for f in proto.fields("PLANT_STATUS", p) if f != "PS_Cycle"]
    return {n: i for i, n in enumerate(names)}


def status_trace(rec: HostRecord, params: Params) -> Trace | None:
    """A :class:`hil.sim.loop.Trace` at the snapshot cycles, from the PLANT_STATUS frames."""
    if len(rec.status) < 4:
        return None
    proto = P.default_protocol()
    col = _snapshot_columns(proto)
    sc = {f: proto.scale(f) for f in STATUS_COLUMNS.values()}
    bits = params.interface.load_encoder_bits
    lsb = params.interface.load_lsb_rad
    wl = params.speed_word_lsb
    cmd_by_k = {}
    held_w = (0, 0)
    for (k, w1, w2, _f, _t) in rec.cmd:
        cmd_by_k[k] = (w1, w2)
    rows = []
    for snap in rec.status:
        k = snap[0]
        f = rec.fb.get(k)
        if f is None or k >= rec.n_cycles:
            continue
        w = cmd_by_k.get(k, held_w)
        held_w = w
        row = {"phi_c": rec.setpoints[k] * lsb, "phi_load": _signed_counts(f[0], bits) * lsb,
               "w1_ref": w[0] * wl, "w2_ref": w[1] * wl}
        row.update({c: snap[col[n]] * sc[n] for c, n in STATUS_COLUMNS.items()})
        rows.append((k, *(row.get(name, math.nan) for name in SIGNALS), snap[col["PS_Faults"]]))
    if len(rows) < 4:
        return None
    a = np.asarray(rows, dtype=float)
    data = {name: a[:, j + 1] for j, name in enumerate(SIGNALS)}
    tr = Trace(params=params, t=a[:, 0] * params.controller.Ts, data=data)
    tr.faults = a[:, -1].astype(int)
    return tr


def bus_timing(rec: HostRecord, params: Params) -> dict:
    """Timing as the host observed it on the bus (frame timestamps)."""
    Ts = params.controller.Ts
    ks = sorted(k for k in rec.fb if k < rec.n_cycles)
    t_fb = [rec.fb[k][1] for k in ks]
    intervals = [b - a - Ts for a, b in zip(t_fb, t_fb[1:])]
    turn = []
    for (k, _w1, _w2, _f, ts) in rec.cmd:
        f = rec.fb.get(k)
        if f is not None:
            turn.append(ts - f[1])
    dur = (t_fb[-1] - t_fb[0]) if len(t_fb) > 1 else math.nan
    return {"cycles_seen": len(ks), "duration_s": dur,
            "cycles_per_s": (len(ks) - 1) / dur if dur and dur > 0 else math.nan,
            "period_jitter_us": summary(intervals), "turnaround_us": summary(turn)}


def node_counters(rec: HostRecord) -> dict:
    """Final counters of the plant and board from their diagnostic frames."""
    proto = P.default_protocol()
    pd, bs = {}, {}
    for page, vals in sorted(rec.plant_diag.items()):
        pd.update(proto.named("PLANT_DIAG", page, vals))
    for page, vals in sorted(rec.board_status.items()):
        bs.update(proto.named("BOARD_STATUS", page, vals))
    plant = {key: pd[sig] for key, sig in PLANT_COUNTERS.items() if sig in pd}
    if "PD_ClockMode" in pd:
        plant["clock"] = "realtime" if pd["PD_ClockMode"] == P.CLOCK_REALTIME else "lockstep"
    board = {key: bs[sig] for key, sig in BOARD_COUNTERS.items() if sig in bs}
    return {"plant": plant, "board": board, "host": dict(rec.rx)}


#: report key <- DBC signal of the nodes' diagnostic pages (PLANT_DIAG, BOARD_STATUS)
PLANT_COUNTERS = {"bad_dlc": "PD_BadDlc", "bad_crc": "PD_BadCrc", "stale": "PD_Stale", "skipped": "PD_Skipped",
                  "unknown_id": "PD_UnknownId", "late_cmd": "PD_LateCmd", "missing_cmd": "PD_MissingCmd",
                  "deadline_miss": "PD_DeadlineMiss", "secoc_auth_failed": "PD_AuthFail",
                  "secoc_not_fresh": "PD_NotFresh", "secoc_unauthenticated": "PD_Unauth"}
BOARD_COUNTERS = {"mode": "BS_Mode", "sat_w1": "BS_SatW1", "sat_w2": "BS_SatW2", "bad_dlc": "BS_BadDlc",
                  "bad_crc": "BS_BadCrc", "stale": "BS_Stale", "skipped": "BS_Skipped", "unknown_id": "BS_UnknownId",
                  "missing_sp": "BS_MissingSp", "late_sp": "BS_LateSp", "sat_x": "BS_SatInt", "steps": "BS_Steps",
                  "secoc_auth_failed": "BS_AuthFail", "secoc_not_fresh": "BS_NotFresh",
                  "secoc_unauthenticated": "BS_Unauth"}
#: the SecOC counters (present only when the nodes run with a key): refused run-control frames
SECOC_REFUSED = ("secoc_auth_failed", "secoc_not_fresh", "secoc_unauthenticated")






def _lost_sync(sh: dict) -> str:
    """The cause of mismatches that start after a command the harness could not verify: the board stepped
    on a feedback the harness never received, so the replay no longer holds the board's state."""
    k0, fm = sh.get("first_unverifiable"), sh.get("first_mismatch")
    if k0 is None or fm is None or fm["cycle"] <= k0:
        return ""
    return (f" (all after cycle {k0}, whose feedback the harness did not receive: the replay cannot follow "
            f"the board's state past it)")


def _ambiguous_commands(rec: HostRecord, sh: dict) -> str:
    """The harness's own ambiguity, when mismatches start at or after it: a command filed on the latest of
    several cycles its 4-bit tag allows (16 or more feedbacks without a command), and no later command
    proved the board lagged instead (hil.bench.command_cycles)."""
    fm = sh.get("first_mismatch")
    if fm is None:
        return ""
    jumps = [j for j in rec.cmd_jumps if j["earlier_candidates"] and j["cycle"] is not None
             and j["cycle"] <= fm["cycle"]]
    if not jumps:
        return ""
    j = jumps[-1]
    return (f" (from cycle {j['cycle']} on, where the harness took the board's command as the first after lost "
            f"ones; it answers cycle {j['cycle']} - 16 n (n <= {j['earlier_candidates']}) instead if the board "
            f"lagged that far behind its feedback: 4-bit tags cannot tell the two apart)")


def _secoc_check(nodes: dict, check) -> None:
    """Informational (never fails the run, the frames were refused): the run-control frames the
    nodes refused under SecOC, by node and reason; absent when the nodes run without a key."""
    sec = {node: {k[6:]: c[k] for k in SECOC_REFUSED if c.get(k)} for node, c in nodes.items()
           if any(k in c for k in SECOC_REFUSED)}
    if sec:
        n = sum(sum(v.values()) for v in sec.values())
        check("run control authenticated (SecOC)", None,
              f"{n} run-control frames refused: {sec}" if n else "every node under SecOC, none refused")


def _checks(rec: HostRecord, sh: dict, nodes: dict, clock: str, max_miss_rate: float, tr) -> list[dict]:
    """The verdict's checks, each with the detail that names its cause."""
    n = rec.n_cycles
    checks = []

    def check(name: str, ok: bool | None, detail: str) -> None:
        checks.append({"name": name, "ok": ok, "detail": detail})
    check("run completed", rec.aborted is None and sh["checked"] + sh["unverifiable"] > 0,
          rec.aborted or f"{len(rec.fb)} feedback and {sh['commands']} command frames")
    miss = sh["missing_commands"] + sh["unverifiable"]
    if clock == "lockstep":
        check("every cycle answered", miss == 0, f"{miss} of {n} cycles without a verifiable command")
    else:
        rate = (nodes["plant"].get("deadline_miss", 0) / n) if n else 0.0
        check("deadline-miss rate", rate <= max_miss_rate,
              f"{rate:.2e} (limit {max_miss_rate:.0e}); {miss} cycles without a verifiable command")
    wd = f"; {sh['watchdog_zero']} watchdog zero commands replayed frozen" if sh["watchdog_zero"] else ""
    if sh["late_setpoints_used"]:
        wd += (f"; {len(sh['late_setpoints_used'])} cycles replayed with a setpoint the host sent 9+ periods "
               f"late, which the board's 4-bit tag check takes for the next cycle with its tag "
               f"(cycle: setpoint's cycle) {sh['late_setpoints_used']}")
    check("board == integer model (bit-exact)", sh["integer_exact_mismatches"] == 0 and sh["checked"] > 0,
          f"{sh['integer_exact_mismatches']} mismatches in {sh['checked']} commands{wd}{_lost_sync(sh)}"
          f"{_ambiguous_commands(rec, sh)}"
          + (f", first {sh['first_mismatch']}" if sh["first_mismatch"] else ""))
    tol = sh["float_tolerance"]
    check("board ~ float reference (hil.equiv.equivalence tolerance)", sh["float_violations"] == 0 and sh["checked"] > 0,
          f"{sh['float_violations']} violations; max deviation {sh['float_dev_words_max']:.3f} words, "
          f"worst ratio to tolerance {sh['float_worst_ratio']:.3f} (w1 abs_tol {tol['w1']['abs_tol']:.3f} words)"
          + (f", first {sh['first_float_violation']}" if sh["first_float_violation"] else ""))
    errs = {node: {e: c.get(e, 0) for e in RX_ERRORS if c.get(e, 0)} for node, c in nodes.items()}
    check("no bad frames on the bus", not any(errs.values()),
          "none" if not any(errs.values()) else f"{errs}")
    _secoc_check(nodes, check)
    check("drive metrics computed", tr is not None, f"{len(tr.t) if tr is not None else 0} status snapshots")
    return checks


def analyze(rec: HostRecord, params: Params, *, clock: str = "lockstep", max_miss_rate: float = 1e-3,
            plant_stats: dict | None = None) -> dict:
    """Results and verdict of one run (see docs/hil-bench.md for the criteria)."""
    from hil.sim.metrics import drive_metrics
    sh = shadow_check(rec, params)
    series = sh.pop("_series")
    nodes = node_counters(rec)
    tr = status_trace(rec, params)
    checks = _checks(rec, sh, nodes, clock, max_miss_rate, tr)
    res = {
        "pass": all(c["ok"] is not False for c in checks), "clock": clock, "n_cycles": rec.n_cycles,
        "checks": checks, "shadow": sh, "nodes": nodes, "bus_timing": bus_timing(rec, params),
        "plant_timing": plant_stats, "metrics": drive_metrics(tr) if tr is not None else None,
        "bus_load": P.bus_load(Ts=params.controller.Ts,
                               secured=any(k in c for c in nodes.values() for k in SECOC_REFUSED)).as_dict(),
        "frames_recorded": rec.frames, "setpoints_skipped": rec.sp_skipped,
        "cycle_reanchors": [list(r) for r in rec.reanchors],
        "cycle_reanchors_refused": [list(r) for r in rec.reanchors_refused],
        "command_jumps": list(rec.cmd_jumps),
        "node_states": dict(rec.fault_reports),
        "wall_clock": {"start": rec.t_start, "end": rec.t_end, "duration_s": rec.t_end - rec.t_start},
        "params": params.to_dict(),
    }
    res["_series"] = series
    res["_trace"] = tr
    return res
