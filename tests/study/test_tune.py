"""backlash-hil tune (hil/study/tune.py) and the paper study's 'beyond the paper' part (hil/study/beyond.py)."""
from __future__ import annotations

import json
import tomllib

import pytest

from hil.cli import main
from hil.params import Params
from hil.study import beyond, tune

#: short runs: one guidance period, metrics over its second half
SHORT = {"periods": 1.0, "steady_periods": 0.5}


def _o(**kw) -> dict:
    base = {"err_max_ratio": 1.0, "residual_ratio": 1.0, "standstill_ratio": 1.0, "eta_el": 0.85,
            "opp_fraction": 0.0, "torque_ratio": 1.0}
    return {**base, **kw}


def test_designs_are_the_grid_product_and_T_sets_both_lags():
    ds = tune.designs("envfade", {"delta_deg": (0.004, 0.005), "v_f_deg": (0.03,), "T_f": (0.2, 0.5, 1.0)})
    assert len(ds) == 6 and {d["T_f"] for d in ds} == {0.2, 0.5, 1.0}
    assert tune.designs("cross", {"T": (0.3,)}) == [{"compensator": "cross", "T1": 0.3, "T2": 0.3}]
    for s in tune.GRIDS:                                   # every default grid is a valid design
        for d in tune.designs(s):
            Params().replace(controller=d)


def test_dominance_front_and_goal():
    a, b, c = _o(err_max_ratio=1.01), _o(err_max_ratio=1.02), _o(err_max_ratio=1.03, eta_el=0.9)
    assert tune.dominates(a, b) and not tune.dominates(b, a) and not tune.dominates(a, a)
    assert not tune.dominates(a, c)                         # c has the better eta_el
    assert tune.front([a, b, c]) == [0, 2]
    assert tune.meets_goal(_o()) and not tune.meets_goal(_o(opp_fraction=0.01))
    assert not tune.meets_goal(_o(eta_el=0.83)) and not tune.meets_goal(_o(err_max_ratio=1.051))
    assert tune.goal_margin(_o(residual_ratio=1.0)) == pytest.approx(0.85 / 0.84)
    rows = [{"default": _o(err_max_ratio=1.06)}, {"default": _o(err_max_ratio=1.04)},
            {"default": _o(err_max_ratio=1.0, eta_el=0.86)}]
    assert tune.recommend(rows) == 2
    assert tune.recommend(rows[:1] + [{"default": _o(err_max_ratio=1.2)}]) == 0   # none meets: the closest


def test_variants_apply_factors_to_the_base():
    p = Params()
    assert tune.variant(p, "backlash x2").plant.backlash_deg == 2 * p.plant.backlash_deg
    f = tune.variant(p, "friction x0.5").plant
    assert (f.coulomb_Nm, f.viscous_load_Nms) == (0.5 * p.plant.coulomb_Nm, 0.5 * p.plant.viscous_load_Nms)
    assert tune.variant(p, "frequency x0.25").guidance.omega_rad_s == 0.25 * p.guidance.omega_rad_s
    assert tune.variant(p, "amplitude 5 deg").guidance.amplitude_deg == 5.0


def test_evaluate_reports_ratios_against_the_ideal_of_each_variant():
    base = Params().replace(guidance=SHORT)
    seen = []
    rows = tune.evaluate(base, [{"compensator": "ideal"}, {"compensator": "none"}],
                         variants=("default", "friction x2", "amplitude 0.2 deg"),
                         progress=lambda d, t: seen.append((d, t)))
    ideal, none = rows
    for v, o in ideal["variants"].items():              # the ideal against itself: exactly 1
        assert o["err_max_ratio"] == 1.0 and o["residual_ratio"] == 1.0 and o["torque_ratio"] == 1.0, v
    assert none["default"]["err_max_ratio"] > 1.1       # backlash costs accuracy
    assert none["worst"]["err_max_ratio"] == max(o["err_max_ratio"] for o in none["variants"].values())
    assert none["worst"]["eta_el"] == min(o["eta_el"] for o in none["variants"].values())
    assert seen[-1][0] == seen[-1][1] == 3 * (3 + 2)    # (ideal + 2 designs) x (3 runs + 2 standstill plants)
    with pytest.raises(ValueError, match="default"):
        tune.evaluate(base, [{"compensator": "none"}], variants=("friction x2",))


