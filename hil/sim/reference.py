"""The float reference board for given parameters: one clip rule for simulation, equivalence and shadow.

The float reference (:mod:`firmware_model.reference`) is the model the integer board is
judged against, so it has the integer board's speed limit: the board's speed word
saturates at ``SPEED_WORD_MAX`` = 32767 LSB, one LSB being omega_rated / 2^15, so

    omega_max = SPEED_WORD_MAX * omega_rated / SPEED_WORD_FULLSCALE     [rad/s at the motor]
              = (32767 / 32768) omega_rated

and the integrator clamp x_max = omega_max / (N Kv) follows from it
(:meth:`firmware_model.reference.ReferenceCoeffs.from_design`).  The simulation
(:mod:`hil.sim.loop`), the equivalence check (:mod:`hil.equiv`) and the bench shadow all
take their reference from :func:`reference_coeffs`.

:func:`reference_angles` is the input rule of the equivalence check and the shadow: the load
count is unwrapped with the integer board's theta (``c - wrap_diff_counts(c, l, b)``) so both
boards see the same dynamic error; the simulation feeds the raw counts instead (the float
wrap gives the same theta up to rounding, docs/fixed-point.md).
"""
from __future__ import annotations

from firmware_model.fixedpoint import wrap_diff_counts
from firmware_model.reference import ReferenceCoeffs, ReferenceController

from hil.params import SPEED_WORD_MAX, Params

__all__ = ["speed_limit", "reference_coeffs", "reference_controller", "unwrapped_load_counts",
           "reference_angles"]


def speed_limit(params: Params) -> float:
    """omega_max [rad/s, motor side] = SPEED_WORD_MAX speed-word LSB: the integer board's saturation."""
    return SPEED_WORD_MAX * params.speed_word_lsb


def reference_coeffs(params: Params) -> ReferenceCoeffs:
    """The float reference's coefficients: the design, the plant's N and :func:`speed_limit`."""
    return ReferenceCoeffs.from_design(params.controller, params.plant.gear_ratio, speed_limit(params))


def reference_controller(params: Params) -> ReferenceController:
    """A stateful float reference (``step(phi_c, phi_l) -> (w1, w2)`` in rad, rad/s) with :func:`speed_limit`."""
    return ReferenceController(params.controller, params.plant.gear_ratio, speed_limit(params))


def unwrapped_load_counts(c: int, l: int, bits: int) -> int:
    """c - theta: the load count unwrapped next to the guidance c with the board's theta (q31 counts)."""
    return c - wrap_diff_counts(c, l, bits)


def reference_angles(c: int, l: int, bits: int, lsb: float) -> tuple[float, float]:
    """(phi_c, phi_l) [rad] for the float reference from guidance c and load encoder l [counts]."""
    return c * lsb, unwrapped_load_counts(c, l, bits) * lsb
