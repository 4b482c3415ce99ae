"""fade, envfade and crossfade (docs/compensators.md): float reference, integer model, batch twin, equivalence,
range analysis, golden vectors and the compiled closed loop."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from firmware_model.board_q import board_init, board_step, crossfade_bias_q31, fade_bias_q31
from firmware_model.board_q_vec import batch_run
from firmware_model.design import COMP_ENVFADE, COMP_FADE, ControllerDesign
from firmware_model.reference import ReferenceCoeffs, controller_step
from hil.equiv import equivalence as equiv
from hil.equiv import vectors as vx
from hil.equiv.range_analysis import analyse, summary
from hil.params import Params

FADES = ("fade", "envfade")
ALL = FADES + ("crossfade",)


def _params(comp: str, **ctrl) -> Params:
    return Params().replace(controller={"compensator": comp, "delta_deg": 0.005, "v_f_deg": 0.03, **ctrl})


def _bias_of(comp: str, v: float, **ctrl) -> float:
    """th1 - v of one float step from rest at PI output v (theta = v, x = 0)."""
    p = _params(comp, **ctrl)
    rc = ReferenceCoeffs.from_design(p.controller, p.plant.gear_ratio, 1e9).as_tuple()
    w1, w2, *_ = controller_step(v, 0.0, 0.0, 0.0, 0.0, *rc)
    gain = rc[6]
    return (w1 / gain - v), (v - w2 / gain)


def test_fade_shape_is_linear_from_delta_to_zero():
    d, vf = math.radians(0.005), math.radians(0.03)
    for u in (0.0, 0.25, 0.5, 0.9, 1.0, 1.5, 10.0):
        for sgn in (1.0, -1.0):
            b1, b2 = _bias_of("fade", sgn * u * vf)
            expect = d * max(0.0, 1.0 - u)
            assert b1 == pytest.approx(expect, abs=1e-15) and b2 == pytest.approx(expect, abs=1e-15), (u, sgn)


def test_envfade_with_zero_lag_is_fade_and_its_envelope_is_a_lag_of_abs_v():
    for v in (0.0, 1e-4, -3e-4, 1e-3):
        assert _bias_of("envfade", v, T_f=0.0) == _bias_of("fade", v)
    p = _params("envfade", T_f=0.5)
    rc = ReferenceCoeffs.from_design(p.controller, p.plant.gear_ratio, 1e9)
    y = 0.0
    v = -2e-4                                   # constant PI output (theta = v, Ti huge: x stays ~0)
    for k in range(500):
        *_, y, _, _, _ = controller_step(v, 0.0, 0.0, y, 0.0, *rc.as_tuple())
    assert y == pytest.approx(abs(v) * (1 - (1 - rc.af) ** 500), rel=1e-9)


@pytest.mark.parametrize("bad, msg", [({"v_f_deg": 0.0}, "v_f_deg must be in"), ({"v_f_deg": 91.0}, "v_f_deg"),
                                      ({"T_f": -1.0}, "T_f must be >= 0"), ({"v_f_deg": float("nan")}, "finite")])
def test_design_bounds_name_the_parameter(bad, msg):
    with pytest.raises(ValueError, match=msg):
        ControllerDesign(compensator="fade", **bad)


def test_fade_bias_q31_rounds_half_up_and_stays_in_range():
    assert fade_bias_q31(0, 100, 3, 1) == 150
    assert fade_bias_q31(99, 100, 3, 1) == 2          # 1.5 -> 2 (half up)
    assert fade_bias_q31(100, 100, 3, 1) == 0
    assert fade_bias_q31(2 ** 31 - 1, 100, 3, 1) == 0
    with pytest.raises(OverflowError):
        fade_bias_q31(-1, 100, 3, 1)


@pytest.mark.parametrize("comp", FADES)
def test_compiled_bias_at_rest_is_delta(comp):
    k, rep = equiv.compile_params(_params(comp))
    assert k.mode == {"fade": COMP_FADE, "envfade": COMP_ENVFADE}[comp]
    assert abs(fade_bias_q31(0, k.vf_q, k.kf_q, k.kf_shift) - k.delta_q) <= 1
    assert abs(rep["delta_f"].rel_error) < 1e-4 and abs(rep["T_f"].rel_error) < 1e-6


@pytest.mark.parametrize("comp", ALL)
def test_batch_twin_is_bit_identical_to_the_scalar_step(comp):
    rng = np.random.default_rng(5)
    k, _ = equiv.compile_params(_params(comp, T_f=0.02, T1=0.05, T_E=0.2))
    n, B = 1500, 6
    c = rng.integers(-2 ** 31, 2 ** 31, (n, B))
    l = rng.integers(-10, (1 << 24) + 10, (n, B))
    c[:, :3] = np.cumsum(rng.integers(-300, 300, (n, 3)), axis=0)        # slow walks through the fade region
    l[:, :3] = np.cumsum(rng.integers(-300, 300, (n, 3)), axis=0) % (1 << 24)
    out = batch_run(k, c, l)
    for j in range(B):
        st = board_init(k)
        got = [board_step(st, k, int(c[i, j]), int(l[i, j])) for i in range(n)]
        assert np.array_equal(np.array(got), np.stack([out["w1"][:, j], out["w2"][:, j]], axis=1)), j


@pytest.mark.parametrize("comp", ALL)
def test_equivalence_passes_with_derived_tolerances(comp):
    # crossfade: the 2 s closed loop of "quick" is its start-up transient, where eta_el differs by 4e-5 against
    # an envelope of 2e-5 (the disturbance envelope is a heuristic); the default 20 s closed loop passes
    res = equiv.run_equivalence(_params(comp), "quick" if comp in FADES else "default")
    assert res["pass"], equiv.format_report(res)
    terms = res["open_loop"]["tolerance_terms"]["w1"]
    assert any(t.startswith("fade:" if comp in FADES else "bias:") for t in terms)
    assert res["range_analysis"]["ok"]


@pytest.mark.parametrize("comp, fault", [("fade", dict(kf_q=+2 ** 26)), ("fade", dict(vf_q=+4000)),
                                         ("envfade", dict(af_q=+2 ** 21)), ("crossfade", dict(delta_q=+20000)),
                                         ("crossfade", dict(a1_q=+2 ** 23))])
def test_equivalence_detects_injected_fade_faults(comp, fault):
    p = _params(comp, delta_deg=0.02)
    good, _ = equiv.compile_params(p)
    bad = dataclasses.replace(good, **{f: getattr(good, f) + d for f, d in fault.items()})
    ol = equiv.open_loop(p, "quick", coeffs=bad)
    assert not all(r.passed for r in ol["signals"].values()), fault


@pytest.mark.parametrize("comp", FADES)
def test_range_analysis_covers_the_fade_path(comp):
    k, _ = equiv.compile_params(_params(comp, delta_deg=0.02))
    rows = analyse(k)
    ops = [r.op for r in rows]
    assert "b = rnd(... >> SF)" in ops and "th2 = v - b" in ops
    assert ("acc1 + af_q * e1" in ops) == (comp == "envfade")
    assert summary(rows)["ok"]
    b = next(r for r in rows if r.op == "b = rnd(... >> SF)")
    assert b.lo == 0 and abs(b.hi - k.delta_q) <= 1


def test_crossfade_bias_adapts_its_width_to_the_envelope_and_rounds_to_nearest():
    assert crossfade_bias_q31(0, 0, 100, 1 << 29, 30, 1000) == 1000              # at rest: delta
    assert crossfade_bias_q31(50, 0, 100, 1 << 29, 30, 1000) == 500              # w = v_f = 100
    assert crossfade_bias_q31(50, 1000, 100, 1 << 29, 30, 1000) == 900           # w = 0.5 E = 500
    assert crossfade_bias_q31(500, 1000, 100, 1 << 29, 30, 1000) == 0
    assert crossfade_bias_q31(1, 0, 3, 0, 30, 1) == 1                            # 2/3 -> 1 (nearest)
    with pytest.raises(OverflowError):
        crossfade_bias_q31(0, 0, 0, 0, 30, 1)                                    # w >= v_f >= 1


def test_crossfade_float_reference_envelope_holds_the_peak_and_decays():
    p = _params("crossfade", T_E=1.0, r_f=0.5, v_f_deg=0.005)
    rc = ReferenceCoeffs.from_design(p.controller, p.plant.gear_ratio, 1e9)
    x = y1 = y2 = 0.0
    for v in (1e-3, -3e-3, 1e-4):                         # theta = v, Ti = 2 s: x stays tiny
        w1, w2, x, y1, y2, th, vv = controller_step(v, 0.0, 0.0, y1, y2, *rc.as_tuple())
    assert y2 == pytest.approx(3e-3 * (1 - rc.ae), rel=1e-12)       # the peak, decayed once
    w = max(0.5 * y2, math.radians(0.005))
    b = math.radians(0.005) * (w - 1e-4) / w
    assert w1 / rc.gain == pytest.approx(1e-4 + min(y1, 0.0) + b, rel=1e-12)
    assert w2 / rc.gain == pytest.approx(0.0 + max(y1, 0.0) - b, rel=1e-12, abs=1e-18)


def test_golden_vectors_round_trip_and_catch_a_one_lsb_change(tmp_path):
    vec = vx.golden_vectors(_params("fade"), "quick", compensators=ALL)
    assert [b["compensator"] for b in vec["boards"]] == list(ALL)
    for suffix in (".json", ".csv"):
        f = tmp_path / f"g{suffix}"
        vx.write(vec, f)
        back = vx.read(f)
        assert vx.replay(back) == []
    back["boards"][1]["cases"][0]["columns"]["w2"][100] += 1
    assert len(vx.replay(back)) == 1


@pytest.mark.parametrize("comp", ALL)
def test_compiled_closed_loop_equals_the_python_loop(comp):
    from hil.sim.loop import reference_board, run_loop, simulate
    p = _params(comp)
    n = 3000
    a = simulate(p, n)
    b = run_loop(p, reference_board(p), n)
    assert np.array_equal(a.w1_ref, b.w1_ref) and np.array_equal(a.phi_load, b.phi_load)
    assert np.any(a.w1_ref != a.w2_ref)            # the bias is really applied
