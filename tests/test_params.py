"""Parameters: defaults derived as documented, TOML round trip, invalid values refused by name."""
import math

import pytest

from hil.params import Params


def test_derived_motor_values_follow_documented_formulas():
    pp = Params().plant
    U, I, P = 440.0, 115.0, 45e3
    w = 750 * 2 * math.pi / 60
    R = 0.5 * (U * I - P) / I ** 2
    assert pp.R == pytest.approx(R)
    assert pp.k == pytest.approx((U - I * R) / w)
    assert pp.b_motor * w ** 2 == pytest.approx(0.5 * (U * I - P))
    assert pp.L == pytest.approx(0.028 * R)
    # rated point: electromagnetic power minus viscous loss equals rated power
    assert pp.k * I * w - pp.b_motor * w ** 2 == pytest.approx(P)
    # locked-rotor resonance of the load on both gears is 3 Hz
    assert math.sqrt(2 * pp.c_gear / pp.J_load_kgm2) / (2 * math.pi) == pytest.approx(3.0)


def test_toml_round_trip(tmp_path):
    p = Params().replace(controller={"compensator": "bias", "delta_deg": 0.011}, plant={"backlash_deg": 0.03})
    f = tmp_path / "p.toml"
    p.dump(f)
    assert Params.load(f) == p


def test_toml_int_for_float_is_accepted():
    assert Params.loads("[plant]\nJ_load_kgm2 = 5000000\n").plant.J_load_kgm2 == 5e6