def test_cli_writes_fronts_json_and_recommendations(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(tune, "QUICK_GRIDS", {"bias": {"delta_deg": (0.005,)},
                                             "envfade": {"delta_deg": (0.005,), "v_f_deg": (0.03,), "T_f": (0.5,)}})
    monkeypatch.setattr(tune, "VARIANTS", {k: tune.VARIANTS[k] for k in ("default", "backlash x2")})
    pf = tmp_path / "p.toml"
    Params().replace(guidance=SHORT).dump(pf)
    out = tmp_path / "t"
    assert main(["tune", "--quick", "--compensator", "bias", "--compensator", "envfade", "--params", str(pf),
                 "--out", str(out)]) == 0
    res = json.loads((out / "tune.json").read_text())
    assert set(res["schemes"]) == {"bias", "envfade"} and res["variants"] == ["default", "backlash x2"]
    r = res["schemes"]["envfade"]["recommended"]
    assert r["controller"] == {"compensator": "envfade", "delta_deg": 0.005, "v_f_deg": 0.03, "T_f": 0.5}
    assert (out / "fronts.png").stat().st_size > 10000
    rec = tomllib.loads((out / "recommended.toml").read_text())
    Params().replace(controller=rec["envfade"])          # a valid [controller] table
    assert "envfade  recommended" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:                  # argparse: a scheme without a grid
        main(["tune", "--compensator", "ideal", "--out", str(out)])
    assert e.value.code == 2


def test_tune_refuses_a_scheme_without_a_grid(tmp_path):
    with pytest.raises(ValueError, match="no parameter grid"):
        tune.tune(Params(), ["ideal"], tmp_path)


def test_beyond_adds_one_scenario_per_new_scheme_with_the_same_metrics_keys(tmp_path):
    base = Params().replace(guidance=SHORT)
    from hil.sim import metrics as mx
    from hil.sim.loop import simulate_batch
    from hil.study.paper import describe, scenario, standstill_pp
    named = [("ideal", scenario(base, "ideal")), ("bias delta=0.005 deg (smallest)", scenario(base, "bias", delta_deg=0.005)),
             ("cross T=0.2 s", scenario(base, "cross", T=0.2))]
    scen = []
    for (name, p), tr, s in zip(named, simulate_batch([p for _, p in named]), standstill_pp([p for _, p in named])):
        d = describe(p, name)
        d["metrics"] = {**mx.drive_metrics(tr), "standstill_pp_mdeg": s}
        scen.append(d)
    results = {"scenarios": scen}
    (tmp_path / "summary.md").write_text("# study\n")
    beyond.extend(base, results, tmp_path, figures=True)
    new = [s for s in results["scenarios"] if s["name"].endswith("(beyond the paper)")]
    assert [s["compensator"] for s in new] == list(beyond.RECOMMENDED)
    for s in new:
        assert set(s["metrics"]) == set(scen[0]["metrics"])
        assert (tmp_path / f"fig07_{s['compensator']}.png").exists()
    on_disk = json.loads((tmp_path / "results.json").read_text())
    assert [s["name"] for s in on_disk["scenarios"]] == [s["name"] for s in results["scenarios"]]
    md = (tmp_path / "summary.md").read_text()
    assert "## Beyond the paper" in md and "| bias at delta* |" in md and "| cross at T = 0.2 s |" in md
    assert md.count("(beyond the paper) |") == len(beyond.RECOMMENDED)
    assert {r["compensator"] for r in results["beyond"]["schemes"]} == set(beyond.RECOMMENDED)


def test_dask_chunks_give_the_batch_path_results_and_resume(tmp_path):
    base = Params().replace(guidance=SHORT)
    ctrls = [{"compensator": "envfade", "delta_deg": 0.005, "v_f_deg": 0.025, "T_f": 0.25},
             {"compensator": "crossfade", "delta_deg": 0.005, "v_f_deg": 0.005, "T1": 0.15, "T2": 0.15, "r_f": 0.55}]
    variants = ("default", "amplitude 0.2 deg")
    ref = tune.evaluate(base, ctrls, variants=variants)
    got = tune.evaluate(base, ctrls, variants=variants, scheduler="inprocess", chunk_dir=tmp_path, chunk_size=2)
    assert got == ref
    files = sorted(p.name for p in tmp_path.rglob("chunk_*.npz"))
    assert len(files) == 2 * (2 + 1)                       # (default + amplitude) runs + 1 standstill, 2 chunks each
    again = tune.evaluate(base, ctrls, variants=variants, scheduler="inprocess", chunk_dir=tmp_path, chunk_size=2)
    assert again == ref and sorted(p.name for p in tmp_path.rglob("chunk_*.npz")) == files


def test_dask_local_cluster_gives_the_same_objectives(tmp_path):
    base = Params().replace(guidance=SHORT)
    ctrls = [{"compensator": "fade", "delta_deg": 0.005, "v_f_deg": 0.025}]
    ref = tune.evaluate(base, ctrls, variants=("default",))
    got = tune.evaluate(base, ctrls, variants=("default",), scheduler="local", chunk_dir=tmp_path)
    assert got == ref
