"""Subcommands of ``backlash-hil``: one module each, with ``add_parser(sub)`` and ``run(args) -> int``."""
