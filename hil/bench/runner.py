"""One runner for every bench topology: :func:`run_bench`.

    res = run_bench(params, Threads(), "out")                   # the demo: threads on the virtual bus
    res = run_bench(params, Processes(transport="udp"), "out")  # plant and board as processes
    res = run_bench(params, Attached(bus), "out")               # nodes (or a real board) already on a bus
    res = run_bench(params, SerialChain(), "out")               # hil.serial.board: the board behind a UART
    res = run_bench(params, pil, "out", stop_event=pil.run_stop)  # pil = hil.serial.pil.Pil(): firmware on QEMU

A run is always the same three steps:

1. :func:`started_nodes` (one context manager) asks the topology to start its nodes and
   hands back a :class:`Started`: the host's bus and the nodes it runs here; every
   resource the topology opened is closed on exit (an ``ExitStack``), and an error of a
   node thread is raised after the shutdown, never swallowed;
2. the :class:`hil.bench.host.Host` performs the run on the host's bus, recording every
   frame (:class:`hil.wire.recorder.Recorder`);
3. :func:`finish` analyses the record (:func:`hil.bench.analysis.analyze`), lets the topology
   and the hooks add to the results (PIL: ``results["pil"]``; fault injection:
   ``results["faults"]``) and writes the report.

A run that ends in an error still writes ``report.json`` (``pass`` false, the error), and
the host says STOP on its way out, so attached nodes are not left mid-run.

A topology is a :class:`Topology` subclass with a ``start(started, params, clock, out_dir)``
method that fills in :class:`Started` and registers its clean-ups on ``started.stack``; its
clean-ups may amend ``started.record`` (the host's record, set when the run has ended), and its
``annotate(results)`` may add to the results.
Hooks (``hooks=``) are objects with optional ``start(started)``, ``stop()`` and
``annotate(results)`` methods (:class:`hil.faults.injection.FaultArm`).
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import can

from hil.bench.analysis import analyze
from hil.bench.board_node import BoardNode
from hil.bench.host import Host
from hil.bench.record import HostRecord
from hil.bench.plant_node import PlantNode
from hil.params import Params
from hil.wire.recorder import Recorder, Stamps

__all__ = ["Attached", "BenchResult", "NodeThread", "Processes", "Started", "Threads", "Topology",
           "child_popen", "end_process", "finish", "run_bench", "started_nodes", "switch_interval", "TRANSPORTS"]

TRANSPORTS = ("udp", "hub")


@dataclass
class BenchResult:
    results: dict
    record: HostRecord
    files: dict
    extras: dict = field(default_factory=dict)     # what the topology adds (serial: the bridge's report)

    @property
    def passed(self) -> bool:
        return bool(self.results["pass"])


@dataclass
class Started:
    """What a topology started: the host's bus and the nodes that run in this process (or None)."""
    stack: contextlib.ExitStack
    host_bus: object = None
    plant: object = None
    board: object = None
    host: Host | None = None
    record: HostRecord | None = None                          # the host's record, once its run has ended
    plant_stats: Callable[[], dict | None] = lambda: None     # read after the nodes have stopped
    errors: list = field(default_factory=list)                # errors of the node threads
    extras: dict = field(default_factory=dict)                # topology-specific results (serial: bridge)


class NodeThread:
    """A node's ``serve()`` in a daemon thread; its error is kept (``errors``) to be raised by the caller."""

    def __init__(self, node, errors: list | None = None, name: str | None = None):
        self.node = node
        self.errors = errors if errors is not None else []
        self.thread = threading.Thread(target=self._serve, daemon=True, name=name or type(node).__name__)
        self.thread.start()

    def _serve(self) -> None:
        try:
            self.node.serve()
        except BaseException as e:      # surfaced by the caller, never swallowed
            self.errors.append(e)

    def close(self, timeout: float = 5.0) -> bool:
        """Stop the node and join; True if the thread ended."""
        self.node.stop_event.set()
        self.thread.join(timeout)
        return not self.thread.is_alive()


class Topology:
    """How the nodes of a run meet (see the module doc)."""
    start_timeout = 20.0

    def start(self, s: Started, params: Params, clock: str, out_dir: Path) -> None:
        raise NotImplementedError

    def annotate(self, results: dict) -> None:
        """Add what only this topology knows to the analysed results (default: nothing)."""


