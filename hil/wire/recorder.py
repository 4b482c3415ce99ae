"""Recording every frame on the bus: python-can's BLF and candump ``.log`` writers.

    rec = Recorder(out_dir / "bus")          # writes bus.blf and bus.log
    rec(msg)                                  # per frame (a python-can Listener too)
    rec.stop()                                # flush and close: both files complete

Files are complete after Ctrl-C or SIGTERM as long as the process turns the
signal into an orderly exit (:func:`graceful_signals`) and calls
:meth:`Recorder.stop` in a ``finally``; the candump log is also flushed every
``flush_every`` frames so a crash loses at most that many lines.  (A BLF file
is only readable once its writer is closed: it holds the object count in the
header.)
"""
from __future__ import annotations

import contextlib
import signal
import threading
from pathlib import Path
from typing import Iterator

import can


class Recorder(can.Listener):
    """Writes each frame to ``<stem>.blf`` and ``<stem>.log`` (candump -L format).

    ``formats`` selects ("blf", "log"); ``channel`` names the interface in the candump file.
    Thread-safe: nodes in one process may share a recorder.
    """

    def __init__(self, stem: str | Path, formats: tuple[str, ...] = ("blf", "log"), channel: str = "can0",
                 flush_every: int = 1000):
        stem = Path(stem)
        stem.parent.mkdir(parents=True, exist_ok=True)
        bad = set(formats) - {"blf", "log"}
        if bad:
            raise ValueError(f"unknown recording format(s) {sorted(bad)} (known: blf, log)")
        self.paths: dict[str, Path] = {}
        self._writers: list[can.Listener] = []
        if "blf" in formats:
            self.paths["blf"] = stem.with_suffix(".blf")
            self._writers.append(can.BLFWriter(self.paths["blf"], channel=1))
        if "log" in formats:
            self.paths["log"] = stem.with_suffix(".log")
            self._log = can.CanutilsLogWriter(self.paths["log"], channel=channel)
            self._writers.append(self._log)
        else:
            self._log = None
        self.count = 0
        self._flush_every = max(1, int(flush_every))
        self._lock = threading.Lock()
        self._closed = False

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            if self._closed:
                return
            # one recording = one channel: python-can's writers would parse a channel *name*
            # (e.g. a virtual bus "bench-123") into a channel number, which BLF cannot hold
            ch = msg.channel
            msg.channel = None
            try:
                for w in self._writers:
                    w.on_message_received(msg)
            finally:
                msg.channel = ch
            self.count += 1
            if self._log is not None and self.count % self._flush_every == 0:
                self._log.file.flush()

    __call__ = on_message_received

    def stop(self) -> None:
        """Flush and close both files (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for w in self._writers:
                w.stop()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def read_log(path: str | Path) -> list[can.Message]:
    """All frames of a recording (``.blf`` or candump ``.log``) with python-can's readers."""
    p = Path(path)
    if p.suffix == ".blf":
        reader = can.BLFReader(p)
    elif p.suffix == ".log":
        reader = can.CanutilsLogReader(p)
    else:
        raise ValueError(f"unknown recording format {p.suffix!r} (known: .blf, .log)")
    try:
        return list(reader)
    finally:
        reader.stop()


class Shutdown(Exception):
    """Raised in the main thread when SIGTERM arrives (under :func:`graceful_signals`)."""


@contextlib.contextmanager
def graceful_signals(stop_event: threading.Event | None = None) -> Iterator[threading.Event]:
    """Turn SIGINT/SIGTERM into an orderly stop.

    The returned event is set on the first signal; loops poll it and return
    normally so that every ``finally`` (closing recorders, final status frames)
    runs.  A second signal raises :class:`KeyboardInterrupt` (impatient user).
    Only installs handlers in the main thread; elsewhere it just yields the event.
    """
    ev = stop_event or threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield ev
        return
    old = {}

    def _handler(signum, frame):
        if ev.is_set():
            raise KeyboardInterrupt
        ev.set()
    for s in (signal.SIGINT, signal.SIGTERM):
        old[s] = signal.signal(s, _handler)
    try:
        yield ev
    finally:
        for s, h in old.items():
            signal.signal(s, h)
