"""Recording every frame on the bus, in the formats python-can writes, picked by suffix as ``can.Logger`` does.

    rec = Recorder(out_dir / "bus")                        # bus.blf and bus.log (candump -L)
    rec = Recorder(files=["run.asc", "run.trc", "x.blf"])  # any of .blf .log .asc .trc .csv .mf4 (asammdf)
    rec(msg)                                               # per frame (a python-can Listener too)
    rec.stop()                                             # flush and close: every file complete

Time stamps (:class:`Stamps`) lie on the physical time axis and never decrease:

- ``lockstep`` runs: the host calls :meth:`Recorder.new_cycle` with the plant's cycle k when it
  sees that cycle's feedback; every frame is stamped epoch + (k + 1) Ts plus the bus time of the frames
  recorded before it in that cycle (their nominal bit count at ``bitrate``, capped inside the
  cycle): a deterministic offset in send order.  A replay (``canplayer -I``, ``python -m
  can.player``) then runs at the simulated pace, whatever the wall-clock speed of the run was;
- ``realtime`` runs (and the default ``receive``): the receive (or send) time on this host;
- ``source``: the frame's own time stamp, where it is a sane number.

A time stamp that is not a finite number in [0, 2^32) s (NaN, inf, a huge value from a
hostile datagram) is never written: the frame gets the last good stamp and is counted in
``bad_stamps``.  Every file is flushed at least once a second (``flush_s``), the BLF file as a
finished container, so after a SIGKILL both files hold the same frames but for the last second.
Files are complete after Ctrl-C or SIGTERM when the process turns the signal into an orderly
exit (:func:`graceful_signals`) and calls :meth:`Recorder.stop` in a ``finally``.
"""
from __future__ import annotations

import contextlib
import math
import signal
import threading
import time
from pathlib import Path
from typing import Iterator, Sequence

import can

__all__ = ["FORMATS", "Recorder", "Shutdown", "Stamps", "graceful_signals", "read_log"]

#: suffixes the recorder writes (python-can's writers; .mf4 needs the optional asammdf package)
FORMATS = (".blf", ".log", ".asc", ".trc", ".csv", ".mf4")
STAMP_MAX = 2.0 ** 32
STAMP_MODES = ("receive", "lockstep", "source")


def _nominal_bits(dlc: int) -> int:
    """Bits of a classic standard frame without stuffing, with the 3-bit intermission."""
    return 47 + 8 * dlc


class Stamps:
    """Non-decreasing time stamps on the physical time axis (module doc).  ``Ts`` [s], ``bitrate`` [bit/s]."""

    def __init__(self, mode: str = "receive", Ts: float = 1e-3, bitrate: float = 1e6, epoch: float | None = None):
        if mode not in STAMP_MODES:
            raise ValueError(f"time stamp mode must be one of {STAMP_MODES}, got {mode!r}")
        if not (Ts > 0 and bitrate > 0):
            raise ValueError(f"Ts and bitrate must be > 0, got {Ts!r}, {bitrate!r}")
        self.mode, self.Ts, self.bitrate = mode, float(Ts), float(bitrate)
        #: lockstep: cycle k starts at epoch + (k + 1) Ts (the frames before the first cycle: [epoch, epoch + Ts))
        self.epoch = float(time.time() if epoch is None else epoch)
        self.last = -math.inf
        self.bad = 0
        self._base = self.epoch
        self._offset = 0.0

    def new_cycle(self, k: int) -> None:
        base = self.epoch + (k + 1) * self.Ts
        if base != self._base:
            self._base = base
            self._offset = 0.0

    def __call__(self, msg) -> float:
        if self.mode == "lockstep":
            t = self._base + min(self._offset, self.Ts * 0.999)
            self._offset += _nominal_bits(len(msg.data)) / self.bitrate
        elif self.mode == "receive":
            t = time.time()
        else:
            t = msg.timestamp
            if not (isinstance(t, (int, float)) and math.isfinite(t) and 0.0 <= t < STAMP_MAX):
                self.bad += 1
                t = self.last if math.isfinite(self.last) else 0.0
        if t < self.last:
            t = self.last
        self.last = t
        return t