@contextlib.contextmanager
def switch_interval(seconds: float | None) -> Iterator[None]:
    """The interpreter's thread switch interval inside (None: unchanged)."""
    old = sys.getswitchinterval()
    if seconds:
        sys.setswitchinterval(seconds)
    try:
        yield
    finally:
        sys.setswitchinterval(old)


class Threads(Topology):
    """Plant, board and host as threads of this process, each on its own bus of ``interface``
    (default a private python-can ``virtual`` channel).

    Hooks for fault injection: ``bus_wrapper(bus, role)`` may wrap each node's bus (role "plant",
    "board" or "host") in anything with python-can's send/recv/shutdown; ``board_factory(bus,
    params, **kw)`` replaces :class:`BoardNode` (a faulty board); ``plant_kw`` / ``board_kw`` go to
    the nodes.  ``switch_interval`` [s]: the interpreter's thread switch interval during the run.
    """

    def __init__(self, interface: str = "virtual", channel: str | None = None, bus_kwargs: dict | None = None, *,
                 bus_wrapper=None, board_factory=None, plant_kw: dict | None = None, board_kw: dict | None = None,
                 rt_priority: int | None = None, status_every: int | None = None,
                 switch_interval: float | None = 5e-4):
        self.interface, self.channel, self.bus_kwargs = interface, channel, dict(bus_kwargs or {})
        self.bus_wrapper, self.board_factory = bus_wrapper, board_factory
        self.plant_kw, self.board_kw = dict(plant_kw or {}), dict(board_kw or {})
        self.rt_priority, self.status_every, self.switch_interval = rt_priority, status_every, switch_interval

    def open_bus(self, channel: str):
        return can.Bus(interface=self.interface, channel=channel, **self.bus_kwargs)

    def start(self, s: Started, params: Params, clock: str, out_dir: Path) -> None:
        channel = self.channel or f"backlash-hil-{os.getpid()}-{time.monotonic_ns()}"
        buses = []
        for role in ("plant", "board", "host"):
            b = self.open_bus(channel)
            s.stack.callback(b.shutdown)
            buses.append(self.bus_wrapper(b, role) if self.bus_wrapper is not None else b)
        stop = threading.Event()
        # no busy-wait in threads: a spinning plant would hold the GIL the board needs
        s.plant = PlantNode(buses[0], params, clock, status_every=self.status_every, runs=1, stop_event=stop,
                            spin_s=0.0, rt_priority=self.rt_priority, **self.plant_kw)
        s.board = (self.board_factory or BoardNode)(buses[1], params, sync=(clock == "lockstep"), stop_event=stop,
                                                    runs=1, rt_priority=self.rt_priority, **self.board_kw)
        s.stack.enter_context(switch_interval(self.switch_interval))
        threads = [NodeThread(n, s.errors) for n in (s.plant, s.board)]
        s.stack.callback(lambda: [t.close() for t in threads])
        s.host_bus = buses[2]
        s.plant_stats = s.plant.timing_stats
        s.extras["channel"] = channel


class Attached(Topology):
    """Nodes (or a real board) already on ``bus``.  ``plant`` / ``board``: the node objects when they run
    in this process (fault reports read their watchdogs); ``plant_stats_path``: a plant's ``--stats`` file."""

    def __init__(self, bus, *, plant=None, board=None, plant_stats_path: str | Path | None = None,
                 start_timeout: float = 20.0):
        self.bus, self.plant, self.board = bus, plant, board
        self.plant_stats_path = plant_stats_path
        self.start_timeout = start_timeout

    def start(self, s: Started, params: Params, clock: str, out_dir: Path) -> None:
        s.host_bus, s.plant, s.board = self.bus, self.plant, self.board
        if self.plant_stats_path is not None:
            path = Path(self.plant_stats_path)
            s.plant_stats = lambda: read_stats(path)
        elif isinstance(self.plant, PlantNode):
            s.plant_stats = self.plant.timing_stats


