"""`backlash-hil paper --scheduler`: the study on a two-worker LocalCluster gives the in-process numbers."""
import json

import pytest

from hil.params import Params
from hil.study import dask_runner as dr
from hil.study.paper import run_study


def _numbers(res: dict) -> dict:
    return {k: v for k, v in res.items() if k != "wall_time_s"}


@pytest.mark.slow
def test_paper_study_on_two_workers_equals_in_process(tmp_path):
    # a steady window of 62,832 samples, as the default study's: LAPACK's lstsq is thread-count
    # dependent there (hil.study.paper.drive_metrics pins BLAS to one thread)
    base = Params().replace(guidance={"periods": 2.0, "steady_periods": 2.0})
    local = run_study(base, tmp_path / "local", figures=False)
    with dr.Cluster(None, n_workers=2) as client:
        remote = run_study(base, tmp_path / "dask", figures=False, client=client)
    assert _numbers(json.loads(json.dumps(remote))) == _numbers(json.loads(json.dumps(local)))
    assert local["sweep"]["eta_el"] and all(s["metrics"]["eta_el"] > 0 for s in local["scenarios"])
