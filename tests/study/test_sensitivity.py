"""Sensitivity and calibration pieces: the reduced study's metrics agree with drive_metrics, the
transition-point interpolation, per-claim residuals and conflicts from hand-written outputs."""
import numpy as np
import pytest

from hil.params import Params
from hil.sim import metrics as mx
from hil.sim.loop import simulate_batch
from hil.study import calibrate as cal
from hil.study import sensitivity as sens
from hil.study.paper import scenario


def test_sample_metrics_agree_with_drive_metrics():
    base = Params().replace(guidance={"omega_rad_s": 0.5, "periods": 2.0, "steady_periods": 1.0})
    trs = simulate_batch([scenario(base, "cross", T=0.2), scenario(base, "bias", delta_deg=0.004),
                          scenario(base, "cross", T=1.0)])
    for tr in trs:
        a, b = sens.sample_metrics(tr), mx.drive_metrics(tr)
        assert a["err_max_mdeg"] == b["err_max_mdeg"] and a["eta_el"] == b["eta_el"]
        assert a["opp_fraction"] == b["opp_fraction"]
        assert a["residual_mdeg"] == pytest.approx(b["residual_mdeg"], rel=1e-9)


def test_transition_T_interpolates_between_grid_points():
    opp = [0.0] * len(sens.T_GRID)
    assert sens.transition_T(opp) == sens.T_GRID[-1]                  # censored: no thrust on the grid
    j = sens.T_GRID.index(0.65)
    opp[j:] = [0.03] * (len(opp) - j)
    # 0 at T = 0.5, 0.03 at 0.65: the 0.01 threshold is crossed a third of the way
    assert sens.transition_T(opp) == pytest.approx(0.5 + 0.15 / 3)
    assert sens.transition_T([0.5] * len(sens.T_GRID)) == 0.0


def _Y(**kw):
    y = dict(zip(sens.OUTPUTS, [0.65, 0.82, 0.35, 0.005, 0.35, 1.0, 1.0, 1.0, 0.9]))
    y.update(kw)
    return np.array([y[o] for o in sens.OUTPUTS])


def test_residual_per_claim_is_zero_only_inside_the_target():
    ok = cal.residuals(_Y())[0]
    assert np.all(ok == 0.0) and cal.objective(_Y())[0] == 0.0
    r = dict(zip(cal.CLAIMS, cal.residuals(_Y(T_star_s=0.27, eta_el_T1=0.60))[0]))
    assert r["T* near 0.65 s (Sec. 5)"] == pytest.approx((0.55 - 0.27) / 0.1)
    assert r["eta_el 30-40 % at T = 1 s (Fig. 8c)"] == pytest.approx((0.60 - 0.40) / 0.05)
    assert cal.residuals(_Y(eta_el_T1=float("nan")))[0][1] == 10.0      # NaN is never met


def test_conflicts_are_claims_met_alone_but_never_together():
    Y = np.stack([_Y(T_star_s=0.27), _Y(eta_el_T1=0.7), _Y(T_star_s=0.27, eta_el_T1=0.7)])
    c = cal.conflicts(Y)
    assert [x["claims"] for x in c] == [["T* near 0.65 s (Sec. 5)", "eta_el 30-40 % at T = 1 s (Fig. 8c)"]]
    assert cal.conflicts(np.stack([_Y(), _Y(T_star_s=0.27)])) == []


def test_scale_round_trips_inside_the_bounds():
    sc = cal.UnitScale(sens.check_bounds())
    X = sc.from_unit(np.random.default_rng(0).random((20, len(sc.names))))
    assert np.all(X >= sc.lo) and np.all(X <= sc.hi)
    assert np.allclose(sc.from_unit(sc.to_unit(X)), X, rtol=1e-12)


def test_calibrate_reports_each_claim_from_the_model(tmp_path):
    base = Params().replace(guidance={"periods": 1.0, "steady_periods": 0.5})
    fit = tmp_path / "fit.toml"
    res = cal.run(base, tmp_path, design=3, rounds=1, bounds={"guidance.omega_rad_s": (0.45, 0.5)},
                  scheduler="inprocess", progress=False, fit_path=fit)
    assert res["evaluated"] == 4 and set(res["claims"]) == set(cal.CLAIMS)
    y = np.array([res["outputs"][o] for o in sens.OUTPUTS])
    assert [d["residual"] for d in res["claims"].values()] == pytest.approx(list(cal.residuals(y)[0]))
    assert res["found"] == fit.exists() == all(d["met"] for d in res["claims"].values())
    assert (tmp_path / "calibration.json").exists() and Params.load(tmp_path / "best.toml")


def test_calibrate_de_evaluates_each_generation_on_the_model(tmp_path):
    base = Params().replace(guidance={"periods": 1.0, "steady_periods": 0.5})
    res = cal.run(base, tmp_path, method="de", popsize=1, maxiter=1, bounds={"guidance.omega_rad_s": (0.45, 0.5)},
                  scheduler="inprocess", progress=False, fit_path=None)
    assert res["method"] == "de" and res["evaluated"] >= 2 * len(sens.UNKNOWNS)
    assert 0 <= res["claims_met"] <= len(cal.CLAIMS)


@pytest.mark.parametrize("method,n", [("morris", 6), ("sobol", 64)])
def test_indices_rank_the_input_that_drives_the_output(tmp_path, method, n):
    """A known model (every output = the first unknown, scaled): SALib's indices must single it out."""
    prob = sens.problem(sens.check_bounds())
    X = sens.draw_samples(prob, method, n, 4, 1)
    lo, hi = prob["bounds"][0]
    Y = np.repeat(((X[:, 0] - lo) / (hi - lo))[:, None], len(sens.OUTPUTS), axis=1)
    ind = sens.analyze(prob, method, X, Y, 4, 1)
    key = "mu_star" if method == "morris" else "ST"
    for o in sens.OUTPUTS:
        v = ind[o][key]
        assert max(v, key=v.get) == prob["names"][0]
        assert all(abs(v[k]) < 0.2 for k in prob["names"][1:])
    sens.figure(tmp_path / "s.png", method, ind)
    assert (tmp_path / "s.png").stat().st_size > 10_000
