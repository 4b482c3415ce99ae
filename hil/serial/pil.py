"""Processor in the loop: the C board as firmware on an emulated Cortex-M4, on the bench.

``plant node ── CAN (virtual) ── bridge ══ TCP 127.0.0.1 (QEMU UART0) ══ firmware on mps2-an386``
with the harness on the same CAN bus.  :class:`Pil` is that bench as a topology of the one
runner (:func:`hil.bench.runner.run_bench`): it builds the image if it is stale
(:func:`hil.serial.firmware.build_image`), boots QEMU (:class:`hil.serial.qemu.QemuBoard`),
starts the bridge and the plant as threads; the runner's :class:`Host` and :func:`analyze` do
the run as in every other bench run, and :class:`Pil` adds what only a target can tell: the
firmware's instructions per step and its link counters (the DIAG frames), the bytes per cycle
on the UART both ways, the boot time to the first HELLO and QEMU's exit.  :func:`run_pil` is
the one call of it; see docs/pil.md.
"""
from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from ..bench.runner import BenchResult, NodeThread, Started, Topology, run_bench, switch_interval
from ..params import Params

__all__ = ["ICOUNT_SHIFT", "Pil", "PilResult", "QemuBoardNode", "attribute_commands", "format_target", "run_pil",
           "target_figures"]

#: -icount shift for exact instruction counts (docs/pil.md); realtime runs go without icount
ICOUNT_SHIFT = 10


@dataclass
class PilResult:
    bench: BenchResult
    bridge: dict
    target: dict

    @property
    def passed(self) -> bool:
        return bool(self.bench.passed) and self.target.get("board_lost") is None


def target_figures(diag: dict, icount: bool) -> dict:
    """The firmware's DIAG fields, grouped: instructions per step, per cycle, link, node."""
    if not diag:
        return {}
    edges = [f"{64 * i}-{64 * i + 63}" for i in range(7)] + ["448+"]
    unit = "instructions" if icount else "host-time ticks/25.6 (no -icount: not instructions)"
    return {"unit": unit,
            "step": {"measured": diag.get("steps_measured"), "min": diag.get("step_insn_min"),
                     "max": diag.get("step_insn_max"), "last": diag.get("step_insn_last"),
                     "histogram": dict(zip(edges, (diag.get(f"step_hist{i}", 0) for i in range(8))))},
            "cycle": {"max": diag.get("cycle_insn_max"), "last": diag.get("cycle_insn_last")},
            "link": {k[5:]: v for k, v in diag.items() if k.startswith("link_")} |
                    {"uart_overruns": diag.get("uart_overruns")},
            "node": {k: v for k, v in diag.items() if k.startswith(("rx_", "wd_", "node_"))},
            "coeffs_status": diag.get("coeffs_status")}


def _firmware_link(qemu, bus, *, lean: bool, **bridge_kw):
    """The host side of the firmware's UART (a :class:`SerialBus` on QEMU's socket) and a bridge
    from ``bus`` to it; ``lean``: the PIL link (:func:`run_pil`).  Returns ``(link, bridge)``, not started."""
    from . import firmware as fw
    from .bridge import Bridge
    from .serial_bus import SerialBus
    link = SerialBus(qemu.url, role="host", reconnect_s=0.05, wait=False, lead_delimiter=not lean)
    return link, Bridge(bus, link, forward=fw.NODE_CONSUMES if lean else None, **bridge_kw)


