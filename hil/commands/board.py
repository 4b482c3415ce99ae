"""``backlash-hil board``: the integer firmware model as a CAN node."""
from __future__ import annotations

import sys

from hil.argtypes import positive_int, priority, seconds
from hil.params import Params
from hil.wire.recorder import graceful_signals
from hil.wire.secoc import add_secoc_argument, secoc_of
from hil.wire.transport import add_bus_arguments, bus_from_args, describe_bus

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("board", help="run the integer firmware model as a CAN node",
                       description="The board: answers every encoder feedback frame with an amplifier command "
                                   "computed by the integer firmware model from the streamed guidance setpoint. "
                                   "Bus configuration as in python-can: -i/--interface, -c/--channel, "
                                   "-b/--bitrate, the CAN_INTERFACE/CAN_CHANNEL environment or a python-can "
                                   "config file.")
    add_bus_arguments(p)
    from hil.serial.board import add_serial_arguments
    add_serial_arguments(p)
    p.add_argument("--params", metavar="TOML", help="parameter file (default: built-in defaults)")
    p.add_argument("--sync", action="store_true",
                   help="wait for the setpoint of each cycle (lockstep benches) instead of holding the last one")
    p.add_argument("--sync-timeout", type=seconds, default=0.5, metavar="S",
                   help="--sync: hold the last setpoint after S seconds (default 0.5)")
    p.add_argument("--runs", type=positive_int, metavar="N", help="exit after N runs (default: until SIGINT/SIGTERM)")
    p.add_argument("--rt-priority", type=priority, metavar="P",
                   help="run the node SCHED_FIFO at priority P (1..99; needs CAP_SYS_NICE)")
    p.add_argument("--idle-timeout", type=seconds, metavar="S", help="exit after S seconds without any frame")
    add_secoc_argument(p)
    p.add_argument("--impl", choices=("python", "c"), default="python",
                   help="board implementation: the Python integer model (default) or the native C port")
    p.set_defaults(func=run)


def run(args) -> int:
    from hil.bench.board_node import BoardNode
    params = Params.load(args.params) if args.params else Params()
    with graceful_signals() as stop:
        if args.serial:
            if args.secoc_key is not None:
                print("backlash-hil board: --secoc-key is for a board on CAN; a board behind --serial gets its "
                      "run control from the bridge, so give the key to `backlash-hil bridge --secoc-key`",
                      file=sys.stderr)
                return 2
            from hil.serial.board import run_from_args
            return run_from_args(args, params, stop, sync=args.sync, sync_timeout=args.sync_timeout,
                                 idle_timeout=args.idle_timeout, runs=args.runs,
                                 rt_priority=args.rt_priority)
        bus = bus_from_args(args)
        try:
            node = BoardNode(bus, params, sync=args.sync, sync_timeout=args.sync_timeout, stop_event=stop,
                             idle_timeout=args.idle_timeout, runs=args.runs,
                             rt_priority=args.rt_priority, impl=args.impl, secoc=secoc_of(args))
            print(f"board: compensator {params.controller.compensator} on {describe_bus(bus)}"
                  f"{' (sync)' if args.sync else ''}", flush=True)
            node.serve()
        finally:
            bus.shutdown()
    s = node.stats()
    print(f"board: {s['steps']} steps in the last run, setpoints missing {s['missing_sp']}, late {s['late_sp']}, "
          f"rx dropped {node.rx.stats.dropped()}", flush=True)
    return 0