def _open_writer(path: Path, channel: str):
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"unknown recording format {path.suffix!r} of {path} (known: {', '.join(FORMATS)})")
    if suffix == ".blf":
        return can.BLFWriter(path, channel=1)
    if suffix == ".log":
        return can.CanutilsLogWriter(path, channel=channel)
    try:
        return can.Logger(path)
    except (ImportError, NotImplementedError) as e:
        raise ValueError(f"cannot write {path}: {e} (.mf4 needs `pip install asammdf`)") from None


def _flush(w) -> None:
    if isinstance(w, can.BLFWriter):
        w._flush()                     # a finished container: readable after a crash
    f = getattr(w, "file", None)
    if f is not None and not f.closed:
        f.flush()


class Recorder(can.Listener):
    """Writes each frame to every file of ``files`` (default ``<stem>.blf`` and ``<stem>.log``).

    ``formats``: suffixes without the dot for the files under ``stem`` (default ("blf", "log"));
    ``channel``: the interface name in the candump file; ``stamps``: a :class:`Stamps` (default
    receive time).  Thread-safe: nodes in one process may share a recorder.
    """

    def __init__(self, stem: str | Path | None = None, formats: tuple[str, ...] = ("blf", "log"),
                 channel: str = "can0", flush_every: int = 1000, *, files: Sequence[str | Path] | None = None,
                 stamps: Stamps | None = None, flush_s: float = 1.0):
        if files:
            paths = [Path(f) for f in files]
        elif stem is not None:
            paths = [Path(stem).with_suffix("." + f.lstrip(".")) for f in formats]
        else:
            raise ValueError("Recorder needs a stem or files")
        self.paths: dict[str, Path] = {}
        self._writers: list = []
        try:
            for p in paths:
                p.parent.mkdir(parents=True, exist_ok=True)
                key = p.suffix.lstrip(".").lower()
                if key in self.paths:
                    key = str(p)
                self._writers.append(_open_writer(p, channel))
                self.paths[key] = p
        except BaseException:
            for w in self._writers:
                w.stop()
            raise
        self.stamps = stamps or Stamps("receive")
        self.count = 0
        self._flush_every = max(1, int(flush_every))
        self._flush_s = float(flush_s)
        self._t_flush = time.monotonic()
        self._lock = threading.Lock()
        self._closed = False

    @property
    def bad_stamps(self) -> int:
        return self.stamps.bad

    def new_cycle(self, k: int) -> None:
        """lockstep stamps: the plant's cycle k begins (its feedback is the next frame recorded)."""
        with self._lock:
            self.stamps.new_cycle(k)

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            if self._closed:
                return
            # one recording = one channel: python-can's writers would parse a channel *name*
            # (e.g. a virtual bus "bench-123") into a channel number, which BLF cannot hold
            ch, ts = msg.channel, msg.timestamp
            msg.channel = None
            msg.timestamp = self.stamps(msg)
            try:
                for w in self._writers:
                    w.on_message_received(msg)
            finally:
                msg.channel, msg.timestamp = ch, ts
            self.count += 1
            if self.count % self._flush_every == 0 or (not self.count & 31
                                                        and time.monotonic() - self._t_flush >= self._flush_s):
                self._t_flush = time.monotonic()
                for w in self._writers:
                    _flush(w)

    __call__ = on_message_received

    def stop(self) -> None:
        """Flush and close every file (idempotent)."""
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
    """All frames of a recording with python-can's reader for its suffix (``can.LogReader``)."""
    p = Path(path)
    if p.suffix.lower() not in FORMATS:
        raise ValueError(f"unknown recording format {p.suffix!r} (known: {', '.join(FORMATS)})")
    reader = can.LogReader(p)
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
