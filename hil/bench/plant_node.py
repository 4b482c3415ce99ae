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

import math
import threading
import time
from dataclasses import dataclass, field

import can

from virtual_plant import encoders
from virtual_plant.plant import Plant

from hil.wire import protocol as P
from hil.params import Params, Watchdog

CLOCKS = ("lockstep", "realtime")
#: default plant watchdog periods and recovery count: ``hil.params.Watchdog`` (justified there)
WATCHDOG_PERIODS = Watchdog().plant_periods
RECOVER_PERIODS = Watchdog().plant_recover
#: PS_Faults bit 6: the amplifiers are disabled by the command watchdog
FAULT_AMP_OFF = 0x40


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


@dataclass
class PlantTiming:
    """Raw realtime timing samples [s] (perf_counter)."""
    fb_t: list = field(default_factory=list)        # FB send times
    lateness: list = field(default_factory=list)    # FB send time - scheduled t_k
    turnaround: list = field(default_factory=list)  # command arrival - FB send of its cycle


def _summary(values, scale: float = 1e6) -> dict:
    """min/mean/p99/max of ``values`` times ``scale`` (default: s -> us); empty -> NaNs."""
    if not values:
        return {"n": 0, "min": math.nan, "mean": math.nan, "p99": math.nan, "max": math.nan}
    v = sorted(values)
    n = len(v)
    p99 = v[min(n - 1, int(math.ceil(0.99 * n)) - 1)]
    return {"n": n, "min": v[0] * scale, "mean": sum(v) / n * scale, "p99": p99 * scale, "max": v[-1] * scale}


