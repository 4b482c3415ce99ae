"""The paper's qualitative claims, on the default calibration (one batch, about a second)."""
import pytest

from hil.sim import metrics as mx
from hil.sim import loop as sim
from hil.study.paper import scenario
from hil.params import Params

SWEEP = (0.0, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 1.0, 2.0)


@pytest.fixture(scope="module")
def runs():
    base = Params()
    named = {"ideal": scenario(base, "ideal"), "none": scenario(base, "none"),
             "bias": scenario(base, "bias", delta_deg=0.01), "cross0.2": scenario(base, "cross", T=0.2)}
    sweep1 = [scenario(base, "cross", T=T) for T in SWEEP]
    sweep2 = [scenario(base, "cross", T=T, backlash_factor=2.0) for T in SWEEP]
    trs = sim.simulate_batch(list(named.values()) + sweep1 + sweep2)
    ms = [mx.drive_metrics(t) for t in trs]
    k = len(named)
    return dict(zip(named, ms[:k])), ms[k:k + len(SWEEP)], ms[k + len(SWEEP):]


def test_backlash_degrades_the_error_against_ideal(runs):
    m, _, _ = runs
    assert m["none"]["err_max_mdeg"] > 1.1 * m["ideal"]["err_max_mdeg"]
    assert m["none"]["residual_mdeg"] > 2.0 * m["ideal"]["residual_mdeg"]


def test_bias_restores_the_error_with_lower_efficiency(runs):
    m, _, _ = runs
    assert m["bias"]["err_max_mdeg"] == pytest.approx(m["ideal"]["err_max_mdeg"], rel=0.02)
    assert m["bias"]["residual_mdeg"] == pytest.approx(m["ideal"]["residual_mdeg"], rel=0.05)
    assert m["bias"]["eta_el"] < 0.5 * m["none"]["eta_el"]
    assert m["bias"]["thrust_torques"]


def test_cross_small_T_has_no_thrust_and_beats_bias(runs):
    m, _, _ = runs
    assert not m["cross0.2"]["thrust_torques"]
    assert m["cross0.2"]["eta_el"] > m["bias"]["eta_el"]


def test_efficiency_does_not_increase_with_T(runs):
    _, s1, s2 = runs
    for s in (s1, s2):
        eta = [x["eta_el"] for x in s]
        assert all(b <= a + 0.005 for a, b in zip(eta, eta[1:])), eta
        assert eta[-1] < eta[0] - 0.2


def test_transition_point_moves_right_with_twice_the_backlash(runs):
    _, s1, s2 = runs
    t1 = next(T for T, x in zip(SWEEP, s1) if x["thrust_torques"])
    t2 = next(T for T, x in zip(SWEEP, s2) if x["thrust_torques"])
    assert t2 > t1
