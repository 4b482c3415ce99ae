"""``backlash-hil bridge --serial URL``: relay between a CAN bus and a board's UART."""
from __future__ import annotations

import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path

__all__ = ["add_parser", "setup_logging", "run"]

log = logging.getLogger("hil.bridge")


def add_parser(sub) -> None:
    from hil.argtypes import milliseconds, out_file, seconds, serial_port
    from hil.wire.transport import add_bus_arguments
    p = sub.add_parser(
        "bridge", help="relay between a CAN bus and a board on a UART (serial link protocol)",
        description="Relays the board's CAN frames between a python-can bus and a serial port with the "
                    "bench's serial link protocol (COBS + CRC-16, docs/serial-link.md), so the plant node "
                    "and the harness run unchanged against a board on a UART. Reconnects when the port "
                    "fails; prints link statistics and latencies at the end (SIGINT/SIGTERM) and every "
                    "--report-every seconds.")
    p.add_argument("--serial", metavar="URL", type=serial_port,
                   help="the board's port: /dev/ttyUSB0, socket://127.0.0.1:PORT, a pty path, loop://")
    p.add_argument("--baud", type=int, default=None,
                   help="UART rate [bit/s] (default: the smallest standard rate the link budget needs at "
                        "the control period; see --budget)")
    p.add_argument("--params", metavar="TOML", help="parameter file (the control period sets the budget)")
    p.add_argument("--silence-ms", type=milliseconds, default=50.0,
                   help="report the board silent after this long without a frame while feedback flows "
                        "(default: 50)")
    p.add_argument("--reconnect-ms", type=milliseconds, default=200.0,
                   help="retry interval when the port is gone (default: 200)")
    p.add_argument("--duration", type=seconds, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--report-every", type=seconds, default=None, metavar="S",
                   help="log the statistics every S seconds")
    p.add_argument("--stats-json", type=out_file, metavar="FILE", help="write the final statistics as JSON")
    p.add_argument("--log", type=out_file, metavar="FILE", help="also write the log to FILE")
    p.add_argument("--budget", action="store_true", help="print the UART budget of the cycle and exit")
    add_bus_arguments(p)
    from hil.wire.secoc import add_secoc_argument
    add_secoc_argument(p)
    p.set_defaults(func=run)


def setup_logging(log_file: str | None) -> None:
    handlers: list[logging.Handler] = [logging.StreamHandler(sys.stderr)]
    if log_file:
        handlers.append(logging.FileHandler(log_file))
    logging.basicConfig(level=logging.INFO, handlers=handlers, force=True,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")


def run(args) -> int:
    from hil.params import Params
    from hil.serial.bridge import Bridge
    from hil.serial.budget import baud_budget
    from hil.serial.serial_bus import SerialBus
    from hil.wire.transport import bus_from_args

    params = Params.load(args.params) if args.params else Params()
    budget = baud_budget(params.controller.Ts)
    if args.budget:
        print(budget.format(args.baud))
        return 0
    baud = _checked_baud(args, budget)
    setup_logging(args.log)

    link = SerialBus(args.serial, role="host", baudrate=baud, reconnect_s=args.reconnect_ms / 1e3, wait=True)
    try:
        can_bus = bus_from_args(args)
    except BaseException:
        link.shutdown()
        raise
    from hil.wire.secoc import secoc_of
    bridge = Bridge(can_bus, link, silence_s=args.silence_ms / 1e3, secoc=secoc_of(args))
    report, text = _relay_until_stopped(args, bridge, link, can_bus)
    log.info("final statistics\n%s", text)
    print(text, flush=True)
    if args.stats_json:
        Path(args.stats_json).write_text(json.dumps(report, indent=2))
    return 0


def _checked_baud(args, budget) -> int:
    """The UART rate [bit/s]: ``--baud`` or the budget's; refuses bad options, warns below the budget."""
    if not args.serial:
        raise ValueError("--serial URL is required (the board's port)")
    baud = args.baud if args.baud is not None else budget.baud       # --baud 0 is refused, not the default
    if baud <= 0:
        raise ValueError(f"--baud must be > 0, got {baud}")
    if baud < budget.required:
        print(f"backlash-hil bridge: warning: {baud} baud is below the {budget.required:.0f} bit/s the "
              f"cycle needs (see --budget)", file=sys.stderr)
    for name in ("silence_ms", "reconnect_ms"):
        if getattr(args, name) <= 0:
            raise ValueError(f"--{name.replace('_', '-')} must be > 0, got {getattr(args, name)}")
    return baud


def _relay_until_stopped(args, bridge, link, can_bus) -> tuple[dict, str]:
    """Run the bridge until SIGINT / SIGTERM or ``--duration`` [s], logging the statistics every
    ``--report-every`` [s]; then stop it, close both buses and return (report, formatted report)."""
    stop = threading.Event()

    def _term(signum, frame):
        stop.set()
    in_main = threading.current_thread() is threading.main_thread()
    old = {s: signal.signal(s, _term) for s in (signal.SIGINT, signal.SIGTERM)} if in_main else {}
    print(f"bridge: {link.channel_info} <-> CAN {getattr(can_bus, 'channel_info', can_bus)}", flush=True)
    t0 = time.monotonic()
    bridge.start()
    try:
        next_report = t0 + args.report_every if args.report_every else None
        while not stop.is_set():
            now = time.monotonic()
            if args.duration is not None and now - t0 >= args.duration:
                break
            if next_report is not None and now >= next_report:
                log.info("statistics\n%s", bridge.format_report())
                next_report += args.report_every
            stop.wait(0.05)
    finally:
        bridge.stop()
        report = bridge.report()
        text = bridge.format_report()
        link.shutdown()
        can_bus.shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    return report, text
