"""The Fig. 5 readings (hil/study/readings.py): every one fits the sentences of Sec. 4 that can be
tested on the BCD alone; the default reading's kernel is the default kernel bit for bit."""

import numpy as np
import pytest

from firmware_model.reference import lag_coeff
from hil.params import Params
from hil.sim import loop as sim
from hil.study import readings
from hil.study.paper import scenario


def _run(code, vs, T, Ts=1e-3):
    a = lag_coeff(T, Ts)
    y1 = y2 = 0.0
    out = []
    for v in vs:
        t1, t2, y1, y2 = readings.bcd_reading(code, v, y1, y2, a, a)
        out.append((t1, t2))
    return np.array(out)


@pytest.mark.parametrize("name", list(readings.READINGS))
def test_T_zero_gives_equal_channels(name):
    """'When the values T1, T2 = 0 are selected ... the signals in the channels will be equal.'"""
    vs = np.random.default_rng(1).normal(0, 1e-3, 2000)
    th = _run(readings.READING_CODES[name], vs, 0.0)
    assert np.array_equal(th[:, 0], vs) and np.array_equal(th[:, 1], vs)


@pytest.mark.parametrize("name", list(readings.READINGS))
def test_steady_motion_sums_the_channels(name):
    """'In the mode of steady motion ... the signal in the second channel is close to the first.'"""
    vs = np.concatenate([np.full(3000, -2e-4), np.full(5000, 3e-4)])      # a reversal, then 5 s steady
    th = _run(readings.READING_CODES[name], vs, 0.2)
    assert th[-1, 0] == pytest.approx(3e-4, rel=1e-6) and th[-1, 1] == pytest.approx(3e-4, rel=1e-6)


def test_readings_differ_at_a_reversal():
    vs = np.concatenate([np.full(3000, -2e-4), np.full(300, 3e-4)])
    ends = {n: tuple(_run(c, vs, 0.5)[3050]) for n, c in readings.READING_CODES.items()}
    assert len(set(ends.values())) == len(ends), ends


def test_default_reading_kernel_is_the_default_kernel():
    base = Params().replace(guidance={"omega_rad_s": 2.0})
    scs = [scenario(base, "cross", T=0.3), scenario(base, "cross", T=1.0), scenario(base, "bias", delta_deg=0.004),
           scenario(base, "none"), scenario(base, "ideal")]
    ref = sim.simulate_batch(scs, n_steps=2500)
    got = sim.simulate_batch(scs, n_steps=2500, kernel=readings.kernel(readings.DEFAULT))
    assert all(np.array_equal(a.data[c], b.data[c]) for a, b in zip(ref, got) for c in a.data)
    other = sim.simulate_batch(scs[:1], n_steps=2500, kernel=readings.kernel("one-channel-lag"))[0]
    assert not np.array_equal(other.w2_ref, ref[0].w2_ref)       # the hook really swaps the BCD


def test_unknown_reading_is_refused_by_name():
    with pytest.raises(ValueError, match="unknown reading 'fig5'"):
        readings.kernel("fig5")


def test_scores_read_every_claim():
    res = {"scenarios": [{"name": n, "delta_deg": 0.005, "metrics": m} for n, m in (
        ("ideal", _m(29.2, 0.53, 0.035, 0.865)), ("none", _m(37.2, 1.59, 1.36, 0.857)),
        ("bias delta=0.005 deg", _m(29.2, 0.53, 0.005, 0.30, opp=0.95)),
        ("cross T=0.2 s", _m(29.5, 0.54, 0.04, 0.84)), ("cross T=1 s", _m(37.0, 2.08, 2.2, 0.35, opp=0.9)))],
        "sweep": {"eta_el": [0.86, 0.84, 0.35], "transition_T": 0.62, "transition_T_grid": 0.7},
        "sweep_2x_backlash": {"eta_el": [0.86], "transition_T": 0.8, "transition_T_grid": 0.8}}
    sc = readings.score(res)
    assert sc["together"] and sc["claims"] == len(sc["verdicts"]) >= 16


def _m(err_max, residual, standstill, eta, opp=0.0):
    return {"err_rms_mdeg": 1.0, "err_max_mdeg": err_max, "residual_mdeg": residual, "standstill_pp_mdeg": standstill,
            "eta_el": eta, "eta_reg": eta, "opp_fraction": opp, "torque1_peak_pct": 2.5, "torque2_peak_pct": 2.5,
            "load_torque_peak_pct": 4.6, "mutual_peak_pct": 2.4, "thrust_torques": opp > 0.01}
