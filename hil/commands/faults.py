"""``backlash-hil faults``: the fault-injection campaign (every fault kind, one lockstep run each).

Prints the table fault / rate / detected / reaction time in periods / watchdog / safe /
recovered / worst tracking error, writes ``faults.json`` (every run's assessment, injection
counts, watchdog logs and the harness checks) and exits 0 if every fault was detected,
reported, safe and recovered, 1 otherwise.  Criteria: docs/faults.md.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from hil.argtypes import can_interface, nonneg_int, out_dir, positive_int
from hil.params import Params

__all__ = ["add_parser", "parse_fault", "run"]


def add_parser(sub) -> None:
    from hil.faults.campaign import KINDS
    p = sub.add_parser("faults", help="fault-injection campaign: detected, reaction, safe, recovered (table)",
                       description="Runs the fault-free baseline and then one lockstep bench run per fault "
                                   "(drop, delay, duplicate, reorder, corrupt CRC, frozen/jumping counter, wrong "
                                   "DLC, babbling node, bus-off) with the plant, board and harness as threads, and "
                                   "judges each against the baseline. Exit 0 if every fault was handled.")
    p.add_argument("--params", metavar="TOML", help="parameter file (default: built-in defaults)")
    p.add_argument("--cycles", type=positive_int, default=3000, metavar="N", help="cycles per run (default 3000)")
    p.add_argument("--start", type=nonneg_int, default=600, metavar="K", help="first faulty cycle (default 600)")
    p.add_argument("--length", type=positive_int, default=400, metavar="N",
                   help="length of the rate-based fault windows in cycles (default 400)")
    p.add_argument("--only", action="append", choices=KINDS, metavar="KIND",
                   help=f"run only these kinds (repeatable; {', '.join(KINDS)})")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="a custom fault instead of the default set: KIND:TARGET[:key=value,...], e.g. "
                        "corrupt_crc:PLANT_FEEDBACK:rate=0.1,start=500,stop=900 or bus_off:board:start=500,stop=600")
    p.add_argument("--seed", type=int, default=1, help="random seed of the fault draws (default 1)")
    p.add_argument("--board-watchdog", type=nonneg_int, metavar="N", help="board watchdog periods (default 5; 0 off)")
    p.add_argument("--plant-watchdog", type=nonneg_int, metavar="N", help="plant watchdog periods (default 10; 0 off)")
    p.add_argument("--interface", default="virtual", type=can_interface, help="python-can interface (default virtual)")
    p.add_argument("--channel", help="python-can channel (default: a private virtual channel)")
    p.add_argument("--out", default="faults-out", type=out_dir, metavar="DIR", help="output folder (default ./faults-out)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--board", choices=("model", "qemu-m4"), default="model",
                   help="model: the integer board node; qemu-m4: the C board as firmware on QEMU's Cortex-M4 "
                        "behind the serial bridge (the per-message kinds only: the faults act on the board's "
                        "frames where they enter and leave the link; docs/pil.md)")
    p.set_defaults(func=run)


def parse_fault(spec: str):
    """``KIND:TARGET[:k=v,...]`` -> :class:`hil.faults.campaign.Fault` (clear errors for bad specs)."""
    from hil.faults.campaign import Fault
    parts = spec.split(":")
    if len(parts) not in (2, 3):
        raise ValueError(f"--fault {spec!r}: expected KIND:TARGET[:key=value,...]")
    kw: dict = {}
    if len(parts) == 3 and parts[2]:
        for item in parts[2].split(","):
            k, sep, v = item.partition("=")
            if not sep:
                raise ValueError(f"--fault {spec!r}: {item!r} is not key=value")
            if k == "rate":
                kw[k] = float(v)
            elif k in ("start", "stop", "delay", "jump", "dlc", "per_period"):
                kw[k] = int(v)
            elif k == "babble_id":
                kw[k] = int(v, 0)
            else:
                raise ValueError(f"--fault {spec!r}: unknown key {k!r} (rate, start, stop, delay, jump, dlc, "
                                 f"per_period, babble_id)")
    return Fault(parts[0], parts[1], **kw)


def run(args) -> int:
    from hil.faults.campaign import campaign, default_campaign, format_table, row_passed
    params = Params.load(args.params) if args.params else Params()
    if args.cycles < 100:
        raise ValueError(f"--cycles must be >= 100, got {args.cycles}")
    faults = [parse_fault(s) for s in args.fault] if args.fault else default_campaign(args.start, args.length)
    if args.only:
        faults = [f for f in faults if f.kind in args.only]
    board_kw = {}
    if args.board == "qemu-m4":
        from hil.faults.injection import MESSAGE_KINDS
        from hil.serial.pil import QemuBoardNode
        faults = [f for f in faults if f.kind in MESSAGE_KINDS]
        board_kw["board_factory"] = QemuBoardNode
    if not faults:
        raise ValueError("no fault selected")
    t0 = time.monotonic()

    def progress(i, n, f):
        if not args.quiet:
            print(f"[{i + 1}/{n}] {f.describe()} ({f.rate_text()})", file=sys.stderr, flush=True)
    kw = dict(interface=args.interface, channel=args.channel,
              board_watchdog=args.board_watchdog, plant_watchdog=args.plant_watchdog, **board_kw)
    base, rows = campaign(params, faults, n_cycles=args.cycles, seed=args.seed, progress=progress, **kw)
    print(format_table(rows))
    print(f"({len(rows) + 1} runs of {args.cycles} cycles in {time.monotonic() - t0:.1f} s; "
          f"criteria: docs/faults.md)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"cycles": args.cycles, "seed": args.seed, "params": params.to_dict(),
           "baseline_checks": base.results["checks"], "runs": [r.as_dict() for r in rows]}
    (out / "faults.json").write_text(json.dumps(doc, indent=1, default=str))
    print(f"report: {out / 'faults.json'}")
    return 0 if all(row_passed(r.assessment) for r in rows) else 1
