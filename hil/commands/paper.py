"""``backlash-hil paper``: the paper's study in one command."""
from __future__ import annotations


from hil.commands.run import progress_bar

from hil.study.paper import run_study
from hil.study.summary import fmt_number
from hil.argtypes import int_range, out_dir
from hil.params import Params

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("paper", help="reproduce the paper's study (scenarios, T sweeps, figures, summary)",
                       description="Runs the paper's scenarios (ideal, none, bias, cross), the T sweeps at 1x "
                                   "and 2x backlash and the bias search in compiled batches; writes "
                                   "DIR/results.json, DIR/summary.md and PNG figures like Figs. 6-10.")
    p.add_argument("--out", default="paper-out", type=out_dir, metavar="DIR", help="output folder (default: paper-out)")
    p.add_argument("--params", metavar="TOML", help="parameter file (default: built-in defaults)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--reading", metavar="NAME",
                   help="run the study with another reading of Fig. 5 (hil.study.readings: gated-lag (default), "
                        "gate-lag, gate-lag-abs, one-channel-lag; docs/fig5-readings.md)")
    p.add_argument("--scheduler", metavar="ADDR",
                   help="run the batches on Dask: tcp://HOST:8786 (a running `dask scheduler`), or 'local' for "
                        "an embedded LocalCluster (one worker process per core on 127.0.0.1); default: in this "
                        "process")
    p.add_argument("--workers", type=int_range(1, 1024), metavar="N", help="workers of the local cluster")
    p.set_defaults(func=run)


def run(args) -> int:
    params = Params.load(args.params) if args.params else Params()
    kernel = "vec"
    if args.reading:
        from hil.study import readings
        kernel = readings.kernel(args.reading)
    if args.scheduler and args.scheduler != "local" and not args.scheduler.startswith(("tcp://", "tls://")):
        raise ValueError(f"--scheduler must be local or look like tcp://HOST:8786, got {args.scheduler!r}")
    bar, progress = progress_bar("paper study", unit="scenario")
    try:
        if args.scheduler:
            from hil.study.dask_runner import Cluster
            with Cluster(args.scheduler, args.workers) as client:
                res = run_study(params, args.out, progress=progress, figures=not args.no_figures,
                                kernel=kernel, client=client)
        else:
            res = run_study(params, args.out, progress=progress, figures=not args.no_figures, kernel=kernel)
    finally:
        bar.close()
    s = res["sweep"]
    print(f"wrote {args.out}/results.json, {args.out}/summary.md and figures "
          f"({res['wall_time_s']:.1f} s); transition T* = {fmt_number(s['transition_T'])} s "
          f"(2x backlash: {fmt_number(res['sweep_2x_backlash']['transition_T'])} s)")
    return 0
