"""``backlash-hil simulate``: one scenario from flags or a TOML file; traces and metrics."""
from __future__ import annotations

from firmware_model.design import COMPENSATORS

import json
from pathlib import Path

import numpy as np

from hil.argtypes import finite_float, out_dir, positive_int
from hil.sim import metrics as mx
from hil.params import Params
from hil.sim.loop import simulate

__all__ = ["add_parser", "params_from_args", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("simulate", help="run one scenario with the float reference board; write traces + metrics",
                       description="Simulates one closed-loop scenario (float reference board + plant) and writes "
                                   "the traces (CSV or NPZ, SI units; columns t, phi_c, phi_load, theta, ...) and "
                                   "the metrics (JSON). Flags override the parameter file, which overrides the "
                                   "defaults (see `backlash-hil simulate --dump-params`).")
    p.add_argument("--params", metavar="TOML", help="parameter file (sections plant, controller, interface, guidance, sim)")
    p.add_argument("--compensator", choices=COMPENSATORS, help="BCD variant")
    p.add_argument("--delta-deg", type=finite_float, help="bias displacement [deg]")
    p.add_argument("--T", type=finite_float, help="cross scheme: T1 = T2 [s]")
    p.add_argument("--T1", type=finite_float, help="cross scheme: T1 [s]")
    p.add_argument("--T2", type=finite_float, help="cross scheme: T2 [s]")
    p.add_argument("--v-f-deg", type=finite_float, help="fade, envfade: fade width v_f [deg]")
    p.add_argument("--T-f", type=finite_float, help="envfade: envelope lag time constant T_f [s]")
    p.add_argument("--r-f", type=finite_float, help="crossfade: fade width share of the peak envelope r_f [0, 1]")
    p.add_argument("--T-E", type=finite_float, help="crossfade: decay time constant of the peak envelope T_E [s]")
    p.add_argument("--backlash-deg", type=finite_float, help="total backlash [deg]")
    p.add_argument("--amplitude-deg", type=finite_float, help="guidance amplitude A [deg]")
    p.add_argument("--omega", type=finite_float, help="guidance frequency w [rad/s]")
    p.add_argument("--periods", type=finite_float, help="run length in guidance periods")
    p.add_argument("--out", default="sim-out", type=out_dir, metavar="DIR", help="output folder (default: sim-out)")
    p.add_argument("--format", choices=("csv", "npz"), default="npz", help="trace file format (default: npz)")
    p.add_argument("--decimate", type=positive_int, default=1, metavar="K", help="write every K-th sample (default: 1)")
    p.add_argument("--dump-params", action="store_true", help="print the effective parameters as TOML and exit")
    p.add_argument("--impl", choices=("python", "c"), help="run the integer board (Python model or native C port) "
                   "in the closed loop (Python loop) instead of the compiled float reference")
    p.set_defaults(func=run)


def params_from_args(args) -> Params:
    p = Params.load(args.params) if args.params else Params()
    ctrl = {k: v for k, v in (("compensator", args.compensator), ("delta_deg", args.delta_deg),
                              ("T1", args.T if args.T is not None else args.T1),
                              ("T2", args.T if args.T is not None else args.T2),
                              ("v_f_deg", args.v_f_deg), ("T_f", args.T_f), ("r_f", args.r_f),
                              ("T_E", args.T_E)) if v is not None}
    plant = {"backlash_deg": args.backlash_deg} if args.backlash_deg is not None else {}
    guid = {k: v for k, v in (("amplitude_deg", args.amplitude_deg), ("omega_rad_s", args.omega),
                              ("periods", args.periods)) if v is not None}
    if guid.get("periods") is not None and guid["periods"] < p.guidance.steady_periods:
        guid["steady_periods"] = guid["periods"] / 2
    return p.replace(controller=ctrl, plant=plant, guidance=guid)


def _integer_loop(params: Params, impl: str):
    from firmware_model.impl import loop_board
    from hil.equiv.equivalence import compile_params
    from hil.sim.loop import run_loop
    return run_loop(params, loop_board(impl, compile_params(params)[0], params.speed_word_lsb))


def run(args) -> int:
    params = params_from_args(args)
    if args.dump_params:
        print(params.dumps(), end="")
        return 0
    tr = simulate(params) if args.impl is None else _integer_loop(params, args.impl)
    met = mx.drive_metrics(tr)
    bad = [k for k, v in met.items() if isinstance(v, float) and not np.isfinite(v)]
    if bad:          # the bounds should make this impossible: never write a NaN result as if it were one
        raise ValueError(f"the simulation diverged (non-finite {', '.join(bad)}); nothing written: the "
                         f"parameters are outside what the model's RK4 step carries (docs/parameters.md, Bounds)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cols = {k: v[::args.decimate] for k, v in tr.as_columns().items()}
    if args.format == "npz":
        np.savez_compressed(out / "trace.npz", **cols)
        tfile = out / "trace.npz"
    else:
        tfile = out / "trace.csv"
        names = list(cols)
        np.savetxt(tfile, np.column_stack([cols[n] for n in names]), delimiter=",",
                   header=",".join(names), comments="", fmt="%.10g")
    (out / "metrics.json").write_text(json.dumps({"metrics": met, "params": params.to_dict(),
                                                  "energy_in_J": tr.energy_in}, indent=2))
    (out / "params.toml").write_text(params.dumps())
    print(f"wrote {tfile}, {out / 'metrics.json'}")
    for k, v in met.items():
        print(f"  {k:20s} {v:.4g}" if isinstance(v, float) else f"  {k:20s} {v}")
    return 0
