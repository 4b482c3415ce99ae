"""``backlash-hil plant``: the virtual plant as a CAN node (the bench's time master)."""
from __future__ import annotations

import json
from pathlib import Path

from hil.wire import protocol as P
from hil.argtypes import milliseconds, out_file, positive_int, priority, seconds
from hil.params import Params
from hil.wire.recorder import graceful_signals
from hil.wire.secoc import add_secoc_argument, secoc_of
from hil.wire.transport import add_bus_arguments, bus_from_args, describe_bus

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("plant", help="run the virtual plant as a CAN node (time master)",
                       description="The virtual plant behind CAN. Every period it sends encoder feedback, then "
                                   "integrates one period with the last command it received. A run starts when "
                                   "the host heartbeat says RUN (or at once with --autostart) and ends on STOP. "
                                   "Bus configuration as in python-can: -i/--interface, -c/--channel, "
                                   "-b/--bitrate, the CAN_INTERFACE/CAN_CHANNEL environment or a python-can "
                                   "config file.")
    add_bus_arguments(p)
    p.add_argument("--params", metavar="TOML", help="parameter file (default: built-in defaults)")
    p.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep: wait for each cycle's command (deterministic); realtime: wall clock, "
                        "count deadline misses (default: lockstep)")
    p.add_argument("--status-every", type=positive_int, metavar="N",
                   help="send a PLANT_STATUS page every N cycles (default: DBC cycle time)")
    p.add_argument("--cmd-timeout", type=seconds, default=1.0, metavar="S",
                   help="lockstep: give up waiting for a command after S seconds (default 1)")
    p.add_argument("--cmd-deadline-ms", type=milliseconds, metavar="MS",
                   help="realtime: command deadline after the cycle start (default 0.8 Ts)")
    p.add_argument("--autostart", action="store_true", help="start a run at once, without a host")
    p.add_argument("--cycles", type=positive_int, metavar="N", help="end each run after N cycles")
    p.add_argument("--runs", type=positive_int, metavar="N", help="exit after N runs (default: serve until SIGINT/SIGTERM)")
    p.add_argument("--idle-timeout", type=seconds, metavar="S", help="exit after S seconds without a run")
    p.add_argument("--rt-priority", type=priority, metavar="P",
                   help="run the node SCHED_FIFO at priority P (1..99; needs CAP_SYS_NICE)")
    add_secoc_argument(p)
    p.add_argument("--stats", type=out_file, metavar="JSON", help="write counters and timing of the last run to this file")
    p.set_defaults(func=run)


def run(args) -> int:
    from hil.bench.plant_node import PlantNode
    params = Params.load(args.params) if args.params else Params()
    print(P.bus_load(Ts=params.controller.Ts,
                     status_every=args.status_every, secured=args.secoc_key is not None).format(), flush=True)
    with graceful_signals() as stop:
        bus = bus_from_args(args)
        try:
            node = PlantNode(bus, params, args.clock, status_every=args.status_every,
                             cmd_timeout=args.cmd_timeout,
                             cmd_deadline=None if args.cmd_deadline_ms is None else args.cmd_deadline_ms * 1e-3,
                             autostart=args.autostart, max_cycles=args.cycles, runs=args.runs,
                             stop_event=stop, idle_timeout=args.idle_timeout,
                             rt_priority=args.rt_priority, secoc=secoc_of(args))
            print(f"plant: {args.clock} on {describe_bus(bus)}, Ts {params.controller.Ts * 1e3:g} ms; "
                  + ("autostart" if args.autostart else "waiting for the host (RUN)")
                  + ("; run control authenticated (SecOC)" if args.secoc_key else ""), flush=True)
            node.serve()
        finally:
            bus.shutdown()
    st = node.timing_stats()
    if args.stats:
        Path(args.stats).write_text(json.dumps(st, indent=2, default=lambda o: None) + "\n")
    c = st["counters"]
    print(f"plant: {node.runs_done} run(s); last: {c['cycles']} cycles, deadline misses {c['deadline_miss']}, "
          f"missing {c['missing_cmd']}, late {c['late_cmd']}, rx dropped {node.rx.stats.dropped()}", flush=True)
    if args.clock == "realtime" and st["turnaround_us"]["n"]:
        t, j = st["turnaround_us"], st["period_jitter_us"]
        print(f"plant: turnaround min/mean/p99/max {t['min']:.0f}/{t['mean']:.0f}/{t['p99']:.0f}/{t['max']:.0f} us; "
              f"period jitter {j['min']:.0f}/{j['mean']:.0f}/{j['p99']:.0f}/{j['max']:.0f} us", flush=True)
    return 0
