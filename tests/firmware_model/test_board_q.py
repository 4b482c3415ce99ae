"""Integer board: compile (formats, refusals), lag exactness, wrap, saturation counters, hand-computed steps."""
from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path

import pytest

from firmware_model import board_q as bq
from firmware_model.board_q import (LagStateQ, board_init, board_reset, board_step, compile_board,
                                    lag_step_q31)
from firmware_model.design import COMP_BIAS, COMP_CROSS, COMP_NONE, ControllerDesign
from hil.params import SPEED_WORD_FULLSCALE, SPEED_WORD_MAX, Params

P = Params()
N = P.plant.gear_ratio
W_RATED = P.plant.omega_rated
BITS = P.interface.load_encoder_bits


def make(**design):
    d = dataclasses.replace(P.controller, **design)
    return compile_board(d, N, W_RATED, BITS, speed_word_fullscale=SPEED_WORD_FULLSCALE,
                         speed_word_max=SPEED_WORD_MAX)


def forged(**values):
    """A ControllerDesign carrying values its own validation would refuse (compile must refuse them too)."""
    d = ControllerDesign()
    for k, v in values.items():
        object.__setattr__(d, k, v)
    return d


# ------------------------------------------------------------------ compile
def test_wire_defaults_equal_hil_params():
    assert bq.Q15_ONE == SPEED_WORD_FULLSCALE and bq.Q15_MAX == SPEED_WORD_MAX


def test_default_formats_and_realised_values():
    k, rep = make()
    # half a turn (2^23) + x_max (174757 counts) must fit q31 in A = counts * 2^F: F = 7, not 8
    assert k.frac == 7
    assert (1 << (BITS - 1)) * 2 ** 8 + 174757 * 2 ** 8 > 2 ** 31 - 1
    # the output gain is N Kv * (2 pi / 2^24) rad/count / (omega_rated / 2^15) = 0.1875 words/count: exact
    assert k.gain_q / 2 ** k.gain_shift * 2 ** k.frac == 0.1875
    assert rep["Ti"].realised == pytest.approx(2.0, rel=1e-9)
    assert rep["T1"].realised == pytest.approx(0.2, rel=1e-6)
    assert abs(rep["delta"].abs_error) <= 0.5 / 2 ** k.frac
    # x_max = omega_max/(N Kv) with omega_max = the clip speed 32767/32768 omega_rated
    omega_max = SPEED_WORD_MAX / SPEED_WORD_FULLSCALE * W_RATED
    assert rep["x_max"].requested == pytest.approx(omega_max / (N * 3.0) * 2 ** BITS / (2 * math.pi))
    assert len(rep.lines()) > 8


def test_unity_lag_T0_is_exact():
    k, rep = make(T1=0.0)
    assert k.a1_q == 1 << k.a1_shift
    assert rep["T1"].realised == 0.0


@pytest.mark.parametrize("field,value,needle", [
    ("T1", -0.1, "T1"), ("T2", -1.0, "T2"), ("Ts", 0.0, "Ts"), ("Ts", -1e-3, "Ts"), ("Ti", 0.0, "Ti"),
    ("Kv", float("nan"), "Kv"), ("delta_deg", -0.01, "delta_deg")])
def test_invalid_design_values_are_refused_naming_them(field, value, needle):
    with pytest.raises(ValueError, match=needle):
        compile_board(forged(**{field: value}), N, W_RATED, BITS)


@pytest.mark.parametrize("design,needle", [
    (dict(Ti=1e12), r"Ts/Ti.*q31 / 2\^SX"),                      # ki = 1e-15: no q31 coefficient holds it
    (dict(T1=1e9), r"a1.*q31 / 2\^SL"),                          # a1 = 1e-12
    (dict(Kv=1e-6), r"x_max.*q31"),                              # integrator clamp of many turns
])
def test_coefficients_that_do_not_fit_are_refused_naming_value_and_format(design, needle):
    with pytest.raises(ValueError, match=needle):
        make(**design)


