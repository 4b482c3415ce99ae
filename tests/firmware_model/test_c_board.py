"""The C board (firmware_model/c) against the integer model, bit for bit, three ways: golden vectors,
>= 10^6 random steps per compensator on hypothesis-drawn designs, and the closed loop.

Every comparison covers the outputs, every state and every saturation counter.  The same file runs
again under ASan + UBSan (tests/firmware_model/test_c_sanitize.py sets BACKLASH_C_VARIANT=sanitize).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings, strategies as st

from firmware_model import board_q as q
from firmware_model import c_board as cb
from firmware_model import c_build
from firmware_model.board_q_vec import batch_init, batch_step
from firmware_model.design import ControllerDesign
from hil.equiv import vectors as vx
from hil.equiv.equivalence import compile_params
from hil.params import Params

pytestmark = pytest.mark.needs("cc")

I32_MIN, I32_MAX = -(1 << 31), (1 << 31) - 1
I64_MIN, I64_MAX = -(1 << 63), (1 << 63) - 1
OMEGA_RATED = 750 * 2 * math.pi / 60
SIGNALS = ("w1", "w2", "theta", "v", "th1", "th2", "x_acc", "acc1", "y1", "acc2", "y2")


def _coeffs(comp: str) -> q.BoardCoeffs:
    return compile_params(Params().replace(controller={"compensator": comp}))[0]


def _scalar_row(s) -> list[int]:
    """The signals, states and counters of a board_q state, in c_board.TRACE_COLUMNS order."""
    return [s.w1, s.w2, s.theta, s.v, s.th1, s.th2, s.x_acc, s.lag1.acc, s.lag1.y, s.lag2.acc, s.lag2.y,
            *s.counters().values()]


def test_variant_under_test_is_the_one_loaded():
    path = cb.library_path()
    assert f"board-{cb.variant()}-" in path
    if cb.variant() == "sanitize":
        assert c_build.asan_loaded()


def test_trace_columns_match_the_state_attributes():
    assert cb.TRACE_COLUMNS[:len(SIGNALS)] == SIGNALS
    assert [c[4:] for c in cb.TRACE_COLUMNS[len(SIGNALS):]] == list(q.COUNTERS)


# ------------------------------------------------------------------ 1. golden vectors
@pytest.fixture(scope="module")
def golden():
    return vx.golden_vectors(Params(), "quick")


def test_golden_vectors_replay_bit_exact(golden):
    cols = cb.run_case(vx.coeffs_from(golden["boards"][0]), [0, 1], [0, 1])
    assert set(vx.COLUMNS) <= set(cols)           # replay skips absent columns: none may be absent
    assert vx.replay(golden, cb.run_case) == []


def test_golden_replay_detects_a_one_lsb_difference(golden):
    import copy
    bad = copy.deepcopy(golden)
    bad["boards"][2]["cases"][0]["columns"]["acc2"][700] += 1
    out = vx.replay(bad, cb.run_case)
    assert len(out) == 1 and "column acc2 first differs at k=700" in out[0]


def test_golden_vectors_with_the_portable_checked_add(golden):
    """-DFIXEDPOINT_PORTABLE: the C99 comparison form of the saturating q63 add instead of the builtin."""
    path = c_build.build_shared(cb.SOURCES, ("-DFIXEDPOINT_PORTABLE", *cb.variant_flags()), cb.INCLUDE_DIRS,
                                name="board-portable-" + cb.variant())
    runner = cb.CBoard(path)
    assert vx.replay(golden, runner.run_case) == []


# ------------------------------------------------------------------ 2. random steps
designs = st.builds(
    dict, Kv=st.floats(0.5, 20), Ti=st.floats(0.05, 100), T1=st.one_of(st.just(0.0), st.floats(0.002, 5)),
    T2=st.one_of(st.just(0.0), st.floats(0.002, 5)), delta_deg=st.floats(0, 1),
    Ts=st.sampled_from([2.5e-4, 1e-3, 5e-3]), v_f_deg=st.floats(0.001, 90),
    T_f=st.one_of(st.just(0.0), st.floats(0.002, 5)), r_f=st.floats(0, 1), T_E=st.floats(0.002, 100))


def _compile(design: dict, comp: str, bits: int, N: float) -> q.BoardCoeffs:
    try:
        return q.compile_board(ControllerDesign(compensator=comp, **design), N, OMEGA_RATED, bits)[0]
    except ValueError:
        assume(False)


def _inputs(rng: np.random.Generator, bits: int, n: int, B: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, B) int64 inputs: normal operation, huge errors, values at and beyond every range limit,
    guidance wrapping around int32; a different mix in every column."""
    M, H = 1 << bits, 1 << (bits - 1)
    kind = rng.integers(0, 4, B)
    flips = rng.random((n, B)) < 0.02
    sign = np.where(np.cumsum(flips, axis=0) % 2 == 0, 1, -1)
    theta = np.clip(np.cumsum(sign * rng.integers(0, 2 + M // 64, (n, B)), axis=0), -H, H)
    base = rng.integers(I32_MIN, I32_MAX, B)
    c = base + np.cumsum(rng.integers(-M // 8, M // 8 + 1, (n, B)), axis=0)
    c = ((c - I32_MIN) % (1 << 32)) + I32_MIN                            # wraps around int32 like a counter
    l = (c - theta) % M
    uni_c, uni_l = rng.integers(I32_MIN, I32_MAX, (n, B), endpoint=True), rng.integers(0, M, (n, B))
    edges_c = np.array([I32_MIN, I32_MIN + 1, -1, 0, 1, I32_MAX - 1, I32_MAX, H, -H, H - 1, -(H - 1), M,
                        I32_MAX + 1, I32_MIN - 1, 1 << 40, -(1 << 40), I64_MAX, I64_MIN], dtype=np.int64)
    edges_l = np.array([0, M - 1, -1, M, I32_MIN, I32_MAX, H, H - 1, I64_MIN, I64_MAX, 1 << 40], dtype=np.int64)
    e_c, e_l = rng.choice(edges_c, (n, B)), rng.choice(edges_l, (n, B))
    pick = rng.random((n, B))
    c = np.where(kind == 1, uni_c, np.where(kind == 2, np.where(pick < 0.5, e_c, c), c))
    l = np.where(kind == 1, uni_l, np.where(kind >= 2, np.where(pick > 0.6, e_l, l), l))
    return c.astype(np.int64), l.astype(np.int64)


def _numpy_trace(sv, k, c: np.ndarray, l: np.ndarray) -> np.ndarray:
    """(B, n, 23) trace of the numpy integer board (board_q_vec), continuing state ``sv``."""
    n, B = c.shape
    out = np.empty((B, n, len(cb.TRACE_COLUMNS)), dtype=np.int64)
    for i in range(n):
        w1, w2 = batch_step(sv, k, c[i], l[i])
        for j, a in enumerate((w1, w2, sv.theta, sv.v, sv.th1, sv.th2, sv.x_acc, sv.acc1, sv.y1, sv.acc2, sv.y2)):
            out[:, i, j] = a
        out[:, i, len(SIGNALS):] = sv.counters
    return out


@pytest.mark.parametrize("comp", ["none", "bias", "cross", "fade", "envfade", "crossfade"])
def test_a_million_random_steps_per_design(comp):
    """Each hypothesis example: one design, 1000 boards x 1000 steps = 10^6 steps, all compared."""
    B, n, chunk = 1000, 1000, 100

    @settings(max_examples=2, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    @given(design=designs, bits=st.integers(8, 30), N=st.floats(10, 1000), seed=st.integers(0, 2 ** 32 - 1))
    def check(design, bits, N, seed):
        k = _compile(design, comp, bits, N)
        c, l = _inputs(np.random.default_rng(seed), bits, n, B)
        sv = batch_init(k, B)
        boards = [cb.board_init(k) for _ in range(B)]
        for i0 in range(0, n, chunk):
            ref = _numpy_trace(sv, k, c[i0:i0 + chunk], l[i0:i0 + chunk])
            for b in range(B):
                got = cb.run(boards[b], k, c[i0:i0 + chunk, b], l[i0:i0 + chunk, b], trace=True)
                have = np.column_stack([got[col] for col in cb.TRACE_COLUMNS])
                if not np.array_equal(have, ref[b]):
                    i, j = np.argwhere(have != ref[b])[0]
                    pytest.fail(f"{comp} board {b} step {i0 + i}: {cb.TRACE_COLUMNS[j]} C {have[i, j]} "
                                f"model {ref[b][i, j]} (inputs {c[i0 + i, b]}, {l[i0 + i, b]}; {k})")
        check.steps += B * n
        check.saturations += int(sv.counters.sum())

    check.steps = check.saturations = 0
    check()
    assert check.steps >= 10 ** 6
    assert check.saturations > 0                 # the inputs did reach the limits


@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck), database=None)
@given(design=designs, comp=st.sampled_from(["none", "bias", "cross", "fade", "envfade", "crossfade"]), bits=st.integers(8, 30),
       N=st.floats(10, 1000), seq=st.lists(st.tuples(
           st.one_of(st.integers(I32_MIN, I32_MAX), st.integers(-(1 << 80), 1 << 80),
                     st.sampled_from([I32_MIN, I32_MAX, I32_MAX + 1, I32_MIN - 1, I64_MAX, I64_MIN, 0])),
           st.one_of(st.integers(-3, 3), st.integers(0, 1 << 30), st.integers(-(1 << 70), 1 << 70)),
           st.integers(1, 300)), min_size=1, max_size=10))
def test_scalar_step_equals_board_q_for_any_python_int(design, comp, bits, N, seq):
    """The scalar API, against board_q itself, with Python ints far beyond int64."""
    k = _compile(design, comp, bits, N)
    sq, sc = q.board_init(k), cb.board_init(k)
    for c, l, rep in seq:
        for _ in range(rep):
            assert cb.board_step(sc, k, c, l) == q.board_step(sq, k, c, l)
        assert _scalar_row(sc) == _scalar_row(sq) and sc.n_steps == sq.n_steps


# ------------------------------------------------------------------ 3. closed loop
@pytest.mark.parametrize("comp", ["none", "cross", "crossfade"] +           # the other three: slow set
                         [pytest.param(c, marks=pytest.mark.slow) for c in ("bias", "fade", "envfade")])
def test_closed_loop_identical_to_the_integer_model(comp):
    from hil.sim.loop import run_loop
    p = Params().replace(controller={"compensator": comp})
    k = _coeffs(comp)
    wl = p.speed_word_lsb
    runs = {}
    for name, mod in (("python", q), ("c", cb)):
        s = mod.board_init(k)
        rows = []

        def step(cc, cl, s=s, mod=mod, rows=rows):
            w1, w2 = mod.board_step(s, k, cc, cl)
            rows.append((cc, cl, *_scalar_row(s)))
            return w1 * wl, w2 * wl
        runs[name] = (run_loop(p, step), np.array(rows, dtype=np.int64))
    (tp, rp), (tc, rc) = runs["python"], runs["c"]
    assert rp.shape == rc.shape and len(rp) == len(tp.t)
    assert np.array_equal(rp, rc)                  # inputs, words, every state and counter at every step
    for sig in tp.data:
        assert np.array_equal(tp.data[sig], tc.data[sig]), sig


# ------------------------------------------------------------------ API, init, errors
def test_reset_and_state_attributes():
    k = _coeffs("cross")
    s = cb.board_init(k)
    for _ in range(50):
        cb.board_step(s, k, 100000, 5)
    assert s.n_steps == 50 and s.lag2.acc != 0 and s.x_acc != 0
    cb.board_reset(s)
    assert _scalar_row(s) == [0] * len(cb.TRACE_COLUMNS) and s.n_steps == 0


def test_init_refuses_a_stale_version_and_bad_coefficients():
    k = _coeffs("bias")
    assert cb.check_coeffs(cb.coeffs_struct(k)) == cb.BOARD_OK
    assert cb.check_coeffs(cb.coeffs_struct(k, version=cb.coeffs_version() - 1)) == cb.BOARD_E_VERSION
    for field, v in (("bits", 31), ("gain_shift", 63), ("a1_shift", 0), ("mode", 6), ("enc_max", 5),
                     ("x_to_a", 0), ("neg_delta_q", 1), ("word_max", 40000), ("x_max_q", -1)):
        c = cb.coeffs_struct(k)
        setattr(c, field, v)
        assert cb.check_coeffs(c) == cb.BOARD_E_COEFFS, field
    import dataclasses
    with pytest.raises(ValueError, match="board_init refused"):
        cb.board_init(dataclasses.replace(k, gain_shift=0))


def test_batch_entry_continues_the_scalar_state():
    k = _coeffs("cross")
    rng = np.random.default_rng(3)
    c, l = rng.integers(-40000, 40000, 3000), rng.integers(0, 1 << 24, 3000)
    s1, s2 = cb.board_init(k), cb.board_init(k)
    w = [cb.board_step(s1, k, int(a), int(b)) for a, b in zip(c, l)]
    out = cb.run(s2, k, c[:1000], l[:1000])
    out2 = cb.run(s2, k, c[1000:], l[1000:])
    assert np.array_equal(np.concatenate([out["w1"], out2["w1"]]), [a for a, _ in w])
    assert _scalar_row(s1) == _scalar_row(s2)
    with pytest.raises(ValueError, match="1-d arrays of one length"):
        cb.run(s2, k, c[:3], l[:4])


def test_no_compiler_is_a_one_line_error(monkeypatch, tmp_path):
    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.setenv("CC", "no-such-cc")
    monkeypatch.setenv("BACKLASH_C_CACHE", str(tmp_path / "cache"))
    with pytest.raises(c_build.BuildError) as e:
        c_build.build_shared([c_build.SRC_DIR / "board.c"], name="x")
    assert "no C compiler found" in str(e.value) and "apt-get install" in str(e.value)
    assert "\n" not in str(e.value)


def test_build_is_cached_by_source_hash(tmp_path, monkeypatch):
    monkeypatch.setenv("BACKLASH_C_CACHE", str(tmp_path))
    src = tmp_path / "one.c"
    src.write_text("int one(void) { return 1; }\n")
    a = c_build.build_shared([src], name="one", include_dirs=())
    assert c_build.build_shared([src], name="one", include_dirs=()) == a
    src.write_text("int one(void) { return 2; }\n")
    b = c_build.build_shared([src], name="one", include_dirs=())
    assert b != a and a.exists() and b.exists()
    src.write_text("int one(void) { return 2 }\n")
    with pytest.raises(c_build.BuildError, match="failed: .*error"):
        c_build.build_shared([src], name="one", include_dirs=())