class PlantNode:
    """The plant behind CAN.  ``serve()`` runs until ``stop_event`` is set or ``runs`` runs are done."""

    def __init__(self, bus, params: Params, clock: str = "lockstep", *, status_every: int | None = None,
                 cmd_timeout: float = 1.0, cmd_deadline: float | None = None, autostart: bool = False,
                 max_cycles: int | None = None, runs: int | None = None, spin_s: float = 2.0e-4,
                 proto: P.Protocol | None = None, stop_event: threading.Event | None = None,
                 idle_timeout: float | None = None, rt_priority: int | None = None,
                 watchdog_periods: int | None = None, recover_periods: int | None = None):
        if watchdog_periods is None:
            watchdog_periods = params.watchdog.plant_periods
        if recover_periods is None:
            recover_periods = params.watchdog.plant_recover
        for name, v, lo in (("watchdog_periods", watchdog_periods, 0), ("recover_periods", recover_periods, 1)):
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
        self.watchdog_periods = watchdog_periods
        self.recover_periods = recover_periods
        self.amp_disabled = False
        self.wd_log: list[tuple[str, int, str]] = []     # (event, cycle k, reason)
        if clock not in CLOCKS:
            raise ValueError(f"clock must be one of {CLOCKS}, got {clock!r}")
        self.bus = bus
        self.params = params
        self.clock = clock
        self.proto = proto or P.default_protocol()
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
        self.runs = runs
        self.spin_s = spin_s
        self.stop_event = stop_event or threading.Event()
        self.idle_timeout = idle_timeout
        self.rt_priority = rt_priority
        self.state = P.STATE_READY
        self.runs_done = 0
        self.tx = P.Sender(self.proto, ["PLANT_FEEDBACK", "PLANT_MOTOR", "PLANT_STATUS", "PLANT_DIAG",
                                        "PLANT_HEARTBEAT"])
        self.rx = P.Receiver(self.proto, ["BOARD_COMMAND", "HOST_HEARTBEAT"])
        self.counters = PlantCounters()
        self.timing = PlantTiming()
        self._host_state: int | None = None
        self._stop_run = False
        self._start_run = False
        self._t_boot = time.monotonic()
        self._t_hb = 0.0
        self._diag_page = 0
        # wire scaling of the status fields, read from the DBC
        db = self.proto.db
        ps = db.get_message_by_name("PLANT_STATUS")
        self._inv = {s.name: 1.0 / s.scale for s in ps.signals if s.scale != 1}
        from hil.sim.loop import effective_plant
        self.plant = Plant(effective_plant(params), self.Ts, params.sim.substeps)
        self.word_lsb = params.speed_word_lsb
        self.bits = params.interface.load_encoder_bits
        self.motor_counts = params.interface.motor_encoder_counts
        self.i_lim = 0.999 * self.plant.params.i_max
        self.u_lim = 0.999 * self.plant.params.voltage_limit_V

    # ------------------------------------------------------------------ frames
    def _send(self, frame_id: int, data: bytes) -> None:
        self._send_msg(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))

    def _send_msg(self, msg) -> None:
        try:
            self.bus.send(msg)
        except can.CanError:
            self.counters.tx_errors += 1      # bus-off, full queue: counted, never fatal

    def _heartbeat(self, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._t_hb >= 0.1:
            self._t_hb = now
            up = min(int(now - self._t_boot), 0xFFFF)
            self._send(self.proto.ID_PLANT_HB, self.tx.pack("PLANT_HEARTBEAT", self.state, up))

    def _diag(self, page: int) -> None:
        st, c = self.rx.stats, self.counters
        s = P.sat_u16
        if page == 0:
            vals = (s(st.bad_dlc), s(st.bad_crc), s(st.stale))
        elif page == 1:
            vals = (s(st.skipped), s(st.unknown_id), s(c.late_cmd))
        else:
            vals = (s(c.missing_cmd), s(c.deadline_miss),
                    P.CLOCK_REALTIME if self.clock == "realtime" else P.CLOCK_LOCKSTEP, self.state)
        self._send(self.proto.ID_DIAG, self.tx.pack("PLANT_DIAG", page, *vals))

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
        # HOST_HEARTBEAT
        prev = self._host_state
        self._host_state = nib
        if nib == P.STATE_RUN and prev != P.STATE_RUN and self.state != P.STATE_RUN:
            self._start_run = True
        elif nib == P.STATE_STOP and self.state in (P.STATE_RUN, P.STATE_FAULT):
            self._stop_run = True
        return None

    # ------------------------------------------------------------------ serving
    def serve(self) -> None:
        """Wait for runs (host RUN or autostart) and run them until stopped."""
        from hil.wire.transport import set_rt_priority
        set_rt_priority(self.rt_priority)
        recv = self.bus.recv
        t_idle = time.monotonic()
        self._heartbeat(force=True)
        if self.autostart:
            self._start_run = True
        while not self.stop_event.is_set():
            if self._start_run:
                self._start_run = False
                self.run()
                t_idle = time.monotonic()
                if self.runs is not None and self.runs_done >= self.runs:
                    break
                continue
            msg = recv(0.05)
            if msg is not None:
                self._handle(msg, None)
            self._heartbeat()
            if self.idle_timeout is not None and time.monotonic() - t_idle > self.idle_timeout:
                break

    def run(self) -> None:
        """One run from rest: cycles until host STOP, ``max_cycles`` or ``stop_event``."""
        import gc
        gc_was = gc.isenabled()
        gc.collect()
        gc.freeze()            # the imports' objects out of reach of the collector,
        gc.disable()           # and no collector pauses during the run (nothing cyclic is allocated)
        self.plant.reset()
        self.counters = PlantCounters()
        self.timing = PlantTiming()
        self.amp_disabled = False
        self.wd_log = []
        self._stop_run = False
        self.state = P.STATE_RUN
        self._heartbeat(force=True)
        try:
            if self.clock == "lockstep":
                self._loop(realtime=False)
            else:
                self._loop(realtime=True)
        finally:
            self.state = P.STATE_STOP
            for page in (0, 1, 2):
                self._diag(page)
            self._heartbeat(force=True)
            self.state = P.STATE_READY
            self.runs_done += 1
            if gc_was:
                gc.enable()

    def _loop(self, realtime: bool) -> None:
        proto, tx, bus = self.proto, self.tx, self.bus
        plant = self.plant
        Msg = can.Message
        send = self._send_msg
        recv = bus.recv
        pc = time.perf_counter
        ID_FB, ID_PM, ID_PS = proto.ID_FEEDBACK, proto.ID_MOTOR, proto.ID_STATUS
        div_pm = proto.divider("PLANT_MOTOR")
        div_pd = proto.divider("PLANT_DIAG")
        se = self.status_every
        bits, mcounts, lsb = self.bits, self.motor_counts, self.word_lsb
        abs_counts, inc_counts = encoders.absolute_counts, encoders.incremental_counts
        Ts = self.Ts
        cnt, tim = self.counters, self.timing
        fb_t, lateness, turnaround = tim.fb_t, tim.lateness, tim.turnaround
        stop_ev = self.stop_event
        max_cycles = self.max_cycles
        w1 = w2 = 0.0                 # held command [rad/s]
        wd_n, wd_r = self.watchdog_periods, self.recover_periods
        wd_miss = wd_ok = 0           # consecutive cycles without / with a valid command
        snap = None
        s = plant.sample()
        k = 0
        t0 = pc() + Ts
        while True:
            if self._stop_run or stop_ev.is_set() or (max_cycles is not None and k >= max_cycles):
                break
            tag = k & 0xF
            if realtime:
                t_k = t0 + k * Ts
                now = pc()
                if now - t_k > 10 * Ts:       # hopelessly behind: restart the schedule
                    cnt.reanchor += 1
                    t0 = now - k * Ts
                    t_k = now
                self._wait_until(t_k)
            # 1. feedback (state at t_k)
            send(Msg(arbitration_id=ID_FB, is_extended_id=False,
                     data=tx.pack("PLANT_FEEDBACK", tag, abs_counts(s.phi_load, bits))))
            t_fb = pc()
            if realtime:
                fb_t.append(t_fb)
                lateness.append(t_fb - t_k)
                deadline = t_k + self.cmd_deadline
            else:
                deadline = t_fb + self.cmd_timeout
            if k % div_pm == 0:
                send(Msg(arbitration_id=ID_PM, is_extended_id=False,
                         data=tx.pack("PLANT_MOTOR", tag, P.wrap24(inc_counts(s.phi_m1, mcounts)),
                                      P.wrap24(inc_counts(s.phi_m2, mcounts)))))
            # 2. wait for the command of this cycle
            cmd = None
            while True:
                remaining = deadline - pc()
                if remaining <= 0:
                    break
                msg = recv(remaining)
                if msg is None:
                    break
                cmd = self._handle(msg, tag)
                if cmd is not None or self._stop_run or stop_ev.is_set():
                    break
            missing = cmd is None
            if missing and (self._stop_run or stop_ev.is_set()):
                break                      # the run ends here: not a missed command
            if missing:
                cnt.missing_cmd += 1
                cnt.deadline_miss += 1
            else:
                if realtime:
                    turnaround.append(pc() - t_fb)
                w1 = cmd[0] * lsb
                w2 = cmd[1] * lsb
            if wd_n:
                if missing:
                    wd_miss += 1
                    wd_ok = 0
                else:
                    wd_ok += 1
                    wd_miss = 0
                if not self.amp_disabled:
                    if wd_miss >= wd_n:
                        self._wd_event(True, k, f"{wd_miss} cycles without a valid command")
                elif wd_ok >= wd_r:
                    self._wd_event(False, k, f"{wd_ok} valid commands")
                if self.amp_disabled:
                    w1 = w2 = 0.0
                    cnt.wd_off_cycles += 1
            # 3. status (snapshot of t_k with the command applied, as hil.sim.loop.run_loop records it)
            if k % se == 0:
                page = (k // se) % 3
                if page == 0:
                    plant.hold(w1, w2)
                    snap = (plant.sample(), k, int(missing) | (2 if self.amp_disabled else 0))
                if snap is not None:
                    send(Msg(arbitration_id=ID_PS, is_extended_id=False, data=self._status(page, snap)))
            if k % div_pd == 0:
                self._diag(self._diag_page)
                self._diag_page = (self._diag_page + 1) % 3
            self._heartbeat()
            # 4. integrate one period
            s = plant.step(w1, w2)
            k += 1
            cnt.cycles = k
            if realtime:
                if pc() > t0 + k * Ts:
                    cnt.overrun += 1
                    if not missing:
                        cnt.deadline_miss += 1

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
        s, k0, held = snap
        inv = self._inv
        clipped = False

        def q(v: float, name: str) -> int:
            nonlocal clipped
            r = int(round(v * inv[name]))
            if r > 32767:
                clipped = True
                return 32767
            if r < -32768:
                clipped = True
                return -32768
            return r
        if page == 0:
            vals = (q(s.i1, "PS_I1"), q(s.i2, "PS_I2"), k0 & 0xFFFF)
        elif page == 1:
            vals = (q(s.u1, "PS_U1"), q(s.u2, "PS_U2"), q(s.w_load, "PS_WLoad"))
        else:
            t1, t2 = q(s.tau_g1, "PS_TauG1"), q(s.tau_g2, "PS_TauG2")
            f = 0
            if abs(s.i1) >= self.i_lim:
                f |= P.FAULT_ILIM1
            if abs(s.i2) >= self.i_lim:
                f |= P.FAULT_ILIM2
            if abs(s.u1) >= self.u_lim:
                f |= P.FAULT_ULIM1
            if abs(s.u2) >= self.u_lim:
                f |= P.FAULT_ULIM2
            # any field of this snapshot clipped (pages 0 and 1 are re-quantised to know)
            for v, n in ((s.i1, "PS_I1"), (s.i2, "PS_I2"), (s.u1, "PS_U1"), (s.u2, "PS_U2"),
                         (s.w_load, "PS_WLoad")):
                q(v, n)
            if clipped:
                f |= P.FAULT_CLIPPED
            if held & 1:
                f |= P.FAULT_CMD_HELD
            if held & 2:
                f |= FAULT_AMP_OFF
            vals = (t1, t2, f)
        return self.tx.pack("PLANT_STATUS", page, *vals)

    # ------------------------------------------------------------------ reporting
    def timing_stats(self) -> dict:
        """Counters and realtime timing summaries (us) of the last run."""
        tim = self.timing
        Ts = self.Ts
        intervals = [b - a - Ts for a, b in zip(tim.fb_t, tim.fb_t[1:])]
        c = self.counters
        n = max(c.cycles, 1)
        return {
            "clock": self.clock, "Ts": Ts, "counters": c.as_dict(), "rx": self.rx.stats.as_dict(),
            "watchdog": {"periods": self.watchdog_periods, "recover_periods": self.recover_periods,
                         "trips": c.wd_trips, "off_cycles": c.wd_off_cycles, "log": list(self.wd_log)},
            "deadline_miss_rate": c.deadline_miss / n,
            "period_jitter_us": _summary(intervals),
            "period_jitter_abs_us": _summary([abs(x) for x in intervals]),
            "lateness_us": _summary(tim.lateness),
            "turnaround_us": _summary(tim.turnaround),
        }
