"""``backlash-hil``: the command line.

Each subcommand lives in its own module under :mod:`hil.commands` and exposes
``add_parser(subparsers)`` (which must set ``func=run`` on its parser) and
``run(args) -> int`` (the exit code).  Register a new one in ``COMMANDS``.
"""
from __future__ import annotations

import argparse
import importlib
import sys

#: subcommand modules, in the order ``--help`` lists them
COMMANDS = [
    "hil.commands.simulate",
    "hil.commands.paper", "hil.commands.tune",
    "hil.commands.equiv",
    "hil.commands.vectors", "hil.commands.firmware",
    "hil.commands.plant", "hil.commands.board", "hil.commands.run", "hil.commands.demo",
    "hil.commands.bridge", "hil.commands.pil",
    "hil.commands.faults",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="backlash-hil",
        description="Backlash compensation in two-motor drives: simulation, fixed-point "
                    "firmware model and CAN/serial HIL bench.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for modname in COMMANDS:
        importlib.import_module(modname).add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as e:
        print(f"backlash-hil {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"backlash-hil {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
