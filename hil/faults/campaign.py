"""Fault injection for the bench, in the style of CANoe's interaction-layer disturbances.

A :class:`FaultyBus` wraps a node's python-can bus (``send``/``recv``/``shutdown``) and
disturbs the frames that node *sends*, so the nodes themselves carry no fault code:

    plan = FaultPlan([Fault("corrupt_crc", "PLANT_FEEDBACK", rate=0.05),
                      Fault("bus_off", "board", start=800, stop=900)], seed=1)
    clock = CycleClock()
    bus = FaultyBus(can.Bus(...), plan, role="plant", clock=clock)   # python-can-like wrapper

Kinds (:data:`KINDS`):

=================  ==================================================================  ==========
kind               what happens to a matching frame                                     target
=================  ==================================================================  ==========
``drop``           not sent                                                             message
``delay``          sent ``delay`` control periods later (released by the cycle clock)   message
``duplicate``      sent twice (the copy is the same frame: a stale counter)             message
``reorder``        held back and sent after the next frame of the same id               message
``corrupt_crc``    one bit of the E2E CRC (byte 0) flipped                               message
``freeze_counter`` alive counter stuck at its value when the fault began, CRC valid     message
``jump_counter``   the sender's alive counter jumps by ``jump`` (CRC valid), for good   message
``wrong_dlc``      payload cut (or zero-padded) to ``dlc`` bytes (default DLC - 1)      message
``bus_off``        the node is off the bus: ``send`` raises ``can.CanOperationError``,  node
                   received frames are lost; it is back at the end of the window
``babble``         a babbling node (:class:`Babbler`) floods the bus with ``per_period``  bus
                   frames of id ``babble_id`` (default 0x000, the highest priority)
                   every control period
=================  ==================================================================  ==========

*When*: ``start``/``stop`` (plant cycles, ``stop`` exclusive) give a window, ``rate`` the
probability per matching frame inside it (1.0 = every frame; a window without a rate means
every frame; a rate without a window means the whole run).  Random draws come from one
seeded :class:`random.Random` per plan: a campaign is reproducible.

The cycle clock is the plant's: the plant-side wrapper advances it on every
``PLANT_FEEDBACK`` the plant sends (attempted, even if that frame is then dropped).
vcan and python-can's virtual bus have no error frames and no arbitration: bus-off and
babbling are simulated here as their effect on the nodes (see docs/faults.md).

:func:`run_fault` runs one lockstep bench run with a plan (plant, board and harness as
threads, like :func:`hil.bench.harness.run_in_process`), samples every node's counters and the
plant's state once per cycle, and :func:`assess` judges it: detected (which counter,
after how many periods), reported (in the harness report), safe (no runaway command,
the load held or stopped) and recovered.  :func:`campaign` runs the default set
(:func:`default_campaign`) and :func:`format_table` prints it (``backlash-hil faults``).
"""
from __future__ import annotations

import math
import os
import random
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import can

from hil.wire import protocol as P

KINDS = ("drop", "delay", "duplicate", "reorder", "corrupt_crc", "freeze_counter", "jump_counter",
         "wrong_dlc", "bus_off", "babble")
MESSAGE_KINDS = KINDS[:8]
NODES = ("plant", "board", "host")
#: which node sends each message (from the DBC's senders)
_SENDER = {"PLANT": "plant", "BOARD": "board", "HOST": "host"}