class Pil(Topology):
    """The firmware in QEMU behind the serial bridge, the plant as a thread (the module doc's picture).

    Run it as ``run_bench(params, pil, out_dir, stop_event=pil.run_stop)``: :attr:`run_stop`, the
    host's stop, is set by ``stop_event`` (the caller's) and by the board's loss (QEMU exited).
    ``icount``: QEMU -icount (None: on in lockstep); ``lean``: the PIL link (:func:`run_pil`);
    ``silence_s`` [s]: the bridge's board-silence threshold; ``cmd_timeout`` [s]: the plant's;
    ``during(qemu, bridge)``: runs in a thread alongside.  On the way out, every node stopped, the
    commands get the cycle the bridge's journal names (:func:`attribute_commands`) in the record
    the runner analyses; :meth:`annotate` adds ``results["pil"]`` and, if QEMU died, a failed
    check.  Afterwards: :attr:`target` (the figures only a target gives), :attr:`bridge_report`.
    One instance per run (it keeps the run's state).
    """

    def __init__(self, *, icount: bool | None = None, lean: bool = True, silence_s: float = 0.05,
                 cmd_timeout: float = 1.0, during=None, stop_event: threading.Event | None = None,
                 secoc_key: bytes | None = None):
        self.icount, self.lean, self.silence_s, self.cmd_timeout = icount, lean, silence_s, cmd_timeout
        self.secoc_key = secoc_key          # SecOC run control: the plant and the bridge (the board's CAN end)
        self.during, self.stop_event = during, stop_event
        self.run_stop = threading.Event()
        self.qemu = self.link = self.bridge = self.started = None
        self.lost: list[str] = []
        self.t_hello: list[float] = []
        self.attribution: dict = {}
        self.target: dict = {}
        self.bridge_report: dict = {}

    def start(self, s: Started, params: Params, clock: str, out_dir: Path) -> None:
        import can

        from ..bench.plant_node import PlantNode
        self.started, self.params = s, params
        s.stack.callback(self._attribute)            # the last clean-up: every node has stopped
        self._boot(s, params, clock, out_dir)
        channel = f"backlash-hil-pil-{os.getpid()}-{time.monotonic_ns()}"
        buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]     # plant, host, bridge
        for b in buses:
            s.stack.callback(b.shutdown)
        self.qemu.wait_listening()
        self._start_link(s, buses[2])
        node_stop = threading.Event()
        s.plant = PlantNode(buses[0], params, clock, runs=1, stop_event=node_stop, spin_s=0.0,
                            cmd_timeout=self.cmd_timeout, secoc=self._secoc())
        s.stack.enter_context(switch_interval(5e-4))
        self.bridge.start()
        s.stack.callback(self.bridge.stop)
        threads = [NodeThread(s.plant, s.errors)]
        for target, args, name in ((self.during, (self.qemu, self.bridge), "during"),
                                   (self._watch, (node_stop,), "qemu-watch")):
            if target is not None:
                threading.Thread(target=target, args=args, name=name, daemon=True).start()
        s.stack.callback(lambda: [t.close() for t in threads])
        s.stack.callback(self._drain)                # the first clean-up: the host's run has ended
        s.host_bus, s.plant_stats = buses[1], s.plant.timing_stats
        s.extras.update(channel=channel, bridge=self.bridge)
        self.t_run = time.perf_counter()

    def _boot(self, s: Started, params: Params, clock: str, out_dir: Path) -> None:
        """Build the image (if stale) and start QEMU on it; QEMU's exit code lands in :attr:`qemu_exit`."""
        from . import firmware as fw
        from .qemu import QemuBoard
        self.icount_on = (clock == "lockstep") if self.icount is None else self.icount
        t0 = time.perf_counter()
        self.image = fw.build_image(params, sync=(clock == "lockstep"))
        self.t_build = time.perf_counter() - t0
        self.qemu = QemuBoard(self.image.elf, icount_shift=ICOUNT_SHIFT if self.icount_on else None,
                              log=out_dir / "qemu.log").start()
        self.qemu_exit = None

        def _stop():
            self.qemu_exit = self.qemu.stop()
        s.stack.callback(_stop)

    def _secoc(self):
        """A new SecOC end for one node (None without a key)."""
        from hil.wire.secoc import for_run_control
        return for_run_control(self.secoc_key) if self.secoc_key is not None else None

    def _start_link(self, s: Started, bus) -> None:
        """The firmware's UART and the bridge to ``bus`` (journal on); the first HELLO's time is kept."""
        self.link, self.bridge = _firmware_link(self.qemu, bus, lean=self.lean, silence_s=self.silence_s,
                                                journal=True, secoc=self._secoc())
        s.stack.callback(self.link.shutdown)
        on_hello = self.link.on_hello

        def _hello(f):
            self.t_hello.append(time.perf_counter())
            on_hello(f)
        self.link.on_hello = _hello

    def _board_gone(self) -> bool:
        """True (the loss noted once in :attr:`lost`) if QEMU has exited."""
        if not self.qemu.alive() and not self.lost:
            self.lost.append(f"QEMU exited with {self.qemu.proc.returncode} during the run")
        return bool(self.lost)

    def _watch(self, node_stop: threading.Event) -> None:
        """Thread: forward the caller's stop, and stop the run when QEMU exits."""
        while not node_stop.is_set():
            if self.stop_event is not None and self.stop_event.is_set():
                self.run_stop.set()
            if self._board_gone():
                self.run_stop.set()
            node_stop.wait(0.02)

    def _drain(self) -> None:
        """After the host's run: wait up to 1.5 s for the DIAG frames the firmware sends after the final burst."""
        self.t_run = time.perf_counter() - self.t_run
        if self.started.record is None:              # the run ended in an error
            return
        n_diag = self.link.diag_frames
        t_end = time.monotonic() + 1.5
        while self.link.diag_frames < n_diag + 3 and time.monotonic() < t_end and self.qemu.alive():
            time.sleep(0.01)
        self._board_gone()

    def _attribute(self) -> None:
        """Give each recorded command the cycle the bridge's journal names, where the tags got it wrong."""
        rec = self.started.record
        if rec is None or self.bridge is None:
            return
        cmd, self.attribution = attribute_commands(rec, self.bridge.journal)
        if cmd is not None and self.attribution["differs"]:
            from ..bench.analysis import shadow_check
            harness_view = shadow_check(rec, self.params)["integer_exact_mismatches"]
            rec.cmd = cmd
            self.attribution["mismatches_with_tag_unwrap"] = harness_view

    def annotate(self, results: dict) -> None:
        """``results["pil"]``: the attribution, the target's figures, the bridge's and link's reports."""
        from . import firmware as fw
        rec = self.started.record
        bre = self.bridge_report = self.bridge.report()
        lk = bre["link"]
        n_done = max(1, len(rec.fb))
        diag = fw.decode_diag(self.link.diag_pages)
        self.target = {
            "image": str(self.image.elf), "build_s": self.t_build, "sizes": fw.image_sizes(self.image.elf),
            "icount_shift": ICOUNT_SHIFT if self.icount_on else None, "qemu_exit": self.qemu_exit,
            "board_lost": self.lost[0] if self.lost else None,
            "boot_to_hello_s": (self.t_hello[0] - self.qemu.t_spawn) if self.t_hello else None,
            "run_s": self.t_run, "cycles_per_s": len(rec.fb) / self.t_run if self.t_run > 0 else None,
            "bytes_per_cycle": {"down": lk["tx_bytes"] / n_done, "up": lk["rx_bytes"] / n_done},
            "firmware": target_figures(diag, self.icount_on), "diag_raw": diag,
        }
        results["pil"] = {"attribution": self.attribution, "target": self.target,
                          "bridge": {k: v for k, v in bre.items() if k != "link"}, "link_host": lk}
        if self.lost:
            results["pass"] = False
            results["checks"].append({"name": "board alive (QEMU)", "ok": False, "detail": self.lost[0]})


