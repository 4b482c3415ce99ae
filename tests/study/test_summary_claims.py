"""summary.md's verdicts, from hand-written results (not from the code under test): the cross
accuracy claims (Sec. 6) and the rule that a NaN is never "reproduced"."""
import math

import pytest

from hil.study.summary import NOT_COMPUTABLE, claims

KEYS = ("err_rms_mdeg", "err_max_mdeg", "residual_mdeg", "standstill_pp_mdeg", "eta_el", "eta_reg",
        "opp_fraction", "torque1_peak_pct", "torque2_peak_pct", "load_torque_peak_pct", "mutual_peak_pct")


def _m(err_max, residual, standstill, eta, opp=0.0, torque=2.5):
    m = dict.fromkeys(KEYS, 1.0)
    m.update(err_max_mdeg=err_max, residual_mdeg=residual, standstill_pp_mdeg=standstill, eta_el=eta,
             opp_fraction=opp, torque1_peak_pct=torque, torque2_peak_pct=torque, thrust_torques=opp > 0.01)
    return m


def _results(cross02):
    """The default study's numbers (README table), with cross T = 0.2 s replaced by ``cross02``."""
    sc = [("ideal", _m(29.2, 0.53, 0.035, 0.865)), ("none", _m(37.2, 1.59, 1.36, 0.857)),
          ("bias delta=0.005 deg", _m(29.2, 0.53, 0.005, 0.427, opp=0.95, torque=4.9)),
          ("cross T=0.2 s", cross02), ("cross T=1 s", _m(37.0, 2.08, 2.20, 0.599, opp=0.44))]
    sweep = {"eta_el": [0.86, 0.85, 0.6], "transition_T": 0.27, "transition_T_grid": 0.3}
    return {"scenarios": [{"name": n, "delta_deg": 0.005, "metrics": m} for n, m in sc],
            "sweep": sweep, "sweep_2x_backlash": dict(sweep, transition_T=0.38)}


def _verdicts(results):
    return {r["claim"]: r["verdict"] for r in claims(results)}


CLOSE = "Cross, small T: the dynamics of the main movement is close to the ideal model"
ACC = "Cross, small T: an increase in the accuracy of operation (the dynamic error is lower, Fig. 7a)"
IDLE = "Cross: compensates for the gap caused by prolonged idling periods"


def test_default_numbers_do_not_reproduce_the_accuracy_claims():
    v = _verdicts(_results(_m(35.4, 1.42, 1.35, 0.851)))
    assert v[CLOSE] == "not reproduced"
    assert v[ACC] == "partially"          # lower than none and T = 1 s, but removes 22 % of the degradation
    assert v[IDLE] == "not reproduced"    # 1.35 mdeg p-p against 1.5 x 0.035


def test_a_cross_drive_like_the_ideal_one_reproduces_them():
    v = _verdicts(_results(_m(29.5, 0.54, 0.04, 0.85)))
    assert v[CLOSE] == v[ACC] == v[IDLE] == "reproduced"


def test_worse_than_none_is_not_an_increase_in_accuracy():
    assert _verdicts(_results(_m(38.0, 1.42, 1.35, 0.85)))[ACC] == "not reproduced"


@pytest.mark.parametrize("key", ["err_max_mdeg", "residual_mdeg", "standstill_pp_mdeg", "eta_el", "opp_fraction"])
def test_a_nan_is_never_reproduced(key):
    c = _m(29.5, 0.54, 0.04, 0.85)
    c[key] = math.nan
    rows = claims(_results(c))
    reading = [r for r in rows if "T = 0.2 s" in r["claim"] or "small T" in r["claim"] or "idling" in r["claim"]]
    assert reading
    assert all(r["verdict"] != "reproduced" for r in rows if r["verdict"] == NOT_COMPUTABLE or "nan" in r["ours"])
    assert any(r["verdict"] == NOT_COMPUTABLE for r in reading)


def test_nan_in_the_sweep_is_not_computable():
    r = _results(_m(35.4, 1.42, 1.35, 0.851))
    r["sweep"]["eta_el"][1] = math.nan
    assert _verdicts(r)["Efficiency does not increase with T"] == NOT_COMPUTABLE
