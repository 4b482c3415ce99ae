"""One float reference with one clip rule: the integer board's speed-word limit, everywhere."""
from __future__ import annotations

import numpy as np

from firmware_model.board_q import board_init, board_step
from hil.equiv import boards
from hil.params import SPEED_WORD_FULLSCALE, SPEED_WORD_MAX, Params
from hil.sim import loop as sim
from hil.sim.reference import reference_angles, reference_coeffs, speed_limit


def test_the_limit_is_the_board_word_limit_not_rated_speed():
    p = Params()
    assert speed_limit(p) == SPEED_WORD_MAX * p.plant.omega_rated / SPEED_WORD_FULLSCALE
    assert speed_limit(p) < p.plant.omega_rated
    rc = reference_coeffs(p)
    assert rc.w_max == speed_limit(p)
    assert rc.x_max == speed_limit(p) / rc.gain                 # the integrator clamp follows the limit
    assert boards.reference_for(p).coeffs == rc                 # equivalence and shadow: the same coefficients
    assert sim.reference_board(p).controller.coeffs == rc       # the simulation's Python path


def test_saturated_runs_clip_at_the_board_limit_in_both_simulation_paths():
    """A 10-degree step of the guidance saturates the drive: the compiled batch and the Python loop
    both clip at SPEED_WORD_MAX LSB, where the integer board clips (its words reach SPEED_WORD_MAX)."""
    p = Params().replace(controller={"compensator": "none"})
    n = 400
    step = np.full(n, np.radians(10.0))
    for tr in (sim.simulate_batch([p], guidance=step)[0], sim.run_loop(p, sim.reference_board(p), n_steps=n, guidance=step)):
        assert np.max(np.abs(tr.w1_ref)) == speed_limit(p)
        assert np.count_nonzero(np.abs(tr.w1_ref) == speed_limit(p)) > 10
    k, _ = boards.compile_params(p)
    st = board_init(k)
    words = [board_step(st, k, int(c), 0) for c in sim.guidance_counts(step[:5], k.bits)]
    assert all(w == (SPEED_WORD_MAX, SPEED_WORD_MAX) for w in words)


def test_reference_angles_unwrap_the_load_with_the_board_theta():
    bits = 24
    M, lsb = 1 << bits, 2 * np.pi / (1 << 24)
    c = 5 * M + 100                                             # multi-turn guidance
    for theta in (-(M // 2), -7, 0, 7, M // 2 - 1):
        l = (c - theta) % M                                     # absolute single-turn encoder
        phi_c, phi_l = reference_angles(c, l, bits, lsb)
        assert phi_c == c * lsb and phi_l == (c - theta) * lsb