def run_pil(params: Params, out_dir: str | Path = ".", *, clock: str = "lockstep", n_cycles: int | None = None,
            lead: int = 4, record: bool = True, report: bool = True, stop_event: threading.Event | None = None,
            max_miss_rate: float = 1e-3, icount: bool | None = None, silence_s: float = 0.05,
            cmd_timeout: float = 1.0, during=None, progress=None, log_files=None, lean: bool = True,
            secoc_key: bytes | None = None) -> PilResult:
    """One PIL run: :func:`hil.bench.runner.run_bench` on :class:`Pil` (see the module docstring).

    ``during(qemu, bridge)`` runs in a thread alongside (fault tests: kill QEMU).  ``icount``
    defaults to True in lockstep, False in realtime.  ``lean``: the PIL link
    (docs/serial-link.md): relay only what the firmware consumes
    (:data:`hil.serial.firmware.NODE_CONSUMES`), no leading delimiter on the noiseless socket;
    False: the bytes ``backlash-hil bridge`` sends a real board.  ``cmd_timeout`` [s]: the
    plant's command watchdog; ``silence_s`` [s]: the bridge's.  ``log_files``: recording files
    (suffix picks the format), default out_dir/bus.blf and bus.log.  ``secoc_key``: authenticated run
    control (hil/wire/secoc.py): the host and the plant, and the bridge for the firmware.
    """
    from hil.wire.secoc import for_run_control
    pil = Pil(icount=icount, lean=lean, silence_s=silence_s, cmd_timeout=cmd_timeout, during=during,
              stop_event=stop_event, secoc_key=secoc_key)
    host_kw = {"secoc": for_run_control(secoc_key)} if secoc_key is not None else None
    res = run_bench(params, pil, out_dir, clock=clock, n_cycles=n_cycles, lead=lead, record=record, report=report,
                    stop_event=pil.run_stop, max_miss_rate=max_miss_rate, progress=progress, log_files=log_files,
                    host_kw=host_kw)
    if "summary" in res.files:                  # the figures only a target gives, after the bench's summary
        with open(res.files["summary"], "a") as fh:
            fh.write("\n" + format_target(pil.target) + "\n")
    pil.target["attribution"] = pil.attribution
    return PilResult(res, pil.bridge_report, pil.target)


