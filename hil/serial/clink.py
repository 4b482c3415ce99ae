"""The C serial link (``firmware_model/c/link``) built natively and driven from Python (ctypes).

:class:`CStreamDecoder` has the interface of :class:`hil.serial.stream.StreamDecoder`
(``feed(bytes) -> list[Frame]``, ``stats``), so the same streams, oracle and tests run on
both, and the C receiver's counters can be compared with the Python ones field by field.
:func:`c_encode` frames a message with the C transmitter.

``sanitize=True`` loads the ``-fsanitize=undefined,address`` build; that works only in a
process started with :func:`firmware_model.c_build.run_sanitized` (ASan must be the first
library of the process).  The build itself is :func:`firmware_model.c_build.build_shared`
(cached by source hash); ctypes and not cffi: the calls here move whole streams, so the
per-call cost does not matter, and ctypes needs nothing installed.
"""
from __future__ import annotations

import ctypes
import functools
from pathlib import Path

from .framing import Frame
from .stream import LinkStats

__all__ = ["LINK_DIR", "SOURCES", "STATS_FIELDS", "load", "CStreamDecoder", "c_encode", "c_crc16"]

LINK_DIR = Path(__file__).resolve().parents[2] / "firmware_model" / "c" / "link"
SOURCES = (LINK_DIR / "link.c", LINK_DIR / "link_host.c")
#: field order of link_stats_t (link.h)
STATS_FIELDS = ("frames", "bytes", "crc_errors", "framing_errors", "overflows", "resyncs", "discarded_bytes",
                "seq_gaps", "frames_lost", "hellos", "replays")


class _Stats(ctypes.Structure):
    _fields_ = [(n, ctypes.c_uint32) for n in STATS_FIELDS]


@functools.lru_cache(maxsize=2)
def load(sanitize: bool = False) -> ctypes.CDLL:
    """Build (cached) and load the C link; ``sanitize`` as in the module docstring."""
    from firmware_model import c_build
    flags = c_build.SANITIZE_FLAGS if sanitize else ()
    if sanitize and not c_build.asan_loaded():
        raise RuntimeError("the sanitizer build needs ASan preloaded: run under "
                           "firmware_model.c_build.run_sanitized")
    path = c_build.build_shared(SOURCES, flags=flags, include_dirs=(LINK_DIR,),
                                name="link-asan" if sanitize else "link")
    lib = ctypes.CDLL(str(path))
    lib.link_rx_size.restype = ctypes.c_size_t
    lib.link_rx_init.argtypes = [ctypes.c_void_p]
    lib.link_rx_feed.restype = ctypes.c_int
    lib.link_rx_feed.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_size_t, ctypes.c_void_p,
                                 ctypes.c_size_t, ctypes.POINTER(ctypes.c_size_t)]
    lib.link_tx_init.argtypes = [ctypes.c_void_p]
    lib.link_tx_encode.restype = ctypes.c_size_t
    lib.link_tx_encode.argtypes = [ctypes.c_void_p, ctypes.c_uint8, ctypes.c_char_p, ctypes.c_uint8,
                                   ctypes.c_void_p, ctypes.c_size_t]
    lib.link_rx_stats.restype = ctypes.c_void_p
    lib.link_rx_stats.argtypes = [ctypes.c_void_p]
    lib.link_crc16.restype = ctypes.c_uint16
    lib.link_crc16.argtypes = [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint16]
    return lib


class CStreamDecoder:
    """The C receiver (``link_rx_t``) with the interface of :class:`~hil.serial.stream.StreamDecoder`."""

    def __init__(self, sanitize: bool = False):
        self.lib = load(sanitize)
        self._rx = ctypes.create_string_buffer(self.lib.link_rx_size())
        self.lib.link_rx_init(self._rx)
        self._stats = ctypes.cast(self.lib.link_rx_stats(self._rx), ctypes.POINTER(_Stats))

    @property
    def stats(self) -> LinkStats:
        s = self._stats.contents
        return LinkStats(**{f: int(getattr(s, f)) for f in STATS_FIELDS})

    def feed(self, chunk: bytes | bytearray | memoryview) -> list[Frame]:
        data = bytes(chunk)
        cap = 10 * len(data) + 80
        out = ctypes.create_string_buffer(cap)
        used = ctypes.c_size_t(0)
        n = self.lib.link_rx_feed(self._rx, data, len(data), out, cap, ctypes.byref(used))
        if n < 0:
            raise RuntimeError("link_rx_feed: output buffer too small (cannot happen with cap = 10 n)")
        raw = out.raw[:used.value]
        frames, i = [], 0
        for _ in range(n):
            t, seq, ack, ln = raw[i], raw[i + 1], raw[i + 2], raw[i + 3]
            frames.append(Frame(t, seq, ack, raw[i + 4:i + 4 + ln]))
            i += 4 + ln
        return frames


class _Tx(ctypes.Structure):
    _fields_ = [("seq", ctypes.c_uint8), ("ack", ctypes.c_uint8), ("frames", ctypes.c_uint32)]


def c_encode(mtype: int, seq: int, ack: int, payload: bytes, sanitize: bool = False) -> bytes:
    """Wire bytes of one frame framed by the C transmitter (``link_tx_encode``); b"" if refused."""
    if len(payload) > 255:
        return b""
    lib = load(sanitize)
    tx = _Tx(seq, ack, 0)
    wire = ctypes.create_string_buffer(80)
    n = lib.link_tx_encode(ctypes.byref(tx), mtype, bytes(payload), len(payload), wire, 80)
    return wire.raw[:n]


def c_crc16(data: bytes, sanitize: bool = False) -> int:
    return load(sanitize).link_crc16(bytes(data), len(data), 0xFFFF)
