"""Plant physics: motor steady states, energy balance, backlash gap, symmetry."""
import dataclasses
import math

import numpy as np
import pytest

from hil.sim import loop as sim
from hil.params import Params
from virtual_plant import encoders
from virtual_plant import model as m
from virtual_plant.params import PlantParams
from virtual_plant.plant import Plant

BIG = 1e9  # rad/s: a speed reference that keeps the amplifier at its voltage limit


def test_no_load_speed_is_U_over_k():
    # gap wide open (the motor never touches the load), no motor friction: w0 = U / k
    pp = PlantParams(backlash_deg=200.0, current_limit_factor=100.0, copper_loss_share=1.0)
    pl = Plant(pp, 1e-3)
    for _ in range(1000):
        s = pl.step(BIG, BIG)
    assert s.tau_g1 == 0.0 and s.tau_g2 == 0.0
    assert s.u1 == pytest.approx(pp.voltage_limit_V)
    assert s.w_m1 == pytest.approx(pp.voltage_limit_V / pp.k, rel=1e-4)


def test_no_load_speed_with_motor_friction():
    pp = PlantParams(backlash_deg=200.0, current_limit_factor=100.0)
    pl = Plant(pp, 1e-3)
    for _ in range(1000):
        s = pl.step(BIG, BIG)
    U, k, R, b = pp.voltage_limit_V, pp.k, pp.R, pp.b_motor
    assert s.w_m1 == pytest.approx(k * U / (k * k + R * b), rel=1e-4)


def test_locked_rotor_current_is_U_over_R():
    pp = PlantParams(J_motor_kgm2=1e15, current_limit_factor=100.0)
    pl = Plant(pp, 1e-3)
    for _ in range(500):  # 0.5 s = 18 armature time constants
        s = pl.step(BIG, BIG)
    assert abs(s.w_m1) < 1e-6
    assert s.i1 == pytest.approx(pp.voltage_limit_V / pp.R, rel=1e-4)


@pytest.mark.parametrize("comp", ["none", "bias", "cross"])
def test_energy_balance_closes_within_one_percent(comp):
    p = Params().replace(controller={"compensator": comp, "T1": 1.0, "T2": 1.0})
    tr = sim.simulate(p, n_steps=40_000)
    assert tr.energy_in > 100.0
    lhs = tr.energy_in
    rhs = tr.energy_lost + tr.energy_stored
    assert abs(lhs - rhs) / lhs < 0.01
    # and the sampled electrical power integrates to the same input energy
    e_sampled = np.sum(tr.u1 * tr.i1 + tr.u2 * tr.i2) * p.controller.Ts
    assert e_sampled == pytest.approx(lhs, rel=0.01)


def test_ideal_equals_none_on_a_separately_built_zero_gap_plant():
    """``ideal`` on the default (backlashed) drive is ``none`` on a plant built by hand with no gap.

    The reference run is a Python loop over a :class:`Plant` made from a copy of the default plant
    parameters with ``backlash_deg = 0`` (not through ``effective_plant``), driven by the ``none``
    board; the ideal run is the compiled batch path.  And the gap matters: ``none`` on the default
    plant differs, so a broken zeroing could not pass.
    """
    p = Params()
    assert p.plant.backlash_deg > 0.0
    n = 6000
    ideal = sim.simulate(p.replace(controller={"compensator": "ideal"}), n_steps=n)
    p_none = p.replace(controller={"compensator": "none"})
    board = sim.reference_board(p_none)
    plant = Plant(dataclasses.replace(p.plant, backlash_deg=0.0), p.controller.Ts, p.sim.substeps)
    bits = p.interface.load_encoder_bits
    cc = sim.guidance_counts(sim.guidance_angles(p, n), bits)
    s = plant.sample()
    phi_load, tau_g1 = np.empty(n), np.empty(n)
    for k in range(n):
        w1, w2 = board(int(cc[k]), encoders.absolute_counts(s.phi_load, bits))
        plant.hold(w1, w2)
        s = plant.sample()
        phi_load[k], tau_g1[k] = s.phi_load, s.tau_g1
        s = plant.step(w1, w2)
    np.testing.assert_array_equal(ideal.phi_load, phi_load)
    np.testing.assert_array_equal(ideal.tau_g1, tau_g1)
    backlashed = sim.simulate(p_none, n_steps=n)
    assert np.max(np.abs(backlashed.phi_load - phi_load)) > 10 * p.interface.load_lsb_rad


def test_gear_inside_its_gap_transmits_no_torque():
    p = m.pack_params(PlantParams())
    h = p[m.P_HALFGAP]
    rng = np.random.default_rng(1)
    for e in rng.uniform(-0.999 * h, 0.999 * h, 200):
        ed = rng.normal() * 1e-2
        assert m.gear_torque(e * p[m.P_N], ed * p[m.P_N], 0.0, 0.0, p) == 0.0
    # at contact it pushes, and it never pulls: separating fast gives zero, not a negative torque
    assert m.gear_torque((h + 1e-6) * p[m.P_N], 0.0, 0.0, 0.0, p) > 0.0
    assert m.gear_torque((h + 1e-9) * p[m.P_N], -10.0, 0.0, 0.0, p) == 0.0
    assert m.gear_torque(-(h + 1e-6) * p[m.P_N], 0.0, 0.0, 0.0, p) < 0.0
    assert m.gear_torque(-(h + 1e-9) * p[m.P_N], 10.0, 0.0, 0.0, p) == 0.0


