"""The harness: streams the guidance, records the bus, shadows the board, computes metrics.

Three pieces, kept apart so that other transports and fault injection plug in:

- :class:`Host` is the harness's node on the bus (any python-can bus).  It
  waits for the plant and board heartbeats, streams ``HOST_SETPOINT`` frames
  ``lead`` cycles ahead of the plant, sends the RUN/STOP heartbeats, records
  every frame (its own too) and decodes what it needs into a :class:`HostRecord`.
- :func:`analyze` turns a record into results: cycle-by-cycle check of the
  board's commands against the integer model (exact) and the float reference
  (equivalence tolerance), drive metrics from the ``PLANT_STATUS`` snapshots,
  bus-observed timing and every node's error counters, and the verdict.
- ``run_*`` orchestrate a run: :func:`run_in_process` (all three nodes as
  threads on python-can's ``virtual`` bus: the demo), :func:`run_subprocesses`
  (plant and board as ``backlash-hil plant/board`` processes over the loopback
  hub) and :func:`run_attached` (nodes or a real board already on a bus).

The shadows step on exactly the inputs the board received: the load-encoder
counts of the feedback frame a command answers (same tag) and the setpoint the
harness streamed for that cycle, or the previously used one when the command
says the board held it (``CMD_FLAG_SP_HELD``).
"""
from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from firmware_model.board_q import board_init, board_step

from hil.wire import protocol as P
from hil.bench.board_node import BoardNode
from hil.params import Params
from hil.bench.plant_node import PlantNode, _summary
from hil.wire.recorder import Recorder
from hil.sim.loop import SIGNALS, Trace, guidance_angles, guidance_counts, n_steps_for


class BenchError(RuntimeError):
    """The run could not be carried out (no nodes on the bus, the bus stalled, ...)."""


