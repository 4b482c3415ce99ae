"""``backlash-hil equiv``: the integer board against the float reference (open + closed loop)."""
from __future__ import annotations

from firmware_model.design import COMPENSATORS

import json
from pathlib import Path

from hil.argtypes import out_file
from hil.params import Params

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("equiv", help="fixed-vs-float equivalence of the board (exit 1 on fail)",
                       description="Runs the integer board model and the float reference on the same inputs "
                                   "(open loop: harmonics, steps, ramps, chirps, random walks, range limits; "
                                   "closed loop: each board on its own copy of the float plant) and judges each "
                                   "output against tol = max(abs_tol, rel_tol*|ref|) from the error-bound analysis "
                                   "of docs/fixed-point.md. Prints max/RMS error per signal in LSB and physical "
                                   "units, the worst case, the saturation counters and PASS/FAIL; exits 1 on fail.")
    p.add_argument("--params", metavar="TOML", help="parameter file (default: built-in defaults)")
    p.add_argument("--compensator", choices=COMPENSATORS, help="override the BCD variant")
    lv = p.add_mutually_exclusive_group()
    lv.add_argument("--quick", dest="level", action="store_const", const="quick",
                    help="short stimuli and a 2 s closed loop (a few seconds)")
    lv.add_argument("--full", dest="level", action="store_const", const="full",
                    help="long stimuli (20000 steps each) and the whole guidance run")
    p.add_argument("--open-loop-only", action="store_true", help="skip the closed-loop part")
    p.add_argument("--json", metavar="FILE", type=out_file, help="also write the result as JSON (top-level boolean 'pass')")
    p.set_defaults(func=run, level="default")


def run(args) -> int:
    from hil.equiv.equivalence import format_report, run_equivalence
    params = Params.load(args.params) if args.params else Params()
    if args.compensator:
        params = params.replace(controller={"compensator": args.compensator})
    res = run_equivalence(params, args.level, closed=not args.open_loop_only)
    print(format_report(res))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2, default=_jsonable) + "\n")
        print(f"wrote {args.json}")
    return 0 if res["pass"] else 1


def _jsonable(o):
    if hasattr(o, "item"):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