def test_load_does_not_move_while_both_gears_are_in_the_gap():
    pp = PlantParams(backlash_deg=2.0)
    pl = Plant(pp, 1e-3)
    for _ in range(200):  # motors turn 0.2 s at 1 rad/s: 0.0005 rad at the output, gap is 0.0175 rad
        s = pl.step(1.0, -1.0)
    assert s.phi_load == 0.0 and s.w_load == 0.0
    assert s.phi_m1 > 0.1 and s.phi_m2 < -0.1


def _mirror(x):
    """Swap the channels and negate every signal (the energy accumulators stay)."""
    y = -x.copy()
    y[0:4], y[4:8] = -x[4:8], -x[0:4]
    y[m.X_EEL], y[m.X_ELOSS] = x[m.X_EEL], x[m.X_ELOSS]
    return y


def test_plant_equations_are_mirror_symmetric():
    """f(mirror(x), -w2, -w1) == mirror(f(x, w1, w2)) for random states, exactly."""
    p = m.pack_params(PlantParams())
    rng = np.random.default_rng(7)
    for _ in range(200):
        x = rng.normal(size=m.N_STATE) * np.array([50, 30, 2, 0.01 * p[m.P_N], 50, 30, 2,
                                                   0.01 * p[m.P_N], 0.002, 0.001, 0, 0])
        w1, w2 = rng.normal(size=2) * 5
        a = np.zeros(m.N_STATE)
        b = np.zeros(m.N_STATE)
        m.derivatives(x, w1, w2, p, a)
        m.derivatives(_mirror(x), -w2, -w1, p, b)
        np.testing.assert_allclose(b, _mirror(a), rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("comp, T1, T2", [("cross", 0.2, 0.6), ("bias", 0.0, 0.0), ("none", 0.0, 0.0)])
def test_swapping_the_channels_mirrors_the_result(comp, T1, T2):
    """Negated guidance with T1 <-> T2 swapped: channel 1 of the new run is minus channel 2 of the old.

    Not bit-exact in closed loop: the encoder's floor is not odd-symmetric, and
    the contact impacts amplify that sub-LSB difference for a while; compare RMS.
    """
    p = Params().replace(controller={"compensator": comp, "T1": T1, "T2": T2, "delta_deg": 0.01})
    q = p.replace(controller={"T1": T2, "T2": T1})
    n = 30_000
    g = sim.guidance_angles(p, n)
    a = sim.run_loop(p, sim.reference_board(p), n_steps=n, guidance=g)
    b = sim.run_loop(q, sim.reference_board(q), n_steps=n, guidance=-g)

    def rms(x):
        return float(np.sqrt(np.mean(x ** 2)))
    assert rms(b.tau_g1 + a.tau_g2) < 0.02 * rms(a.tau_g2)
    assert rms(b.tau_g2 + a.tau_g1) < 0.02 * rms(a.tau_g1)
    assert rms(b.phi_load + a.phi_load) < 1e-3 * rms(a.phi_load)
    # the unmirrored comparison differs (the test can tell the channels apart) for the asymmetric T
    if T1 != T2:
        assert rms(b.tau_g1 + a.tau_g1) > 0.05 * rms(a.tau_g1)


def test_batch_and_python_loop_agree_bit_for_bit():
    p = Params().replace(controller={"compensator": "cross", "T1": 0.4, "T2": 0.3})
    a = sim.simulate(p, n_steps=5000)
    b = sim.run_loop(p, sim.reference_board(p), n_steps=5000)
    for name in sim.SIGNALS:
        np.testing.assert_array_equal(a.data[name], b.data[name])


def test_a_scenario_does_not_depend_on_its_batch():
    """A trace is the same alone, in the middle of a batch and in a batch split into groups and threads."""
    p = Params().replace(controller={"compensator": "cross", "T1": 0.4, "T2": 0.3})
    others = [Params().replace(controller={"compensator": c}, plant={"backlash_deg": b})
              for c, b in (("none", 0.5), ("bias", 2.0), ("ideal", 1.0), ("cross", 3.0))]
    n = 3000
    alone = sim.simulate_batch([p], n_steps=n)[0]
    batch = others[:2] + [p] + others[2:]
    mixed = sim.simulate_batch(batch, n_steps=n)[2]
    grouped = sim.simulate_batch(batch, n_steps=n, max_bytes=2 * n * len(sim.SIGNALS) * 8)[2]
    for name in sim.SIGNALS:
        np.testing.assert_array_equal(alone.data[name], mixed.data[name])
        np.testing.assert_array_equal(alone.data[name], grouped.data[name])
    assert not np.array_equal(alone.phi_load, sim.simulate_batch(batch, n_steps=n)[3].phi_load)


def test_plant_refuses_bad_input():
    with pytest.raises(ValueError, match="Ts"):
        Plant(PlantParams(), 0.0)
    pl = Plant(PlantParams(), 1e-3)
    with pytest.raises(ValueError, match="finite"):
        pl.step(math.nan, 0.0)