@dataclass
class HostRecord:
    """What the host saw during one run.

    Cycle indices k are unwrapped from the 4-bit tags and re-anchored on the 16-bit
    ``PS_Cycle`` of ``PLANT_STATUS`` page 0 (see :meth:`Host._reanchor`).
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
    plant_state: int | None = None
    board_state: int | None = None
    # cycles whose streamed setpoint is not the guidance's: after a re-anchor, the setpoints streamed
    # under the lost count (k -> counts the board received for cycle k)
    sp_streamed: dict = field(default_factory=dict)
    reanchors: list = field(default_factory=list)     # (cycle of the gap, cycles lost, at PS_Cycle)


class Host:
    """The harness's node.  ``run()`` performs one run of ``n_cycles`` cycles and returns the record."""

    def __init__(self, bus, params: Params, n_cycles: int | None = None, *, recorder: Recorder | None = None,
                 lead: int = 4, proto: P.Protocol | None = None, stop_event: threading.Event | None = None,
                 start_timeout: float = 20.0, stall_timeout: float = 5.0, end_timeout: float = 2.0,
                 guidance: np.ndarray | None = None, clock: str = "lockstep", poll_s: float | None = None,
                 progress=None):
        self.clock = clock
        self.progress = progress          # progress(cycles_done, n_cycles), about once a second
        self.poll_s = poll_s
        if not 1 <= lead <= 7:
            raise ValueError(f"lead must be 1..7 cycles (tags are 4 bits), got {lead!r}")
        self.bus = bus
        self.params = params
        self.proto = proto or P.default_protocol()
        self.n = int(n_cycles if n_cycles is not None else
                     (len(guidance) if guidance is not None else n_steps_for(params)))
        if self.n < 1:
            raise ValueError(f"n_cycles must be >= 1, got {self.n}")
        self.recorder = recorder
        self.lead = lead
        self.stop_event = stop_event or threading.Event()
        self.start_timeout = start_timeout
        self.stall_timeout = stall_timeout
        self.end_timeout = end_timeout
        phi = guidance_angles(params, self.n) if guidance is None else np.asarray(guidance, dtype=float)
        if phi.shape != (self.n,):
            raise ValueError(f"guidance must have shape ({self.n},), got {phi.shape}")
        self.cc = [int(c) for c in guidance_counts(phi, params.interface.load_encoder_bits)]
        self.tx = P.Sender(self.proto, ["HOST_SETPOINT", "HOST_HEARTBEAT"])
        self.rx = P.Receiver(self.proto, ["PLANT_FEEDBACK", "BOARD_COMMAND", "PLANT_STATUS", "PLANT_DIAG",
                                          "BOARD_STATUS", "PLANT_HEARTBEAT", "BOARD_HEARTBEAT"])
        self.state = P.STATE_READY
        self._t_boot = time.monotonic()
        self._t_hb = 0.0

    # ------------------------------------------------------------------ sending
    def _send(self, fid: int, data: bytes) -> None:
        msg = can.Message(arbitration_id=fid, data=data, is_extended_id=False, timestamp=time.time())
        self.bus.send(msg)
        if self.recorder is not None:
            self.recorder(msg)

    def _heartbeat(self, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._t_hb >= 0.1:
            self._t_hb = now
            up = min(int(now - self._t_boot), 0xFFFF)
            self._send(self.proto.ID_HOST_HB, self.tx.pack("HOST_HEARTBEAT", self.state, up))

    def _setpoint(self, k: int) -> None:
        self._send(self.proto.ID_SETPOINT, self.tx.pack("HOST_SETPOINT", k & 0xF, self.cc[k]))

    # ------------------------------------------------------------------ the run
    def wait_for_nodes(self, rec: HostRecord) -> None:
        """Record frames until both a plant and a board heartbeat have been seen."""
        seen = set()
        t_end = time.monotonic() + self.start_timeout
        while seen != {"PLANT_HEARTBEAT", "BOARD_HEARTBEAT"}:
            if self.stop_event.is_set():
                raise BenchError("stopped while waiting for the plant and board")
            if time.monotonic() > t_end:
                missing = {"PLANT_HEARTBEAT", "BOARD_HEARTBEAT"} - seen
                raise BenchError(f"no {' and no '.join(sorted(n.split('_')[0].lower() for n in missing))} "
                                 f"heartbeat on the bus within {self.start_timeout:g} s")
            self._heartbeat()
            msg = self.bus.recv(0.05)
            if msg is None:
                continue
            if self.recorder is not None:
                self.recorder(msg)
            r = self.rx.feed(msg)
            if r is not None and r[0] in ("PLANT_HEARTBEAT", "BOARD_HEARTBEAT"):
                seen.add(r[0])

    def run(self) -> HostRecord:
        """One run (see the module doc); the garbage collector is paused meanwhile (the record only grows)."""
        import gc
        gc_was = gc.isenabled()
        gc.disable()
        try:
            return self._run()
        finally:
            if gc_was:
                gc.enable()

    def _run(self) -> HostRecord:
        rec = HostRecord(n_cycles=self.n, setpoints=self.cc)
        self.wait_for_nodes(rec)
        realtime = self.clock == "realtime"
        Ts = self.params.controller.Ts
        n, lead = self.n, self.lead
        proto = self.proto
        ID_FB, ID_CMD, ID_PS = proto.ID_FEEDBACK, proto.ID_COMMAND, proto.ID_STATUS
        ID_PD, ID_BS = proto.ID_DIAG, proto.ID_BOARD_STATUS
        ID_PH, ID_BH = proto.ID_PLANT_HB, proto.ID_BOARD_HB
        feed = self.rx.feed
        recv = self.bus.recv
        recorder = self.recorder
        fb, cmd, status = rec.fb, rec.cmd, rec.status
        # a fresh run: forget the counters of frames seen before, prime the setpoint stream, RUN
        sp_next = 0
        while sp_next < min(n, lead):
            self._setpoint(sp_next)
            sp_next += 1
        self.state = P.STATE_RUN
        self._heartbeat(force=True)
        rec.t_start = time.time()
        k_fb = -1
        last_cmd_k = -1
        # re-anchoring on PS_Cycle: the feedback cycles filed since the last PS_Cycle that agreed,
        # and the first command filed since then
        since: list = []
        cmd_i0 = 0
        snap = None
        t_last = time.monotonic()
        stop_ev = self.stop_event
        poll_s = self.poll_s
        sleep = time.sleep
        progress = self.progress
        t_prog = time.monotonic()
        while True:
            if poll_s:
                # batch mode (threads of one process): drain what is there, then nap, instead of waking
                # for every frame and competing for the GIL with the plant and the board
                msg = recv(0.0)
                if msg is None:
                    sleep(poll_s)
                    msg = recv(0.0)
                    if msg is None:
                        msg = recv(0.05)
            else:
                msg = recv(0.05)
            now = time.monotonic()
            if msg is None:
                if now - t_last > self.stall_timeout:
                    rec.aborted = f"bus stalled: no frame for {self.stall_timeout:g} s at cycle {k_fb}"
                    break
                self._heartbeat()
                if stop_ev.is_set():
                    rec.aborted = "interrupted"
                    break
                continue
            t_last = now
            if recorder is not None:
                recorder(msg)
            rec.frames += 1
            r = feed(msg)
            if r is None:
                continue
            fid = msg.arbitration_id
            name, nib, vals = r
            if fid == ID_FB:
                if k_fb < 0:
                    k_fb = nib
                else:
                    k_fb += ((nib - k_fb) & 0xF) or 16
                fb[k_fb] = (vals[0], msg.timestamp)
                since.append(k_fb)
                if len(since) > 512:      # no PS_Cycle for long (status frames lost): keep the recent past
                    del since[:256]
                if realtime:
                    # the plant runs on without us: never stream a setpoint for a cycle it has probably
                    # passed (a tag 9..15 cycles behind the board would alias to 'ahead'); the board holds
                    # the last one instead and says so in its command, which the shadow follows
                    k_est = k_fb + int((time.time() - msg.timestamp) / Ts)
                    if sp_next <= k_est:
                        rec.sp_skipped += k_est + 1 - sp_next
                        sp_next = k_est + 1
                target = k_fb + 1 + lead
                if target > n:
                    target = n
                while sp_next < target:
                    self._setpoint(sp_next)
                    sp_next += 1
                if k_fb >= n or (last_cmd_k >= n - 1 and k_fb >= n - 1):
                    break                 # past the end, or the last command overtook its feedback
            elif fid == ID_CMD:
                # the board answers feedback frames in order, one command each: unwrap the tag on the
                # command sequence itself (robust to a board lagging the plant, or a command overtaking
                # its feedback on python-can's virtual bus, which puts a frame into each queue in turn)
                k = last_cmd_k + (((nib - last_cmd_k) & 0xF) or 16)
                cmd.append((k, vals[0], vals[1], vals[2], msg.timestamp))
                last_cmd_k = k
                if k >= n - 1 and k_fb >= n - 1:
                    break
            elif fid == ID_PS:
                if nib == 0:
                    ref = k_fb if k_fb >= 0 else 0
                    d = (vals[2] - ref) & 0xFFFF
                    ks = ref + (d - 0x10000 if d >= 0x8000 else d)
                    snap = [ks, vals[0], vals[1]]
                    if k_fb >= 0:
                        lost = ((ks - k_fb) >> 4) << 4 if ks - k_fb >= 16 else 0
                        if lost:
                            last_cmd_k = self._reanchor(rec, since, cmd_i0, lost, last_cmd_k, sp_next, ks)
                            k_fb += lost
                            sp_next += lost
                        since = [k_fb]
                        cmd_i0 = len(cmd)
                elif snap is not None and nib == 1 and len(snap) == 3:
                    snap += vals
                elif snap is not None and nib == 2 and len(snap) == 6:
                    snap += vals
                    status.append(tuple(snap))
                    snap = None
                else:
                    snap = None          # a page was lost: drop the incomplete snapshot
            elif fid == ID_PD:
                rec.plant_diag[nib] = vals
            elif fid == ID_BS:
                rec.board_status[nib] = vals
            elif fid == ID_PH:
                rec.plant_state = nib
            elif fid == ID_BH:
                rec.board_state = nib
            if now - self._t_hb >= 0.1:
                self._heartbeat()
                if progress is not None and now - t_prog >= 1.0:
                    progress(k_fb + 1, n)
                    t_prog = now
            if stop_ev.is_set():
                rec.aborted = "interrupted"
                break
        rec.t_end = time.time()
        if progress is not None:
            progress(min(k_fb + 1, n), n)
        self.finish(rec)
        return rec

    def _reanchor(self, rec: HostRecord, since: list, cmd_i0: int, lost: int, last_cmd_k: int,
                  sp_next: int, ks: int) -> int:
        """The plant's ``PS_Cycle`` says the count is ``lost`` (a multiple of 16) cycles behind: move.

        A 4-bit tag cannot tell a silence of more than 15 periods from a shorter one: the
        count then lags the plant's by a multiple of 16 from the first frame after the
        silence on.  That frame is the one after the longest (bus timestamp) pause among the
        feedback frames filed since the last ``PS_Cycle`` that agreed (``since``, in filing
        order).  From it on, feedback, commands and the setpoints streamed are moved
        ``lost`` cycles later: the board used the setpoint the host streamed under the tag of
        its cycle, so cycle k + lost got the guidance of k (``rec.sp_streamed``).  Returns the
        corrected command count.
        """
        fb, cmd = rec.fb, rec.cmd
        g = since[0] if since else 0
        if len(since) >= 2:
            best = -math.inf
            for a, b in zip(since, since[1:]):
                dt = fb[b][1] - fb[a][1] if a in fb and b in fb else 0.0
                if dt > best:
                    best, g = dt, b
        for k in sorted((k for k in since if k >= g and k in fb), reverse=True):
            fb[k + lost] = fb.pop(k)
        for i in range(cmd_i0, len(cmd)):
            c = cmd[i]
            if c[0] >= g:
                cmd[i] = (c[0] + lost,) + c[1:]
        sps = rec.sp_streamed
        cc = self.cc
        for h in range(sp_next - 1, g - 1, -1):
            sps[h + lost] = sps.pop(h, cc[h])
        rec.reanchors.append((g, lost, ks))
        return last_cmd_k + lost if last_cmd_k >= g else last_cmd_k

    def finish(self, rec: HostRecord) -> None:
        """STOP, then collect the final diagnostics until both nodes report STOP (or ``end_timeout``)."""
        self.state = P.STATE_STOP
        self._heartbeat(force=True)
        rec.plant_state = rec.board_state = None
        t_end = time.monotonic() + self.end_timeout
        # both nodes send their final diagnostics, then a STOP heartbeat (frames of one sender stay in order)
        while time.monotonic() < t_end:
            msg = self.bus.recv(0.05)
            if msg is None:
                continue
            if self.recorder is not None:
                self.recorder(msg)
            r = self.rx.feed(msg)
            if r is None:
                continue
            name, nib, vals = r
            if name == "PLANT_DIAG":
                rec.plant_diag[nib] = vals
            elif name == "BOARD_STATUS":
                rec.board_status[nib] = vals
            elif name == "PLANT_HEARTBEAT":
                rec.plant_state = nib
            elif name == "BOARD_HEARTBEAT":
                rec.board_state = nib
            if rec.plant_state == P.STATE_STOP and rec.board_state == P.STATE_STOP:
                break
        rec.rx = self.rx.stats.as_dict()
        self.state = P.STATE_READY
        self._heartbeat(force=True)


# ======================================================================== analysis
def _signed_counts(c: int, bits: int) -> int:
    half = 1 << (bits - 1)
    return c - (1 << bits) if c >= half else c


def shadow_check(rec: HostRecord, params: Params) -> dict:
    """Replay the integer model and the float reference on the inputs the board received.

    The integer model must reproduce the board's words exactly.  The float
    reference (:func:`hil.equiv.equivalence.reference_for`, fed the load count unwrapped
    with the board's theta as in :mod:`hil.equiv.equivalence`) is judged per sample and
    channel against the equivalence tolerance specification
    :func:`hil.equiv.equivalence.tolerance_spec` (tol = max(abs_tol, rel_tol |ref|) words).
    """
    from hil.equiv.equivalence import compile_params, reference_for, tolerance_spec
    coeffs, report = compile_params(params)
    st = board_init(coeffs)
    ref = reference_for(params)
    bits = params.interface.load_encoder_bits
    h, msk = 1 << (bits - 1), (1 << bits) - 1
    lsb_rad = params.interface.load_lsb_rad
    wlsb = params.speed_word_lsb
    cc = rec.setpoints
    sps = rec.sp_streamed
    fb = rec.fb
    held = 0
    exact_mismatch = 0
    first_mismatch = None
    unverifiable = 0
    held_count = 0
    last_k = -1
    gaps = 0
    ks, w1s, w2s, r1s, r2s = [], [], [], [], []
    step_ref = ref.step
    for (k, w1, w2, flags, _ts) in rec.cmd:
        if k <= last_k:
            continue                      # duplicate (cannot happen on a reliable bus; counted by rx)
        if k != last_k + 1:
            gaps += k - last_k - 1
        last_k = k
        f = fb.get(k)
        if f is None:
            unverifiable += 1
            continue
        if flags & P.CMD_FLAG_SP_HELD:
            phi_c = held
            held_count += 1
        else:
            phi_c = sps[k] if k in sps else (cc[k] if k < len(cc) else held)
            held = phi_c
        cl = f[0]
        s1, s2 = board_step(st, coeffs, phi_c, cl)
        th = ((phi_c - cl + h) & msk) - h
        r1, r2 = step_ref(phi_c * lsb_rad, (phi_c - th) * lsb_rad)
        if (s1, s2) != (w1, w2):
            exact_mismatch += 1
            if first_mismatch is None:
                first_mismatch = {"cycle": k, "board": [w1, w2], "integer_model": [s1, s2]}
        ks.append(k)
        w1s.append(w1)
        w2s.append(w2)
        r1s.append(r1)
        r2s.append(r2)
    kk = np.asarray(ks, dtype=np.int64)
    b1, b2 = np.asarray(w1s, dtype=float), np.asarray(w2s, dtype=float)
    f1, f2 = np.asarray(r1s, dtype=float) / wlsb, np.asarray(r2s, dtype=float) / wlsb
    c_max = int(max((abs(c) for c in cc), default=0))
    spec = tolerance_spec(coeffs, report, max(rec.n_cycles, 1), c_max)
    viol = 0
    worst = 0.0
    first_viol = None
    dev_max = 0.0
    for b_, f_, name in ((b1, f1, "w1"), (b2, f2, "w2")):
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
            if first_viol is None or cand["cycle"] < first_viol["cycle"]:
                first_viol = cand
    out = {
        "commands": len(rec.cmd), "checked": len(ks), "expected": rec.n_cycles,
        "missing_commands": max(0, rec.n_cycles - (last_k + 1)) + gaps,
        "unverifiable": unverifiable,
        "setpoint_held": held_count,
        "integer_exact_mismatches": exact_mismatch, "first_mismatch": first_mismatch,
        "float_dev_words_max": dev_max, "float_worst_ratio": worst,
        "float_tolerance": {n: {"abs_tol": spec[n].abs_tol, "rel_tol": spec[n].rel_tol} for n in ("w1", "w2")},
        "float_violations": viol, "first_float_violation": first_viol,
    }
    out["_series"] = {"k": kk, "w1": b1, "w2": b2, "r1": f1 * wlsb, "r2": f2 * wlsb}
    return out


def status_trace(rec: HostRecord, params: Params) -> Trace | None:
    """A :class:`hil.sim.loop.Trace` at the snapshot cycles, from the PLANT_STATUS frames."""
    if len(rec.status) < 4:
        return None
    db = P.default_protocol().db.get_message_by_name("PLANT_STATUS")
    sc = {s.name: s.scale for s in db.signals}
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
        rows.append((k, rec.setpoints[k] * lsb, _signed_counts(f[0], bits) * lsb, snap[5] * sc["PS_WLoad"],
                     math.nan, math.nan, snap[1] * sc["PS_I1"], snap[2] * sc["PS_I2"],
                     snap[3] * sc["PS_U1"], snap[4] * sc["PS_U2"], snap[6] * sc["PS_TauG1"],
                     snap[7] * sc["PS_TauG2"], w[0] * wl, w[1] * wl, snap[8]))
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
            "period_jitter_us": _summary(intervals), "turnaround_us": _summary(turn)}


