"""The integer firmware model as a CAN node: it knows only frames.

On every valid ``PLANT_FEEDBACK`` (tag k) the board takes the guidance
setpoint the host streamed for tag k, runs
:func:`firmware_model.board_q.board_step` on (phi_c counts, load counts) and
answers with ``BOARD_COMMAND`` (tag k, both speed words, flags).  Setpoints
arrive ahead of time (the host leads by a few cycles) and wait in a 16-slot
table indexed by tag; a setpoint for a cycle already behind the last feedback
is *late* (counted, dropped).  If the setpoint of cycle k is not there:

- default (free running, what a real board does): hold the last setpoint,
  count *missing*, set ``CMD_FLAG_SP_HELD`` in the command;
- ``sync=True`` (lockstep benches): wait for it up to ``sync_timeout`` [s],
  then hold as above.

Host heartbeat RUN (a transition) resets the controller state
(:func:`board_reset`), STOP clears the setpoint table.  Every
``BOARD_STATUS`` divider cycles one status page goes out (mode, state,
saturation counters, receive error counters); heartbeats every 100 ms.
Bad frames are counted by the receiver (:class:`hil.wire.protocol.Receiver`) and
never raise; a send the bus refuses (e.g. bus-off) is counted in ``tx_errors``.

Feedback watchdog (docs/faults.md): while RUN, the board counts the control
periods without a valid ``PLANT_FEEDBACK``, i.e. time, never frames: the tag gap seen
at the next valid one, the periods whose own feedback frame came but was rejected (a
rejected frame with the tag of the next period; replays, duplicates and junk carry no
time and are only counted by the receiver), and (free running, ``sync=False``) the wall
clock in units of Ts.  At ``watchdog_periods`` (N,
default ``params.watchdog.board_periods``) it trips: state FAULT (heartbeat sent at
once, ``BS_State``), every command is then zero (``CMD_FLAG_WATCHDOG``) and the
controller is frozen (no step: its integrator and lags keep their values, so
nothing winds up).  After ``recover_periods`` consecutive valid feedbacks it
resumes from that state and returns to RUN.
``watchdog_periods=0`` disables it.
"""
from __future__ import annotations

import threading
import time

from firmware_model.design import compensator_code
from firmware_model import impl as board_impl

from hil.bench.node import Node
from hil.wire import protocol as P
from hil.equiv.boards import compile_params as compile_for   # the board's const block: one home, hil.equiv.boards
from hil.params import Params, Watchdog

__all__ = ["BoardNode", "CMD_FLAG_WATCHDOG", "RECOVER_PERIODS", "WATCHDOG_PERIODS", "compile_for"]

#: default board watchdog periods and recovery count: ``hil.params.Watchdog`` (justified there)
WATCHDOG_PERIODS = Watchdog().board_periods
RECOVER_PERIODS = Watchdog().board_recover
#: CMD_Flags bit 3: the command is the watchdog's zero, not the controller's output
CMD_FLAG_WATCHDOG = P.CMD_FLAG_WATCHDOG