def attribute_commands(rec, journal) -> tuple[list | None, dict]:
    """The harness's commands with the cycle the bridge's journal (:class:`Bridge` ``journal=True``)
    gives each: the FEEDBACK the firmware was handling when it answered (link ``ack``).

    The harness unwraps a command's 4-bit tag to the latest cycle <= its newest feedback + 1 with
    that tag; a board more than 15 periods behind (realtime on a slow emulator) answers an older
    cycle with the same tag, and the shadow would replay the wrong inputs, reporting mismatches
    whose true cause is misses.  Returns ``(cmd, info)``: ``cmd`` = ``rec.cmd`` with each k
    replaced by the journal's (None if the journal does not line up with the commands: then
    nothing is replaced, ``info["reason"]`` says why); ``info["differs"]``: commands whose cycle
    the tag unwrap got wrong; ``info["unattributed"]``: commands whose ack names no FEEDBACK
    (lockstep: released by a late SETPOINT or the sync timeout), left at the harness's k.
    """
    info = {"commands": len(rec.cmd), "journal": len(journal or ()), "differs": 0, "unattributed": 0,
            "used": False, "reason": None}
    if journal is None or len(journal) < len(rec.cmd):
        info["reason"] = "the bridge relayed fewer commands than the harness recorded"
        return None, info
    out = []
    for i, ((k, *rest), (n, tag)) in enumerate(zip(rec.cmd, journal)):
        if (k & 0xF) != tag or (n is not None and (n & 0xF) != tag):
            info["reason"] = f"command {i}: tags disagree (harness cycle {k}, journal cycle {n}, CMD_Tag {tag})"
            return None, info
        if n is None:
            info["unattributed"] += 1
            n = k
        info["differs"] += n != k
        out.append((n, *rest))
    info["used"] = True
    return out, info


def format_target(t: dict) -> str:
    """A few lines for the terminal: the figures only a target gives."""
    fwf = t.get("firmware") or {}
    st = fwf.get("step", {})
    lines = [f"pil: image {Path(t['image']).name} text {t['sizes']['text']} B, bss {t['sizes']['bss']} B; "
             f"boot to first HELLO {_ms(t.get('boot_to_hello_s'))}; QEMU exit {t.get('qemu_exit')}",
             f"pil: {t.get('cycles_per_s') or 0:.0f} cycles/s; UART bytes per cycle down "
             f"{t['bytes_per_cycle']['down']:.1f}, up {t['bytes_per_cycle']['up']:.1f}"]
    if st:
        lines.append(f"pil: board_step on target ({fwf.get('unit')}): min {st.get('min')} max {st.get('max')} "
                     f"over {st.get('measured')} steps; whole cycle max {fwf.get('cycle', {}).get('max')}")
        lk = fwf.get("link", {})
        lines.append(f"pil: firmware link rx {lk.get('frames')} frames, {lk.get('crc_errors')} CRC errors, "
                     f"{lk.get('framing_errors')} framing errors, {lk.get('replays')} replays, "
                     f"{lk.get('frames_lost')} lost by seq, {lk.get('uart_overruns')} UART overruns")
    else:
        lines.append("pil: no DIAG frames received from the firmware")
    at = t.get("attribution") or {}
    if at.get("differs"):
        lines.append(f"pil: {at['differs']} of {at['commands']} commands answered a feedback 16+ periods older than "
                     f"their 4-bit tag suggests (the board fell behind: misses); judged on the cycle the bridge's "
                     f"journal gives (tag unwrap alone: {at.get('mismatches_with_tag_unwrap')} mismatches)")
    elif at.get("reason"):
        lines.append(f"pil: commands attributed by their tags only ({at['reason']})")
    if t.get("board_lost"):
        lines.append(f"pil: BOARD LOST: {t['board_lost']}")
    return "\n".join(lines)


def _ms(s) -> str:
    return "n/a" if s is None else f"{s * 1e3:.0f} ms"


