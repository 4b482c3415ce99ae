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
