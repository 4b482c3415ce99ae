"""Float reference of the board: PI, BCD variants, lag discretisation."""
import math

import numpy as np
import pytest

from firmware_model.design import ControllerDesign
from firmware_model.reference import ReferenceController, lag_coeff

N, WMAX = 400.0, 750 * 2 * math.pi / 60
OMEGA_CONST = 0.5671432904097838  # W(1): solution of x = exp(-x)


def ctrl(**kw):
    return ReferenceController(ControllerDesign(**kw), N, WMAX)


def bcd_outputs(c, v_seq):
    res = []
    for v in v_seq:
        c.x = v
        w1, w2 = c.step(0.0, 0.0)
        res.append((w1 / c.coeffs.gain, w2 / c.coeffs.gain))
    return np.array(res)


def test_lag_coefficient_matched_pole():
    assert lag_coeff(0.0, 1e-3) == 1.0
    assert lag_coeff(0.2, 1e-3) == pytest.approx(1 - math.exp(-0.005))
    with pytest.raises(ValueError):
        lag_coeff(-1.0, 1e-3)


def test_T_zero_gives_both_channels_equal_v():
    c = ctrl(compensator="cross", T1=0.0, T2=0.0)
    rng = np.random.default_rng(3)
    for phi_c in rng.normal(size=500) * 1e-3:
        w1, w2 = c.step(phi_c, 0.0)
        assert w1 == w2 == pytest.approx(max(-WMAX, min(WMAX, c.coeffs.gain * c.v)))


def test_none_and_bias():
    c = ctrl(compensator="none")
    w1, w2 = c.step(1e-4, 0.0)
    assert w1 == w2 == pytest.approx(N * 3.0 * 1e-4)
    c = ctrl(compensator="bias", delta_deg=0.01)
    w1, w2 = c.step(1e-4, 0.0)
    d = math.radians(0.01)
    assert w1 == pytest.approx(N * 3.0 * (1e-4 + d))
    assert w2 == pytest.approx(N * 3.0 * (1e-4 - d))


def test_lagged_term_converges_to_the_direct_one_in_steady_motion():
    T = 0.2
    c = ctrl(compensator="cross", T1=T, T2=T, Ti=1e9)
    th = bcd_outputs(c, [1e-4] * int(10 * T / 1e-3))
    assert th[0, 0] == pytest.approx(1e-4) and th[0, 1] < 1e-4 * 0.01   # channel 2 starts from the lag
    assert th[-1, 1] == pytest.approx(th[-1, 0], rel=1e-4)              # and catches up (e^-10)
    th = bcd_outputs(ctrl(compensator="cross", T1=T, T2=T, Ti=1e9), [-1e-4] * int(10 * T / 1e-3))
    assert th[0, 1] == pytest.approx(-1e-4) and th[-1, 0] == pytest.approx(th[-1, 1], rel=1e-4)


@pytest.mark.parametrize("T", [0.2, 1.0])
def test_channels_have_opposite_signs_for_about_T_at_a_reversal(T):
    """A ramp v = -r (t - t0) through zero after a long ramp: channel 2 stays positive while
    n + Lag(p) > 0, i.e. for x T with x = exp(-x), x = 0.567 (continuous-time analysis)."""
    Ts, r = 1e-3, 1e-3
    k0 = int(20 * T / Ts)
    v = [r * (k0 - k) * Ts for k in range(k0 + int(3 * T / Ts))]
    th = bcd_outputs(ctrl(compensator="cross", T1=T, T2=T, Ti=1e9), v)
    after = th[k0 + 1:]
    opposite = (np.sign(after[:, 0]) * np.sign(after[:, 1])) < 0
    duration = np.argmin(opposite) * Ts if not opposite.all() else len(opposite) * Ts
    assert opposite[0]
    assert duration == pytest.approx(OMEGA_CONST * T, rel=0.05)


def test_integrator_is_shared_and_clamped():
    c = ctrl(compensator="bias", Ti=0.01)
    for _ in range(10_000):
        w1, w2 = c.step(0.5, 0.0)
    assert c.x == pytest.approx(c.coeffs.x_max)
    assert w1 == WMAX and w2 == WMAX


def test_error_wraps_at_half_a_turn():
    c = ctrl(compensator="none")
    c.step(math.pi - 1e-3, -math.pi + 1e-3)   # 2 mrad apart across the wrap, not 2 pi - 2 mrad
    assert c.theta == pytest.approx(-2e-3)
