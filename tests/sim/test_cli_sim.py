"""The ``simulate`` and ``paper`` commands end to end (the paper study is the main job)."""
import json

import numpy as np
import pytest

from hil.cli import main

KEYS = {"err_rms_mdeg", "err_max_mdeg", "residual_mdeg", "eta_el", "eta_reg", "opp_fraction",
        "torque1_peak_pct", "torque2_peak_pct", "mutual_peak_pct"}


def test_simulate_writes_traces_and_metrics(tmp_path, capsys):
    out = tmp_path / "s"
    assert main(["simulate", "--compensator", "bias", "--delta-deg", "0.01", "--periods", "1",
                 "--format", "csv", "--decimate", "10", "--out", str(out)]) == 0
    met = json.loads((out / "metrics.json").read_text())
    assert KEYS <= set(met["metrics"])
    assert met["params"]["controller"]["compensator"] == "bias"
    header = (out / "trace.csv").read_text().splitlines()[0].split(",")
    assert {"t", "phi_c", "phi_load", "theta", "tau_g1", "tau_g2"} <= set(header)
    data = np.loadtxt(out / "trace.csv", delimiter=",", skiprows=1)
    assert data.shape[0] == pytest.approx(2 * np.pi / 0.2 / 1e-3 / 10, abs=2)


def test_simulate_from_toml_and_bad_toml(tmp_path, capsys):
    f = tmp_path / "p.toml"
    f.write_text("[controller]\ncompensator = \"none\"\n[guidance]\nperiods = 1.0\nsteady_periods = 0.5\n")
    assert main(["simulate", "--params", str(f), "--out", str(tmp_path / "o")]) == 0
    f.write_text("[controller]\nT1 = -1.0\n")
    assert main(["simulate", "--params", str(f), "--out", str(tmp_path / "o")]) == 2
    assert "controller.T1" in capsys.readouterr().err
    assert main(["simulate", "--params", str(tmp_path / "missing.toml")]) == 2


def test_paper_study_writes_results_summary_and_figures(tmp_path):
    out = tmp_path / "paper"
    assert main(["paper", "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    names = [s["compensator"] for s in res["scenarios"]]
    assert names.count("bias") == 3 and names.count("cross") == 5 and "ideal" in names and "none" in names
    for s in res["scenarios"]:
        assert KEYS <= set(s["metrics"])
        assert 0.0 <= s["metrics"]["eta_el"] <= 1.0
    for key in ("sweep", "sweep_2x_backlash"):
        sw = res[key]
        assert len(sw["T"]) == len(sw["eta_el"]) == len(sw["opp_fraction"]) == 22
        assert 0.65 in sw["T"]
    assert res["sweep_2x_backlash"]["transition_T"] > res["sweep"]["transition_T"]
    bias = [s for s in res["scenarios"] if s["compensator"] == "bias"]
    assert bias[0]["delta_deg"] == res["bias_search"]["delta_deg"]
    assert bias[1]["delta_deg"] > bias[0]["delta_deg"]
    for fig in ("fig06_bias.png", "fig07_cross_T0.2.png", "fig08_cross_T1.0.png",
                "fig09_efficiency_vs_T.png", "fig10_efficiency_torques_vs_T.png"):
        assert (out / fig).stat().st_size > 10_000
    summary = (out / "summary.md").read_text()
    assert "reproduced" in summary and "Transition point" in summary
