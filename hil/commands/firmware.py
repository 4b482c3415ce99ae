"""``backlash-hil firmware``: artefacts for the C board (firmware_model/c, docs/porting.md)."""
from __future__ import annotations

from hil.params import Params

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("firmware", help="generate the C board's coefficient header (board_coeffs.h)",
                       description="firmware header: runs compile_board on the parameters and writes board_coeffs.h "
                                   "(a const board_coeffs_t with the version stamp board_init checks, and the compile "
                                   "report as comments) for firmware_model/c/board.c; see docs/porting.md.")
    fs = p.add_subparsers(dest="what", metavar="WHAT", required=True)
    h = fs.add_parser("header", help="write board_coeffs.h")
    h.add_argument("--params", metavar="TOML", help="parameter file (default: built-in defaults)")
    h.add_argument("--out", metavar="FILE", help="output file (default: standard output)")
    p.set_defaults(func=run)


def run(args) -> int:
    from firmware_model.c_header import coeffs_header
    from hil.equiv.equivalence import compile_params
    params = Params.load(args.params) if args.params else Params()
    coeffs, report = compile_params(params)
    src = f"--params {args.params}" if args.params else "built-in default parameters"
    text = coeffs_header(coeffs, report, source=f"{src}, compensator {params.controller.compensator}")
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
        print(f"wrote {args.out} (compensator {params.controller.compensator}, board_coeffs_t)")
    else:
        print(text, end="")
    return 0
