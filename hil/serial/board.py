"""Board emulator behind a serial port: the integer firmware node on a UART.

The CAN board node (:class:`hil.bench.board_node.BoardNode`) runs unchanged on a
board-side :class:`hil.serial.serial_bus.SerialBus`: the same frames, the same
E2E checks, the same watchdog, only the transport differs.  With
``url="pty"`` the emulator creates a pseudo-terminal pair and serves its
master side; the bridge opens the slave path (printed, and optionally made
available under a fixed symlink, ``pty_link``, so that a restarted emulator
is found at the same name, like a USB adapter plugged in again).

:class:`SerialBoard` is the in-process handle used by tests and benchmarks:
``start()`` serves in a thread, ``reset()`` restarts the node on the same
port (what a board reset looks like: state lost, HELLO sent again),
``hangup()`` closes the port (the cable pulled), ``pause()`` stops answering
while keeping the port open (a hung board).
"""
from __future__ import annotations

import logging
import os
import threading
import time

from hil.bench.runner import Started, Topology
from hil.params import Params
from hil.serial.port import PtyPort, open_port
from hil.serial.serial_bus import ROLE_BOARD, SerialBus, default_baud

__all__ = ["SerialBoard", "SerialChain", "SerialProcesses", "add_serial_arguments", "main", "run_from_args",
           "run_serial_in_process"]

log = logging.getLogger("hil.serial.board")


