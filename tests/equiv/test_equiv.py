"""Fixed-vs-float equivalence: passes for every BCD, fails for injected faults, CLI and JSON contract."""
from __future__ import annotations

import dataclasses
import json

import pytest

from hil.equiv import boards
from hil.equiv import equivalence as equiv
from hil.cli import main
from hil.params import Params


@pytest.mark.parametrize("comp", ["none", "bias", "cross"])
def test_open_loop_equivalence_passes_for_every_compensator(comp):
    p = Params().replace(controller={"compensator": comp})
    ol = equiv.open_loop(p, "quick")
    for name, r in ol["signals"].items():
        assert r.passed, (name, r.to_dict())
        assert r.n > 10000
    # the output error is dominated by the final rounding: it really reaches ~0.5 LSB, and no more
    assert 0.45 < ol["signals"]["w1"].max_err <= ol["spec"]["w1"].abs_tol
    assert ol["signals"]["theta"].max_err < 1e-5               # theta is exact up to float64 conversion


@pytest.mark.parametrize("fault", [dict(a1_q=+2000), dict(gain_q=+2 ** 20), dict(ki_q=+2 ** 22),
                                   dict(delta_q=+64), dict(x_max_q=-2 ** 50)])
def test_open_loop_detects_injected_coefficient_faults(fault):
    comp = "bias" if "delta_q" in fault else "cross"
    p = Params().replace(controller={"compensator": comp})
    good, _ = equiv.compile_params(p)
    bad = dataclasses.replace(good, **{k: getattr(good, k) + d for k, d in fault.items()})
    ol = equiv.open_loop(p, "quick", coeffs=bad)
    assert not all(r.passed for r in ol["signals"].values()), fault


def test_tolerance_terms_add_up_and_do_not_depend_on_results():
    p = Params().replace(controller={"compensator": "none"})
    k, rep = equiv.compile_params(p)
    spec = equiv.tolerance_spec(k, rep, n_steps=4000, c_max=2 ** 31)
    w = spec["w1"]
    # none: 0.5 (output rounding) + G * e_v, G = 0.1875 words/count, e_v ~ q/2 = 2^-8 counts
    assert w.abs_tol == pytest.approx(0.5 + 0.1875 * spec["v"].abs_tol + w.terms["gain_error*th_lin"]
                                      + w.terms["float_eval_w"])
    assert 0.5 < w.abs_tol < 0.502
    assert spec["v"].abs_tol == pytest.approx(sum(spec["v"].terms.values()))
    # longer declared runs widen the integrator term, never narrow it
    assert equiv.tolerance_spec(k, rep, 40000, 2 ** 31)["v"].abs_tol > spec["v"].abs_tol


def test_stimuli_cover_the_declared_ranges():
    p = Params()
    st = equiv.open_loop_stimuli(p, "quick")
    names = " ".join(s.name for s in st)
    for word in ("harmonic", "steps", "ramps", "chirp", "random walk", "limits"):
        assert word in names
    H = 1 << (p.interface.load_encoder_bits - 1)
    import numpy as np
    allc = np.concatenate([s.c for s in st])
    assert allc.max() == 2 ** 31 - 1 and allc.min() == -2 ** 31          # across the int32 wrap
    alll = np.concatenate([s.l for s in st])
    assert alll.min() == 0 and alll.max() == (1 << p.interface.load_encoder_bits) - 1
    th = np.concatenate([((s.c - s.l + H) % (2 * H)) - H for s in st])
    assert th.max() == H - 1 and th.min() == -(H - 1)


def test_closed_loop_quick_passes():
    res = equiv.closed_loop(Params(), 1500)
    assert all(r.passed for r in res["signals"].values())
    assert all(v["pass"] for v in res["trajectories"].values()), res["trajectories"]
    assert all(v["pass"] for v in res["metrics"].values()), res["metrics"]


def test_cli_json_and_exit_codes(tmp_path, monkeypatch, capsys):
    out = tmp_path / "eq.json"
    assert main(["equiv", "--quick", "--open-loop-only", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["pass"] is True and isinstance(d["pass"], bool)
    assert set(d["open_loop"]["signals"]) == {"theta", "v", "w1", "w2"}
    text = capsys.readouterr().out
    assert "PASS" in text and "words" in text and "rpm" in text and "saturation counters" in text
    # a broken board makes the command fail with exit code 1 and pass = false
    real = equiv.compile_params

    def broken(params):
        k, r = real(params)
        return dataclasses.replace(k, gain_q=k.gain_q + 2 ** 22), r
    monkeypatch.setattr(boards, "compile_params", broken)   # the one compile every part uses
    assert main(["equiv", "--quick", "--open-loop-only", "--json", str(out)]) == 1
    assert json.loads(out.read_text())["pass"] is False


def test_batch_sweep_against_the_compiled_reference():
    sw = equiv.sweep(Params(), batch=64, n_steps=800)
    assert sw["sample_steps"] == 64 * 800
    for name, r in sw["signals"].items():
        assert r.passed, r.to_dict()
        assert r.max_err > 0.4                  # the comparison really ran on non-trivial outputs


def test_closed_loop_detects_a_broken_board(monkeypatch):
    real = equiv.compile_params

    def broken(params):
        k, r = real(params)
        return dataclasses.replace(k, gain_q=k.gain_q + k.gain_q // 1000), r      # gain 0.1 % high
    monkeypatch.setattr(boards, "compile_params", broken)   # the one compile every part uses
    res = equiv.closed_loop(Params(), 1500)
    assert not all(r.passed for r in res["signals"].values())
