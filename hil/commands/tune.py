"""``backlash-hil tune``: Pareto fronts of the compensators' own parameters, over the robustness set."""
from __future__ import annotations


from hil.commands.run import progress_bar

from hil.argtypes import out_dir
from hil.params import Params

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    from hil.study.tune import GRIDS
    p = sub.add_parser("tune", help="Pareto fronts of each compensator's parameters (default + robustness set)",
                       description="Simulates every design of each scheme's parameter grid (float reference, "
                                   "compiled batches) on the default scenario and the robustness set (2x "
                                   "backlash, friction x0.5/x2, amplitude 0.2/5 deg, frequency x0.25/x4) with "
                                   "the ideal drive and the standstill test; writes DIR/tune.json (objectives "
                                   "per design and variant, fronts, recommendations), DIR/recommended.toml and "
                                   "DIR/fronts.png. Objectives: docs/metrics.md.")
    p.add_argument("--compensator", action="append", choices=tuple(GRIDS), metavar="NAME",
                   help=f"scheme to tune, repeatable (one of {', '.join(GRIDS)}; default: all)")
    p.add_argument("--params", metavar="TOML", help="base parameter file (default: built-in defaults)")
    p.add_argument("--out", default="tune-out", type=out_dir, metavar="DIR", help="output folder (default: tune-out)")
    p.add_argument("--quick", action="store_true", help="two designs per scheme (a smoke run)")
    p.add_argument("--no-figure", action="store_true", help="skip fronts.png")
    p.add_argument("--scheduler", metavar="ADDR",
                   help="run on Dask: 'local' (a LocalCluster on 127.0.0.1, one worker per core) or tcp://HOST:8786; "
                        "chunks are checkpointed under DIR/chunks and a rerun resumes (default: the batch path here)")
    p.set_defaults(func=run)


def run(args) -> int:
    from hil.study.tune import GRIDS, QUICK_GRIDS, tune
    base = Params.load(args.params) if args.params else Params()
    schemes = args.compensator or list(GRIDS)
    bar, progress = progress_bar("tune", unit="scenario")
    try:
        res = tune(base, schemes, args.out, grids=QUICK_GRIDS if args.quick else GRIDS, progress=progress,
                   figure=not args.no_figure, scheduler=args.scheduler)
    finally:
        bar.close()
    for s, v in res["schemes"].items():
        r = v["recommended"]
        d, w = r["default"], r["worst"]
        ctrl = ", ".join(f"{k}={x:g}" for k, x in r["controller"].items() if k != "compensator")
        print(f"{s:<8} recommended {ctrl}: {'meets' if r['meets_goal'] else 'misses'} the goal "
              f"(margin {r['goal_margin']:.3f}); default err max {d['err_max_ratio']:.3f}x, residual "
              f"{d['residual_ratio']:.2f}x, standstill {d['standstill_ratio']:.2f}x, eta_el {d['eta_el']:.1%}, "
              f"thrust {d['opp_fraction']:.1%}; worst err max {w['err_max_ratio']:.2f}x, eta_el {w['eta_el']:.1%}, "
              f"thrust {w['opp_fraction']:.1%}")
    print(f"wrote {args.out}/tune.json, recommended.toml{'' if args.no_figure else ', fronts.png'} "
          f"({res['wall_time_s']:.0f} s)")
    return 0