def node_counters(rec: HostRecord) -> dict:
    """Final counters of the plant and board from their diagnostic frames."""
    pd, bs = rec.plant_diag, rec.board_status
    plant = {}
    if 0 in pd:
        plant.update(bad_dlc=pd[0][0], bad_crc=pd[0][1], stale=pd[0][2])
    if 1 in pd:
        plant.update(skipped=pd[1][0], unknown_id=pd[1][1], late_cmd=pd[1][2])
    if 2 in pd:
        plant.update(missing_cmd=pd[2][0], deadline_miss=pd[2][1],
                     clock="realtime" if pd[2][2] == P.CLOCK_REALTIME else "lockstep")
    board = {}
    if 0 in bs:
        board.update(mode=bs[0][0], sat_w1=bs[0][2], sat_w2=bs[0][3])
    if 1 in bs:
        board.update(bad_dlc=bs[1][0], bad_crc=bs[1][1], stale=bs[1][2])
    if 2 in bs:
        board.update(skipped=bs[2][0], unknown_id=bs[2][1], missing_sp=bs[2][2])
    if 3 in bs:
        board.update(late_sp=bs[3][0], sat_x=bs[3][1], steps=bs[3][2])
    return {"plant": plant, "board": board, "host": dict(rec.rx)}


RX_ERRORS = ("bad_dlc", "bad_crc", "stale", "skipped", "unknown_id")


