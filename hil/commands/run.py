"""``backlash-hil run``: the harness (stream guidance, record, shadow, metrics, report; exit 0 pass / 1 fail)."""
from __future__ import annotations

from firmware_model.design import COMPENSATORS

import sys

from hil.argtypes import finite_float, fraction, int_range, out_dir, positive_float, positive_int, priority, seconds
from hil.params import Params
from hil.wire.recorder import graceful_signals
from hil.wire.secoc import add_secoc_argument
from hil.wire.transport import add_bus_arguments, bus_from_args

__all__ = ["add_scenario_arguments", "scenario_params", "add_parser", "progress_bar", "report_and_exit", "log_files",
           "run"]


def add_scenario_arguments(p) -> None:
    g = p.add_argument_group("scenario")
    g.add_argument("--params", metavar="TOML", help="parameter file (default: built-in defaults)")
    g.add_argument("--compensator", choices=COMPENSATORS, help="BCD variant")
    g.add_argument("--T", type=finite_float, help="cross scheme: T1 = T2 [s]")
    g.add_argument("--delta-deg", type=finite_float, help="bias displacement [deg]")
    g.add_argument("--backlash-deg", type=finite_float, help="total backlash [deg]")
    g.add_argument("--periods", type=positive_float, help="run length in guidance periods")
    g.add_argument("--cycles", type=positive_int, metavar="N", help="run exactly N control cycles (overrides --periods)")
    g.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep",
                   help="plant clock (default: lockstep)")
    g.add_argument("--lead", type=int_range(1, 7), default=4, metavar="K", help="stream setpoints K cycles ahead (1..7, default 4)")
    g.add_argument("--max-miss-rate", type=fraction, default=1e-3, metavar="R",
                   help="realtime: largest deadline-miss rate that passes (default 0.001)")
    g.add_argument("--no-record", action="store_true", help="do not write the BLF/candump logs")
    g.add_argument("--log", nargs="+", metavar="FILE", default=None,
                   help="record every frame into these files instead of OUT/bus.blf and OUT/bus.log; the suffix "
                        "picks the format as python-can's can.Logger does: .blf .log (candump -L) .asc .trc .csv "
                        "(.mf4 with asammdf)")
    g.add_argument("--rt-priority", type=priority, metavar="P",
                   help="run the plant and board SCHED_FIFO at priority P (1..99; needs CAP_SYS_NICE)")


def scenario_params(args) -> Params:
    p = Params.load(args.params) if args.params else Params()
    ctrl = {k: v for k, v in (("compensator", args.compensator), ("delta_deg", args.delta_deg),
                              ("T1", args.T), ("T2", args.T)) if v is not None}
    plant = {"backlash_deg": args.backlash_deg} if args.backlash_deg is not None else {}
    guid = {}
    if args.periods is not None:
        guid["periods"] = args.periods
        if args.periods < p.guidance.steady_periods:
            guid["steady_periods"] = args.periods / 2
    return p.replace(controller=ctrl, plant=plant, guidance=guid)


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="the harness: run the bench and judge the board (exit 0 pass, 1 fail)",
                       description="Streams the guidance scenario, records every frame (BLF and candump .log), "
                                   "shadows the integer model and the float reference on the board's inputs, "
                                   "checks every command, computes the drive metrics from the plant status "
                                   "frames and writes report.json, summary.txt and plots.png. By default it "
                                   "starts the plant and board as subprocesses on a loopback transport "
                                   "(127.0.0.1 only: the udp_loopback bus, or --transport hub); with --attach it "
                                   "drives nodes (or a real board) already on the bus given by the python-can "
                                   "options.")
    add_scenario_arguments(p)
    p.add_argument("--transport", choices=("udp", "hub"), default="udp",
                   help="without --attach: how the processes meet on 127.0.0.1: udp = hub-less udp_loopback "
                        "bus on a free block of UDP ports in 40000..60000 picked for each run (default, fastest), "
                        "hub = python-can-remote websocket hub on a free TCP port; the first output line names "
                        "the channel")
    p.add_argument("--attach", action="store_true",
                   help="do not start nodes: use the bus from -i/-c/-b, CAN_* environment or config file")
    p.add_argument("--out", default="hil-run", type=out_dir, metavar="DIR", help="output folder (default: ./hil-run)")
    p.add_argument("--start-timeout", type=seconds, default=20.0, metavar="S",
                   help="--attach: wait S seconds for the plant and board heartbeats (default 20)")
    add_secoc_argument(p)
    add_bus_arguments(p)
    p.set_defaults(func=run)


def progress_bar(desc: str, unit: str = "cycle"):
    """A tqdm bar on stderr and the ``progress(done, total)`` callback that drives it (every long command's)."""
    from tqdm import tqdm
    bar = tqdm(total=1, unit=unit, unit_scale=True, file=sys.stderr, desc=desc, mininterval=1.0)

    started: list[bool] = []

    def progress(done: int, total: int) -> None:
        if not started:                      # the clock starts at the first update, not while the nodes boot
            started.append(True)             # (1 cycle after 1 s of start-up showed an ETA of 52 h)
            bar.reset(total=total)
            bar.initial = max(0, done)
        bar.total = total
        bar.n = max(0, done)
        bar.refresh()
    return bar, progress


def report_and_exit(res, out) -> int:
    sys.stdout.write(open(res.files["summary"]).read() if "summary" in res.files else "")
    print(f"report: {out}/report.json, {out}/summary.txt" + (f", {res.files['png']}" if "png" in res.files else ""))
    frames = [v for k, v in res.files.items() if k not in ("json", "summary", "png")]
    if frames:
        print(f"frames: {', '.join(frames)}")
    return 0 if res.passed else 1


def log_files(args):
    """``--log FILE ...``: the recording files, checked before the run (one-line error for a bad suffix)."""
    if not getattr(args, "log", None):
        return None
    from hil.wire.recorder import FORMATS
    for f in args.log:
        if not any(f.lower().endswith(s) for s in FORMATS):
            raise ValueError(f"--log {f}: unknown recording format (known: {', '.join(FORMATS)})")
    return args.log


def run(args) -> int:
    from hil.bench import harness
    params = scenario_params(args)
    logs = log_files(args)                 # a bad --log is refused before anything starts
    bar, progress = progress_bar("run")
    with graceful_signals() as stop:
        try:
            if args.attach:
                bus = bus_from_args(args)
                try:
                    res = harness.run_attached(bus, params, args.out, clock=args.clock, n_cycles=args.cycles,
                                               lead=args.lead, record=not args.no_record, stop_event=stop,
                                               max_miss_rate=args.max_miss_rate, log_files=logs,
                                               start_timeout=args.start_timeout, progress=progress,
                                               secoc_key=args.secoc_key)
                finally:
                    bus.shutdown()
            else:
                res = harness.run_subprocesses(params, args.out, clock=args.clock, n_cycles=args.cycles,
                                               lead=args.lead, record=not args.no_record, stop_event=stop,
                                               max_miss_rate=args.max_miss_rate, rt_priority=args.rt_priority,
                                               transport=args.transport, progress=progress,
                                               log_files=logs, secoc_key=args.secoc_key)
        except harness.BenchError as e:
            print(f"backlash-hil run: {e}", file=sys.stderr)
            return 2
        finally:
            bar.close()
    return report_and_exit(res, args.out)
