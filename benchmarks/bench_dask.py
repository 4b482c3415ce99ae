"""Dask figures of issue 16, from one run (prints them; exit 0 when every goal passes).

Run:  /work/venv/bin/python benchmarks/bench_dask.py [--quick] [--morris]

1. the batch kernel's throughput on one core ("vec" and "scalar", benchmarks/bench_sim.py section 0);
2. 1 vs 2 workers: the same sensitivity samples (a fresh checkpoint folder each) on an embedded
   LocalCluster with 1 and with 2 worker processes;
3. Dask against the in-process batch for the paper study on the same cores:
   ``run_study(..., client=LocalCluster(2 workers))`` vs ``run_study(...)`` (2 kernel threads), overhead
   = wall(Dask) / wall(in-process) - 1, goal <= 10 %; ``--quick`` shortens the guidance (1 period at
   0.5 rad/s) so that this takes seconds instead of minutes;
4. with ``--morris``: the default Morris study's wall time (``backlash-hil sensitivity`` defaults, a fresh
   folder), goal under 10 minutes on this 2-core machine.

Every timing includes what a user waits for (cluster start, worker start-up, numba cache loading).
The load of other sessions on the machine is printed; it slows everything.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

GOAL_OVERHEAD = 0.10
GOAL_MORRIS_S = 600.0
results: list[tuple[str, str, bool | None]] = []


def hr(t: str) -> None:
    print(f"\n== {t} " + "=" * max(0, 74 - len(t)), flush=True)


def _warm(client) -> float:
    """Import the project and load the numba caches on every worker; returns the time it took."""
    t0 = time.perf_counter()
    client.run(_load_kernels)
    return time.perf_counter() - t0


def _load_kernels() -> None:
    from hil.params import Params
    from hil.sim.loop import simulate_batch
    from hil.study import sensitivity as sens
    simulate_batch([Params()], n_steps=10, threads=1)
    sens.residual_rms(np.zeros(4), np.arange(4.0), 0.2, 1)


def workers_ratio(n_samples: int) -> None:
    from hil.params import Params
    from hil.study import sensitivity as sens
    from hil.study.dask_runner import Cluster
    hr(f"2. 1 vs 2 workers: {n_samples} sensitivity samples (reduced study each), chunks of 2")
    prob = sens.problem(sens.check_bounds())
    X = sens.draw_samples(prob, "morris", 2, 4, 7)[:n_samples]
    walls, ys = {}, {}
    for w in (1, 2):
        t0 = time.perf_counter()
        with Cluster(None, n_workers=w) as client, tempfile.TemporaryDirectory() as d:
            start = time.perf_counter() - t0
            warm = _warm(client)
            t1 = time.perf_counter()
            ys[w] = sens.evaluate(Params(), prob["names"], X, d, chunk_size=2, progress=False, client=client)
            walls[w] = time.perf_counter() - t1
        print(f"{w} worker(s): {walls[w]:6.1f} s on a warm cluster (start {start:.1f} s, worker imports and "
              f"numba caches {warm:.1f} s; load average {os.getloadavg()[0]:.2f})", flush=True)
    same = bool(np.array_equal(ys[1], ys[2]))
    print(f"speed-up 2 vs 1 workers: {walls[1] / walls[2]:.2f}x; outputs bit-identical: {same}")
    results.append(("2 vs 1 workers (speed-up, warm cluster)", f"{walls[1] / walls[2]:.2f}x", None))
    results.append(("1 and 2 workers bit-identical", str(same), same))


def paper_overhead(quick: bool) -> None:
    import json
    from hil.params import Params
    from hil.study.dask_runner import Cluster
    from hil.study.paper import run_study
    base = Params()
    if quick:
        base = base.replace(guidance={"omega_rad_s": 0.5, "periods": 1.0, "steady_periods": 0.5})
    hr(f"3. paper study: Dask (LocalCluster, 2 workers) vs in-process batch{' (--quick guidance)' if quick else ''}")
    with tempfile.TemporaryDirectory() as d:
        run_study(base, Path(d) / "warm", figures=False)              # numba cache loaded in this process
        t0 = time.perf_counter()
        a = run_study(base, Path(d) / "in", figures=False)
        w_in = time.perf_counter() - t0
        t0 = time.perf_counter()
        with Cluster(None, n_workers=2) as client:
            start = time.perf_counter() - t0
            warm = _warm(client)
            t1 = time.perf_counter()
            b = run_study(base, Path(d) / "dask", figures=False, client=client)
            w_dk = time.perf_counter() - t1
    strip = lambda r: json.dumps({k: v for k, v in r.items() if k != "wall_time_s"}, sort_keys=True)  # noqa: E731
    same = strip(a) == strip(b)
    over = w_dk / w_in - 1.0
    over_all = (w_dk + start + warm) / w_in - 1.0
    print(f"in-process: {w_in:6.1f} s; Dask on a warm cluster: {w_dk:6.1f} s, overhead {100 * over:+.0f} %; "
          f"cluster start {start:.1f} s + worker imports/numba caches {warm:.1f} s: overhead with them "
          f"{100 * over_all:+.0f} % (load average {os.getloadavg()[0]:.2f}); results identical: {same}")
    results.append(("paper study, Dask overhead vs in-process (warm)", f"{100 * over:+.0f} % (goal <= +10 %)",
                    over <= GOAL_OVERHEAD))
    results.append(("paper study, Dask overhead incl. cluster start", f"{100 * over_all:+.0f} %", None))
    results.append(("paper study, Dask == in-process", str(same), same))


def morris() -> None:
    from hil.params import Params
    from hil.study import sensitivity as sens
    hr("4. the default Morris study (10 trajectories x 11 = 110 samples), fresh folder, 2 workers")
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        r = sens.run(Params(), d, progress=True)
        w = time.perf_counter() - t0
    print(f"{r['samples']} samples in {w:.0f} s (load average {os.getloadavg()[0]:.2f})")
    results.append(("default Morris study wall time", f"{w:.0f} s (goal < {GOAL_MORRIS_S:.0f} s)", w < GOAL_MORRIS_S))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="short guidance for the paper-study comparison")
    ap.add_argument("--morris", action="store_true", help="also time the default Morris study (about 6 min)")
    ap.add_argument("--samples", type=int, default=8, help="samples of the 1-vs-2-workers run (default 8)")
    a = ap.parse_args(argv)
    print(f"bench_dask: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import bench_sim
    bench_sim.bench_kernel()
    results.extend(bench_sim.results)
    workers_ratio(a.samples)
    paper_overhead(a.quick)
    if a.morris:
        morris()
    hr("goals and checks")
    w = max(len(r[0]) for r in results)
    for what, measured, ok in results:
        print(f"{what:{w}s}  {measured:44s}  {'info' if ok is None else ('PASS' if ok else 'FAIL')}")
    return 0 if all(ok for _, _, ok in results if ok is not None) else 1


if __name__ == "__main__":
    sys.exit(main())
