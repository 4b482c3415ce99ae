"""The CAN protocol of the bench: one DBC file, E2E protection, a fast frame codec.

The single source of the wire is ``hil/wire/backlash.dbc`` (loaded with cantools).
This module reads frame IDs, lengths, cycle times, the E2E DataID lists, the flag bits
and the enumeration values from it, and builds the struct layouts of the hot path from
its signals when it loads (:mod:`hil.wire.layout`); ``tests/wire/test_protocol.py``
proves the result identical to cantools' encoding (every message, every page, random raw
values).  Bus load: :mod:`hil.wire.busload` (re-exported here).

Every frame follows AUTOSAR E2E profile 2 (as in :mod:`cantools.autosar`):

    byte 0        CRC-8H2F (poly 0x2F, init 0xFF, final xor 0xFF) over
                  bytes 1..DLC-1 followed by DataIDList[counter]
    byte 1 [3:0]  alive counter 0..15, +1 per frame of that ID
    byte 1 [7:4]  a per-message nibble: cycle tag, multiplexer page or state
    bytes 2..     raw integers, little endian (the board is integer-only)

Values travel as tuples of raw integers in the order of the page's fields
(:meth:`Protocol.fields`); flag bits travel as one integer per flag word
(``CMD_Flags``, ``PS_Faults``) with the masks ``CMD_FLAG_*`` / ``FAULT_*`` of this module.
By name: :meth:`Protocol.named`, :meth:`Protocol.values_of`, :meth:`Sender.pack_named`.

Receivers (:class:`Receiver`) check, in this order, and count and drop:
unknown frame (ID not in the DBC, unknown multiplexer page, remote, error,
extended-ID or FD frame), wrong DLC, bad CRC, stale counter (delta 0: the
same frame again) and skipped counter (delta > 1: frames were lost or
injected).  After a skip the receiver re-synchronises on the frame it
dropped, so the stream resumes with the next frame (see docs/can-protocol.md).

Named constants read from the DBC (module attributes, resolved on first use):
``STATE_BOOT .. STATE_FAULT`` and ``STATE_NAMES`` (value table of the ``*_State`` signals),
``CLOCK_LOCKSTEP``/``CLOCK_REALTIME`` (``PD_ClockMode``), the ``CMD_Flags`` masks
``CMD_FLAG_SP_HELD``, ``CMD_FLAG_SAT_W1``, ``CMD_FLAG_SAT_W2``, ``CMD_FLAG_WATCHDOG`` and the
``PS_Faults`` masks ``FAULT_ILIM1``, ``FAULT_ILIM2``, ``FAULT_ULIM1``, ``FAULT_ULIM2``,
``FAULT_CLIPPED``, ``FAULT_CMD_HELD``, ``FAULT_AMP_OFF``.
"""
from __future__ import annotations

import functools
import struct
from dataclasses import dataclass
from typing import Mapping

from hil.wire import layout as _layout
from hil.wire.busload import BusLoad, BusLoadRow, bus_load, frame_bits  # noqa: F401  (re-exported)
from hil.wire.dbc import DBC_PATH, TAG_MOD, data_ids as _data_ids, load_database  # noqa: F401  (re-exported)
from hil.wire.e2e import crc8_h2f, e2e_p2_crc  # noqa: F401  (re-exported)
from hil.wire.endpoint import Receiver, RxStats, Sender  # noqa: F401  (re-exported)
from hil.wire.layout import join_wide, split_wide

__all__ = ["DBC_PATH", "TAG_MOD", "COUNTER_SAT", "load_database", "crc8_h2f", "e2e_p2_crc", "FrameSpec", "Protocol",
           "default_protocol", "name_prefix", "wrap24", "sat_u16", "Sender", "RxStats", "Receiver", "tag_ahead",
           "frame_bits", "BusLoad", "BusLoadRow", "bus_load"]

COUNTER_SAT = 0xFFFF  # diagnostic counters saturate here on the wire