class BoardNode(Node):
    """The board behind CAN.  ``serve()`` runs until ``stop_event`` is set (or ``idle_timeout``)."""
    HEARTBEAT = "BOARD_HEARTBEAT"

    def __init__(self, bus, params: Params, *, sync: bool = False, sync_timeout: float = 0.5,
                 proto: P.Protocol | None = None, stop_event: threading.Event | None = None,
                 idle_timeout: float | None = None, rt_priority: int | None = None, runs: int | None = None,
                 watchdog_periods: int | None = None, recover_periods: int | None = None, impl: str = "python",
                 secoc=None):
        if watchdog_periods is None:
            watchdog_periods = params.watchdog.board_periods
        if recover_periods is None:
            recover_periods = params.watchdog.board_recover
        for name, v in (("watchdog_periods", watchdog_periods), ("recover_periods", recover_periods)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 0 or (name == "recover_periods" and v < 1):
                raise ValueError(f"{name} must be an integer >= {0 if name == 'watchdog_periods' else 1}, "
                                 f"got {v!r}")
        super().__init__(bus, proto, tx=["BOARD_COMMAND", "BOARD_STATUS", "BOARD_HEARTBEAT"],
                         rx=["PLANT_FEEDBACK", "HOST_SETPOINT", "HOST_HEARTBEAT"], stop_event=stop_event,
                         rt_priority=rt_priority, idle_timeout=idle_timeout, runs=runs, secoc=secoc)
        self._status_pages = 5 if secoc is not None else 4    # page 4 (SECOC) only with a key
        self.watchdog_periods = watchdog_periods
        self.recover_periods = recover_periods
        self.params = params
        self.sync = sync
        self.sync_timeout = float(sync_timeout)
        self.coeffs, self.compile_report = compile_for(params)
        self.mode = compensator_code(params.controller.compensator)
        self.board = board_impl.get(impl)            # python | c (firmware_model.impl)
        self.st = self.board.board_init(self.coeffs)
        self.slots: list[int | None] = [None] * P.TAG_MOD
        self.last_tag: int | None = None
        self.held = 0                   # the setpoint used when one is missing (counts)
        self.missing_sp = 0
        self.late_sp = 0
        self.steps = 0
        self._pending: tuple[int, int, float] | None = None   # (tag, load counts, arrival) in sync mode
        self._status_page = 0
        self._early: tuple[int, int] | None = None    # a feedback that came before the host's RUN
        self._div_bs = self.proto.divider("BOARD_STATUS")
        # free running: the watchdog also counts wall-clock periods (lockstep: only the plant's tags)
        self._wd_wall = watchdog_periods * params.controller.Ts if watchdog_periods and not sync else None
        self._poll = 0.02 if self._wd_wall is None else min(0.02, self._wd_wall / 2)
        self._wd_reset()
        self.wd_trips = 0
        self.wd_zero_cmds = 0
        self.wd_log: list[tuple[str, int, str]] = []     # (event, steps so far, reason)

    def _wd_reset(self) -> None:
        self._wd_tag: int | None = None       # tag of the last valid feedback
        self._wd_t: float | None = None       # its arrival (monotonic)
        self._wd_bad = 0                       # periods since then whose feedback came but was rejected
        self._wd_ok = 0                        # consecutive valid feedbacks while in FAULT

    # ------------------------------------------------------------------ frames
    def status_values(self, page: int) -> tuple:
        s, st, rx = P.sat_u16, self.st, self.rx.stats
        vals = {"BS_Mode": self.mode, "BS_State": self.state, "BS_SatW1": s(st.sat_w1), "BS_SatW2": s(st.sat_w2),
                "BS_BadDlc": s(rx.bad_dlc), "BS_BadCrc": s(rx.bad_crc), "BS_Stale": s(rx.stale),
                "BS_Skipped": s(rx.skipped), "BS_UnknownId": s(rx.unknown_id), "BS_MissingSp": s(self.missing_sp),
                "BS_LateSp": s(self.late_sp), "BS_SatInt": s(st.sat_x), "BS_Steps": self.steps & 0xFFFF}
        if page == 4:
            sec = self.secoc_stats
            vals |= {"BS_AuthFail": s(sec.auth_failed), "BS_NotFresh": s(sec.not_fresh),
                     "BS_Unauth": s(sec.unauthenticated)}
        return self.proto.values_of("BOARD_STATUS", page, vals)

    def _status(self, page: int) -> None:
        self._send(self.proto.ID_BOARD_STATUS, self.tx.pack("BOARD_STATUS", page, *self.status_values(page)))

    def on_frame(self, msg) -> None:
        """Handle one frame from the bus (never raises for bad frames: they are counted)."""
        r = self.rx.feed(msg)
        if r is None:
            if msg.arbitration_id == self.proto.ID_FEEDBACK and self.watchdog_periods:
                self._wd_rejected(msg)
            return
        name, nib, vals = r
        if name == "PLANT_FEEDBACK":
            self._on_feedback(nib, vals[0])
        elif name == "HOST_SETPOINT":
            self._on_setpoint(nib, vals[0])
        else:
            self.on_run_control(name, nib, msg.data)

    def _on_setpoint(self, tag: int, phi_c: int) -> None:
        pend = self._pending
        if pend is not None and pend[0] == tag:
            self._pending = None
            self._step(tag, phi_c, pend[1], held=False)
            return
        if self.last_tag is not None and P.tag_ahead(tag, self.last_tag) <= 0:
            self.late_sp += 1            # its cycle has been stepped already
            return
        self.slots[tag] = phi_c

    def _wd_rejected(self, msg) -> None:
        """A rejected feedback frame is evidence of a period without valid feedback only if it carries the
        tag of the next period (the plant's own frame, damaged): a replay, a duplicate or junk does not
        advance the watchdog's time, so they cannot trip it while valid feedback keeps coming."""
        data = msg.data
        if self._wd_tag is None or len(data) < 2 or (data[1] >> 4) != (self._wd_tag + 1 + self._wd_bad) & 0xF:
            return
        self._wd_bad += 1
        self._wd_ok = 0
        if self.state == P.STATE_RUN and self._wd_bad >= self.watchdog_periods:
            self._wd_trip(f"{self._wd_bad} periods without valid feedback (their frames rejected)")

    def _wd_trip(self, reason: str) -> None:
        self.state = P.STATE_FAULT
        self.wd_trips += 1
        self._wd_ok = 0
        self._pending = None
        self.wd_log.append(("trip", self.steps, reason))
        self._heartbeat(force=True)

    def _wd_feedback(self, tag: int) -> bool:
        """Watchdog bookkeeping of a valid feedback; True if the board is (still) in FAULT."""
        if self._wd_tag is not None:
            missed = max(((tag - self._wd_tag) & 0xF) - 1, self._wd_bad)
            if self.state == P.STATE_RUN and missed >= self.watchdog_periods:
                self._wd_trip(f"{missed} periods without valid feedback")
        ok_run = self._wd_tag is not None and ((tag - self._wd_tag) & 0xF) == 1 and self._wd_bad == 0
        self._wd_tag = tag
        self._wd_t = time.monotonic()
        self._wd_bad = 0
        if self.state != P.STATE_FAULT:
            return False
        self._wd_ok = self._wd_ok + 1 if ok_run or self._wd_ok == 0 else 1
        if self._wd_ok >= self.recover_periods:
            self.state = P.STATE_RUN      # resume: the controller state was frozen, not wound up
            self.wd_log.append(("recover", self.steps, f"{self._wd_ok} valid feedbacks"))
            self._heartbeat(force=True)
            return False
        return True

    def _wd_zero(self, tag: int) -> None:
        """FAULT: answer with a zero command; the setpoint of that cycle is used up."""
        self.slots[tag] = None
        self._send(self.proto.ID_COMMAND, self.tx.pack("BOARD_COMMAND", tag, 0, 0, CMD_FLAG_WATCHDOG))
        self.last_tag = tag
        self.wd_zero_cmds += 1

    def _on_feedback(self, tag: int, load: int) -> None:
        if self._host_state is not None and self._host_state != P.STATE_RUN and self.state == P.STATE_READY:
            # a host drives this board and has not said RUN: the plant's first feedback may overtake the
            # host's RUN (two senders).  Keep it for the RUN edge if this run's setpoints are primed (a
            # frame after the last STOP, before any priming, is the previous run's tail: dropped)
            if any(sp is not None for sp in self.slots):
                self._early = (tag, load)
            return
        if self.watchdog_periods and self._wd_feedback(tag):
            self._forget_skipped(tag)
            self._wd_zero(tag)
            return
        if self._pending is not None:    # the previous cycle never got its setpoint
            ptag, pload, _ = self._pending
            self._pending = None
            self._step(ptag, None, pload, held=True)
        self._forget_skipped(tag)
        sp = self.slots[tag]
        if sp is not None:
            self.slots[tag] = None
            self._step(tag, sp, load, held=False)
        elif self.sync:
            self.last_tag = tag
            self._pending = (tag, load, time.monotonic())
        else:
            self._step(tag, None, load, held=True)

    def _forget_skipped(self, tag: int) -> None:
        """The cycles skipped since the last answered feedback (lost feedback): their setpoints are dead.
        Also on the watchdog's path: a setpoint left in its slot across a trip would otherwise be taken,
        16 cycles later, for the cycle with the same tag (issue 13: false mismatches after a recovery)."""
        if self.last_tag is not None:
            for j in range(1, (tag - self.last_tag) & 0xF):
                self.slots[(self.last_tag + j) & 0xF] = None

    def _step(self, tag: int, phi_c: int | None, load: int, held: bool) -> None:
        if held or phi_c is None:
            self.missing_sp += 1
            phi_c = self.held
            held = True
        else:
            self.held = phi_c
        st = self.st
        s1, s2 = st.sat_w1, st.sat_w2
        w1, w2 = self.board.board_step(st, self.coeffs, phi_c, load)
        flags = (P.CMD_FLAG_SP_HELD if held else 0) | (P.CMD_FLAG_SAT_W1 if st.sat_w1 != s1 else 0) | \
            (P.CMD_FLAG_SAT_W2 if st.sat_w2 != s2 else 0)
        self._send(self.proto.ID_COMMAND, self.tx.pack("BOARD_COMMAND", tag, w1, w2, flags))
        self.last_tag = tag
        self.steps += 1
        if self.steps % self._div_bs == 0:
            self._status(self._status_page)
            self._status_page = (self._status_page + 1) % self._status_pages

    def on_run_edge(self) -> None:
        self.board.board_reset(self.st)
        self.begin_run_counters()
        self.held = 0
        self.missing_sp = self.late_sp = self.steps = 0
        self.last_tag = None
        self._pending = None
        self._wd_reset()
        self.wd_trips = self.wd_zero_cmds = 0
        self.wd_log = []
        self.state = P.STATE_RUN
        self._heartbeat(force=True)
        early, self._early = self._early, None
        if early is not None:
            self._on_feedback(*early)        # the feedback that overtook the RUN, answered now

    def on_stop_edge(self) -> None:
        self._early = None
        self.slots = [None] * P.TAG_MOD
        self.last_tag = None
        self._pending = None
        self._wd_reset()
        if self.state in (P.STATE_RUN, P.STATE_FAULT):
            self.state = P.STATE_STOP
            self.final_burst()
            self.end_run()
        self.state = P.STATE_READY

    def final_burst(self) -> None:
        """All status pages and a heartbeat at once (end of a run, shutdown)."""
        for page in range(self._status_pages):
            self._status(page)
        self._heartbeat(force=True)

    # ------------------------------------------------------------------ serving
    def poll_timeout(self) -> float:
        return self._poll if self._pending is None else min(self._poll, self.sync_timeout)

    def on_poll(self, now: float) -> None:
        pend = self._pending
        if pend is not None and now - pend[2] > self.sync_timeout:
            self._pending = None
            self._step(pend[0], None, pend[1], held=True)
        if self._wd_wall is not None and self.state == P.STATE_RUN and self._wd_t is not None \
                and now - self._wd_t > self._wd_wall:
            self._wd_trip(f"no valid feedback for {(now - self._wd_t) * 1e3:.1f} ms "
                          f"(> {self.watchdog_periods} Ts)")

    def on_serve_end(self) -> None:
        self.state = P.STATE_STOP
        if self.done:
            return              # the last run's STOP sent the final burst already
        try:
            self.final_burst()
        except Exception:       # the bus may be gone already at shutdown
            pass

    def watchdog_report(self) -> dict:
        """The feedback watchdog of the last run (``results["faults"]["board"]``, docs/faults.md)."""
        return {"periods": self.watchdog_periods, "recover_periods": self.recover_periods, "trips": self.wd_trips,
                "zero_commands": self.wd_zero_cmds, "state": P.STATE_NAMES[self.state], "log": list(self.wd_log),
                "tx_errors": self.tx_errors}

    def stats(self) -> dict:
        return {"steps": self.steps, "missing_sp": self.missing_sp, "late_sp": self.late_sp,
                "rx": self.rx.stats.as_dict(), "rx_lifetime": self.rx_totals(), "saturation": self.st.counters(),
                "tx_errors": self.tx_errors, "watchdog": self.watchdog_report()}