def test_angle_format_that_does_not_fit_q31_is_refused():
    # 30-bit encoder: half a turn is 2^29 counts; + 1000 deg of bias no longer fits q31 even with F = 0
    d = dataclasses.replace(P.controller, compensator="bias", delta_deg=1000.0)
    with pytest.raises(ValueError, match=r"largest angle signal.*q31"):
        compile_board(d, N, W_RATED, 30)
    k, _ = compile_board(dataclasses.replace(d, delta_deg=100.0), N, W_RATED, 30)
    assert k.frac == 1          # (2^29 + x_max + 100 deg) * 2 still fits q31


@pytest.mark.parametrize("args,needle", [((0.0, W_RATED, BITS), "gear_ratio"), ((N, -1.0, BITS), "omega_rated"),
                                         ((N, W_RATED, 31), "load_encoder_bits"),
                                         ((N, W_RATED, 24.0), "load_encoder_bits")])
def test_invalid_interface_values_are_refused(args, needle):
    with pytest.raises(ValueError, match=needle):
        compile_board(ControllerDesign(), *args)


def test_speed_word_scaling_must_fit_int16():
    with pytest.raises(ValueError, match="speed_word_max"):
        compile_board(ControllerDesign(), N, W_RATED, BITS, speed_word_max=40000)


# ------------------------------------------------------------------ the lag
@pytest.mark.parametrize("T", [0.2, 0.05, 2.0, 0.0])
@pytest.mark.parametrize("target", [1, 7, 1000, -1, -999, 1 << 29, -(1 << 29), 0])
def test_lag_reaches_a_constant_input_exactly_from_both_sides(T, target):
    k, _ = make(T1=T)
    for start in (target - 5000, target + 5000, target - 1, target + 1):
        s = LagStateQ()
        # settle at the start value first (from 0), then step to the target
        for x in (start, target):
            prev = None
            for i in range(40000 if T <= 0.2 else 400000):
                y = lag_step_q31(s, k.a1_q, k.a1_shift, x)
                assert s.sat_e == 0 and s.sat_acc == 0
                if prev is not None:             # monotone, never past the input
                    assert (prev <= y <= x) or (prev >= y >= x)
                prev = y
                if y == x:
                    break
            assert y == x, (T, start, x, y)
        # and it stays there
        for _ in range(100):
            assert lag_step_q31(s, k.a1_q, k.a1_shift, target) == target


def test_plain_shift_lag_would_stall_short_of_its_input():
    """The contrast the issue names: y += (x - y) >> k stalls up to 2^k LSB short (here k = 8)."""
    y, x = 0, 200
    for _ in range(10000):
        y += (x - y) >> 8
    assert y == 0          # never moves: (200 - 0) >> 8 == 0
    s = LagStateQ()
    for _ in range(10000):
        yq = lag_step_q31(s, 1, 8, x)          # the same a = 2^-8 in the accumulator form
    assert yq == x


# ------------------------------------------------------------------ steps computed by hand
def test_first_steps_by_hand_mode_none():
    k, _ = make(compensator="none")
    st = board_init(k)
    # x = 0: v = theta = 1000 counts, w = round half up(0.1875 * 1000) = round(187.5) = 188
    assert board_step(st, k, 1000, 0) == (188, 188)
    # x = Ts/Ti * 1000 = 0.5 counts; v = -1000 + 0.5 = -999.5; w = -187.40625 -> -187
    assert board_step(st, k, -1000, 0) == (-187, -187)
    assert st.theta == -1000 and st.v == -999 * 128 - 64


def test_bias_mode_by_hand():
    k, rep = make(compensator="bias")
    st = board_init(k)
    d = k.delta_q / 2 ** k.frac                # 932.0703125 counts
    w1, w2 = board_step(st, k, 0, 0)
    assert (w1, w2) == (math.floor(0.1875 * d + 0.5), math.floor(-0.1875 * d + 0.5))   # (175, -175)


def test_cross_mode_first_step_by_hand():
    k, _ = make()
    st = board_init(k)
    a = k.a1_q / 2 ** k.a1_shift
    # v = 1000 counts > 0: p = 1000, n = 0; y2 = a * 1000 (rounded to A), y1 = 0
    y2 = math.floor(a * 1000 * 128 + 0.5) / 128
    w1, w2 = board_step(st, k, 1000, 0)
    assert w1 == 188 and w2 == math.floor(0.1875 * y2 + 0.5)