def read_stats(p: Path, timeout: float = 10.0) -> dict | None:
    """A plant's ``--stats`` JSON, waiting up to ``timeout`` [s] for it to appear complete."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if p.is_file():
            try:
                return json.loads(p.read_text())
            except ValueError:
                pass
        time.sleep(0.05)
    return None


def _die_with_parent() -> None:
    """preexec_fn of every child: SIGTERM when the parent dies (Linux prctl PR_SET_PDEATHSIG)."""
    import ctypes
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)    # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass
    if os.getppid() == 1:            # the parent died before prctl took effect
        os._exit(1)


def child_popen(cmd: list[str], **kw) -> subprocess.Popen:
    """``subprocess.Popen`` of a bench child that dies with this process (issue 13 item 5); the child
    also learns our pid (``BACKLASH_HIL_PARENT``) for its own parent check."""
    env = dict(kw.pop("env", None) or os.environ)
    env["BACKLASH_HIL_PARENT"] = str(os.getpid())
    return subprocess.Popen(cmd, preexec_fn=_die_with_parent, env=env, **kw)


def end_process(p: subprocess.Popen, wait: float = 0.0) -> None:
    """Wait up to ``wait`` [s] for a child to end by itself, then terminate it (kill after 5 s)."""
    try:
        p.wait(wait) if wait else None
    except subprocess.TimeoutExpired:
        pass
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(5.0)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def node_command(kind: str, params_path: Path, url: str, *extra: str, interface: str = "remote") -> list[str]:
    """Command line of a ``backlash-hil plant|board`` subprocess on a loopback transport."""
    return [sys.executable, "-m", "hil.cli", kind, "--interface", interface, "--channel", url,
            "--params", str(params_path), *extra]


class Processes(Topology):
    """Plant and board as ``backlash-hil plant|board`` processes on a loopback transport (127.0.0.1 only).

    ``transport="udp"``: the hub-less ``udp_loopback`` bus (fastest); ``"hub"``: the
    python-can-remote hub (started here unless ``hub_url`` is given).  Node logs go to
    ``out_dir/plant.log`` and ``out_dir/board.log``; the children die with this process.
    """
    start_timeout = 60.0

    def __init__(self, transport: str = "udp", *, hub_url: str | None = None, rt_priority: int | None = None,
                 status_every: int | None = None, secoc_key_file: str | Path | None = None):
        if transport not in TRANSPORTS:
            raise ValueError(f"transport must be one of {TRANSPORTS}, got {transport!r}")
        self.transport, self.hub_url, self.rt_priority, self.status_every = transport, hub_url, rt_priority, status_every
        self.secoc_key_file = secoc_key_file      # both children: --secoc-key (the host needs host_kw secoc)

    def _meeting_point(self, s: Started, out_dir: Path) -> tuple[str, str]:
        from hil.wire.transport import new_udp_channel, start_hub
        if self.transport == "udp":      # a fresh block and per-run secret; the children inherit it (environment)
            return "udp_loopback", new_udp_channel(secret_file=out_dir / "bus.key")
        if self.hub_url is not None:
            return "remote", self.hub_url
        hub = start_hub(log_path=str(out_dir / "hub.log"), rt_priority=self.rt_priority)
        s.stack.callback(hub.close)
        return "remote", hub.url

    def _node_args(self, clock: str, stats_path: Path) -> dict:
        extra_p = ["--clock", clock, "--runs", "1", "--stats", str(stats_path), "--idle-timeout", "60"]
        if self.status_every:
            extra_p += ["--status-every", str(self.status_every)]
        extra_b = ["--runs", "1", "--idle-timeout", "60"] + (["--sync"] if clock == "lockstep" else [])
        if self.rt_priority is not None:
            extra_p += ["--rt-priority", str(self.rt_priority)]
            extra_b += ["--rt-priority", str(self.rt_priority)]
        if self.secoc_key_file is not None:
            extra_p += ["--secoc-key", str(self.secoc_key_file)]
            extra_b += ["--secoc-key", str(self.secoc_key_file)]
        return {"plant": extra_p, "board": extra_b}

    def start(self, s: Started, params: Params, clock: str, out_dir: Path) -> None:
        from hil.wire.transport import make_bus
        params_path = out_dir / "params.toml"
        params.dump(params_path)
        stats_path = out_dir / "plant_stats.json"
        if stats_path.exists():
            stats_path.unlink()
        iface, url = self._meeting_point(s, out_dir)
        print(f"run: plant and board processes on {iface} channel {url}", flush=True)     # the first line of `run`
        procs = []
        for kind, extra in self._node_args(clock, stats_path).items():
            lf = s.stack.enter_context(open(out_dir / f"{kind}.log", "w"))
            p = child_popen(node_command(kind, params_path, url, *extra, interface=iface),
                            stdout=lf, stderr=subprocess.STDOUT)
            procs.append(p)
            s.stack.callback(end_process, p)
        s.stack.callback(lambda: [end_process(p, wait=10.0) for p in procs])
        s.host_bus = make_bus(interface=iface, channel=url)
        s.stack.callback(s.host_bus.shutdown)
        s.plant_stats = lambda: read_stats(stats_path)
        s.extras.update(channel=url, interface=iface)


@contextlib.contextmanager
def started_nodes(topology: Topology, params: Params, clock: str, out_dir: Path) -> Iterator[Started]:
    """Start the topology's nodes; on exit stop and close everything, then raise a node thread's error."""
    with contextlib.ExitStack() as stack:
        s = Started(stack)
        topology.start(s, params, clock, out_dir)
        yield s
    if s.errors:
        raise s.errors[0]


def finish(rec: HostRecord, params: Params, clock: str, out_dir: Path, recorder: Recorder | None,
           plant_stats: dict | None, report: bool, max_miss_rate: float, hooks=()) -> BenchResult:
    """Analyse a run, let the hooks (the topology first) annotate the results, write the report;
    the :class:`BenchResult`."""
    if recorder is not None:
        recorder.stop()
    res = analyze(rec, params, clock=clock, plant_stats=plant_stats, max_miss_rate=max_miss_rate)
    for h in hooks:
        if hasattr(h, "annotate"):
            h.annotate(res)
    files = dict(recorder.paths) if recorder is not None else {}
    if report:
        from hil.bench.report import write_report
        files.update(write_report(res, out_dir))
    return BenchResult(res, rec, {k: str(v) for k, v in files.items()})


def run_bench(params: Params, topology: Topology, out_dir: str | Path = ".", *, clock: str = "lockstep",
              n_cycles: int | None = None, lead: int = 4, record: bool = True, report: bool = True,
              stop_event: threading.Event | None = None, max_miss_rate: float = 1e-3, progress=None,
              poll_s: float | None = None, host_kw: dict | None = None, hooks=(),
              log_files=None, bitrate: float = 1e6) -> BenchResult:
    """One bench run of ``n_cycles`` cycles (default: the guidance's) on ``topology`` (module doc).

    ``record``: write every frame (``out_dir/bus.blf`` and ``bus.log``, or ``log_files``: paths
    whose suffix picks the format; lockstep time stamps at ``bitrate`` [bit/s]); ``report``: report.json, summary.txt, plots.png;
    ``stop_event``: ends the run early (SIGINT/SIGTERM); ``progress(done, total)``: about once a
    second; ``host_kw``: more :class:`hil.bench.host.Host` options.  Raises
    :class:`hil.bench.record.BenchError` when the run could not be carried out (report.json says so).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    recorder = None
    if record:
        stamps = Stamps("lockstep" if clock == "lockstep" else "receive", Ts=params.controller.Ts, bitrate=bitrate)
        recorder = Recorder(out_dir / "bus", files=log_files, stamps=stamps)
    hooks = tuple(hooks)
    try:
        with started_nodes(topology, params, clock, out_dir) as s:
            s.host = Host(s.host_bus, params, n_cycles, recorder=recorder, lead=lead, stop_event=stop_event,
                          clock=clock, poll_s=poll_s, progress=progress, start_timeout=topology.start_timeout,
                          **(host_kw or {}))
            for h in hooks:
                if hasattr(h, "start"):
                    h.start(s)
                if hasattr(h, "stop"):
                    s.stack.callback(h.stop)
            s.record = s.host.run()
    except BaseException as e:
        if recorder is not None:
            recorder.stop()
        if report:
            from hil.bench.report import write_error_report
            write_error_report(e, params, clock, out_dir)
        raise
    res = finish(s.record, params, clock, out_dir, recorder, s.plant_stats(), report, max_miss_rate,
                 (topology, *hooks))
    res.extras = s.extras
    return res
