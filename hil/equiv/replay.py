"""The closed-loop replay: the integer board and the float reference stepped on recorded inputs.

One function, :func:`replay`, used by the bench's shadow check (:mod:`hil.bench.analysis`, on the
inputs the board received over CAN) and by the closed-loop equivalence
(:func:`hil.equiv.equivalence.closed_loop`, on the fixed-point loop's own encoder counts).

For every step k the board's inputs are the guidance setpoint phi_c[k] and the load-encoder
count phi_l[k] (both counts of the load encoder, ``bits`` wide).  The integer model
(:func:`firmware_model.board_q.board_step`) steps on them as they are; the float reference
(:func:`hil.equiv.boards.reference_for`) steps on phi_c [rad] and the load angle unwrapped
with the board's error theta (:func:`hil.sim.reference.reference_angles`: two's-complement wrap
of phi_c - phi_l to ``bits`` bits, as the board computes it), so a load count that wrapped does
not look like a full-turn error:

    theta_k = wrap_bits(phi_c[k] - phi_l[k]),    ref_k = reference.step(phi_c[k] lsb, (phi_c[k] - theta_k) lsb)

``frozen[k]`` true: the board's watchdog answered step k with a zero command and did not step
its controller (docs/faults.md: the state is frozen, not reset): both models then skip the step
and their words for k are zero.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from firmware_model.board_q import board_init, board_step

__all__ = ["Replay", "replay"]


@dataclass
class Replay:
    """Words of both models per step: ``integer`` int64 (n, 2) [speed-word LSB] or None; ``reference``
    float (n, 2) [rad/s at the motor] or None."""
    integer: np.ndarray | None
    reference: np.ndarray | None


def replay(params, phi_c: Sequence[int], phi_l: Sequence[int], *, frozen: Sequence[bool] | None = None,
           integer: bool = True, reference: bool = True, coeffs=None) -> Replay:
    """Step the integer model and/or the float reference once per (phi_c[k], phi_l[k]) [counts].

    ``params``: :class:`hil.params.Params`; ``coeffs``: the compiled board (default compiled from
    ``params``); ``frozen``: per step, the board did not step (watchdog zero command).
    """
    from hil.equiv.boards import compile_params, reference_for
    from hil.sim.reference import reference_angles
    n = len(phi_c)
    if len(phi_l) != n or (frozen is not None and len(frozen) != n):
        raise ValueError(f"phi_c, phi_l (and frozen) must have one entry per step, got {n}, {len(phi_l)}"
                         + (f", {len(frozen)}" if frozen is not None else ""))
    if coeffs is None:
        coeffs = compile_params(params)[0]
    bits = params.interface.load_encoder_bits
    lsb = params.interface.load_lsb_rad
    st = board_init(coeffs) if integer else None
    ref_step = reference_for(params).step if reference else None
    out_i = np.zeros((n, 2), dtype=np.int64) if integer else None
    out_r = np.zeros((n, 2)) if reference else None
    for k in range(n):
        if frozen is not None and frozen[k]:
            continue
        cc, cl = int(phi_c[k]), int(phi_l[k])
        if integer:
            out_i[k] = board_step(st, coeffs, cc, cl)
        if reference:
            out_r[k] = ref_step(*reference_angles(cc, cl, bits, lsb))
    return Replay(out_i, out_r)
