"""``backlash-hil vectors``: golden input/expected-output vectors of the integer board (for a C/MCU port)."""
from __future__ import annotations

import sys

from hil.argtypes import in_file, out_file
from hil.params import Params

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("vectors", help="write golden vectors of the integer board (CSV or JSON)",
                       description="Runs the integer board model (none, bias and cross, each from init) over the "
                                   "equivalence stimuli plus the half-turn tie and out-of-range encoder values, and "
                                   "writes inputs, expected speed words, internal signals and states per step. The "
                                   "format follows the file name (.csv or .json); see docs/fixed-point.md. "
                                   "With --check FILE it replays a vectors file against the model instead.")
    p.add_argument("--out", metavar="FILE", type=out_file, help="output file, .csv or .json")
    p.add_argument("--check", metavar="FILE", type=in_file, help="replay FILE against the integer model; exit 1 on a mismatch")
    p.add_argument("--params", metavar="TOML", help="parameter file (default: built-in defaults)")
    p.add_argument("--full", action="store_true", help="long stimuli (20000 steps each) instead of 1500")
    p.add_argument("--impl", choices=("python", "c"), default="python",
                   help="--check: replay on the Python integer model (default) or the native C board")
    p.add_argument("--serial", metavar="URL",
                   help="--check: replay on the target through the serial link (the PIL firmware's vector "
                        "service): /dev/ttyUSB0, socket://127.0.0.1:PORT, or 'qemu' to boot the PIL image here")
    p.set_defaults(func=run)


def run(args) -> int:
    from hil.equiv import vectors as vx
    if not args.out and not args.check:
        raise ValueError("give --out FILE (write) or --check FILE (replay)")
    if args.check:
        from firmware_model import impl
        try:
            data = vx.read(args.check)
        except (KeyError, IndexError, ValueError) as e:      # another model's file, a truncated or binary one
            raise ValueError(f"{args.check} is not a vectors file of this model "
                             f"({type(e).__name__}: {' '.join(str(e).split())[:200]})") from None
        if args.serial:
            from hil.serial.target_vectors import TargetError, replay_on_target
            try:
                bad, info = replay_on_target(data, args.serial)
            except (TargetError, OSError) as e:
                print(f"backlash-hil vectors: {e}", file=sys.stderr)
                return 2
            print(f"{args.check}: {info['steps']} steps on the target at {args.serial} in {info['seconds']:.1f} s")
        else:
            bad = vx.replay(data, None if args.impl == "python" else impl.get(args.impl).run_case)
        for line in bad:
            print(line)
        print(f"{args.check}: {'MISMATCH' if bad else 'all cases bit-exact'}")
        return 1 if bad else 0
    params = Params.load(args.params) if args.params else Params()
    vec = vx.golden_vectors(params, "full" if args.full else "quick")
    vx.write(vec, args.out)
    n = sum(len(c["columns"]["phi_c"]) for b in vec["boards"] for c in b["cases"])
    print(f"wrote {args.out}: {len(vec['boards'])} boards, "
          f"{sum(len(b['cases']) for b in vec['boards'])} cases, {n} steps")
    return 0
