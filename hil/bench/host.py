"""The harness's node: it streams the guidance, sends RUN/STOP, records every frame and files what it sees.

:class:`Host` waits for the plant and board heartbeats, primes ``lead`` setpoints, sends
the heartbeat RUN, then streams ``HOST_SETPOINT`` frames ``lead`` cycles ahead of the plant
while it records every frame (its own too) and files what it needs into a
:class:`HostRecord`: feedback and commands under their cycle, the ``PLANT_STATUS``
snapshots, the final diagnostics.  Cycle indices are unwrapped from the 4-bit tags:
feedback on the feedback sequence, commands on the feedback count and the command sequence
(:mod:`hil.bench.command_cycles`: neither a board bus-off nor a board lagging 16 periods or
more behind its queue files a command under the wrong cycle); a silence of the plant is
re-anchored on the 16-bit ``PS_Cycle`` (:meth:`Host._reanchor`).
"""
from __future__ import annotations

import math
import threading
import time

import can
import numpy as np

from hil.bench.command_cycles import CommandCycles
from hil.bench.node import Node, gc_paused
from hil.bench.record import BenchError, HostRecord, bus_stamp, late_setpoints
from hil.params import Params
from hil.sim.loop import guidance_angles, guidance_counts, n_steps_for
from hil.wire import protocol as P
from hil.wire.recorder import Recorder

__all__ = ["Host"]

#: PS_Faults bit 6: the plant's amplifiers are off (its command watchdog)
FAULT_AMP_OFF = P.FAULT_AMP_OFF
#: a setpoint sent this many periods (estimated) after its cycle or later is recorded as late
#: (``HostRecord.sp_late``): from 9 on, the board's 4-bit tag check can take it for the cycle 16 n later
#: (one period of margin on the estimate)
SP_LATE_SUSPECT = 8