class SerialBoard:
    """The integer board node served over a serial port (see the module docstring).

    Args: url = ``"pty"`` or anything :func:`hil.serial.port.open_port` opens;
    params = the bench parameters; baudrate [bit/s] (default: the link
    budget's rate); pty_link = path of a symlink to the pty's slave;
    node_kwargs = passed to :class:`~hil.bench.board_node.BoardNode` (``sync``, ...).
    """

    def __init__(self, url: str, params: Params | None = None, *, baudrate: int | None = None,
                 pty_link: str | None = None, **node_kwargs):
        self.url = url
        self.params = params or Params()
        self.baudrate = baudrate or default_baud(self.params.controller.Ts)
        self.pty_link = pty_link
        self.node_kwargs = node_kwargs
        self.port = None
        self.bus: SerialBus | None = None
        self.node = None
        self.resets = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._open_port()

    # ------------------------------------------------------------------ port
    def _open_port(self) -> None:
        self.port = open_port(self.url, self.baudrate)
        if isinstance(self.port, PtyPort) and self.pty_link:
            tmp = f"{self.pty_link}.tmp{os.getpid()}"
            if os.path.lexists(tmp):
                os.unlink(tmp)
            os.symlink(self.port.slave_path, tmp)
            os.replace(tmp, self.pty_link)      # atomic: the bridge never sees a missing link

    @property
    def peer_path(self) -> str:
        """What the bridge opens: the pty slave (or its symlink), or the URL itself."""
        if isinstance(self.port, PtyPort):
            return self.pty_link or self.port.slave_path
        return self.url

    # ------------------------------------------------------------------ serving
    def _make_node(self):
        from hil.bench.board_node import BoardNode
        self.bus = SerialBus(port=self.port, role=ROLE_BOARD, baudrate=self.baudrate)
        self._stop = threading.Event()
        self.node = BoardNode(self.bus, self.params, stop_event=self._stop, **self.node_kwargs)
        return self.node

    def serve(self) -> dict:
        """Serve in this thread until :meth:`stop` (or the node's own end); returns the node's stats."""
        node = self._make_node()
        node.serve()
        return node.stats()

    def start(self) -> "SerialBoard":
        node = self._make_node()
        self._thread = threading.Thread(target=node.serve, name="serial-board", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        if self.bus is not None:
            self._last_link_stats = self.bus.stats()
            self.bus.shutdown()          # the port itself stays open (it belongs to this object)

    def pause(self) -> None:
        """Stop answering (a hung board): the port stays open, incoming bytes pile up unread."""
        self.stop()

    def reset(self) -> None:
        """Restart the node on the same port (state lost, HELLO sent again), serving in a thread."""
        self.stop()
        self.resets += 1
        self.start()

    def hangup(self) -> None:
        """Close the port (cable pulled); :meth:`replug` opens a new one (same ``pty_link``)."""
        self.stop()
        if self.port is not None:
            self.port.close()

    def replug(self) -> None:
        self._open_port()
        self.start()

    def close(self) -> None:
        self.stop()
        if self.port is not None:
            self.port.close()
        if self.pty_link and isinstance(self.port, PtyPort) and os.path.islink(self.pty_link) \
                and os.readlink(self.pty_link) == self.port.slave_path:
            os.unlink(self.pty_link)

    def stats(self) -> dict:
        link = self.bus.stats() if self.bus is not None and self._thread is not None \
            else getattr(self, "_last_link_stats", None)
        return {"node": self.node.stats() if self.node else None, "link": link, "resets": self.resets}

    def __enter__(self) -> "SerialBoard":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ============================================================================ CLI glue for `backlash-hil board`


def add_serial_arguments(parser) -> None:
    """The ``--serial`` options of ``backlash-hil board`` (the board command calls this)."""
    from hil.argtypes import new_path, positive_int, serial_port
    g = parser.add_argument_group("serial board (instead of CAN)")
    g.add_argument("--serial", metavar="URL", default=None, type=serial_port,
                   help="serve the board over a serial port instead of CAN: 'pty' (create a pseudo-terminal "
                        "pair and print its path for `backlash-hil bridge --serial PATH`), a device "
                        "(/dev/ttyUSB0), socket://127.0.0.1:PORT, loop://")
    g.add_argument("--serial-baud", type=positive_int, default=None, metavar="BAUD",
                   help="UART rate [bit/s] (default: the link budget's rate for the control period)")
    g.add_argument("--pty-link", metavar="PATH", default=None, type=new_path,
                   help="with --serial pty: also make the pty reachable as this symlink")


def run_from_args(args, params: Params, stop_event: threading.Event | None = None, **node_kwargs) -> int:
    """Serve the board on ``args.serial`` until ``stop_event`` / SIGTERM / the node's end; prints the stats.

    ``node_kwargs`` go to :class:`~hil.bench.board_node.BoardNode` (``sync``, ``runs``, ``idle_timeout``, ...).
    """
    import json
    import signal
    board = SerialBoard(args.serial, params, baudrate=getattr(args, "serial_baud", None),
                        pty_link=getattr(args, "pty_link", None), **node_kwargs)
    print(f"board: serial {board.url} -> peer opens {board.peer_path} "
          f"({board.baudrate} baud)", flush=True)
    node = board._make_node()
    watcher = None
    if stop_event is not None:              # forward an outside stop (the CLI's signal handling)
        def _watch():
            while not node.stop_event.is_set():
                if stop_event.wait(0.05):
                    node.stop_event.set()
        watcher = threading.Thread(target=_watch, daemon=True)
        watcher.start()
    in_main = threading.current_thread() is threading.main_thread() and stop_event is None
    old = signal.signal(signal.SIGTERM, lambda signum, frame: node.stop_event.set()) if in_main else None
    stats: dict = {}
    try:
        node.serve()
        stats = node.stats()
    except KeyboardInterrupt:
        stats = node.stats()
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, old)
        node.stop_event.set()
        link = board.bus.stats() if board.bus else {}
        board.close()
    print(json.dumps({"board": stats, "link": link}, default=str), flush=True)
    return 0


# ============================================================================ the whole chain in one process


