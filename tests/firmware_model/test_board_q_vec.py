"""The numpy batch path is bit-identical to the scalar integer board (signals, states and counters)."""
from __future__ import annotations

import numpy as np
import pytest

from firmware_model.board_q import COUNTERS, board_init, board_step
from firmware_model.board_q_vec import add_sat_q63_v, batch_run
from firmware_model import fixedpoint as fx
from hil.equiv.equivalence import compile_params, open_loop_stimuli
from hil.params import Params

RECORD = ("w1", "w2", "theta", "v", "th1", "th2", "x_acc", "acc1", "acc2")


def _inputs(bits, n, B, seed):
    rng = np.random.default_rng(seed)
    M, H = 1 << bits, 1 << (bits - 1)
    th = np.cumsum(rng.integers(-3000, 3000, (n, B)), axis=0)
    th[:, 0] = np.where(np.arange(n) % 2, H - 1, -H)              # half turn both ways
    th[:, 1] = rng.integers(-H, H, n)                              # anything
    c = rng.integers(-2 ** 31, 2 ** 31, (n, B))
    l = (c - th) % M
    l[:, 2] = rng.integers(-2 ** 31, 2 ** 31, n)                   # load encoder out of range
    l[::7, 3] = -1
    l[::5, 4] = M
    return c, l


@pytest.mark.parametrize("comp", ["none", "bias", "cross"])
def test_batch_is_bit_identical_to_scalar(comp):
    p = Params().replace(controller={"compensator": comp})
    k, _ = compile_params(p)
    n, B = 600, 8
    c, l = _inputs(k.bits, n, B, seed=len(comp))
    out = batch_run(k, c, l, RECORD)
    for j in range(B):
        st = board_init(k)
        for i in range(n):
            w1, w2 = board_step(st, k, int(c[i, j]), int(l[i, j]))
            got = (out["w1"][i, j], out["w2"][i, j], out["theta"][i, j], out["v"][i, j], out["th1"][i, j],
                   out["th2"][i, j], out["x_acc"][i, j], out["acc1"][i, j], out["acc2"][i, j])
            exp = (w1, w2, st.theta, st.v, st.th1, st.th2, st.x_acc, st.lag1.acc, st.lag2.acc)
            assert tuple(int(g) for g in got) == exp, (comp, i, j)
        assert [int(v) for v in out["state"].counters[j]] == [st.counters()[n_] for n_ in COUNTERS]
    assert out["state"].counters.sum() > 0            # the edge columns did saturate something


def test_batch_replays_the_equivalence_stimuli():
    p = Params()
    k, _ = compile_params(p)
    st = [s for s in open_loop_stimuli(p, "quick")]
    n = min(len(s.c) for s in st)
    C = np.stack([s.c[:n] for s in st], axis=1)
    L = np.stack([s.l[:n] for s in st], axis=1)
    out = batch_run(k, C, L)
    for j in (0, len(st) - 2, len(st) - 1):
        b = board_init(k)
        ws = [board_step(b, k, int(C[i, j]), int(L[i, j])) for i in range(n)]
        assert [w[0] for w in ws] == out["w1"][:, j].tolist()
        assert [w[1] for w in ws] == out["w2"][:, j].tolist()


def test_vector_saturating_add_matches_scalar():
    a = np.array([fx.INT64_MAX, fx.INT64_MIN, 5, -(1 << 62), 1 << 62, fx.INT64_MAX], dtype=np.int64)
    b = np.array([1, -1, -7, -(1 << 62), 1 << 62, fx.INT64_MIN], dtype=np.int64)
    assert add_sat_q63_v(a, b).tolist() == [fx.add_sat_q63(int(x), int(y)) for x, y in zip(a, b)]
