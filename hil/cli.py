"""``backlash-hil``: the command line.

Each subcommand lives in its own module under :mod:`hil.commands` and exposes
``add_parser(subparsers)`` (which must set ``func=run`` on its parser) and
``run(args) -> int`` (the exit code).  Register a new one in ``COMMANDS``.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from importlib.metadata import PackageNotFoundError, version

from hil.argtypes import REFUSED_INTERFACES

__all__ = ["COMMANDS", "Parser", "build_parser", "main"]

#: subcommand modules, in the order ``--help`` lists them
COMMANDS = [
    "hil.commands.simulate",
    "hil.commands.paper", "hil.commands.sensitivity", "hil.commands.calibrate", "hil.commands.tune",
    "hil.commands.equiv",
    "hil.commands.vectors", "hil.commands.firmware",
    "hil.commands.plant", "hil.commands.board", "hil.commands.run", "hil.commands.demo",
    "hil.commands.bridge", "hil.commands.pil",
    "hil.commands.faults",
]


class Parser(argparse.ArgumentParser):
    """argparse with a one-line error: ``backlash-hil run: error: argument --x: ... (see --help)``."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def package_version() -> str:
    try:
        return version("backlash-hil")
    except PackageNotFoundError:           # a source tree without an install
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="backlash-hil",
        description="Backlash compensation in two-motor drives: simulation, fixed-point "
                    "firmware model and CAN/serial HIL bench.")
    parser.add_argument("--version", action="version", version=f"backlash-hil {package_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True, parser_class=Parser)
    for modname in COMMANDS:
        importlib.import_module(modname).add_parser(sub)
    for p in sub.choices.values():
        _offer_accepted_interfaces(p)
    return parser


def _offer_accepted_interfaces(p: argparse.ArgumentParser) -> None:
    """``-i`` lists only the interfaces the bench accepts (python-can's list less REFUSED_INTERFACES)."""
    for a in p._actions:
        if a.dest.endswith("interface") and a.choices and any(r in a.choices for r in REFUSED_INTERFACES):
            a.choices = [c for c in a.choices if c not in REFUSED_INTERFACES]


def _one_line(e: BaseException) -> str:
    """The message of an expected error, on one line."""
    import can
    if isinstance(e, can.exceptions.CanInterfaceNotImplementedError) and "None" in str(e):
        return ("no CAN interface configured: give -i/--interface and -c/--channel, the CAN_INTERFACE/CAN_CHANNEL "
                "environment or a python-can config file (--can-config FILE)")
    if isinstance(e, OSError) and e.filename is not None and e.strerror:
        return f"{e.filename}: {e.strerror}"
    text = " ".join(str(e).split()) or type(e).__name__
    return text if isinstance(e, (ValueError, OSError)) else f"{type(e).__name__}: {text}"


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; expected errors (bad input, files, the bus) end in one line and exit 2."""
    import can
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, OSError, can.CanError) as e:
        print(f"backlash-hil {args.command}: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except RuntimeError as e:       # expected only when an expected error caused it (e.g. a node's bus failed)
        if not isinstance(e.__cause__, (ValueError, OSError, can.CanError)):
            raise
        print(f"backlash-hil {args.command}: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"backlash-hil {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
