"""The SIMD batch kernel ("vec", scenarios side by side) against the scalar one: bit for bit,
for any batch size, lane grouping, thread count and substeps (issue 16, kernel throughput)."""
import numpy as np
import pytest

from hil.params import Params
from hil.sim import loop as sim
from virtual_plant import model as m

N = 2500   # 2.5 s at a fast guidance (w = 2 rad/s): two reversals of the load


def _scenarios(base):
    out = []
    for comp, kw in (("none", {}), ("ideal", {}), ("bias", {"delta_deg": 0.004}), ("cross", {"T1": 0.2, "T2": 0.2}),
                     ("cross", {"T1": 1.0, "T2": 0.5}), ("fade", {})):
        for plant in ({}, {"backlash_deg": 0.034, "Ks_A_per_rad_s": 60.0}, {"coulomb_Nm": 2e4, "J_load_kgm2": 2e6}):
            try:
                out.append(base.replace(controller={"compensator": comp, **kw}, plant=plant))
            except ValueError:      # a compensator this checkout does not have
                pass
    return out


def _same(a, b):
    return all(np.array_equal(a.data[c], b.data[c]) for c in a.data) and \
        (a.energy_in, a.energy_lost, a.energy_stored) == (b.energy_in, b.energy_lost, b.energy_stored)


@pytest.fixture(scope="module")
def base():
    return Params().replace(guidance={"omega_rad_s": 2.0})


@pytest.mark.parametrize("threads,substeps", [(1, 1), (2, 1), (1, 2)])
def test_vec_kernel_is_bit_identical_to_the_scalar_kernel(base, threads, substeps):
    scs = [s.replace(sim={"substeps": substeps}) for s in _scenarios(base)]
    assert len(scs) > m.LANES and len(scs) % m.LANES, "the batch must fill one group and leave a padded one"
    vec = sim.simulate_batch(scs, n_steps=N, kernel="vec", threads=threads)
    ref = sim.simulate_batch(scs, n_steps=N, kernel="scalar", threads=1)
    assert all(_same(a, b) for a, b in zip(vec, ref))
    assert np.ptp(ref[0].w_load) > 0 and np.any(ref[0].w_load > 0) and np.any(ref[0].w_load < 0)


def test_a_scenario_does_not_depend_on_its_lane_neighbours(base):
    scs = _scenarios(base)
    alone = sim.simulate_batch(scs[5:6], n_steps=N)[0]
    rev = sim.simulate_batch(scs[::-1], n_steps=N)
    assert _same(alone, rev[len(scs) - 1 - 5])


def test_vec_kernel_equals_the_python_loop(base):
    p = _scenarios(base)[3]
    ref = sim.run_loop(p, sim.reference_board(p), n_steps=N)
    assert _same(sim.simulate_batch([p], n_steps=N)[0], ref)


def test_unknown_kernel_is_refused(base):
    with pytest.raises(ValueError, match="kernel"):
        sim.simulate_batch([base], n_steps=10, kernel="simd")
