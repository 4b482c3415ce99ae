"""``backlash-hil calibrate``: one parameter set for the paper's numbers at once (on Dask)."""
from __future__ import annotations

from hil.argtypes import int_range, out_dir
from hil.commands.sensitivity import add_dask_options
from hil.params import Params

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("calibrate", help="search the unknowns for a set reproducing the paper's numbers together",
                       description="Searches the bounds of the paper's unknowns (docs/parameters.md) for one set "
                                   "meeting T* near 0.65 s, eta_el 30-40 %% at T = 1 s and 80-85 %% at T = 0.2 s, "
                                   "bias eta_el <= 40 %% and the cross accuracy near ideal. Writes "
                                   "DIR/calibration.json (residual per claim, conflicting claims), DIR/best.toml "
                                   "and, when every claim is met, params/paper-fit.toml.")
    p.add_argument("--out", default="calibrate-out", type=out_dir, metavar="DIR",
                   help="output folder (default: calibrate-out)")
    p.add_argument("--params", metavar="TOML", help="parameter file (default: built-in defaults)")
    p.add_argument("--method", choices=("surrogate", "de"), default="surrogate",
                   help="surrogate (RBF + differential_evolution, checked on the model; default) or de "
                        "(differential_evolution on the model itself)")
    p.add_argument("--samples", metavar="NPZ", help="reuse a sensitivity run's samples.npz in the design")
    p.add_argument("--design", type=int_range(0, 100000), default=40, help="Latin-hypercube design size (default 40)")
    p.add_argument("--rounds", type=int_range(0, 1000), default=6, help="surrogate rounds (default 6)")
    p.add_argument("--popsize", type=int_range(1, 100), default=5, help="de: population per unknown (default 5)")
    p.add_argument("--maxiter", type=int_range(0, 1000), default=4, help="de: generations (default 4)")
    p.add_argument("--seed", type=int_range(0, 2 ** 31 - 1), default=1)
    p.add_argument("--bounds", nargs="+", metavar="NAME=LO:HI", help="narrower bounds (see sensitivity)")
    p.add_argument("--fit", default="params/paper-fit.toml", metavar="TOML",
                   help="where a set meeting every claim is saved (default params/paper-fit.toml)")
    add_dask_options(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from hil.study import calibrate as cal
    from hil.study import sensitivity as sens
    params = Params.load(args.params) if args.params else Params()
    bounds = sens.check_bounds(sens.parse_bounds(args.bounds))
    res = cal.run(params, args.out, method=args.method, bounds=bounds, design=args.design, rounds=args.rounds,
                  samples_npz=args.samples, popsize=args.popsize, maxiter=args.maxiter, seed=args.seed,
                  chunk_size=args.chunk, scheduler=args.scheduler, n_workers=args.workers,
                  progress=not args.no_progress, fit_path=args.fit)
    print(cal.fmt_table(res))
    if res["conflicts"]:
        print("conflicting claims (each met by some set, never together): " +
              "; ".join(" vs ".join(c["claims"]) for c in res["conflicts"]))
    print(f"{'found' if res['found'] else 'no set meets every claim'} after {res['evaluated']} evaluations; "
          f"wrote {args.out}/calibration.json" + (f" and {res['fit_path']}" if res.get("fit_path") else ""))
    return 0
