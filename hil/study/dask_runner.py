"""Chunks of scenario work on Dask distributed: checkpointed, resumable, worker-loss tolerant.

    res = run_chunks(fn, chunks, out_dir / "chunks", tag, scheduler=None)

``fn(*chunk)`` returns a dict of numpy arrays (one chunk's result); it runs on a Dask worker,
where it calls the numba batch kernel (one kernel thread per worker: one worker process per
core).  Every finished chunk is written by the client as ``<dir>/<tag>/chunk_NNNNN.npz``,
atomically (a temporary file in the same folder, then ``os.replace``), so a killed run leaves
only whole chunks; a restart with the same tag loads them and submits only the missing ones.
A worker that dies mid-chunk loses nothing: the scheduler reruns its chunk elsewhere (Dask's
``distributed.scheduler.allowed-failures`` times) and only finished chunks are ever written.
The results do not depend on the number of workers or the chunk size: each scenario is
computed alone in its SIMD lane (tests/sim/test_batch_kernel.py), and the chunks are put
back in order.

``scheduler``: ``None`` (or ``"local"``) starts the embedded LocalCluster (one single-threaded worker process per
core, everything bound to 127.0.0.1, no dashboard); ``"tcp://HOST:8786"`` joins a running
cluster (``dask scheduler`` and ``dask worker tcp://HOST:8786 --nthreads 1`` on each machine);
``"inprocess"`` runs the chunks in this process, without Dask (the reference the tests compare
the cluster against).
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

__all__ = ["INPROCESS", "run_tag", "chunk_path", "save_atomic", "load_chunk", "local_cluster", "Cluster", "run_chunks"]

INPROCESS = "inprocess"


def run_tag(*parts) -> str:
    """A short stable hash of JSON-able parts and numpy arrays: the checkpoint folder's name."""
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, np.ndarray):
            h.update(str(p.dtype).encode() + str(p.shape).encode() + np.ascontiguousarray(p).tobytes())
        else:
            h.update(json.dumps(p, sort_keys=True, default=str).encode())
    return h.hexdigest()[:16]


def chunk_path(folder: Path, j: int) -> Path:
    return folder / f"chunk_{j:05d}.npz"


def save_atomic(path: Path, arrays: dict) -> None:
    """np.savez into a temporary file next to ``path``, then rename (atomic on POSIX)."""
    fd, tmp = tempfile.mkstemp(prefix=path.stem + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load_chunk(path: Path) -> dict | None:
    """A checkpointed chunk, or None when missing or unreadable (then it is recomputed)."""
    if not path.exists():
        return None
    try:
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError):
        return None


def local_cluster(n_workers: int | None = None):
    """The embedded cluster: one single-threaded worker process per core, on 127.0.0.1 only."""
    from dask.distributed import LocalCluster
    return LocalCluster(n_workers=n_workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                        host="127.0.0.1", dashboard_address="127.0.0.1:0", silence_logs=40)


class Cluster:
    """Context manager: a distributed.Client on ``scheduler`` (see the module docstring), or None."""

    def __init__(self, scheduler: str | None = None, n_workers: int | None = None):
        self.scheduler, self.n_workers = scheduler, n_workers
        self.cluster = self.client = None

    def __enter__(self):
        if self.scheduler == INPROCESS:
            return None
        from dask.distributed import Client
        if self.scheduler in (None, "local"):
            self.cluster = local_cluster(self.n_workers)
            self.client = Client(self.cluster)
        else:
            if not str(self.scheduler).startswith(("tcp://", "tls://", "inproc://")):
                raise ValueError(f"--scheduler must be local, inprocess or tcp://HOST:8786, got {self.scheduler!r}")
            self.client = Client(self.scheduler, timeout="20s")
        return self.client

    def __exit__(self, *exc):
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        return False


def _bar(total: int, done: int, desc: str, show: bool):
    from tqdm import tqdm
    return tqdm(total=total, initial=done, unit="chunk", desc=desc, file=sys.stderr, disable=not show)


def run_chunks(fn: Callable[..., dict], chunks: Sequence[tuple], folder: str | Path, tag: str,
               scheduler: str | None = None, client=None, n_workers: int | None = None,
               progress: bool = True, desc: str = "chunks",
               on_saved: Callable[[int], None] | None = None) -> list[dict]:
    """Run ``fn(*chunks[j])`` for every chunk not yet checkpointed under ``folder/tag``.

    Returns the chunks' results in order (all loaded from their npz files, fresh or resumed).
    ``client``: an existing distributed.Client (else one is made from ``scheduler``).
    ``on_saved(j)`` is called after chunk j's file is written (tests use it to kill a worker).
    """
    d = Path(folder) / tag
    d.mkdir(parents=True, exist_ok=True)
    missing = [j for j in range(len(chunks)) if load_chunk(chunk_path(d, j)) is None]
    bar = _bar(len(chunks), len(chunks) - len(missing), desc, progress)
    try:
        if missing and client is None and scheduler != INPROCESS:
            with Cluster(scheduler, n_workers) as c:
                _submit_all(c, fn, chunks, missing, d, bar, on_saved)
        elif missing and client is not None:
            _submit_all(client, fn, chunks, missing, d, bar, on_saved)
        else:
            for j in missing:
                save_atomic(chunk_path(d, j), fn(*chunks[j]))
                bar.update(1)
                if on_saved:
                    on_saved(j)
    finally:
        bar.close()
    out = [load_chunk(chunk_path(d, j)) for j in range(len(chunks))]
    bad = [j for j, r in enumerate(out) if r is None]
    if bad:
        raise RuntimeError(f"chunks {bad} of {d} could not be read back")
    return out


def _submit_all(client, fn, chunks, missing, d: Path, bar, on_saved) -> None:
    from dask.distributed import as_completed
    futs = {client.submit(fn, *chunks[j], key=f"{d.name}-chunk-{j}", pure=False, retries=2): j for j in missing}
    for fut in as_completed(futs):
        j = futs[fut]
        save_atomic(chunk_path(d, j), fut.result())
        fut.release()
        bar.update(1)
        if on_saved:
            on_saved(j)