class SerialChain(Topology):
    """plant node -> CAN -> bridge -> UART (pty) -> board -> UART -> bridge -> CAN -> plant.

    Plant, host and bridge share a python-can ``virtual`` bus; the board node serves the master
    side of a pty (in a thread, or ``board_process=True``: as its own process, ``python -m
    hil.serial.board``, as a real board would be: no shared GIL), the bridge opens its slave.
    ``during(board, bridge)`` (optional) runs in a thread alongside the run (fault scenarios:
    pause, reset, hang up).  ``switch_interval`` [s]: the interpreter's thread switch interval.
    ``started.extras`` gets ``bridge`` (the :class:`hil.serial.bridge.Bridge`) and ``board_stats``.
    """

    def __init__(self, *, board_process: bool = False, baudrate: int | None = None, silence_s: float = 0.05,
                 status_every: int | None = None, plant_kwargs: dict | None = None, during=None,
                 switch_interval: float = 5e-4, bridge_kwargs: dict | None = None):
        if board_process and during is not None:
            raise ValueError("fault scenarios (during=...) need the board in this process (board_process=False)")
        self.board_process, self.baudrate, self.silence_s = board_process, baudrate, silence_s
        self.status_every, self.plant_kwargs, self.during = status_every, dict(plant_kwargs or {}), during
        self.switch_interval = switch_interval
        self.bridge_kwargs = dict(bridge_kwargs or {})      # e.g. secoc=... (hil.serial.run_control)

    def _board(self, s: Started, params: Params, clock: str, out_dir) -> tuple[str, int]:
        """Start the board (thread or process); its stats land in ``s.extras["board_stats"]`` at the end."""
        if self.board_process:
            proc, peer, baud = _spawn_board(params, out_dir, clock, self.baudrate)
            s.stack.callback(lambda: s.extras.__setitem__("board_stats", _end_board(proc)))
            return peer, baud
        board = SerialBoard("pty", params, baudrate=self.baudrate, pty_link=str(out_dir / "board-tty"),
                            sync=(clock == "lockstep"), runs=1)
        s.board = board

        def _close():
            s.extras["board_stats"] = board.stats()
            board.close()
        s.stack.callback(_close)
        return board.peer_path, board.baudrate

    def start(self, s: Started, params: Params, clock: str, out_dir) -> None:
        import can
        from hil.bench.plant_node import PlantNode
        from hil.bench.runner import NodeThread, switch_interval
        from hil.serial.bridge import Bridge
        channel = f"backlash-hil-serial-{os.getpid()}-{time.monotonic_ns()}"
        buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]   # plant, host, bridge
        for b in buses:
            s.stack.callback(b.shutdown)
        peer, baud = self._board(s, params, clock, out_dir)
        link = SerialBus(peer, role="host", baudrate=baud, reconnect_s=0.02, wait=True)
        s.stack.callback(link.shutdown)
        s.stack.enter_context(switch_interval(self.switch_interval))
        bridge = s.extras["bridge"] = Bridge(buses[2], link, silence_s=self.silence_s, **self.bridge_kwargs)
        s.plant = PlantNode(buses[0], params, clock, status_every=self.status_every, runs=1,
                            **self.plant_kwargs)
        bridge.start()
        s.stack.callback(bridge.stop)
        if isinstance(s.board, SerialBoard):
            s.board.start()
            s.stack.callback(s.board.stop)
        threads = [NodeThread(s.plant, s.errors)]
        if self.during is not None:
            t = threading.Thread(target=self.during, args=(s.board, bridge), name="during", daemon=True)
            t.start()
            s.stack.callback(t.join, 5.0)
        s.stack.callback(lambda: [t.close() for t in threads])
        s.host_bus = buses[1]
        s.plant_stats = s.plant.timing_stats


class SerialProcesses(Topology):
    """The user's serial set-up as processes: a python-can-remote hub, ``backlash-hil board --serial pty``,
    ``backlash-hil plant`` and ``backlash-hil bridge`` (each with its own interpreter); the host attaches
    to the hub here.  ``started.extras["bridge_stats"]``: the bridge's ``--stats-json`` at the end."""
    start_timeout = 60.0

    def start(self, s: Started, params: Params, clock: str, out_dir) -> None:
        import json
        import signal
        import subprocess
        import sys
        from hil.bench.runner import child_popen, end_process
        from hil.wire.transport import make_bus, start_hub
        params.dump(out_dir / "params.toml")
        hub = start_hub(log_path=str(out_dir / "hub.log"))
        s.stack.callback(hub.close)
        exe = [sys.executable, "-m", "hil.cli"]
        tty, stats = out_dir / "board-tty", out_dir / "bridge.json"
        bus_opt = ["-i", "remote", "-c", hub.url]
        common = ["--params", str(out_dir / "params.toml"), "--runs", "1", "--idle-timeout", "60"]
        quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for cmd in (["board", "--serial", "pty", "--pty-link", str(tty)] + (["--sync"] if clock == "lockstep" else [])
                    + common, ["plant", *bus_opt, "--clock", clock, *common]):
            s.stack.callback(end_process, child_popen(exe + cmd, **quiet))
        t_end = time.monotonic() + 30
        while not tty.exists() and time.monotonic() < t_end:
            time.sleep(0.05)
        bridge = child_popen(exe + ["bridge", "--serial", str(tty), *bus_opt, "--stats-json", str(stats)], **quiet)

        def _end_bridge():
            bridge.send_signal(signal.SIGINT)          # stop: the final statistics
            end_process(bridge, wait=20.0)
            s.extras["bridge_stats"] = json.loads(stats.read_text()) if stats.is_file() else None
        s.stack.callback(_end_bridge)
        s.host_bus = make_bus(interface="remote", channel=hub.url)
        s.stack.callback(s.host_bus.shutdown)


