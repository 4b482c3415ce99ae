"""The bench and the studies around the board: everything that is neither the algorithm
(:mod:`firmware_model`) nor the physics (:mod:`virtual_plant`).

Rooms, one concern each (dependencies point one way, enforced by the import-linter
contracts in ``pyproject.toml``):

- :mod:`hil.params`: the one parameters dataclass (TOML in and out, physical bounds);
- :mod:`hil.sim`: the closed-loop simulation (plant + board) and the drive metrics;
- :mod:`hil.study`: the paper study, its figures and its claim-by-claim summary;
- :mod:`hil.equiv`: fixed-point against float equivalence, golden vectors, range analysis;
- :mod:`hil.wire`: the CAN wire: the DBC, E2E codec, bus load, transports, recorder;
- :mod:`hil.bench`: the bench nodes (plant, board, host), analysis and report;
- :mod:`hil.serial`: the board on a UART: the serial link, the bridge, the board emulator;
- :mod:`hil.faults`: fault injection, assessment and the fault campaign;
- :mod:`hil.cli`, :mod:`hil.commands`: the ``backlash-hil`` command line;
- :mod:`hil.pytest_plugin`: the ``backlash_hil`` pytest plugin (fixtures for users' benches).
"""