def __getattr__(name: str):
    """The DBC's named constants (``STATE_RUN``, ``CMD_FLAG_SP_HELD``, ...), cached as globals."""
    if not name.startswith("__"):
        consts = default_protocol().constants
        if name in consts:
            globals()[name] = consts[name]
            return consts[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class FrameSpec:
    """Everything the codec needs about one message, read from the DBC."""
    name: str
    frame_id: int
    dlc: int
    cycle_ms: int                       # GenMsgCycleTime at the default 1 kHz cycle
    data_ids: tuple[int, ...]           # E2E DataIDList, indexed by the alive counter
    nibble: str                         # signal in byte 1 bits 4..7
    pages: dict                         # page (or None) -> (struct.Struct, field names)
    multiplexed: bool
    senders: tuple[str, ...]
    layouts: dict                       # page (or None) -> hil.wire.layout.PageLayout
    wide: bool = False                  # some page has a 24-bit field (split into 16 + 8 bits)

    def struct_for(self, page: int | None) -> struct.Struct:
        return self.pages[page][0]


def _spec(m) -> FrameSpec:
    nibble, lays = _layout.page_layouts(m)
    pages = {}
    for page, lay in lays.items():
        s = struct.Struct(lay.fmt)
        if s.size != m.length:
            raise ValueError(f"codec layout of {m.name} page {page} is {s.size} bytes, the DBC says {m.length}")
        pages[page] = (s, lay.names)
    return FrameSpec(name=m.name, frame_id=m.frame_id, dlc=m.length, cycle_ms=int(m.cycle_time or 0),
                     data_ids=_data_ids(m), nibble=nibble, pages=pages, multiplexed=m.is_multiplexed(),
                     senders=tuple(m.senders), layouts=lays, wide=any(lay.wide for lay in lays.values()))


class Protocol:
    """The frame set of the bench, built once from the DBC (use :func:`default_protocol`)."""

    def __init__(self, db=None):
        db = db if db is not None else load_database()
        self.db = db
        self.specs: dict[str, FrameSpec] = {m.name: _spec(m) for m in db.messages}
        self.by_id: dict[int, FrameSpec] = {s.frame_id: s for s in self.specs.values()}
        self.constants: dict = _layout.constants(db)
        self.constants["STATE_NAMES"] = {v: k[len("STATE_"):] for k, v in self.constants.items()
                                         if k.startswith("STATE_")}
        self._signals = {s.name: s for m in db.messages for s in m.signals}
        # frame IDs as attributes for the hot path
        ids = {"ID_FEEDBACK": "PLANT_FEEDBACK", "ID_COMMAND": "BOARD_COMMAND", "ID_SETPOINT": "HOST_SETPOINT",
               "ID_STATUS": "PLANT_STATUS", "ID_MOTOR": "PLANT_MOTOR", "ID_DIAG": "PLANT_DIAG",
               "ID_BOARD_STATUS": "BOARD_STATUS", "ID_HOST_HB": "HOST_HEARTBEAT",
               "ID_BOARD_HB": "BOARD_HEARTBEAT", "ID_PLANT_HB": "PLANT_HEARTBEAT"}
        for attr, name in ids.items():
            setattr(self, attr, self.spec(name).frame_id)

    def spec(self, name: str) -> FrameSpec:
        try:
            return self.specs[name]
        except KeyError:
            raise ValueError(f"unknown message {name!r} (known: {', '.join(self.specs)})") from None

    def base_cycle_ms(self) -> int:
        """The control cycle the DBC cycle times refer to (PLANT_FEEDBACK's)."""
        return self.specs["PLANT_FEEDBACK"].cycle_ms

    def divider(self, name: str) -> int:
        """Send every ``divider`` control cycles (DBC cycle time / control cycle)."""
        c = self.specs[name].cycle_ms
        b = self.base_cycle_ms()
        if c <= 0 or c % b:
            raise ValueError(f"message {name}: cycle time {c} ms is not a multiple of {b} ms")
        return c // b

    # ---------------- signals by name ----------------
    def fields(self, name: str, page: int | None = None) -> tuple[str, ...]:
        """Field names of a page's values tuple, in order (flag bits as their WORD)."""
        spec = self.spec(name)
        try:
            return spec.pages[page if spec.multiplexed else None][1]
        except KeyError:
            raise ValueError(f"message {name} has no page {page!r} (pages: {sorted(spec.pages)})") from None

    def named(self, name: str, page: int | None, values: tuple, *, bits: bool = False) -> dict:
        """Raw values of a page by field name; ``bits=True`` adds each flag bit by its signal name."""
        out = dict(zip(self.fields(name, page), values))
        if bits:
            spec = self.specs[name]
            for f in spec.layouts[page if spec.multiplexed else None].fields:
                for sig, shift, n in f.bits:
                    out[sig] = (out[f.name] >> shift) & ((1 << n) - 1)
        return out

    def values_of(self, name: str, page: int | None, mapping: Mapping[str, int]) -> tuple:
        """The values tuple of a page from raw values by field name (other keys are ignored)."""
        names = self.fields(name, page)
        try:
            return tuple(mapping[n] for n in names)
        except KeyError as e:
            raise ValueError(f"{name} page {page}: no value for field {e.args[0]}") from None

    def physical(self, name: str, page: int | None, values: tuple) -> dict:
        """Values of a page by field name in the DBC's physical units (flag words stay raw)."""
        out = {}
        for n, v in zip(self.fields(name, page), values):
            s = self._signals.get(n)
            out[n] = v * s.scale + s.offset if s is not None else v
        return out

    def scale(self, signal: str) -> float:
        """DBC factor of a signal (physical = raw * scale + offset)."""
        return self.signal(signal).scale

    def raw_limits(self, signal: str) -> tuple[int, int]:
        """Raw range of a signal: its field, narrowed by the DBC's physical [min|max]."""
        return _layout.raw_limits(self.signal(signal))

    def signal(self, signal: str):
        try:
            return self._signals[signal]
        except KeyError:
            raise ValueError(f"unknown DBC signal {signal!r}") from None

    # ---------------- raw codec ----------------
    def pack(self, name: str, counter: int, nibble: int, values: tuple, page: int | None = None) -> bytes:
        """Frame bytes of ``name`` with the given alive counter, nibble and raw field values.

        For multiplexed messages the nibble is the page and selects the layout.
        """
        spec = self.specs[name]
        if spec.multiplexed:
            page = nibble
        s = spec.pages[page][0]
        if spec.wide:
            values = split_wide(values, spec.layouts[page])
        b1 = (counter & 0xF) | ((nibble & 0xF) << 4)
        body = s.pack(0, b1, *values)
        crc = e2e_p2_crc(memoryview(body)[1:], spec.data_ids[counter & 0xF])
        return bytes((crc,)) + body[1:]

    def unpack(self, name: str, data: bytes) -> tuple[int, int, tuple]:
        """(counter, nibble, raw values) of a frame; no checks (see :class:`Receiver`)."""
        spec = self.specs[name]
        b1 = data[1]
        nib = b1 >> 4
        page = nib if spec.multiplexed else None
        vals = spec.pages[page][0].unpack(data)[2:]
        if spec.wide:
            vals = join_wide(vals, spec.layouts[page])
        return b1 & 0xF, nib, vals

    # ---------------- cantools reference (slow; tests, tools) ----------------
    def encode_cantools(self, name: str, counter: int, nibble: int, values: tuple) -> bytes:
        """Same frame as :meth:`pack`, encoded by cantools from the DBC plus cantools' E2E CRC."""
        from cantools.autosar import apply_profile2_crc
        spec = self.specs[name]
        page = nibble if spec.multiplexed else None
        sig = {f"{name_prefix(spec)}_CRC": 0, f"{name_prefix(spec)}_Counter": counter, spec.nibble: nibble}
        sig.update(self.named(name, page, values, bits=True))
        for f in spec.layouts[page].fields:
            if f.bits:
                del sig[f.name]
        msg = self.db.get_message_by_name(name)
        raw = msg.encode(sig, scaling=False, strict=True)
        return bytes(apply_profile2_crc(raw, spec.data_ids[counter]))

    def decode_cantools(self, frame_id: int, data: bytes) -> dict:
        """Physical values of a frame, decoded by cantools (for humans and reports)."""
        return self.db.decode_message(frame_id, data, decode_choices=False)


def name_prefix(spec: FrameSpec) -> str:
    """Signal-name prefix of a message: ``FB`` for ``FB_Tag`` etc."""
    return spec.nibble.split("_", 1)[0]


def wrap24(v: int) -> int:
    """Two's-complement wrap of an integer to 24 bits (motor positions on the wire)."""
    u = v & 0xFFFFFF
    return u - 0x1000000 if u & 0x800000 else u


def sat_u16(v: int) -> int:
    """Diagnostic counter on the wire: clamp to 0..65535."""
    return v if v < COUNTER_SAT else COUNTER_SAT


@functools.lru_cache(maxsize=1)
def default_protocol() -> Protocol:
    """The packaged protocol (parsed once per process)."""
    return Protocol()


# ----------------------------------------------------------------------------------------------
# modular tag arithmetic
# ----------------------------------------------------------------------------------------------
def tag_ahead(tag: int, ref: int) -> int:
    """How many cycles ``tag`` is ahead of ``ref`` modulo 16, in -8..7."""
    d = (tag - ref) & 0xF
    return d - 16 if d >= 8 else d
