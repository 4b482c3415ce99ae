"""``backlash-hil pil``: the C board as firmware on an emulated Cortex-M4 (QEMU mps2-an386) in the loop."""
from __future__ import annotations

import sys
import time

from hil.argtypes import out_dir
from hil.commands.run import add_scenario_arguments, log_files, progress_bar, report_and_exit, scenario_params
from hil.wire.recorder import graceful_signals

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("pil", help="processor in the loop: the C board as firmware on QEMU's Cortex-M4 "
                                   "(exit 0 pass, 1 fail)",
                       description="Builds the firmware image (the C board, the C serial link, the board node) "
                                   "for QEMU's mps2-an386 if it is stale, boots qemu-system-arm with UART0 on a "
                                   "TCP socket on 127.0.0.1, starts the serial bridge, the plant and the harness "
                                   "and runs the scenario. Writes the report of `demo` (report.json, summary.txt, "
                                   "plots.png, bus.blf, bus.log) plus the firmware's instructions per step and "
                                   "link counters (report.json 'pil'); exit 0 only if the firmware's commands "
                                   "equal the integer model bit for bit and stay within the float tolerance. "
                                   "docs/pil.md.")
    add_scenario_arguments(p)
    p.add_argument("--out", default="hil-pil", type=out_dir, metavar="DIR", help="output folder (default: ./hil-pil)")
    p.add_argument("--icount", choices=("auto", "on", "off"), default="auto",
                   help="QEMU -icount shift=10 for exact instruction counts (auto: on in lockstep, off in "
                        "realtime, where the firmware's clock must follow host time)")
    p.add_argument("--full-link", action="store_true",
                   help="send the firmware the bytes `backlash-hil bridge` sends a real board (every frame the "
                        "DBC sends the board, both delimiters); default: the PIL link, only the frames the "
                        "firmware consumes (docs/serial-link.md 6a)")
    from hil.wire.secoc import add_secoc_argument
    add_secoc_argument(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from hil import sysdeps
    from hil.bench.harness import BenchError
    from hil.sim.loop import n_steps_for
    from hil.serial.pil import format_target, run_pil
    for req in ("arm-gcc", "qemu-arm"):
        if sysdeps.missing(req):
            print(f"backlash-hil pil: {sysdeps.install_hint(req)}", file=sys.stderr)
            return 2
    if args.rt_priority is not None:
        print("backlash-hil pil: --rt-priority is not supported here (the board is QEMU)", file=sys.stderr)
        return 2
    params = scenario_params(args)
    n = args.cycles if args.cycles is not None else n_steps_for(params)
    icount = None if args.icount == "auto" else args.icount == "on"
    print(f"pil: {n} cycles ({n * params.controller.Ts:.1f} s simulated), {args.clock}, compensator "
          f"{params.controller.compensator}, firmware on qemu-system-arm mps2-an386 ...", flush=True)
    t0 = time.perf_counter()
    bar, progress = progress_bar("pil")
    with graceful_signals() as stop:
        try:
            r = run_pil(params, args.out, clock=args.clock, n_cycles=n, lead=args.lead,
                        record=not args.no_record, stop_event=stop, max_miss_rate=args.max_miss_rate,
                        icount=icount, progress=progress, log_files=log_files(args), lean=not args.full_link,
                        secoc_key=args.secoc_key.key if args.secoc_key is not None else None)
        except (BenchError, RuntimeError) as e:
            print(f"backlash-hil pil: {e}", file=sys.stderr)
            return 2
        finally:
            bar.close()
    print(format_target(r.target))
    print(f"pil: done in {time.perf_counter() - t0:.1f} s wall (build {r.target['build_s']:.1f} s)")
    if stop.is_set():
        print("backlash-hil pil: interrupted (QEMU stopped, report written)", file=sys.stderr)
    rc = report_and_exit(r.bench, args.out)
    if r.target.get("board_lost"):
        print(f"backlash-hil pil: board lost: {r.target['board_lost']}", file=sys.stderr)
        return 1
    return rc
