"""The virtual plant as a CAN node: the time master of the bench.

Every period k the node

1. sends ``PLANT_FEEDBACK`` (tag k mod 16, load encoder of the state at t_k)
   and, on its divider, ``PLANT_MOTOR`` (motor encoders);
2. waits for the ``BOARD_COMMAND`` answering tag k -- in ``lockstep`` until it
   comes (or ``cmd_timeout`` passes), in ``realtime`` until the command
   deadline t_k + ``cmd_deadline``;
3. applies it (or, if it did not come, holds the last command: *missing*),
   sends the ``PLANT_STATUS`` page / ``PLANT_DIAG`` page due this cycle,
4. integrates [t_k, t_k+1) and, in ``realtime``, sleeps until t_k+1.

Speed words become speed references w = word * omega_rated / 2^15
(``Params.speed_word_lsb``), exactly as the in-process loop
:func:`hil.sim.loop.run_loop` applies them, so a lockstep run reproduces it bit for bit.

Counters: frames dropped by the receiver (wrong DLC, bad CRC, stale/skipped
counter, unknown ID), *late* commands (a tag other than the awaited one, i.e.
the answer to an earlier cycle), *missing* commands (a cycle integrated with a
held command) and *deadline misses* (missing, or in realtime the cycle's work
ended after t_k+1).  Realtime timing (perf_counter): period jitter = FB-to-FB
interval - Ts, lateness = FB send time - t_k, turnaround = command arrival -
FB send; all summarised min/mean/p99/max by :meth:`PlantNode.timing_stats`.

A run starts when the host heartbeat changes to RUN (or at once with
``autostart``) and ends on host STOP, after ``max_cycles``, or when
``stop_event`` is set (SIGINT/SIGTERM); the node then sends a final burst of
diagnostics and a STOP heartbeat.  The node loop, the codec
(:mod:`hil.wire.protocol`) and the bus (:mod:`hil.wire.transport`) are separate: any
object with python-can's ``send``/``recv`` works as ``bus``; a send the bus
refuses (e.g. bus-off) is counted in ``tx_errors``, never fatal.

Command watchdog (docs/faults.md): ``watchdog_periods`` (N, default
``params.watchdog.plant_periods``) consecutive cycles without a valid command disable
the amplifiers: state FAULT (heartbeat at once, ``PD_State``), ``PS_Faults``
bit :data:`FAULT_AMP_OFF`, and both speed references forced to zero (the
model's stand-in for "amplifier disabled, holding brake": its speed loops
bring the motors to standstill and hold them).  ``recover_periods``
consecutive valid commands re-enable them (state RUN).  ``watchdog_periods=0``
disables it (commands are then held indefinitely, the old behaviour).
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import can

from virtual_plant import encoders
from virtual_plant.plant import Plant

from hil.bench.node import Node, gc_paused
from hil.bench.plant_status import StatusQuantiser
from hil.bench.timing import PlantTiming, summary
from hil.wire import protocol as P
from hil.params import Params, Watchdog

__all__ = ["CLOCKS", "FAULT_AMP_OFF", "PlantCounters", "PlantNode", "RECOVER_PERIODS", "WATCHDOG_PERIODS"]

CLOCKS = ("lockstep", "realtime")
#: default plant watchdog periods and recovery count: ``hil.params.Watchdog`` (justified there)
WATCHDOG_PERIODS = Watchdog().plant_periods
RECOVER_PERIODS = Watchdog().plant_recover
#: PS_Faults bit 6: the amplifiers are disabled by the command watchdog
FAULT_AMP_OFF = P.FAULT_AMP_OFF


@dataclass
class PlantCounters:
    cycles: int = 0
    late_cmd: int = 0
    missing_cmd: int = 0
    deadline_miss: int = 0
    overrun: int = 0          # realtime: cycle work ended after t_k+1
    reanchor: int = 0         # realtime: fell more than 10 periods behind, schedule restarted
    tx_errors: int = 0        # sends the bus refused (bus-off, full queue)
    wd_trips: int = 0         # command watchdog: amplifiers disabled
    wd_off_cycles: int = 0    # cycles integrated with the amplifiers disabled

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class PlantNode(Node):
    """The plant behind CAN.  ``serve()`` runs until ``stop_event`` is set or ``runs`` runs are done."""
    HEARTBEAT = "PLANT_HEARTBEAT"
    ACTIVE_ON_FRAME = False          # idle_timeout: time without a run

    def __init__(self, bus, params: Params, clock: str = "lockstep", *, status_every: int | None = None,
                 cmd_timeout: float = 1.0, cmd_deadline: float | None = None, autostart: bool = False,
                 max_cycles: int | None = None, runs: int | None = None, spin_s: float = 2.0e-4,
                 proto: P.Protocol | None = None, stop_event: threading.Event | None = None,
                 idle_timeout: float | None = None, rt_priority: int | None = None,
                 watchdog_periods: int | None = None, recover_periods: int | None = None, secoc=None):
        if watchdog_periods is None:
            watchdog_periods = params.watchdog.plant_periods
        if recover_periods is None:
            recover_periods = params.watchdog.plant_recover
        for name, v, lo in (("watchdog_periods", watchdog_periods, 0), ("recover_periods", recover_periods, 1)):
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
        if clock not in CLOCKS:
            raise ValueError(f"clock must be one of {CLOCKS}, got {clock!r}")
        super().__init__(bus, proto, tx=["PLANT_FEEDBACK", "PLANT_MOTOR", "PLANT_STATUS", "PLANT_DIAG",
                                         "PLANT_HEARTBEAT"], rx=["BOARD_COMMAND", "HOST_HEARTBEAT"],
                         stop_event=stop_event, rt_priority=rt_priority, idle_timeout=idle_timeout, runs=runs,
                         secoc=secoc)
        self.watchdog_periods = watchdog_periods
        self.recover_periods = recover_periods
        self._diag_pages = 4 if secoc is not None else 3     # page 3 (SECOC) only with a key
        self.amp_disabled = False
        self.wd_log: list[tuple[str, int, str]] = []     # (event, cycle k, reason)
        self.params = params
        self.clock = clock
        self.Ts = params.controller.Ts
        self.status_every = int(status_every or self.proto.divider("PLANT_STATUS"))
        if self.status_every < 1:
            raise ValueError(f"status_every must be >= 1, got {status_every!r}")
        self.cmd_timeout = float(cmd_timeout)
        self.cmd_deadline = float(cmd_deadline if cmd_deadline is not None else 0.8 * self.Ts)
        if not 0 < self.cmd_deadline <= self.Ts and clock == "realtime":
            raise ValueError(f"cmd_deadline must be in (0, Ts], got {self.cmd_deadline!r}")
        self.autostart = autostart
        self.max_cycles = max_cycles
        self.spin_s = spin_s
        self.counters = PlantCounters()
        self.timing = PlantTiming()
        self._stop_run = False
        self._start_run = autostart
        self._diag_page = 0
        self._div_pm = self.proto.divider("PLANT_MOTOR")
        from hil.sim.loop import effective_plant
        self.plant = Plant(effective_plant(params), self.Ts, params.sim.substeps)
        self.plant.step(0.0, 0.0)        # warm up: the first step loads the compiled kernels (~0.5 s),
        self.plant.reset()               # here, not in cycle 0 of the first run (each run resets the plant)
        self.word_lsb = params.speed_word_lsb
        self.bits = params.interface.load_encoder_bits
        self.motor_counts = params.interface.motor_encoder_counts
        self.status_q = StatusQuantiser(self.proto, self.plant.params)

    # ------------------------------------------------------------------ frames
    def count_tx_error(self) -> None:
        self.counters.tx_errors += 1      # per run, with the other counters

    def _diag(self, page: int) -> None:
        st, c, s = self.rx.stats, self.counters, P.sat_u16
        vals = {"PD_BadDlc": s(st.bad_dlc), "PD_BadCrc": s(st.bad_crc), "PD_Stale": s(st.stale),
                "PD_Skipped": s(st.skipped), "PD_UnknownId": s(st.unknown_id), "PD_LateCmd": s(c.late_cmd),
                "PD_MissingCmd": s(c.missing_cmd), "PD_DeadlineMiss": s(c.deadline_miss),
                "PD_ClockMode": P.CLOCK_REALTIME if self.clock == "realtime" else P.CLOCK_LOCKSTEP,
                "PD_State": self.state}
        if page == 3:
            sec = self.secoc_stats
            vals |= {"PD_AuthFail": s(sec.auth_failed), "PD_NotFresh": s(sec.not_fresh),
                     "PD_Unauth": s(sec.unauthenticated)}
        self._send(self.proto.ID_DIAG, self.tx.pack_named("PLANT_DIAG", page, vals))

    def _handle(self, msg, want_tag: int | None):
        """Feed one frame; return (w1, w2, flags) if it is the awaited command, else None."""
        r = self.rx.feed(msg)
        if r is None:
            return None
        name, nib, vals = r
        if name == "BOARD_COMMAND":
            if want_tag is not None and nib == want_tag:
                return vals
            self.counters.late_cmd += 1
            if self.clock == "realtime" and self.timing.fb_t:
                # an answer to an earlier cycle: its turnaround is still a measurement
                back = (want_tag - nib) & 0xF if want_tag is not None else 0
                idx = len(self.timing.fb_t) - 1 - back
                if back and idx >= 0:
                    self.timing.turnaround.append(time.perf_counter() - self.timing.fb_t[idx])
            return None
        self.on_run_control(name, nib, msg.data)          # HOST_HEARTBEAT(_SEC)
        return None

    def on_run_edge(self) -> None:
        if self.state != P.STATE_RUN:
            self._start_run = True

    def on_stop_edge(self) -> None:
        if self.state in (P.STATE_RUN, P.STATE_FAULT):
            self._stop_run = True

    # ------------------------------------------------------------------ serving
    def serve(self) -> None:
        """Wait for runs (host RUN, or at once with ``autostart``) and run them until stopped."""
        self._start_run = self._start_run or self.autostart
        super().serve()

    def on_frame(self, msg) -> None:
        self._handle(msg, None)

    def on_poll(self, now: float) -> None:
        if self._start_run:
            self._start_run = False
            self.run()
            self._t_active = time.monotonic()

    def run(self) -> None:
        """One run from rest: cycles until host STOP, ``max_cycles`` or ``stop_event``."""
        with gc_paused():       # no collector pauses during the run (nothing cyclic is allocated)
            self.plant.reset()
            self.begin_run_counters()
            self.counters = PlantCounters()
            self.timing = PlantTiming()
            self.amp_disabled = False
            self.wd_log = []
            self._stop_run = False
            self.state = P.STATE_RUN
            self._heartbeat(force=True)
            try:
                self._loop(realtime=self.clock == "realtime")
            finally:
                self.state = P.STATE_STOP
                for page in range(self._diag_pages):
                    self._diag(page)
                self._heartbeat(force=True)
                self.state = P.STATE_READY
                self.end_run()

    def _loop(self, realtime: bool) -> None:
        plant, cnt, tim = self.plant, self.counters, self.timing
        pc = time.perf_counter
        Ts, lsb, se = self.Ts, self.word_lsb, self.status_every
        div_pd = self.proto.divider("PLANT_DIAG")
        stop_ev, max_cycles = self.stop_event, self.max_cycles
        w1 = w2 = 0.0                 # held command [rad/s]
        self._wd_miss = self._wd_ok = 0   # consecutive cycles without / with a valid command
        self._snap = None
        s = plant.sample()
        k = 0
        t0 = pc() + Ts
        while not (self._stop_run or stop_ev.is_set() or (max_cycles is not None and k >= max_cycles)):
            t_k = None
            if realtime:
                t0, t_k = self._schedule(t0, k)
            t_fb, deadline = self._send_feedback(k, s, t_k)
            cmd = self._await_command(k & 0xF, deadline)
            missing = cmd is None
            if missing and (self._stop_run or stop_ev.is_set()):
                break                      # the run ends here: not a missed command
            if missing:
                cnt.missing_cmd += 1
                cnt.deadline_miss += 1
            else:
                if realtime:
                    tim.turnaround.append(pc() - t_fb)
                w1 = cmd[0] * lsb
                w2 = cmd[1] * lsb
            if self.watchdog_periods:
                w1, w2 = self._watchdog(missing, k, w1, w2)
            # 3. status (snapshot of t_k with the command applied, as hil.sim.loop.run_loop records it)
            if k % se == 0:
                self._send_status_page(k, (k // se) % 3, w1, w2, missing)
            if k % div_pd == 0:
                self._diag(self._diag_page)
                self._diag_page = (self._diag_page + 1) % self._diag_pages
            self._heartbeat()
            # 4. integrate one period
            s = plant.step(w1, w2)
            k += 1
            cnt.cycles = k
            if realtime and pc() > t0 + k * Ts:
                cnt.overrun += 1
                if not missing:
                    cnt.deadline_miss += 1

    def _schedule(self, t0: float, k: int) -> tuple[float, float]:
        """Realtime: the start t_k of cycle k (restarting the schedule when hopelessly behind); wait for it."""
        Ts = self.Ts
        t_k = t0 + k * Ts
        now = time.perf_counter()
        if now - t_k > 10 * Ts:
            self.counters.reanchor += 1
            t0 = now - k * Ts
            t_k = now
        self._wait_until(t_k)
        return t0, t_k

    def _send_feedback(self, k: int, s, t_k: float | None) -> tuple[float, float]:
        """1. PLANT_FEEDBACK (state at t_k) and, on its divider, PLANT_MOTOR; returns (send time, deadline)."""
        tag, tx, proto = k & 0xF, self.tx, self.proto
        self._send_msg(can.Message(arbitration_id=proto.ID_FEEDBACK, is_extended_id=False,
                                   data=tx.pack("PLANT_FEEDBACK", tag,
                                                encoders.absolute_counts(s.phi_load, self.bits))))
        t_fb = time.perf_counter()
        if t_k is not None:
            self.timing.fb_t.append(t_fb)
            self.timing.lateness.append(t_fb - t_k)
            deadline = t_k + self.cmd_deadline
        else:
            deadline = t_fb + self.cmd_timeout
        if k % self._div_pm == 0:
            inc, mc = encoders.incremental_counts, self.motor_counts
            self._send_msg(can.Message(arbitration_id=proto.ID_MOTOR, is_extended_id=False,
                                       data=tx.pack("PLANT_MOTOR", tag, P.wrap24(inc(s.phi_m1, mc)),
                                                    P.wrap24(inc(s.phi_m2, mc)))))
        return t_fb, deadline

    def _await_command(self, tag: int, deadline: float):
        """2. The command of this cycle, or None when ``deadline`` (perf_counter) passes or the run ends."""
        pc, recv, stop_ev = time.perf_counter, self.bus.recv, self.stop_event
        while True:
            remaining = deadline - pc()
            if remaining <= 0:
                return None
            msg = recv(remaining)
            if msg is None:
                return None
            cmd = self._handle(msg, tag)
            if cmd is not None or self._stop_run or stop_ev.is_set():
                return cmd

    def _watchdog(self, missing: bool, k: int, w1: float, w2: float) -> tuple[float, float]:
        """The command watchdog (module doc); returns the speed references to apply (and hold)."""
        if missing:
            self._wd_miss += 1
            self._wd_ok = 0
        else:
            self._wd_ok += 1
            self._wd_miss = 0
        if not self.amp_disabled:
            if self._wd_miss >= self.watchdog_periods:
                self._wd_event(True, k, f"{self._wd_miss} cycles without a valid command")
        elif self._wd_ok >= self.recover_periods:
            self._wd_event(False, k, f"{self._wd_ok} valid commands")
        if self.amp_disabled:
            self.counters.wd_off_cycles += 1
            return 0.0, 0.0
        return w1, w2

    def _send_status_page(self, k: int, page: int, w1: float, w2: float, missing: bool) -> None:
        if page == 0:
            self.plant.hold(w1, w2)
            self._snap = (self.plant.sample(), k, int(missing) | (2 if self.amp_disabled else 0))
        if self._snap is not None:
            self._send_msg(can.Message(arbitration_id=self.proto.ID_STATUS, is_extended_id=False,
                                       data=self._status(page, self._snap)))

    def _wd_event(self, trip: bool, k: int, reason: str) -> None:
        self.amp_disabled = trip
        self.state = P.STATE_FAULT if trip else P.STATE_RUN
        if trip:
            self.counters.wd_trips += 1
        self.wd_log.append(("trip" if trip else "recover", k, reason))
        self._heartbeat(force=True)

    def _wait_until(self, t: float) -> None:
        """Realtime: handle frames until shortly before ``t``, then spin to ``t``."""
        pc = time.perf_counter
        recv = self.bus.recv
        while True:
            remaining = t - pc() - self.spin_s
            if remaining <= 0:
                break
            msg = recv(remaining)
            if msg is not None:
                self._handle(msg, None)
        while pc() < t:
            pass

    def _status(self, page: int, snap) -> bytes:
        return self.tx.pack("PLANT_STATUS", page, *self.status_q.values(page, snap))

    # ------------------------------------------------------------------ reporting
    def watchdog_report(self) -> dict:
        """The command watchdog of the last run (``results["faults"]["plant"]``, docs/faults.md)."""
        c = self.counters
        return {"periods": self.watchdog_periods, "recover_periods": self.recover_periods, "trips": c.wd_trips,
                "off_cycles": c.wd_off_cycles, "log": list(self.wd_log), "tx_errors": c.tx_errors}

    def timing_stats(self) -> dict:
        """Counters and realtime timing summaries (us) of the last run."""
        tim = self.timing
        Ts = self.Ts
        intervals = [b - a - Ts for a, b in zip(tim.fb_t, tim.fb_t[1:])]
        c = self.counters
        n = max(c.cycles, 1)
        return {
            "clock": self.clock, "Ts": Ts, "counters": c.as_dict(), "rx": self.rx.stats.as_dict(),
            "rx_lifetime": self.rx_totals(), "watchdog": self.watchdog_report(),
            "deadline_miss_rate": c.deadline_miss / n,
            "period_jitter_us": summary(intervals),
            "period_jitter_abs_us": summary([abs(x) for x in intervals]),
            "lateness_us": summary(tim.lateness),
            "turnaround_us": summary(tim.turnaround),
        }
