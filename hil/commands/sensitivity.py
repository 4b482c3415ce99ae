"""``backlash-hil sensitivity``: which unknown sets which result (SALib Morris or Sobol, on Dask)."""
from __future__ import annotations

from hil.argtypes import int_range, out_dir
from hil.params import Params

__all__ = ["add_dask_options", "add_parser", "run"]


def add_dask_options(p) -> None:
    """--scheduler, --workers, --chunk, --no-progress (sensitivity, calibrate, paper)."""
    p.add_argument("--scheduler", metavar="ADDR",
                   help="Dask scheduler tcp://HOST:8786 (start `dask scheduler` there and `dask worker "
                        "tcp://HOST:8786 --nthreads 1` per core); default: an embedded LocalCluster, one worker "
                        "process per core on 127.0.0.1; 'inprocess' runs without Dask")
    p.add_argument("--workers", type=int_range(1, 1024), metavar="N",
                   help="workers of the embedded cluster (default: one per core)")
    p.add_argument("--chunk", type=int_range(1, 100000), default=4, metavar="N",
                   help="samples per unit of work (default 4); results do not depend on it")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_parser(sub) -> None:
    p = sub.add_parser("sensitivity", help="global sensitivity of the paper's results to its unknowns (Morris/Sobol)",
                       description="Morris screening (default) or Sobol indices of T*, eta_el at T = 0.2 and 1 s, "
                                   "delta* and the bias eta_el, the cross accuracy and the thrust at T = 1 s over "
                                   "the parameters the paper does not give (bounds: docs/parameters.md). Writes "
                                   "DIR/sensitivity.json, DIR/sensitivity.png, DIR/samples.npz and one checkpoint "
                                   "per chunk in DIR/chunks/ (a rerun resumes).")
    p.add_argument("--out", default="sensitivity-out", type=out_dir, metavar="DIR",
                   help="output folder (default: sensitivity-out)")
    p.add_argument("--params", metavar="TOML", help="parameter file (default: built-in defaults)")
    p.add_argument("--method", choices=("morris", "sobol"), default="morris")
    p.add_argument("-n", type=int_range(1, 100000), metavar="N",
                   help="Morris trajectories (default 10) or Sobol base samples (default 64)")
    p.add_argument("--levels", type=int_range(2, 100), default=4, help="Morris grid levels (default 4)")
    p.add_argument("--seed", type=int_range(0, 2 ** 31 - 1), default=1)
    p.add_argument("--bounds", nargs="+", metavar="NAME=LO:HI",
                   help="narrower bounds, e.g. plant.coulomb_Nm=0:5000 (inside the justified range)")
    add_dask_options(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from hil.study import sensitivity as sens
    params = Params.load(args.params) if args.params else Params()
    bounds = sens.check_bounds(sens.parse_bounds(args.bounds))
    res = sens.run(params, args.out, method=args.method, n=args.n, levels=args.levels, seed=args.seed,
                   bounds=bounds, chunk_size=args.chunk, scheduler=args.scheduler, n_workers=args.workers,
                   progress=not args.no_progress)
    key = "mu_star" if args.method == "morris" else "ST"
    print(f"wrote {args.out}/sensitivity.json and sensitivity.png ({res['samples']} samples, "
          f"{res['wall_time_s']:.0f} s); strongest unknown per output ({key}):")
    for o, ix in res["indices"].items():
        v = ix[key]
        top = max(v, key=lambda k: abs(v[k]))
        print(f"  {o:30s} {top:28s} {v[top]:.3g}")
    return 0
