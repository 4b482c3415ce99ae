"""Choose the implementation of the integer board by name: ``python`` (:mod:`firmware_model.board_q`) or ``c``
(:mod:`firmware_model.c_board`, the C port built natively on first use).

Both returned objects have the board_q API: ``compile_board``, ``board_init(coeffs)``,
``board_reset(st)``, ``board_step(st, coeffs, phi_c, phi_l) -> (w1, w2)``, ``COUNTERS``; the C port
also has ``run_case(coeffs, phi_c, phi_l) -> columns`` (the golden-vector runner in C; the Python
one is :func:`hil.equiv.vectors.run_case`, since nothing here imports :mod:`hil`).
Callers (the board node, the simulator, ``vectors --check``) only pass the name through.
"""
from __future__ import annotations

__all__ = ["IMPLS", "get", "loop_board"]

IMPLS = ("python", "c")


class _Python:
    """board_q under the common implementation interface."""

    def __init__(self):
        from . import board_q
        self.name = "python"
        self.compile_board = board_q.compile_board
        self.board_init = board_q.board_init
        self.board_reset = board_q.board_reset
        self.board_step = board_q.board_step
        self.COUNTERS = board_q.COUNTERS


def get(name: str = "python"):
    """The implementation called ``name`` (one of :data:`IMPLS`); ValueError otherwise.

    ``c`` builds the native library on first use and raises
    :class:`firmware_model.c_build.BuildError` (one line) if there is no C compiler.
    """
    if name == "python":
        return _Python()
    if name == "c":
        from . import c_board
        b = c_board.default()
        b.name = "c"
        return b
    raise ValueError(f"board implementation must be one of {IMPLS}, got {name!r}")


def loop_board(name: str, coeffs, word_lsb: float):
    """The board ``name`` as a closed-loop callable ``step(c_c, c_L) -> (w1, w2)`` [rad/s]
    (``hil.sim.loop.run_loop``): integer words times ``word_lsb`` [rad/s per word]; ``step.state``."""
    b = get(name)
    st = b.board_init(coeffs)

    def step(cc: int, cl: int) -> tuple[float, float]:
        w1, w2 = b.board_step(st, coeffs, cc, cl)
        return w1 * word_lsb, w2 * word_lsb
    step.state = st
    return step
