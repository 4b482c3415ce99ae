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

:class:`FaultArm` arms a plan for one bench run (a hook of :func:`hil.bench.runner.run_bench`:
the plan on every wrapper, the babblers started and stopped) and writes the run's
``results["faults"]`` in the one schema of :func:`fault_report` (docs/faults.md).
"""
from __future__ import annotations

import random
import threading
import time
from dataclasses import dataclass

import can

from hil.wire import protocol as P

__all__ = ["Babbler", "CycleClock", "Fault", "FaultArm", "FaultPlan", "FaultStats", "FaultyBus", "KINDS",
           "MESSAGE_KINDS", "NODES", "fault_report"]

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


def fault_report(plan: FaultPlan, seed: int, plant, board, wrappers: dict, babblers: list) -> dict:
    """``results["faults"]`` of a run with faults (one schema, docs/faults.md): the plan's injection
    counts, each node's watchdog report (None for a node not run here, e.g. an external board),
    the frames each wrapper lost while bus-off, and the babbled frames."""
    def wd(node):
        return node.watchdog_report() if hasattr(node, "watchdog_report") else None
    return {"seed": seed, "injected": plan.report(), "plant": wd(plant), "board": wd(board),
            "lost_rx": {r: b.lost_rx for r, b in wrappers.items()},
            "refused_tx": {r: b.refused_tx for r, b in wrappers.items()},
            "babbled": sum(b.sent for b in babblers)}


class FaultArm:
    """A :func:`hil.bench.runner.run_bench` hook: ``plan`` on the ``wrappers`` (role -> :class:`FaultyBus`)
    for one run, cycles counted from the run's start, babblers on buses from ``open_bus()``; afterwards
    every wrapper passes frames unchanged again and ``results["faults"]`` holds :func:`fault_report`."""

    def __init__(self, plan: FaultPlan, wrappers: dict, clock: CycleClock, open_bus, seed: int = 1):
        self.plan, self.wrappers, self.clock, self.open_bus, self.seed = plan, wrappers, clock, open_bus, seed
        self.babblers: list[Babbler] = []
        self.started = None

    def start(self, started) -> None:
        self.started = started
        self.clock.cycle = -1                 # the plant numbers the run's cycles from 0
        for fb in self.wrappers.values():
            fb.set_plan(self.plan)
        self.babblers = [Babbler(self.open_bus(), f, self.plan, i, self.clock).start()
                         for i, f in enumerate(self.plan.faults) if f.kind == "babble"]

    def stop(self) -> None:
        for b in self.babblers:
            b.close()
        empty = FaultPlan([])
        for fb in self.wrappers.values():
            fb.set_plan(empty)

    def annotate(self, results: dict) -> None:
        s = self.started
        results["faults"] = fault_report(self.plan, self.seed, s.plant if s else None, s.board if s else None,
                                         self.wrappers, self.babblers)
