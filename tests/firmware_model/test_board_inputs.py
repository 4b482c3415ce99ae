"""Inputs of the integer board: numpy integers are converted, non-integers refused (issue 13 item 11),
and the float reference and the integer model take the same side at exactly half a turn."""
import math
import random

import numpy as np
import pytest

from firmware_model.board_q import board_init, board_step
from firmware_model.fixedpoint import as_int
from firmware_model.reference import controller_step
from hil.equiv.equivalence import compile_params, reference_for
from hil.params import Params


@pytest.fixture(scope="module", params=["none", "bias", "cross"])
def board(request):
    p = Params().replace(controller={"compensator": request.param})
    return p, compile_params(p)[0]


@pytest.mark.parametrize("np_type", [np.int32, np.int64, np.uint32, np.int16])
def test_numpy_integer_inputs_give_the_python_int_result(board, np_type):
    _, k = board
    rng = random.Random(7)
    info = np.iinfo(np_type)
    for _ in range(300):
        c = rng.randint(max(info.min, -2 ** 31), min(info.max, 2 ** 31 - 1))
        l = rng.randint(0, min(info.max, (1 << k.bits) - 1))
        a, b = board_init(k), board_init(k)
        for _ in range(3):      # a few steps: the states must stay Python ints too
            want = board_step(a, k, c, l)
            got = board_step(b, k, np_type(c), np_type(l))
            assert got == want
            assert type(got[0]) is int and type(got[1]) is int
            assert type(b.x_acc) is int and type(b.theta) is int


def test_issue_example_int32_no_longer_wraps():
    p = Params().replace(controller={"compensator": "cross"})
    k = compile_params(p)[0]
    c, l = 1132903364, 8558696
    assert board_step(board_init(k), k, np.int32(c), np.int32(l)) == board_step(board_init(k), k, c, l)


@pytest.mark.parametrize("bad", [1.0, 2.5, np.float64(3.0), "12", None, 1 + 0j])
def test_non_integer_inputs_are_refused_by_name(board, bad):
    _, k = board
    with pytest.raises(TypeError, match="phi_c_counts"):
        board_step(board_init(k), k, bad, 0)
    with pytest.raises(TypeError, match="phi_l_counts"):
        board_step(board_init(k), k, 0, bad)


def test_non_integer_input_message_names_the_argument_exactly(board):
    _, k = board
    with pytest.raises(TypeError, match=r"^board_step phi_c_counts must be an integer, got float 2\.5$"):
        board_step(board_init(k), k, 2.5, 0)
    with pytest.raises(TypeError, match=r"^board_step phi_l_counts must be an integer, got NoneType None$"):
        board_step(board_init(k), k, 0, None)


def test_as_int_contract():
    assert as_int(np.int32(-5), "x") == -5 and type(as_int(np.int32(-5), "x")) is int
    assert as_int(np.uint64(2 ** 63), "x") == 2 ** 63          # no wrap: the value is kept, range checks follow
    with pytest.raises(TypeError, match=r"^x must be an integer, got float 1\.5$"):
        as_int(1.5, "x")


# ---------------------------------------------------------------- the half-turn tie, float vs integer
def _half_turn_cases(bits):
    M, H = 1 << bits, 1 << (bits - 1)
    cases = [(H, 0), (-H, 0), (0, H), (H + 5 * M, 0), (-H - 7 * M, 0), (H + 3, 3), (2 ** 31 - 1, (2 ** 31 - 1 - H) % M),
             (-2 ** 31 + H, 0), (H - 1 + M, M - 1)]
    rng = random.Random(3)
    for _ in range(2000):
        l = rng.randrange(M)
        turns = rng.randint(-(2 ** 31 // M) + 1, 2 ** 31 // M - 2)
        cases.append((turns * M + l + H if rng.random() < 0.5 else turns * M + l - H, l))
    assert all((c - l) % M == H for c, l in cases)
    return [(c, l) for c, l in cases if -2 ** 31 <= c < 2 ** 31 and 0 <= l < M]


@pytest.mark.parametrize("bits", [8, 16, 24, 30])
def test_float_takes_the_tie_side_with_the_shadows_unwrapped_load_count(bits):
    """The equivalence check and the bench shadow feed l unwrapped next to c: (c - theta) * lsb."""
    p = Params().replace(interface={"load_encoder_bits": bits}, controller={"compensator": "none"})
    k = compile_params(p)[0]
    lsb = p.interface.load_lsb_rad
    for c, l in _half_turn_cases(bits):
        st = board_init(k)
        board_step(st, k, c, l)
        th = controller_step(c * lsb, (c - st.theta) * lsb, 0.0, 0.0, 0.0, 0, 0.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1e9)[5]
        assert th == pytest.approx(-math.pi, abs=lsb * 1e-3), (bits, c, l, th)


@pytest.mark.parametrize("bits", [8, 16, 24, 30])
def test_float_and_integer_take_the_same_side_at_half_a_turn(bits):
    p = Params().replace(interface={"load_encoder_bits": bits}, controller={"compensator": "none"})
    k = compile_params(p)[0]
    lsb = p.interface.load_lsb_rad
    for c, l in _half_turn_cases(bits):
        st = board_init(k)
        ref = reference_for(p)
        for _ in range(2):
            w_int = board_step(st, k, c, l)
            # the float reference gets what the shadow gives it: multi-turn guidance and the raw encoder count
            w_flt = ref.step(c * lsb, l * lsb)
            assert st.theta == -(1 << (bits - 1)), (c, l)             # the integer tie: -2^(b-1)
            assert ref.theta == pytest.approx(-math.pi, abs=lsb * 1e-3), (bits, c, l, ref.theta)
            assert w_int[0] < 0 and w_flt[0] < 0 and w_int[1] < 0 and w_flt[1] < 0, (c, l, w_int, w_flt)


@pytest.mark.parametrize("bits", [8, 24, 30])
def test_float_wrap_is_unchanged_away_from_the_tie(bits):
    """One count either side of the tie keeps its side, also at the int32 guidance limit."""
    lsb = 2 * math.pi / (1 << bits)
    H, M = 1 << (bits - 1), 1 << bits
    top = 2 ** 31 // M - 1
    args = (0.0, 0.0, 0.0, 0, 0.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1e9)
    for turns in (0, 5, -7, top, -top):
        th = controller_step((turns * M + H - 1) * lsb, 0.0, *args)[5]
        assert th == pytest.approx(math.pi - lsb, abs=lsb * 1e-3)
        th = controller_step((turns * M - H + 1) * lsb, 0.0, *args)[5]
        assert th == pytest.approx(-math.pi + lsb, abs=lsb * 1e-3)
    for d in np.linspace(-20, 20, 1001):
        th = controller_step(float(d), 0.0, *args)[5]
        assert -math.pi <= th < math.pi
        assert th == pytest.approx(d - 2 * math.pi * math.floor((d + math.pi) / (2 * math.pi)), abs=1e-12)