@dataclass(frozen=True)
class Fault:
    """One disturbance.  ``target``: a message name (message kinds), a node (bus_off), ignored (babble)."""
    kind: str
    target: str = ""
    rate: float | None = None
    start: int | None = None
    stop: int | None = None
    delay: int = 2                 # delay: periods
    jump: int = 5                  # jump_counter: counter steps
    dlc: int | None = None         # wrong_dlc: new length (default DLC - 1)
    per_period: int = 20           # babble: frames per control period
    babble_id: int = 0x000

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"unknown fault kind {self.kind!r} (known: {', '.join(KINDS)})")
        proto = P.default_protocol()
        if self.kind in MESSAGE_KINDS and self.target not in proto.specs:
            raise ValueError(f"fault {self.kind}: target must be a message of the DBC "
                             f"({', '.join(proto.specs)}), got {self.target!r}")
        if self.kind == "bus_off" and self.target not in ("plant", "board"):
            raise ValueError(f"fault bus_off: target must be a node (plant, board), got {self.target!r}")
        if self.rate is not None and not (isinstance(self.rate, (int, float)) and 0.0 <= self.rate <= 1.0):
            raise ValueError(f"fault {self.kind}: rate must be in 0..1, got {self.rate!r}")
        for name in ("start", "stop"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
                raise ValueError(f"fault {self.kind}: {name} must be a cycle index >= 0, got {v!r}")
        if self.start is not None and self.stop is not None and self.stop <= self.start:
            raise ValueError(f"fault {self.kind}: stop ({self.stop}) must be after start ({self.start})")
        if self.kind in ("bus_off", "babble") and (self.start is None or self.stop is None):
            raise ValueError(f"fault {self.kind} needs a window: start and stop cycles")
        if not 1 <= self.delay <= 15:
            raise ValueError(f"fault delay: delay must be 1..15 periods, got {self.delay!r}")
        if not 1 <= self.jump <= 15:
            raise ValueError(f"fault jump_counter: jump must be 1..15, got {self.jump!r}")
        if self.dlc is not None and not 0 <= self.dlc <= 8:
            raise ValueError(f"fault wrong_dlc: dlc must be 0..8, got {self.dlc!r}")
        if not 1 <= self.per_period <= 1000:
            raise ValueError(f"fault babble: per_period must be 1..1000, got {self.per_period!r}")

    @property
    def sender(self) -> str | None:
        """The node whose bus carries this fault."""
        if self.kind in MESSAGE_KINDS:
            return _SENDER[P.default_protocol().spec(self.target).senders[0]]
        return self.target if self.kind == "bus_off" else None

    def in_window(self, k: int) -> bool:
        return (self.start is None or k >= self.start) and (self.stop is None or k < self.stop)

    def describe(self) -> str:
        what = {"delay": f"delay {self.delay}T", "jump_counter": f"jump_counter +{self.jump}",
                "babble": f"babble {self.per_period}/T id {self.babble_id:#05x}"}.get(self.kind, self.kind)
        return f"{what} {self.target}".strip()

    def rate_text(self) -> str:
        w = f"cycles {self.start}-{self.stop}" if self.start is not None or self.stop is not None else "whole run"
        r = "every frame" if self.rate in (None, 1.0) else f"{100 * self.rate:g} %"
        return f"{r}, {w}"


class CycleClock:
    """The plant's cycle index as the fault wrappers see it (advanced by the plant-side wrapper)."""

    def __init__(self):
        self.cycle = -1
        self.probe = None        # called with (k, feedback frame) at every cycle start

    def tick(self, msg) -> None:
        self.cycle += 1
        if self.probe is not None:
            self.probe(self.cycle, msg)


@dataclass
class FaultStats:
    injected: int = 0
    first: int | None = None      # cycle of the first injection
    last: int | None = None

    def hit(self, k: int) -> None:
        self.injected += 1
        if self.first is None:
            self.first = k
        self.last = k


class FaultPlan:
    """Faults of one run plus their injection counters; one seeded RNG for the whole plan."""

    def __init__(self, faults=(), seed: int = 1):
        self.faults = list(faults)
        self.rng = random.Random(seed)
        self.stats = [FaultStats() for _ in self.faults]
        self._lock = threading.Lock()

    def draw(self, i: int, k: int) -> bool:
        f = self.faults[i]
        if not f.in_window(k):
            return False
        if f.rate is None or f.rate >= 1.0:
            return True
        with self._lock:
            return self.rng.random() < f.rate

    def report(self) -> list[dict]:
        return [{"fault": f.describe(), "kind": f.kind, "target": f.target, "rate": f.rate,
                 "start": f.start, "stop": f.stop, "injected": s.injected, "first_cycle": s.first,
                 "last_cycle": s.last} for f, s in zip(self.faults, self.stats)]


def _rewrite_counter(spec: P.FrameSpec, data: bytes, ctr: int) -> bytes:
    """The frame with alive counter ``ctr`` and the CRC a sender would compute for it."""
    b = bytearray(data)
    b[1] = (b[1] & 0xF0) | (ctr & 0xF)
    b[0] = P.e2e_p2_crc(memoryview(b)[1:], spec.data_ids[ctr & 0xF])
    return bytes(b)


class FaultyBus:
    """python-can-like wrapper that disturbs the frames ``role`` sends (see module docstring)."""

    def __init__(self, bus, plan: FaultPlan, role: str, clock: CycleClock):
        if role not in NODES:
            raise ValueError(f"role must be one of {NODES}, got {role!r}")
        self.bus = bus
        self.role = role
        self.clock = clock
        self.proto = P.default_protocol()
        self.channel_info = f"faulty({getattr(bus, 'channel_info', type(bus).__name__)})"
        self.lost_rx = 0
        self.refused_tx = 0
        self.set_plan(plan)

    def set_plan(self, plan: FaultPlan) -> None:
        """Disturb from now on as ``plan`` says (an empty plan passes every frame unchanged)."""
        role = self.role
        self.plan = plan
        mine = [i for i, f in enumerate(plan.faults) if f.sender == role]
        self._msg_faults: dict[int, list[int]] = {}
        for i in mine:
            f = plan.faults[i]
            if f.kind in MESSAGE_KINDS:
                self._msg_faults.setdefault(self.proto.spec(f.target).frame_id, []).append(i)
        self._bus_off = [i for i in mine if plan.faults[i].kind == "bus_off"]
        self._delayed: list[tuple[int, can.Message]] = []     # (release cycle, frame)
        self._reorder: dict[int, can.Message] = {}             # id -> held frame
        self._frozen: dict[int, int] = {}                      # fault index -> frozen counter
        self._jump: dict[int, int] = {}                        # frame id -> counter offset

    # ------------------------------------------------------------------ python-can interface
    def _off(self) -> int | None:
        k = self.clock.cycle
        for i in self._bus_off:
            if self.plan.faults[i].in_window(k):
                return i
        return None

    def send(self, msg, timeout=None) -> None:
        fid = msg.arbitration_id
        if self.role == "plant" and fid == self.proto.ID_FEEDBACK:
            self.clock.tick(msg)
        k = self.clock.cycle
        self._release(k)
        i_off = self._off()
        if i_off is not None:
            self.plan.stats[i_off].hit(k)
            self.refused_tx += 1
            raise can.CanOperationError(f"{self.role}: bus-off (simulated fault)")
        out = [msg]
        for i in self._msg_faults.get(fid, ()):
            f = self.plan.faults[i]
            if f.kind == "freeze_counter" and not f.in_window(k):
                self._frozen.pop(i, None)
            if not self.plan.draw(i, k):
                continue
            out = self._apply(i, f, out, k)
            self.plan.stats[i].hit(k)
        off = self._jump.get(fid)
        for m in out:
            if off:
                spec = self.proto.by_id[fid]
                m = can.Message(arbitration_id=fid, is_extended_id=False,
                                data=_rewrite_counter(spec, bytes(m.data), (m.data[1] & 0xF) + off))
            self.bus.send(m, timeout)
        if out and fid in self._reorder and self._reorder[fid] is not msg:
            self.bus.send(self._reorder.pop(fid), timeout)       # the held frame, after its successor

    def _apply(self, i: int, f: Fault, out: list, k: int) -> list:
        spec = self.proto.spec(f.target)
        res = []
        for m in out:
            data = bytes(m.data)
            if f.kind == "drop":
                continue
            if f.kind == "delay":
                self._delayed.append((k + f.delay, m))
                continue
            if f.kind == "duplicate":
                res += [m, can.Message(arbitration_id=m.arbitration_id, is_extended_id=False, data=data)]
                continue
            if f.kind == "reorder":
                if m.arbitration_id in self._reorder:
                    res.append(m)           # one held at a time
                else:
                    self._reorder[m.arbitration_id] = m
                continue
            if f.kind == "corrupt_crc":
                data = bytes([data[0] ^ 0x01]) + data[1:]
            elif f.kind == "freeze_counter":
                ctr = self._frozen.setdefault(i, data[1] & 0xF)
                data = _rewrite_counter(spec, data, ctr)
            elif f.kind == "jump_counter":
                self._jump[m.arbitration_id] = self._jump.get(m.arbitration_id, 0) + f.jump
                res.append(m)               # the offset applies from this frame on (in send)
                continue
            elif f.kind == "wrong_dlc":
                n = spec.dlc - 1 if f.dlc is None else f.dlc
                data = (data + bytes(8))[:n]
            res.append(can.Message(arbitration_id=m.arbitration_id, is_extended_id=False, data=data))
        return res

    def _release(self, k: int) -> None:
        if self._delayed:
            due = [m for (r, m) in self._delayed if r <= k]
            if due:
                self._delayed = [(r, m) for (r, m) in self._delayed if r > k]
                for m in due:
                    self.bus.send(m)

    def recv(self, timeout=None):
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            self._release(self.clock.cycle)
            left = None if end is None else max(0.0, end - time.monotonic())
            step = left if not self._delayed else min(left if left is not None else 0.002, 0.002)
            msg = self.bus.recv(step)
            if msg is not None:
                if self._off() is not None:
                    self.lost_rx += 1       # a bus-off controller receives nothing
                    continue
                return msg
            if end is not None and time.monotonic() >= end:
                return None

    def shutdown(self) -> None:
        self.bus.shutdown()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.shutdown()


class Babbler:
    """A babbling node: ``per_period`` frames of ``babble_id`` every plant cycle inside the window."""

    def __init__(self, bus, fault: Fault, plan: FaultPlan, index: int, clock: CycleClock):
        self.bus, self.fault, self.plan, self.index, self.clock = bus, fault, plan, index, clock
        self.stop_event = threading.Event()
        self.sent = 0
        self.thread = threading.Thread(target=self._run, daemon=True, name="babbler")

    def start(self) -> "Babbler":
        self.thread.start()
        return self

    def _run(self) -> None:
        rng = random.Random(self.index)
        last = -1
        f = self.fault
        while not self.stop_event.is_set():
            k = self.clock.cycle
            if k != last and f.in_window(k):
                last = k
                for _ in range(f.per_period):
                    self.bus.send(can.Message(arbitration_id=f.babble_id, is_extended_id=False,
                                              data=bytes(rng.getrandbits(8) for _ in range(8))))
                    self.sent += 1
                    self.plan.stats[self.index].hit(k)
            elif self.clock.cycle == last or not f.in_window(k):
                time.sleep(2e-4)

    def close(self) -> None:
        self.stop_event.set()
        self.thread.join(5.0)
        self.bus.shutdown()


# ======================================================================== one run with faults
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


def run_fault(params, faults, *, n_cycles: int = 2400, seed: int = 1, out_dir: str | Path | None = None,
              interface: str = "virtual", channel: str | None = None, cmd_timeout: float = 0.05,
              sync_timeout: float = 0.005, board_watchdog: int | None = None,
              plant_watchdog: int | None = None, report: bool = False, lead: int = 4,
              baseline: "FaultRun | None" = None) -> FaultRun:
    """One lockstep run with ``faults`` (a :class:`FaultPlan` or a list of :class:`Fault`).

    Plant, board and harness run as threads, each on its own bus of ``interface``/``channel``
    (default: a private python-can ``virtual`` channel), wrapped in :class:`FaultyBus`.
    ``cmd_timeout`` [s]: how long the lockstep plant waits for a command before it counts
    it missing (short, so a campaign of lost frames stays quick).  ``baseline``: the fault-free
    run of the same parameters, for :func:`assess`.
    """
    from hil.bench.board_node import BoardNode
    from hil.bench.harness import Host, analyze
    from hil.bench.plant_node import PlantNode
    plan = faults if isinstance(faults, FaultPlan) else FaultPlan(faults, seed=seed)
    channel = channel or f"faults-{os.getpid()}-{time.monotonic_ns()}"
    clock = CycleClock()
    raw = [can.Bus(interface=interface, channel=channel) for _ in range(3)]
    buses = {role: FaultyBus(b, plan, role, clock) for role, b in zip(NODES, raw)}
    stop = threading.Event()
    plant = PlantNode(buses["plant"], params, "lockstep", cmd_timeout=cmd_timeout, runs=1, stop_event=stop,
                      watchdog_periods=plant_watchdog)     # None: params.watchdog
    board = BoardNode(buses["board"], params, sync=True, sync_timeout=sync_timeout, stop_event=stop, runs=1,
                      watchdog_periods=board_watchdog)
    host = Host(buses["host"], params, n_cycles, lead=lead, stall_timeout=10.0)
    probe = Probe()
    lsb = params.speed_word_lsb

    def sample(k, msg):
        s = plant.plant.sample()
        c = _counters(plant, board, host)
        probe.k.append(k)
        probe.which.append(c)
        probe.errors.append(sum(v for n, v in c.items()))
        probe.phi_load.append(s.phi_load)
        probe.w_load.append(s.w_load)
        w = plant.plant.w_ref
        probe.w_ref.append(max(abs(w[0]), abs(w[1])))
        probe.w_motor.append(max(abs(s.w_m1), abs(s.w_m2)))
        probe.plant_off.append(plant.amp_disabled)
        probe.board_fault.append(board.state == P.STATE_FAULT)
    clock.probe = sample
    babblers = []
    for i, f in enumerate(plan.faults):
        if f.kind == "babble":
            babblers.append(Babbler(can.Bus(interface=interface, channel=channel), f, plan, i, clock).start())
    errors: list[BaseException] = []

    def serve(node):
        try:
            node.serve()
        except BaseException as e:       # surfaced below
            errors.append(e)
    threads = [threading.Thread(target=serve, args=(n,), daemon=True) for n in (plant, board)]
    for t in threads:
        t.start()
    try:
        rec = host.run()
    finally:
        stop.set()
        for t in threads:
            t.join(10.0)
        for b in babblers:
            b.close()
        for b in buses.values():
            b.shutdown()
    if errors:
        raise RuntimeError(f"a node crashed under faults: {errors[0]!r}") from errors[0]
    res = analyze(rec, params, clock="lockstep", plant_stats=plant.timing_stats())
    res["faults"] = {"injected": plan.report(), "seed": seed,
                     "board": board.stats()["watchdog"] | {"tx_errors": board.tx_errors},
                     "plant": plant.timing_stats()["watchdog"] | {"tx_errors": plant.counters.tx_errors},
                     "lost_rx": {r: b.lost_rx for r, b in buses.items()},
                     "babbled": sum(b.sent for b in babblers)}
    run = FaultRun(plan, res, probe, rec)
    res["assessment"] = assess(run, params, baseline)
    if report and out_dir is not None:
        from hil.bench.report import write_report
        write_report(res, Path(out_dir))
    return run


# ======================================================================== judging a run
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
        from hil.bench.report import _clean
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


def row_passed(a: dict) -> bool:
    """A fault is handled: injected, detected, reported, safe and recovered."""
    return bool(a["injected"] and a["detected"] and a["reported"] and a["safe"] and a["recovered"])


def format_table(rows: list[CampaignRow]) -> str:
    head = ("fault", "rate", "inj", "detected (first counter)", "reaction/T", "watchdog", "safe", "recovered",
            "worst err/mdeg", "worst dev/mdeg")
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
                      f"{a['worst_err_mdeg']:.1f}", "-" if a["worst_dev_mdeg"] is None else f"{a['worst_dev_mdeg']:.1f}"))
    widths = [max(len(h), *(len(l[i]) for l in lines)) if lines else len(h) for i, h in enumerate(head)]
    out = ["  ".join(h.ljust(w) for h, w in zip(head, widths)), "  ".join("-" * w for w in widths)]
    out += ["  ".join(c.ljust(w) for c, w in zip(l, widths)) for l in lines]
    ok = sum(row_passed(r.assessment) for r in rows)
    out.append(f"{ok} of {len(rows)} faults detected, reported, safe and recovered")
    return "\n".join(out)
