"""The two boards the equivalence compares, built from :class:`hil.params.Params`.

- :func:`compile_params`: the integer board's coefficients (the firmware's const block) for these
  parameters; the bench's board node and the golden vectors use the same function.
- :func:`reference_for`: the float reference with the board's speed limit
  (:func:`hil.sim.reference.speed_limit`, SPEED_WORD_MAX LSB).
- :func:`int_board`, :func:`float_board`: both as ``board_step(c_c, c_L) -> (w1, w2)`` [rad/s]
  callables for :func:`hil.sim.loop.run_loop`.
"""
from __future__ import annotations

from firmware_model.board_q import BoardCoeffs, CompileReport, board_init, board_step, compile_board
from firmware_model.reference import ReferenceController

from hil.params import SPEED_WORD_FULLSCALE, SPEED_WORD_MAX, Params
from hil.sim.reference import reference_controller, speed_limit, unwrapped_load_counts

__all__ = ["compile_params", "reference_for", "int_board", "float_board"]


def compile_params(params: Params) -> tuple[BoardCoeffs, CompileReport]:
    """compile_board with the plant's N, omega_rated and the interface's encoder and word scaling."""
    return compile_board(params.controller, params.plant.gear_ratio, params.plant.omega_rated,
                         params.interface.load_encoder_bits, speed_word_fullscale=SPEED_WORD_FULLSCALE,
                         speed_word_max=SPEED_WORD_MAX)


def reference_for(params: Params) -> ReferenceController:
    """The float reference with the SAME speed limit as the board: omega_max = SPEED_WORD_MAX LSB."""
    return reference_controller(params)


def int_board(params: Params, coeffs: BoardCoeffs):
    """The integer board as a run_loop callable [rad/s]; ``.words`` logs (c_c, c_L, w1, w2) per step."""
    st = board_init(coeffs)
    wl = params.speed_word_lsb

    def step(cc: int, cl: int) -> tuple[float, float]:
        w1, w2 = board_step(st, coeffs, cc, cl)
        step.words.append((cc, cl, w1, w2))
        return w1 * wl, w2 * wl
    step.state = st
    step.words = []
    return step


def float_board(params: Params, bias_words: float = 0.0, sign_of_theta: bool = False):
    """The float reference as a run_loop callable [rad/s], optionally disturbed.

    The disturbance adds ``bias_words`` speed-word LSB to both outputs (times sign(theta) if
    ``sign_of_theta``), then clips to the board's speed limit again.
    """
    ref = reference_for(params)
    lsb = params.interface.load_lsb_rad
    bits = params.interface.load_encoder_bits
    wl = params.speed_word_lsb
    wmax = speed_limit(params)

    def step(cc: int, cl: int) -> tuple[float, float]:
        l_unw = unwrapped_load_counts(cc, cl, bits)         # the load count unwrapped like the board does
        w1, w2 = ref.step(cc * lsb, l_unw * lsb)
        d = bias_words * wl * ((1.0 if cc - l_unw >= 0 else -1.0) if sign_of_theta else 1.0)
        return min(max(w1 + d, -wmax), wmax), min(max(w2 + d, -wmax), wmax)
    step.ref = ref
    return step