def analyze(rec: HostRecord, params: Params, *, clock: str = "lockstep", max_miss_rate: float = 1e-3,
            plant_stats: dict | None = None) -> dict:
    """Results and verdict of one run (see docs/hil-bench.md for the criteria)."""
    from hil.sim.metrics import drive_metrics
    sh = shadow_check(rec, params)
    series = sh.pop("_series")
    nodes = node_counters(rec)
    timing = bus_timing(rec, params)
    tr = status_trace(rec, params)
    metrics = drive_metrics(tr) if tr is not None else None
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
    check("board == integer model (bit-exact)", sh["integer_exact_mismatches"] == 0 and sh["checked"] > 0,
          f"{sh['integer_exact_mismatches']} mismatches in {sh['checked']} commands"
          + (f", first {sh['first_mismatch']}" if sh["first_mismatch"] else ""))
    tol = sh["float_tolerance"]
    check("board ~ float reference (hil.equiv.equivalence tolerance)", sh["float_violations"] == 0 and sh["checked"] > 0,
          f"{sh['float_violations']} violations; max deviation {sh['float_dev_words_max']:.3f} words, "
          f"worst ratio to tolerance {sh['float_worst_ratio']:.3f} (w1 abs_tol {tol['w1']['abs_tol']:.3f} words)"
          + (f", first {sh['first_float_violation']}" if sh["first_float_violation"] else ""))
    errs = {node: {e: c.get(e, 0) for e in RX_ERRORS if c.get(e, 0)} for node, c in nodes.items()}
    check("no bad frames on the bus", not any(errs.values()),
          "none" if not any(errs.values()) else f"{errs}")
    check("drive metrics computed", metrics is not None,
          f"{len(tr.t) if tr is not None else 0} status snapshots")
    verdict = all(c["ok"] is not False for c in checks)
    res = {
        "pass": verdict, "clock": clock, "n_cycles": n, "checks": checks, "shadow": sh,
        "nodes": nodes, "bus_timing": timing, "plant_timing": plant_stats, "metrics": metrics,
        "bus_load": P.bus_load(Ts=params.controller.Ts).as_dict(),
        "frames_recorded": rec.frames, "setpoints_skipped": rec.sp_skipped,
        "cycle_reanchors": [list(r) for r in rec.reanchors],
        "params": params.to_dict(),
    }
    res["_series"] = series
    res["_trace"] = tr
    return res