def test_wrap_multi_turn_and_encoder_range():
    k, _ = make(compensator="none")
    m = 1 << BITS
    cases = [(5 * m + 100, 0, 100), (-3 * m - 100, 0, -100), (0, m - 1, 1), (m // 2, 0, -(m // 2)),
             (m // 2 - 1, 0, m // 2 - 1), (2 ** 31 - 1, 0, (2 ** 31 - 1) % m - (m if (2 ** 31 - 1) % m >= m // 2 else 0)),
             (-2 ** 31, m - 1, 1)]
    for c, l, theta in cases:
        st = board_init(k)
        board_step(st, k, c, l)
        assert st.theta == theta, (c, l)
        assert st.counters()["phi_l"] == 0 and st.counters()["phi_c"] == 0


@pytest.mark.parametrize("c,l,name", [(0, -1, "phi_l"), (0, 1 << BITS, "phi_l"), (0, -2 ** 31, "phi_l"),
                                      (2 ** 40, 0, "phi_c"), (-2 ** 40, 0, "phi_c")])
def test_out_of_range_inputs_saturate_and_count(c, l, name):
    k, _ = make()
    st = board_init(k)
    board_step(st, k, c, l)
    assert st.counters()[name] == 1
    assert sum(st.counters().values()) >= 1


def test_output_clip_and_integrator_clamp_count():
    k, _ = make(compensator="none")
    st = board_init(k)
    big = 1 << (BITS - 2)                      # a quarter turn of error: far beyond the speed limit
    for _ in range(5000):
        w1, w2 = board_step(st, k, big, 0)
    assert (w1, w2) == (SPEED_WORD_MAX, SPEED_WORD_MAX)
    c = st.counters()
    assert c["w1"] == 5000 and c["w2"] == 5000
    assert c["x"] > 0 and st.x_acc == k.x_max_q
    board_reset(st)
    assert sum(st.counters().values()) == 0 and st.x_acc == 0
    for _ in range(100):
        board_step(st, k, -big, 0)
    assert st.w1 == -SPEED_WORD_MAX and st.counters()["w1"] == 100


def test_modes_cover_the_design_codes():
    assert make(compensator="none")[0].mode == COMP_NONE
    assert make(compensator="ideal")[0].mode == COMP_NONE
    assert make(compensator="bias")[0].mode == COMP_BIAS
    assert make()[0].mode == COMP_CROSS


# ------------------------------------------------------------------ the step path's imports and operators
STEP_MODULES = ["firmware_model/fixedpoint.py", "firmware_model/board_q.py"]
STEP_FUNCS = {"board_step", "board_init", "board_reset", "lag_step_q31", "lag_init_q31"}


@pytest.mark.parametrize("path", STEP_MODULES)
def test_step_path_imports_only_the_stdlib_and_uses_no_float_or_true_division(path):
    src = Path(__file__).resolve().parents[2] / path
    tree = ast.parse(src.read_text())
    for node in tree.body:                          # module-level imports
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            names = [node.module or ""]
        else:
            continue
        for nm in names:
            assert nm.split(".")[0] in ("__future__", "dataclasses", "") or node.level > 0 \
                if isinstance(node, ast.ImportFrom) else nm in ("dataclasses",), nm
    funcs = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)
             and (n.name in STEP_FUNCS or path.endswith("fixedpoint.py"))]
    assert funcs
    for f in funcs:
        for n in ast.walk(f):
            assert not (isinstance(n, ast.BinOp) and isinstance(n.op, ast.Div)), (f.name, "true division")
            assert not (isinstance(n, ast.Constant) and isinstance(n.value, float)), (f.name, "float literal")
            assert not (isinstance(n, ast.Name) and n.id in ("float", "math", "round")), (f.name, n.id)
            assert not (isinstance(n, ast.Import) or isinstance(n, ast.ImportFrom)), (f.name, "import")
