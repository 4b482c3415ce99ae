"""``backlash-hil demo``: plant, board and harness in one process on python-can's virtual bus."""
from __future__ import annotations

import sys
import time

from hil.argtypes import out_dir
from hil.wire import protocol as P
from hil.wire.recorder import graceful_signals
from hil.commands.run import add_scenario_arguments, log_files, progress_bar, report_and_exit, scenario_params

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="the whole bench in one process on the virtual CAN bus (no root, no kernel CAN)",
                       description="Runs the plant, the board and the harness as threads of one process on "
                                   "python-can's 'virtual' interface: no root, no kernel CAN. Writes the report "
                                   "(report.json, summary.txt, plots.png) and the frame logs (bus.blf, bus.log) "
                                   "to ./hil-demo (--out DIR to change); exit 0 on pass, 1 on fail.")
    add_scenario_arguments(p)
    p.add_argument("--out", default="hil-demo", type=out_dir, metavar="DIR", help="output folder (default: ./hil-demo)")
    from hil.wire.secoc import add_secoc_argument
    add_secoc_argument(p)
    p.add_argument("--impl", choices=("python", "c"), default="python",
                   help="board implementation: the Python integer model (default) or the native C port")
    p.set_defaults(func=run)


def _board_factory(impl: str):
    from hil.bench.board_node import BoardNode
    return lambda bus, params, **kw: BoardNode(bus, params, impl=impl, **kw)


def run(args) -> int:
    from hil.bench import harness
    from hil.sim.loop import n_steps_for
    params = scenario_params(args)
    n = args.cycles if args.cycles is not None else n_steps_for(params)
    print(P.bus_load(Ts=params.controller.Ts, secured=args.secoc_key is not None).format())
    print(f"demo: {n} cycles ({n * params.controller.Ts:.1f} s simulated), {args.clock}, compensator "
          f"{params.controller.compensator}, virtual bus in one process ...", flush=True)
    t0 = time.perf_counter()
    logs = log_files(args)                 # a bad --log is refused before anything starts
    bar, progress = progress_bar("demo")
    with graceful_signals() as stop:
        try:
            res = harness.run_in_process(params, args.out, clock=args.clock, n_cycles=n, lead=args.lead,
                                         record=not args.no_record, stop_event=stop,
                                         max_miss_rate=args.max_miss_rate, rt_priority=args.rt_priority,
                                         progress=progress, board_factory=_board_factory(args.impl),
                                         log_files=logs, secoc_key=args.secoc_key)
        except harness.BenchError as e:
            print(f"backlash-hil demo: {e}", file=sys.stderr)
            return 2
        finally:
            bar.close()
    print(f"demo: done in {time.perf_counter() - t0:.1f} s wall")
    return report_and_exit(res, args.out)