# ======================================================================== orchestration
@dataclass
class BenchResult:
    results: dict
    record: HostRecord
    files: dict

    @property
    def passed(self) -> bool:
        return bool(self.results["pass"])


def _finish(rec: HostRecord, params: Params, clock: str, out_dir: Path, recorder: Recorder | None,
            plant_stats: dict | None, report: bool, max_miss_rate: float) -> BenchResult:
    if recorder is not None:
        recorder.stop()
    res = analyze(rec, params, clock=clock, plant_stats=plant_stats, max_miss_rate=max_miss_rate)
    files = dict(recorder.paths) if recorder is not None else {}
    if report:
        from hil.bench.report import write_report
        files.update(write_report(res, out_dir))
    return BenchResult(res, rec, {k: str(v) for k, v in files.items()})


def run_in_process(params: Params, out_dir: str | Path = ".", *, clock: str = "lockstep",
                   n_cycles: int | None = None, lead: int = 4, record: bool = True, report: bool = True,
                   channel: str | None = None, status_every: int | None = None,
                   stop_event: threading.Event | None = None, max_miss_rate: float = 1e-3,
                   interface: str = "virtual", bus_kwargs: dict | None = None,
                   bus_wrapper=None, board_factory=None, rt_priority: int | None = None,
                   poll_s: float | None = None, progress=None) -> BenchResult:
    """All three nodes as threads of this process on one python-can bus (default ``virtual``).

    Hooks for fault injection: ``bus_wrapper(bus, role)`` may wrap each node's bus
    (role "plant", "board" or "host") in anything with python-can's send/recv/shutdown;
    ``board_factory(bus, params, **kw)`` replaces :class:`BoardNode` (a faulty board).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    channel = channel or f"backlash-hil-{os.getpid()}-{time.monotonic_ns()}"
    kw = dict(bus_kwargs or {})
    stop = stop_event or threading.Event()
    buses = [can.Bus(interface=interface, channel=channel, **kw) for _ in range(3)]
    if bus_wrapper is not None:
        buses = [bus_wrapper(b, role) for b, role in zip(buses, ("plant", "board", "host"))]
    recorder = Recorder(out_dir / "bus") if record else None
    node_stop = threading.Event()
    # no busy-wait in threads: a spinning plant would hold the GIL the board needs
    plant = PlantNode(buses[0], params, clock, status_every=status_every, runs=1, stop_event=node_stop,
                      spin_s=0.0, rt_priority=rt_priority)
    board = (board_factory or BoardNode)(buses[1], params, sync=(clock == "lockstep"), stop_event=node_stop,
                                         runs=1, rt_priority=rt_priority)
    errors: list[BaseException] = []

    def _serve(node):
        try:
            node.serve()
        except BaseException as e:      # surfaced below, never swallowed
            errors.append(e)
    threads = [threading.Thread(target=_serve, args=(nd,), name=type(nd).__name__, daemon=True)
               for nd in (plant, board)]
    old_si = sys.getswitchinterval()
    sys.setswitchinterval(5e-4)
    try:
        for t in threads:
            t.start()
        host = Host(buses[2], params, n_cycles, recorder=recorder, lead=lead, stop_event=stop, clock=clock,
                    poll_s=poll_s, progress=progress)
        rec = host.run()
    finally:
        node_stop.set()
        for t in threads:
            t.join(5.0)
        sys.setswitchinterval(old_si)
        for b in buses:
            b.shutdown()
        if recorder is not None and errors:
            recorder.stop()
    if errors:
        raise errors[0]
    return _finish(rec, params, clock, out_dir, recorder, plant.timing_stats(), report, max_miss_rate)


def run_attached(bus, params: Params, out_dir: str | Path = ".", *, clock: str = "lockstep",
                 n_cycles: int | None = None, lead: int = 4, record: bool = True, report: bool = True,
                 stop_event: threading.Event | None = None, plant_stats_path: str | Path | None = None,
                 max_miss_rate: float = 1e-3, start_timeout: float = 20.0, progress=None) -> BenchResult:
    """Drive nodes already on ``bus`` (any python-can bus; a real board too)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    recorder = Recorder(out_dir / "bus") if record else None
    try:
        host = Host(bus, params, n_cycles, recorder=recorder, lead=lead, stop_event=stop_event,
                    start_timeout=start_timeout, clock=clock, progress=progress)
        rec = host.run()
    except BaseException:
        if recorder is not None:
            recorder.stop()
        raise
    stats = None
    if plant_stats_path is not None:
        stats = _read_stats(Path(plant_stats_path))
    return _finish(rec, params, clock, out_dir, recorder, stats, report, max_miss_rate)