def run_serial_in_process(params: Params, out_dir=".", *, clock: str = "lockstep", n_cycles: int | None = None,
                          lead: int = 4, record: bool = False, report: bool = False, baudrate: int | None = None,
                          status_every: int | None = None, silence_s: float = 0.05, plant_kwargs: dict | None = None,
                          during=None, max_miss_rate: float = 1e-3, board_process: bool = False,
                          switch_interval: float = 5e-4):
    """The bench with the board behind the serial link (:class:`SerialChain`), one call of
    :func:`hil.bench.runner.run_bench`: the same run as :func:`hil.bench.harness.run_in_process`
    except for the board's transport.

    Returns ``(BenchResult, bridge report dict, board stats dict)``.
    """
    from hil.bench.runner import run_bench
    topo = SerialChain(board_process=board_process, baudrate=baudrate, silence_s=silence_s,
                       status_every=status_every, plant_kwargs=plant_kwargs, during=during,
                       switch_interval=switch_interval)
    res = run_bench(params, topo, out_dir, clock=clock, n_cycles=n_cycles, lead=lead, record=record, report=report,
                    max_miss_rate=max_miss_rate)
    return res, res.extras["bridge"].report(), res.extras.get("board_stats", {})


def _spawn_board(params: Params, out_dir, clock: str, baudrate: int | None):
    """Start ``python -m hil.serial.board --serial pty`` and wait for the pty path it prints."""
    import subprocess
    import sys
    from hil.bench.runner import child_popen
    params_path = out_dir / "board-params.toml"
    params.dump(params_path)
    link = out_dir / "board-tty"
    cmd = [sys.executable, "-m", "hil.serial.board", "--serial", "pty", "--pty-link", str(link),
           "--params", str(params_path), "--runs", "1", "--idle-timeout", "30"]
    if clock == "lockstep":
        cmd.append("--sync")
    if baudrate:
        cmd += ["--serial-baud", str(baudrate)]
    proc = child_popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if not line.startswith("board: serial"):
        proc.kill()
        err = proc.stderr.read()
        raise RuntimeError(f"the board emulator did not start: {line!r} {err[-2000:]}")
    baud = int(line.rsplit("(", 1)[1].split()[0])
    return proc, str(link), baud


def _end_board(proc) -> dict:
    """Wait for the emulator subprocess (it ends after its run), return its printed statistics."""
    import json
    import subprocess
    if proc is None:
        return {}
    try:
        out, err = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.terminate()
        out, err = proc.communicate(timeout=5)
    for line in reversed(out.splitlines()):
        if line.startswith("{"):
            try:
                return json.loads(line)
            except ValueError:
                break
    return {"returncode": proc.returncode, "stderr": err[-2000:]}


# ============================================================================ python -m hil.serial.board


def main(argv: list[str] | None = None) -> int:
    """``python -m hil.serial.board --serial URL``: the emulator alone (the bench's subprocess form)."""
    import argparse
    ap = argparse.ArgumentParser(prog="python -m hil.serial.board",
                                 description="The integer board node served over a serial port.")
    add_serial_arguments(ap)
    ap.add_argument("--params", metavar="TOML", help="parameter file")
    ap.add_argument("--sync", action="store_true", help="lockstep: wait for the setpoint of each cycle")
    ap.add_argument("--runs", type=int, default=None, help="stop after this many runs")
    ap.add_argument("--idle-timeout", type=float, default=None, metavar="S",
                    help="stop after S seconds without a frame")
    args = ap.parse_args(argv)
    if not args.serial:
        ap.error("--serial URL is required")
    params = Params.load(args.params) if args.params else Params()
    return run_from_args(args, params, sync=args.sync, runs=args.runs, idle_timeout=args.idle_timeout)


if __name__ == "__main__":
    raise SystemExit(main())