class QemuBoardNode:
    """The firmware in QEMU behind :class:`BoardNode`'s interface, for the bench's topologies.

    ``QemuBoardNode(bus, params, sync=..., stop_event=...)`` builds the image in the constructor
    (errors early); :meth:`serve` boots QEMU, bridges ``bus`` (the board's python-can bus, which
    may be fault-wrapped) to the firmware's UART and returns when ``stop_event`` is set, QEMU
    stopped.  The attributes the fault campaign and the plugin read (``rx.stats``, ``missing_sp``,
    ``late_sp``, ``state``, ``wd_trips``, ``wd_log``, ``tx_errors``) are a live view decoded from
    the BOARD_STATUS pages and BOARD_HEARTBEAT frames the firmware sends (so they lag by up to
    one status cycle), and the firmware's DIAG figures at the end (``stats()["target"]``).
    Use it as ``board_factory`` of :class:`hil.bench.runner.Threads`.
    """

    def __init__(self, bus, params: Params, *, sync: bool = False, sync_timeout: float = 0.5,
                 stop_event: threading.Event | None = None, watchdog_periods: int | None = None,
                 recover_periods: int | None = None, icount: bool | None = None, lean: bool = True, secoc=None,
                 **_ignored):
        from ..wire import protocol as P
        from . import firmware as fw
        wd = {k: v for k, v in (("board_periods", watchdog_periods), ("board_recover", recover_periods))
              if v is not None}
        self.params = params.replace(watchdog=wd) if wd else params
        self.image = fw.build_image(self.params, sync=sync, sync_timeout=sync_timeout)
        self.bus = bus
        self.stop_event = stop_event or threading.Event()
        self.icount = sync if icount is None else icount
        self.lean = lean                          # the PIL link, as run_pil's
        self.secoc = secoc                        # SecOC run control: the bridge is the board's CAN end
        self.proto = P.default_protocol()
        self.rx = type("Rx", (), {})()
        self.rx.stats = P.RxStats()
        self.missing_sp = self.late_sp = self.tx_errors = self.wd_trips = self.wd_zero_cmds = self.steps = 0
        self.state = P.STATE_BOOT
        self.wd_log: list[tuple[str, int, str]] = []
        self.watchdog_periods = self.params.watchdog.board_periods
        self.recover_periods = self.params.watchdog.board_recover
        self.qemu = self.link = self.bridge = None
        self.diag: dict = {}
        self.lost: str | None = None

    def _on_frame(self, f, t) -> None:
        from ..wire import protocol as P
        from . import link as sl
        self._bridge_on_frame(f, t)
        try:
            if f.type == sl.MessageType.STATUS and len(f.payload) == 8:
                _, page, v = self.proto.unpack("BOARD_STATUS", f.payload)
                st = self.rx.stats
                if page == 1:
                    st.bad_dlc, st.bad_crc, st.stale = v
                elif page == 2:
                    st.skipped, st.unknown_id, self.missing_sp = v
                elif page == 3:
                    self.late_sp, _, self.steps = v
            elif f.type == sl.MessageType.HEARTBEAT and len(f.payload) == 4:
                state = f.payload[1] >> 4
                if state == P.STATE_FAULT and self.state == P.STATE_RUN:
                    self.wd_trips += 1
                    self.wd_log.append(("trip", self.steps, "firmware heartbeat FAULT"))
                elif state == P.STATE_RUN and self.state == P.STATE_FAULT:
                    self.wd_log.append(("recover", self.steps, "firmware heartbeat RUN"))
                elif state == P.STATE_RUN and self.state != P.STATE_RUN:
                    self.wd_trips, self.wd_log = 0, []
                self.state = state
        except (ValueError, KeyError, IndexError):      # a page this view does not know: ignored
            pass

    def serve(self) -> None:
        from . import firmware as fw
        from .qemu import QemuBoard
        self.qemu = QemuBoard(self.image.elf, icount_shift=ICOUNT_SHIFT if self.icount else None).start()
        try:
            self.qemu.wait_listening()
            kw = {"secoc": self.secoc} if self.secoc is not None else {}
            self.link, self.bridge = _firmware_link(self.qemu, self.bus, lean=self.lean, **kw)
            self._bridge_on_frame = self.link.on_frame
            self.link.on_frame = self._on_frame
            self.bridge.start()
            while not self.stop_event.wait(0.02):
                if not self.qemu.alive():
                    self.lost = f"QEMU exited with {self.qemu.proc.returncode}"
                    break
        finally:
            if self.bridge is not None:
                self.bridge.stop()
            if self.link is not None:
                self.diag = fw.decode_diag(self.link.diag_pages)
                self.link.shutdown()
            self.qemu.stop()

    def watchdog_report(self) -> dict:
        from ..wire import protocol as P
        return {"periods": self.watchdog_periods, "recover_periods": self.recover_periods, "trips": self.wd_trips,
                "zero_commands": self.diag.get("wd_zero_cmds"), "state": P.STATE_NAMES.get(self.state, "?"),
                "log": list(self.wd_log), "tx_errors": self.tx_errors}

    def stats(self) -> dict:
        return {"steps": self.steps, "missing_sp": self.missing_sp, "late_sp": self.late_sp,
                "rx": self.rx.stats.as_dict(), "tx_errors": self.tx_errors, "watchdog": self.watchdog_report(),
                "target": target_figures(self.diag, self.icount), "lost": self.lost}