@pytest.mark.parametrize("text, name", [
    ("[plant]\nJ_motor_kgm2 = -1.0\n", "plant.J_motor_kgm2"),
    ("[plant]\nJ_load_kgm2 = 0.0\n", "plant.J_load_kgm2"),
    ("[plant]\nbacklash_deg = nan\n", "backlash_deg"),
    ("[controller]\nT1 = -0.1\n", "controller.T1"),
    ("[controller]\ndelta_deg = -0.01\n", "controller.delta_deg"),
    ("[controller]\nTs = 0.0\n", "controller.Ts"),
    ("[controller]\ncompensator = \"magic\"\n", "controller.compensator"),
    ("[plant]\nno_such_thing = 1.0\n", "plant.no_such_thing"),
    ("[nonsense]\nx = 1\n", "nonsense"),
    ("[guidance]\nomega_rad_s = \"fast\"\n", "guidance.omega_rad_s"),
    ("[interface]\nload_encoder_bits = 40\n", "interface.load_encoder_bits"),
])
def test_invalid_parameters_are_refused_with_their_name(text, name):
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        Params.loads(text)


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        Params.load(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant\n")
    with pytest.raises(ValueError, match="not valid TOML"):
        Params.load(bad)


def test_watchdog_periods_come_from_the_parameters():
    import can

    from hil.bench.board_node import BoardNode
    from hil.bench.plant_node import PlantNode
    p = Params.loads("[watchdog]\nboard_periods = 7\nplant_periods = 0\nplant_recover = 3\n")
    bus = can.Bus(interface="virtual", channel="test-watchdog-params")
    try:
        b = BoardNode(bus, p)
        pl = PlantNode(bus, p)
        assert (b.watchdog_periods, b.recover_periods) == (7, 5)
        assert (pl.watchdog_periods, pl.recover_periods) == (0, 3)
        assert BoardNode(bus, p, watchdog_periods=2).watchdog_periods == 2   # explicit argument wins
    finally:
        bus.shutdown()
    with pytest.raises(ValueError, match=r"watchdog\.board_recover"):
        Params.loads("[watchdog]\nboard_recover = 0\n")


# ---------------------------------------------------------------- bounds (issue 13 item 7)
import dataclasses  # noqa: E402
import random  # noqa: E402
import re  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from hil.params import BOUNDS, CROSS_CHECKS, SECTIONS  # noqa: E402

DOC = Path(__file__).resolve().parents[1] / "docs" / "parameters.md"


def _numeric_fields():
    p = Params()
    for sec in SECTIONS:
        for f in dataclasses.fields(getattr(p, sec)):
            v = getattr(getattr(p, sec), f.name)
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                yield f"{sec}.{f.name}", v


def test_every_numeric_parameter_has_a_bound_and_the_defaults_are_inside():
    names = dict(_numeric_fields())
    assert set(names) <= set(BOUNDS), f"parameters without bounds: {sorted(set(names) - set(BOUNDS))}"
    for name, v in names.items():
        assert BOUNDS[name].holds(v), name
        assert BOUNDS[name].why


def test_the_docs_table_is_the_bounds_table():
    rows = {}
    for line in DOC.read_text().splitlines():
        m = re.match(r"^\| `(\w+\.\w+)` \| ([\[(][^|]*\]) \| ([^|]*) \| ([^|]*) \|$", line)
        if m:
            rows[m.group(1)] = (m.group(2), m.group(3).strip(), m.group(4).strip())
    assert set(rows) == set(BOUNDS)
    for name, b in BOUNDS.items():
        assert rows[name] == (b.interval(), b.unit, b.why), name
    text = DOC.read_text()
    for _names, rule, why, _v, _l in CROSS_CHECKS:
        assert f"| {rule} | | {why} |" in text, rule


@pytest.mark.parametrize("name", sorted(BOUNDS))
@pytest.mark.parametrize("value", ["1e300", "-1e300", "nan", "inf", "-inf"])
def test_huge_nan_and_inf_are_refused_by_name(name, value):
    sec, field_name = name.split(".")
    with pytest.raises(ValueError, match=re.escape(name)) as e:
        Params.loads(f"[{sec}]\n{field_name} = {value}\n")
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("text, name", [
    ("[guidance]\namplitude_deg = 1e300\n", "guidance.amplitude_deg"),            # was ZeroDivisionError
    ("[plant]\nn_rated_rpm = 1e300\n", "plant.n_rated_rpm"),                       # was OverflowError
    ("[guidance]\namplitude_deg = 50000.0\n", "guidance.amplitude_deg"),           # demo: was struct.error
    ("[guidance]\namplitude_deg = 1000.0\n[interface]\nload_encoder_bits = 30\n", "interface.load_encoder_bits"),
    ("[plant]\ngear_resonance_hz = 900.0\n", "plant.gear_resonance_hz"),            # RK4 unstable
    ("[plant]\ncopper_loss_share = 0.001\n", "plant.copper_loss_share"),
    ("[controller]\nKv = 900.0\n", "controller.Kv"),
    ("[guidance]\nomega_rad_s = 1e-5\n", "guidance.omega_rad_s"),                   # 2.5e9 cycles
    ("[guidance]\nomega_rad_s = 1e300\n", "guidance.omega_rad_s"),                  # was 'n_steps must be >= 1'
])
def test_issue_examples_and_cross_checks_are_refused_by_name(text, name):
    with pytest.raises(ValueError, match=re.escape(name)):
        Params.loads(text)


def test_replace_refuses_unknown_names_by_name():
    with pytest.raises(ValueError, match=r"unknown parameter controller\.no_such"):     # was a TypeError
        Params().replace(controller={"no_such": 1.0})


def test_binary_and_odd_parameter_files_name_the_file(tmp_path):
    b = tmp_path / "binary.toml"
    b.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(ValueError, match=r"binary\.toml is not a UTF-8 text \(TOML\) file"):
        Params.load(b)
    z = tmp_path / "nul.toml"
    z.write_bytes(b"[plant]\x00\n")
    with pytest.raises(ValueError, match=r"nul\.toml is not a text \(TOML\) file"):
        Params.load(z)
    with pytest.raises(ValueError, match="is not a regular file"):
        Params.load(tmp_path)
    v = tmp_path / "range.toml"
    v.write_text("[plant]\nn_rated_rpm = 1e300\n")
    with pytest.raises(ValueError, match=r"range\.toml: parameter plant\.n_rated_rpm"):
        Params.load(v)


def _draw(rng, b):
    if isinstance(b.lo, int) and isinstance(b.hi, int):
        return rng.randint(b.lo, b.hi)
    if b.lo > 0 and b.hi / b.lo > 100:
        return math.exp(rng.uniform(math.log(b.lo), math.log(b.hi)))
    if b.lo == 0 and b.hi > 0.1:
        return rng.choice([0.0, math.exp(rng.uniform(math.log(b.hi * 1e-6), math.log(b.hi)))])
    return rng.uniform(b.lo, b.hi) or b.hi


def test_in_range_parameters_simulate_finite():
    """Random in-range sets (1-3 values changed) that pass every check give finite traces.

    25 sets by default; ``HIL_PARAM_SAMPLES=N`` runs N (docs/parameters.md quotes a 1000-set run)."""
    import os

    from hil.sim.loop import simulate
    rng = random.Random(int(os.environ.get("HIL_PARAM_SEED", "11")))
    names = [k for k, _ in _numeric_fields() if not k.startswith("watchdog")]
    ran = 0
    while ran < int(os.environ.get("HIL_PARAM_SAMPLES", "25")):
        upd: dict = {}
        for n in rng.sample(names, rng.randint(1, 3)):
            sec, f = n.split(".")
            upd.setdefault(sec, {})[f] = _draw(rng, BOUNDS[n])
        try:
            p = Params().replace(**upd)
        except ValueError:
            continue
        ran += 1
        tr = simulate(p, n_steps=min(2000, int(p.guidance.duration_s / p.controller.Ts)))
        for k, v in tr.as_columns().items():
            assert np.all(np.isfinite(v)), (upd, k)


@pytest.mark.parametrize("text, name", [
    ("[guidance]\nperiods = 1e-300\nsteady_periods = 1e-300\n", "guidance.periods"),      # was 'n_steps must be >= 1'
    ("[guidance]\nperiods = 1.0\nsteady_periods = 1e-6\n", "guidance.steady_periods"),    # was an empty-window error
])
def test_runs_and_metrics_windows_too_short_to_measure_are_refused(text, name):
    with pytest.raises(ValueError, match=re.escape(name)):
        Params.loads(text)