class Host(Node):
    """The harness's node.  ``run()`` performs one run of ``n_cycles`` cycles and returns the record."""
    HEARTBEAT = "HOST_HEARTBEAT"

    def __init__(self, bus, params: Params, n_cycles: int | None = None, *, recorder: Recorder | None = None,
                 lead: int = 4, proto: P.Protocol | None = None, stop_event: threading.Event | None = None,
                 start_timeout: float = 20.0, stall_timeout: float = 5.0, end_timeout: float = 2.0,
                 guidance: np.ndarray | None = None, clock: str = "lockstep", poll_s: float | None = None,
                 progress=None, end_grace: float = 1.0, secoc=None):
        if not 1 <= lead <= 7:
            raise ValueError(f"lead must be 1..7 cycles (tags are 4 bits), got {lead!r}")
        super().__init__(bus, proto, tx=["HOST_SETPOINT", "HOST_HEARTBEAT"],
                         rx=["PLANT_FEEDBACK", "BOARD_COMMAND", "PLANT_STATUS", "PLANT_DIAG", "BOARD_STATUS",
                             "PLANT_HEARTBEAT", "BOARD_HEARTBEAT"], stop_event=stop_event, secoc=secoc)
        self.clock = clock
        self.progress = progress          # progress(cycles_done, n_cycles), about once a second
        self.poll_s = poll_s
        self.params = params
        self.n = int(n_cycles if n_cycles is not None else
                     (len(guidance) if guidance is not None else n_steps_for(params)))
        if self.n < 1:
            raise ValueError(f"n_cycles must be >= 1, got {self.n}")
        self.recorder = recorder
        self.lead = lead
        self.start_timeout = start_timeout
        self.stall_timeout = stall_timeout
        self.end_timeout = end_timeout
        self.end_grace = end_grace         # [s] after the feedback past the last cycle: wait for its command
        phi = guidance_angles(params, self.n) if guidance is None else np.asarray(guidance, dtype=float)
        if phi.shape != (self.n,):
            raise ValueError(f"guidance must have shape ({self.n},), got {phi.shape}")
        self.cc = [int(c) for c in guidance_counts(phi, params.interface.load_encoder_bits)]

    # ------------------------------------------------------------------ sending
    def _send(self, fid: int, data: bytes) -> None:
        msg = can.Message(arbitration_id=fid, data=data, is_extended_id=False, timestamp=time.time())
        self._send_msg(msg)
        if self.recorder is not None:
            self.recorder(msg)

    def _setpoint(self, k: int) -> None:
        self._send(self.proto.ID_SETPOINT, self.tx.pack("HOST_SETPOINT", k & 0xF, self.cc[k]))
        # a setpoint that reaches the board 9 or more periods after its cycle can pass its 4-bit late
        # check and be taken for the next cycle with its tag: realtime, this thread descheduled after
        # its check (_on_feedback), even inside the send; lockstep, this thread descheduled longer than
        # the board's sync timeout (the board holds and goes on).  Judged at the end against the
        # feedback time stamps, and in realtime also now (latest feedback + the time since)
        now = time.time()
        self._sp_sent_at[k] = now
        if self.clock == "realtime" and self._k_fb >= 0:
            late = self._k_fb + int(max(0.0, now - self._t_fb) / self.params.controller.Ts) - k
            if late >= SP_LATE_SUSPECT:
                self._sp_late[k] = late

    def _stream_to(self, target: int) -> None:
        """Send the setpoints up to cycle ``target`` - 1 (at most the last one)."""
        target = min(target, self.n)
        while self._sp_next < target:
            self._setpoint(self._sp_next)
            self._sp_next += 1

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
            msg, r = self._recv_recorded(0.05)
            if r is not None and r[0] in ("PLANT_HEARTBEAT", "BOARD_HEARTBEAT"):
                seen.add(r[0])

    def _drain(self, limit_s: float = 1.0) -> int:
        """Record and forget the frames queued before this run (a bus shared with earlier runs may hold
        the tail of one that ended early): they must not be filed under this run's cycles."""
        t_end = time.monotonic() + limit_s
        n = 0
        while time.monotonic() < t_end and self._recv_recorded(0.0)[0] is not None:
            n += 1
        self.rx.stats = P.RxStats()          # the counters of this run start here
        return n

    def _recv_recorded(self, timeout: float):
        """One frame (recorded) and its decoding: (msg, (name, nibble, values) or None); (None, None) on timeout."""
        msg = self.bus.recv(timeout)
        if msg is None:
            return None, None
        if self.recorder is not None:
            self.recorder(msg)
        return msg, self.rx.feed(msg)

    def run(self) -> HostRecord:
        """One run (see the module doc); the garbage collector is paused meanwhile (the record only grows)."""
        with gc_paused(freeze=False):
            try:
                return self._run()
            except BaseException:
                self._abandon()
                raise

    def _abandon(self) -> None:
        """The run ends in an error: say STOP, then READY, so that attached nodes are not left mid-run."""
        if self.state != P.STATE_RUN:
            return
        for state in (P.STATE_STOP, P.STATE_READY):
            self.state = state
            try:
                self._heartbeat(force=True)
            except Exception:        # the bus may be gone: nothing more to do
                pass

    def _begin(self, rec: HostRecord) -> None:
        """A fresh run: prime the setpoint stream, RUN."""
        self._k_fb = -1
        self._cmds = CommandCycles()
        self._t_fb = math.nan
        self._sp_sent_at: dict = {}                   # cycle -> time.time() its setpoint's send returned
        self._sp_late: dict = {}
        # re-anchoring on PS_Cycle: the feedback cycles filed since the last PS_Cycle that agreed,
        # and the first command filed since then
        self._since: list = []
        self._cmd_i0 = 0
        self._snap = None
        self._sp_next = 0
        # the plant's feedback past the last cycle may overtake the board's last command (udp_loopback
        # sends to each peer in turn): wait up to end_grace for it instead of ending the run at once
        self._t_past_end = None
        self._stream_to(self.lead)
        self.state = P.STATE_RUN
        self._heartbeat(force=True)
        rec.t_start = time.time()

    def _next_frame(self):
        poll_s, recv = self.poll_s, self.bus.recv
        if not poll_s:
            return recv(0.05)
        # batch mode (threads of one process): drain what is there, then nap, instead of waking
        # for every frame and competing for the GIL with the plant and the board
        msg = recv(0.0)
        if msg is None:
            time.sleep(poll_s)
            msg = recv(0.0)
            if msg is None:
                msg = recv(0.05)
        return msg

    def _run(self) -> HostRecord:
        rec = HostRecord(n_cycles=self.n, setpoints=self.cc)
        self._drain()
        self.wait_for_nodes(rec)
        self._begin(rec)
        proto = self.proto
        handlers = {proto.ID_FEEDBACK: self._on_feedback, proto.ID_COMMAND: self._on_command,
                    proto.ID_STATUS: self._on_status, proto.ID_DIAG: self._on_final,
                    proto.ID_BOARD_STATUS: self._on_final, proto.ID_PLANT_HB: self._on_final,
                    proto.ID_BOARD_HB: self._on_final}
        feed, recorder, stop_ev = self.rx.feed, self.recorder, self.stop_event
        id_fb = proto.ID_FEEDBACK
        lockstep_stamps = recorder is not None and getattr(recorder, "stamps", None) is not None \
            and recorder.stamps.mode == "lockstep"
        t_last = t_prog = time.monotonic()
        while True:
            msg = self._next_frame()
            now = time.monotonic()
            if msg is None:
                if self._t_past_end is not None and now - self._t_past_end > self.end_grace:
                    break
                if self._stalled(rec, now, t_last):
                    break
                self._heartbeat()
                if stop_ev.is_set():
                    rec.aborted = "interrupted"
                    break
                continue
            rec.frames += 1
            r = feed(msg)
            if r is not None and msg.arbitration_id == id_fb:
                t_last = now                  # the stall clock: valid feedback, not just any frame
                if lockstep_stamps:
                    recorder.new_cycle(self._fb_cycle(r[1]))     # this feedback opens its cycle
            if recorder is not None:
                recorder(msg)
            if t_last != now and self._stalled(rec, now, t_last):
                break
            if r is not None and handlers[msg.arbitration_id](rec, r[0], r[1], r[2], msg):
                break
            if self._t_past_end is not None and now - self._t_past_end > self.end_grace:
                break                      # the last command is lost for good
            if now - self._t_hb >= 0.1:
                self._heartbeat()
                if self.progress is not None and now - t_prog >= 1.0:
                    self.progress(self._k_fb + 1, self.n)
                    t_prog = now
            if stop_ev.is_set():
                rec.aborted = "interrupted"
                break
        rec.t_end = time.time()
        rec.cmd_jumps = self._cmds.jumps_report(rec.cmd)
        rec.sp_late = late_setpoints(rec.fb, self._sp_sent_at, self._sp_late, SP_LATE_SUSPECT)
        if lockstep_stamps:
            recorder.new_cycle(self.n)          # STOP and the final diagnostics: after the last cycle
        if self.progress is not None:
            self.progress(min(self._k_fb + 1, self.n), self.n)
        self.finish(rec)
        return rec

    def _stalled(self, rec: HostRecord, now: float, t_fb: float) -> bool:
        """No valid feedback for ``stall_timeout`` (other frames do not count: a flood of foreign or
        refused frames must not hide a stopped plant); sets ``rec.aborted``."""
        if self._t_past_end is not None or now - t_fb <= self.stall_timeout:
            return False
        rec.aborted = (f"bus stalled: no valid feedback for {self.stall_timeout:g} s at cycle {self._k_fb} "
                       f"({rec.frames} frames received in all)") + self._not_started(rec)
        return True

    def _not_started(self, rec: HostRecord) -> str:
        """Why a run never began, when the nodes' heartbeats say they did not take the host's RUN."""
        idle = [n for n, st in (("plant", rec.plant_state), ("board", rec.board_state)) if st != P.STATE_RUN]
        if self._k_fb >= 0 or not idle:
            return ""
        how = "with" if self.secoc is not None else "without"
        return (f"; the {' and the '.join(idle)} never took the host's RUN (host {how} a SecOC key: "
                f"every node needs the same key as the host, and clocks that agree within the freshness window)")

    def _fb_cycle(self, tag: int) -> int:
        """The cycle of a feedback with this tag: the next one after the last, modulo 16."""
        k_fb = self._k_fb
        return tag if k_fb < 0 else k_fb + (((tag - k_fb) & 0xF) or 16)

    def _on_feedback(self, rec: HostRecord, name, nib: int, vals, msg) -> bool:
        self._k_fb = k_fb = self._fb_cycle(nib)
        self._t_fb = ts = bus_stamp(msg)
        rec.fb[k_fb] = (vals[0], ts)
        since = self._since
        since.append(k_fb)
        if len(since) > 512:      # no PS_Cycle for long (status frames lost): keep the recent past
            del since[:256]
        if self.clock == "realtime":
            # the plant runs on without us: never stream a setpoint for a cycle it has probably
            # passed (a tag 9..15 cycles behind the board would alias to 'ahead'); the board holds
            # the last one instead and says so in its command, which the shadow follows
            k_est = k_fb + int(max(0.0, time.time() - ts) / self.params.controller.Ts)
            if self._sp_next <= k_est:
                rec.sp_skipped += k_est + 1 - self._sp_next
                self._sp_next = k_est + 1
        self._stream_to(k_fb + 1 + self.lead)
        if k_fb >= self.n and self._t_past_end is None:
            self._t_past_end = time.monotonic()
        return self._done(self._cmds.last, k_fb)

    def _on_command(self, rec: HostRecord, name, nib: int, vals, msg) -> bool:
        # the cycle it answers, from its tag and the feedback seen (hil.bench.command_cycles: a silence
        # of the board, or a board lagging 16 periods or more, aliases the 4-bit tags)
        k = self._cmds.file(rec.cmd, nib, self._k_fb, (vals[0], vals[1], vals[2], bus_stamp(msg)))
        return self._done(k, self._k_fb)

    def _done(self, last_cmd_k: int, k_fb: int) -> bool:
        """The run's last cycle is answered, and no command filing is still a hypothesis a later
        command could refute (otherwise the run ends on ``end_grace``)."""
        n = self.n
        return last_cmd_k >= n - 1 and k_fb >= n - 1 and not self._cmds.pending

    def _on_status(self, rec: HostRecord, name, nib: int, vals, msg) -> bool:
        snap = self._snap
        if nib == 0:
            k_fb = self._k_fb
            ref = k_fb if k_fb >= 0 else 0
            d = (vals[2] - ref) & 0xFFFF
            ks = ref + (d - 0x10000 if d >= 0x8000 else d)
            self._snap = [ks, vals[0], vals[1]]
            if k_fb >= 0:
                lost = ((ks - k_fb) >> 4) << 4 if ks - k_fb >= 16 else 0
                if lost and not self._silence_matches(rec, lost):
                    rec.reanchors_refused.append((k_fb, lost, vals[2]))
                    self._snap = None            # its cycle number is not believable: drop the snapshot
                    return False
                if lost:
                    self._cmds.last = self._reanchor(rec, self._since, self._cmd_i0, lost, self._cmds.last,
                                                     self._sp_next, ks)
                    self._k_fb = k_fb + lost
                    self._sp_next += lost
                self._since = [self._k_fb]
                self._cmd_i0 = len(rec.cmd)
        elif snap is not None and nib == 1 and len(snap) == 3:
            snap += vals
        elif snap is not None and nib == 2 and len(snap) == 6:
            snap += vals
            rec.status.append(tuple(snap))
            rec.fault_reports["plant"] += bool(vals[-1] & FAULT_AMP_OFF)
            self._snap = None
        else:
            self._snap = None          # a page was lost: drop the incomplete snapshot
        return False

    def _on_final(self, rec: HostRecord, name, nib: int, vals, msg) -> bool:
        """Diagnostic pages and the nodes' heartbeats (also what :meth:`finish` collects)."""
        if name == "PLANT_DIAG":
            rec.plant_diag[nib] = vals
        elif name == "BOARD_STATUS":
            rec.board_status[nib] = vals
        elif name == "PLANT_HEARTBEAT":
            rec.plant_state = nib
            rec.fault_reports["plant"] += nib == P.STATE_FAULT
        elif name == "BOARD_HEARTBEAT":
            rec.board_state = nib
            rec.fault_reports["board"] += nib == P.STATE_FAULT
        return False

    @staticmethod
    def _silence(rec: HostRecord, since: list) -> tuple[int, float, float]:
        """The longest pause between the feedback frames filed since the last agreeing ``PS_Cycle``:
        (first cycle after it, the pause [s], the median feedback interval [s]) by bus time stamps."""
        fb = rec.fb
        g, best, dts = (since[0] if since else 0), 0.0, []
        for a, b in zip(since, since[1:]):
            dt = fb[b][1] - fb[a][1] if a in fb and b in fb else 0.0
            if not math.isfinite(dt):
                dt = 0.0
            dts.append(dt)
            if dt > best:
                best, g = dt, b
        dts.sort()
        return g, best, (dts[len(dts) // 2] if dts else 0.0)

    def _silence_matches(self, rec: HostRecord, lost: int) -> bool:
        """A re-anchor by ``lost`` cycles needs a matching silence on the bus: a pause of at least half of
        ``lost`` typical feedback intervals (and of 8).  A ``PS_Cycle`` far ahead without one (a spoofed
        or corrupted status frame) is refused and counted (``HostRecord.reanchors_refused``)."""
        _g, pause, typical = self._silence(rec, self._since)
        if typical <= 0.0:
            return pause > 0.0
        return pause >= max(8.0, 0.5 * lost) * typical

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
        g = self._silence(rec, since)[0]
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
            for late in (self._sp_late, self._sp_sent_at):
                if h in late:
                    late[h + lost] = late.pop(h)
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
            msg, r = self._recv_recorded(0.05)
            if r is None:
                continue
            self._on_final(rec, *r, msg)
            if rec.plant_state == P.STATE_STOP and rec.board_state == P.STATE_STOP:
                break
        rec.rx = self.rx.stats.as_dict()
        self.state = P.STATE_READY
        self._heartbeat(force=True)