def _read_stats(p: Path, timeout: float = 10.0) -> dict | None:
    import json
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if p.is_file():
            try:
                return json.loads(p.read_text())
            except ValueError:
                pass
        time.sleep(0.05)
    return None


def node_command(kind: str, params_path: Path, url: str, *extra: str, interface: str = "remote") -> list[str]:
    """Command line of a ``backlash-hil plant|board`` subprocess on a loopback transport."""
    return [sys.executable, "-m", "hil.cli", kind, "--interface", interface, "--channel", url,
            "--params", str(params_path), *extra]


TRANSPORTS = ("udp", "hub")


def run_subprocesses(params: Params, out_dir: str | Path = ".", *, clock: str = "lockstep",
                     n_cycles: int | None = None, lead: int = 4, record: bool = True, report: bool = True,
                     stop_event: threading.Event | None = None, max_miss_rate: float = 1e-3,
                     status_every: int | None = None, hub_url: str | None = None,
                     rt_priority: int | None = None, transport: str = "udp", progress=None) -> BenchResult:
    """Plant and board as separate processes, on a loopback transport (127.0.0.1 only).

    ``transport="udp"``: the hub-less ``udp_loopback`` bus (fastest); ``"hub"``: the
    python-can-remote hub (started here unless ``hub_url`` is given).  Node logs go to
    ``out_dir/plant.log`` and ``out_dir/board.log``.
    """
    from hil.wire.transport import free_udp_block, make_bus, start_hub
    if transport not in TRANSPORTS:
        raise ValueError(f"transport must be one of {TRANSPORTS}, got {transport!r}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    params_path = out_dir / "params.toml"
    params.dump(params_path)
    stats_path = out_dir / "plant_stats.json"
    if stats_path.exists():
        stats_path.unlink()
    hub = None
    if transport == "udp":
        iface, url = "udp_loopback", f"127.0.0.1:{free_udp_block()}"
    else:
        iface = "remote"
        hub = start_hub(log_path=str(out_dir / "hub.log"), rt_priority=rt_priority) if hub_url is None else None
        url = hub.url if hub is not None else hub_url
    procs: list[subprocess.Popen] = []
    logs = []
    try:
        extra_p = ["--clock", clock, "--runs", "1", "--stats", str(stats_path), "--idle-timeout", "60"]
        if status_every:
            extra_p += ["--status-every", str(status_every)]
        extra_b = ["--runs", "1", "--idle-timeout", "60"] + (["--sync"] if clock == "lockstep" else [])
        if rt_priority is not None:
            extra_p += ["--rt-priority", str(rt_priority)]
            extra_b += ["--rt-priority", str(rt_priority)]
        for kind, extra in (("plant", extra_p), ("board", extra_b)):
            lf = open(out_dir / f"{kind}.log", "w")
            logs.append(lf)
            procs.append(subprocess.Popen(node_command(kind, params_path, url, *extra, interface=iface),
                                          stdout=lf, stderr=subprocess.STDOUT))
        bus = make_bus(interface=iface, channel=url)
        try:
            res = run_attached(bus, params, out_dir, clock=clock, n_cycles=n_cycles, lead=lead, record=record,
                               report=report, stop_event=stop_event, plant_stats_path=stats_path,
                               max_miss_rate=max_miss_rate, start_timeout=60.0, progress=progress)
        finally:
            bus.shutdown()
        for p in procs:
            try:
                p.wait(10.0)
            except subprocess.TimeoutExpired:
                pass
        return res
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(5.0)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        for lf in logs:
            lf.close()
        if hub is not None:
            hub.close()
