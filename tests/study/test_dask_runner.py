"""The Dask path (issue 16 item 5): same numbers as in-process for any worker count and chunk size,
a killed worker changes nothing, a resumed run recomputes only missing chunks, bad bounds refused."""
import os
import signal

import numpy as np
import pytest

from hil.params import Params
from hil.study import dask_runner as dr
from hil.study import sensitivity as sens

#: cheap samples: a fast guidance (runs of ~14 s) and one guidance period
BOUNDS = {"guidance.omega_rad_s": (0.45, 0.5)}


@pytest.fixture(scope="module")
def setup():
    base = Params().replace(guidance={"periods": 1.0, "steady_periods": 0.5})
    b = sens.check_bounds(BOUNDS)
    X = sens.draw_samples(sens.problem(b), "morris", 1, 4, 3)[:5]
    return base, list(b), X


@pytest.fixture(scope="module")
def inprocess(setup, tmp_path_factory):
    base, names, X = setup
    return sens.evaluate(base, names, X, tmp_path_factory.mktemp("inproc"), chunk_size=2,
                         scheduler=dr.INPROCESS, progress=False)


def test_two_worker_local_cluster_equals_the_in_process_batch(setup, inprocess, tmp_path):
    base, names, X = setup
    with dr.Cluster(None, n_workers=2) as client:
        assert client.scheduler.address.startswith("tcp://127.0.0.1:")
        assert len(client.scheduler_info()["workers"]) == 2
        Y = _evaluate_on(client, base, names, X, tmp_path, chunk_size=1)
    assert np.all(np.isfinite(inprocess))
    assert np.array_equal(Y, inprocess)          # bit for bit, chunk size 1 vs 2, 2 workers vs none


def _evaluate_on(client, base, names, X, folder, chunk_size, on_saved=None):
    bd = base.to_dict()
    chunks = [(bd, names, X[a:a + chunk_size]) for a in range(0, len(X), chunk_size)]
    tag = dr.run_tag("test", bd, names, X, chunk_size)
    res = dr.run_chunks(sens.evaluate_chunk, chunks, folder, tag, client=client, progress=False, on_saved=on_saved)
    return np.concatenate([r["Y"] for r in res])


def test_killing_a_worker_mid_run_changes_nothing(setup, inprocess, tmp_path):
    base, names, X = setup
    killed = []
    with dr.Cluster(None, n_workers=2) as client:
        pids = client.run(os.getpid)

        def kill_one(j):
            if not killed:                       # after the first saved chunk: others are running
                pid = next(iter(pids.values()))
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
        Y = _evaluate_on(client, base, names, X, tmp_path, chunk_size=1, on_saved=kill_one)
    assert killed
    assert np.array_equal(Y, inprocess)


def test_a_resumed_run_recomputes_only_the_missing_chunks(tmp_path):
    calls = []

    def fn(j):
        calls.append(j)
        return {"y": np.array([j, j * j], dtype=float)}
    chunks = [(j,) for j in range(6)]
    first = dr.run_chunks(fn, chunks, tmp_path, "t", scheduler=dr.INPROCESS, progress=False)
    assert calls == list(range(6))
    d = tmp_path / "t"
    os.unlink(dr.chunk_path(d, 2))
    dr.chunk_path(d, 4).write_bytes(b"truncated")        # a torn file is recomputed too
    calls.clear()
    again = dr.run_chunks(fn, chunks, tmp_path, "t", scheduler=dr.INPROCESS, progress=False)
    assert sorted(calls) == [2, 4]
    assert all(np.array_equal(a["y"], b["y"]) for a, b in zip(first, again))
    assert not list(d.glob("*.tmp"))
    calls.clear()
    dr.run_chunks(fn, chunks, tmp_path, "t", scheduler=dr.INPROCESS, progress=False)
    assert calls == []


def test_a_killed_run_leaves_only_whole_chunks(tmp_path):
    def fn(j):
        if j == 3:
            raise KeyboardInterrupt          # the run dies while chunk 3 is being computed
        return {"y": np.full(3, float(j))}
    with pytest.raises(KeyboardInterrupt):
        dr.run_chunks(fn, [(j,) for j in range(5)], tmp_path, "k", scheduler=dr.INPROCESS, progress=False)
    d = tmp_path / "k"
    assert sorted(p.name for p in d.iterdir()) == [f"chunk_0000{j}.npz" for j in range(3)]


def test_unknown_names_and_invalid_bounds_are_refused_by_name():
    with pytest.raises(ValueError, match=r"unknown parameter name\(s\): plant\.nonsense"):
        sens.check_bounds({"plant.nonsense": (0, 1)})
    with pytest.raises(ValueError, match=r"plant\.coulomb_Nm=\[5, 1\].*lo < hi"):
        sens.check_bounds({"plant.coulomb_Nm": (5, 1)})
    with pytest.raises(ValueError, match=r"plant\.J_load_kgm2=.*outside the justified range"):
        sens.check_bounds({"plant.J_load_kgm2": (1.0, 1e9)})
    with pytest.raises(ValueError, match=r"plant\.Ks_A_per_rad_s=\[nan"):
        sens.check_bounds({"plant.Ks_A_per_rad_s": (float("nan"), 10)})
    with pytest.raises(ValueError, match="NAME=LO:HI"):
        sens.parse_bounds(["plant.coulomb_Nm"])


def test_cli_refuses_bad_bounds_in_one_line(capsys):
    from hil.cli import main
    for bounds, named in ((["plant.nonsense=0:1"], "plant.nonsense"), (["plant.coulomb_Nm=9:1"], "plant.coulomb_Nm")):
        rc = main(["sensitivity", "--bounds", *bounds, "--scheduler", "inprocess"])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc != 0 and len(err) == 1 and named in err[0], err
