"""The CAN protocol of the bench: one DBC file, E2E protection, a fast frame codec, bus load.

The single source of the wire layout is ``hil/wire/backlash.dbc`` (loaded with
cantools).  This module reads frame IDs, lengths, cycle times and the E2E
DataID lists from it; the hot path packs and unpacks with precompiled
:class:`struct.Struct` formats whose identity with cantools' encoding of the
DBC is proven by ``tests/test_protocol.py`` (every message, every page,
random raw values).

Every frame follows AUTOSAR E2E profile 2 (as in :mod:`cantools.autosar`):

    byte 0        CRC-8H2F (poly 0x2F, init 0xFF, final xor 0xFF) over
                  bytes 1..DLC-1 followed by DataIDList[counter]
    byte 1 [3:0]  alive counter 0..15, +1 per frame of that ID
    byte 1 [7:4]  a per-message nibble: cycle tag, multiplexer page or state
    bytes 2..     raw integers, little endian (the board is integer-only)

Receivers (:class:`Receiver`) check, in this order, and count and drop:
unknown frame (ID not in the DBC, unknown multiplexer page, remote, error,
extended-ID or FD frame), wrong DLC, bad CRC, stale counter (delta 0: the
same frame again) and skipped counter (delta > 1: frames were lost or
injected).  After a skip the receiver re-synchronises on the frame it
dropped, so the stream resumes with the next frame (see docs/can-protocol.md).
"""
from __future__ import annotations

import functools
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

DBC_PATH = Path(__file__).with_name("backlash.dbc")

#: heartbeat / node states (``*_State`` signals)
STATE_BOOT, STATE_READY, STATE_RUN, STATE_STOP, STATE_FAULT = 0, 1, 2, 3, 4
STATE_NAMES = {0: "BOOT", 1: "READY", 2: "RUN", 3: "STOP", 4: "FAULT"}
#: PD_ClockMode values
CLOCK_LOCKSTEP, CLOCK_REALTIME = 0, 1

#: CMD_Flags bits
CMD_FLAG_SP_HELD = 0x01
CMD_FLAG_SAT_W1 = 0x02
CMD_FLAG_SAT_W2 = 0x04
#: PS_Faults bits
FAULT_ILIM1, FAULT_ILIM2, FAULT_ULIM1, FAULT_ULIM2 = 0x01, 0x02, 0x04, 0x08
FAULT_CLIPPED, FAULT_CMD_HELD = 0x10, 0x20

TAG_MOD = 16          # cycle tags and alive counters run modulo 16 (4-bit fields)
COUNTER_SAT = 0xFFFF  # diagnostic counters saturate here on the wire

# ----------------------------------------------------------------------------------------------
# CRC-8H2F (AUTOSAR), table driven
# ----------------------------------------------------------------------------------------------
_POLY = 0x2F


def _make_table() -> tuple[int, ...]:
    t = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ _POLY) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        t.append(c)
    return tuple(t)


_CRC_TABLE = _make_table()


def crc8_h2f(data: bytes | bytearray | memoryview, crc: int = 0xFF) -> int:
    """CRC-8H2F without final xor: returns the register after ``data``, starting from ``crc``."""
    t = _CRC_TABLE
    for b in data:
        crc = t[crc ^ b]
    return crc


def e2e_p2_crc(body: bytes | bytearray | memoryview, data_id: int) -> int:
    """AUTOSAR E2E profile 2 CRC of a frame whose bytes 1..DLC-1 are ``body``.

    CRC-8H2F (init 0xFF, final xor 0xFF) over ``body`` then ``data_id``; equal to
    ``cantools.autosar.compute_profile2_crc(b"\\0" + body, data_id)``.
    """
    t = _CRC_TABLE
    crc = 0xFF
    for b in body:
        crc = t[crc ^ b]
    return t[crc ^ data_id] ^ 0xFF


# ----------------------------------------------------------------------------------------------
# the DBC
# ----------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=4)
def load_database(path: str | None = None):
    """Load the bench DBC with cantools (cached).  ``path`` defaults to the packaged file."""
    import cantools   # imported lazily: nodes that only use the codec do not pay for it
    p = Path(path) if path else DBC_PATH
    if not p.is_file():
        raise FileNotFoundError(f"DBC file not found: {p}")
    return cantools.database.load_file(str(p), database_format="dbc", strict=True)


#: struct layouts of bytes 0..DLC-1 per message and multiplexer page.  Byte 0 is the CRC, byte 1 the
#: counter | nibble << 4; the remaining fields are listed by DBC signal name so that the test can map
#: them onto cantools' encoding.  ``None`` as page key: not multiplexed.
_LAYOUTS: dict[str, dict[int | None, tuple[str, tuple[str, ...]]]] = {
    "PLANT_FEEDBACK": {None: ("<BBI", ("FB_LoadPos",))},
    "BOARD_COMMAND": {None: ("<BBhhB", ("CMD_W1", "CMD_W2", "CMD_Flags"))},
    "HOST_SETPOINT": {None: ("<BBi", ("SP_PhiC",))},
    "PLANT_STATUS": {0: ("<BBhhH", ("PS_I1", "PS_I2", "PS_Cycle")),
                     1: ("<BBhhh", ("PS_U1", "PS_U2", "PS_WLoad")),
                     2: ("<BBhhH", ("PS_TauG1", "PS_TauG2", "PS_Faults"))},
    # two signed 24-bit fields: packed as (low 16, high 8) pairs, see _pack_motor / _unpack_motor
    "PLANT_MOTOR": {None: ("<BBHBHB", ("PM_Pos1", "PM_Pos2"))},
    "PLANT_DIAG": {0: ("<BBHHH", ("PD_BadDlc", "PD_BadCrc", "PD_Stale")),
                   1: ("<BBHHH", ("PD_Skipped", "PD_UnknownId", "PD_LateCmd")),
                   2: ("<BBHHBB", ("PD_MissingCmd", "PD_DeadlineMiss", "PD_ClockMode", "PD_State"))},
    "BOARD_STATUS": {0: ("<BBBBHH", ("BS_Mode", "BS_State", "BS_SatW1", "BS_SatW2")),
                     1: ("<BBHHH", ("BS_BadDlc", "BS_BadCrc", "BS_Stale")),
                     2: ("<BBHHH", ("BS_Skipped", "BS_UnknownId", "BS_MissingSp")),
                     3: ("<BBHHH", ("BS_LateSp", "BS_SatInt", "BS_Steps"))},
    "HOST_HEARTBEAT": {None: ("<BBH", ("HH_Uptime",))},
    "BOARD_HEARTBEAT": {None: ("<BBH", ("BH_Uptime",))},
    "PLANT_HEARTBEAT": {None: ("<BBH", ("PH_Uptime",))},
}
#: name of the signal in the upper nibble of byte 1, per message
_NIBBLE = {"PLANT_FEEDBACK": "FB_Tag", "BOARD_COMMAND": "CMD_Tag", "HOST_SETPOINT": "SP_Tag",
           "PLANT_STATUS": "PS_Page", "PLANT_MOTOR": "PM_Tag", "PLANT_DIAG": "PD_Page",
           "BOARD_STATUS": "BS_Page", "HOST_HEARTBEAT": "HH_State", "BOARD_HEARTBEAT": "BH_State",
           "PLANT_HEARTBEAT": "PH_State"}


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

    def struct_for(self, page: int | None) -> struct.Struct:
        return self.pages[page][0]


class Protocol:
    """The frame set of the bench, built once from the DBC (use :func:`default_protocol`)."""

    def __init__(self, db=None):
        db = db if db is not None else load_database()
        self.db = db
        self.specs: dict[str, FrameSpec] = {}
        names_in_dbc = {m.name for m in db.messages}
        if names_in_dbc != set(_LAYOUTS):
            raise ValueError(f"DBC messages {sorted(names_in_dbc)} do not match the codec "
                             f"layouts {sorted(_LAYOUTS)}")
        for m in db.messages:
            attr = m.dbc.attributes.get("E2E_DataIDList") if m.dbc else None
            if attr is None:
                raise ValueError(f"DBC message {m.name} lacks the E2E_DataIDList attribute")
            ids = tuple(int(x, 0) for x in str(attr.value).split(","))
            if len(ids) != TAG_MOD or not all(0 <= i <= 255 for i in ids):
                raise ValueError(f"DBC message {m.name}: E2E_DataIDList needs 16 byte values")
            pages = {}
            for page, (fmt, fields_) in _LAYOUTS[m.name].items():
                s = struct.Struct(fmt)
                if s.size != m.length:
                    raise ValueError(f"codec layout of {m.name} page {page} is {s.size} bytes, "
                                     f"the DBC says {m.length}")
                pages[page] = (s, fields_)
            self.specs[m.name] = FrameSpec(
                name=m.name, frame_id=m.frame_id, dlc=m.length, cycle_ms=int(m.cycle_time or 0),
                data_ids=ids, nibble=_NIBBLE[m.name], pages=pages,
                multiplexed=m.is_multiplexed(), senders=tuple(m.senders))
        self.by_id: dict[int, FrameSpec] = {s.frame_id: s for s in self.specs.values()}
        # frame IDs as attributes for the hot path
        self.ID_FEEDBACK = self.specs["PLANT_FEEDBACK"].frame_id
        self.ID_COMMAND = self.specs["BOARD_COMMAND"].frame_id
        self.ID_SETPOINT = self.specs["HOST_SETPOINT"].frame_id
        self.ID_STATUS = self.specs["PLANT_STATUS"].frame_id
        self.ID_MOTOR = self.specs["PLANT_MOTOR"].frame_id
        self.ID_DIAG = self.specs["PLANT_DIAG"].frame_id
        self.ID_BOARD_STATUS = self.specs["BOARD_STATUS"].frame_id
        self.ID_HOST_HB = self.specs["HOST_HEARTBEAT"].frame_id
        self.ID_BOARD_HB = self.specs["BOARD_HEARTBEAT"].frame_id
        self.ID_PLANT_HB = self.specs["PLANT_HEARTBEAT"].frame_id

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

    # ---------------- raw codec ----------------
    def pack(self, name: str, counter: int, nibble: int, values: tuple, page: int | None = None) -> bytes:
        """Frame bytes of ``name`` with the given alive counter, nibble and raw field values.

        For multiplexed messages the nibble is the page and selects the layout.
        """
        spec = self.specs[name]
        if spec.multiplexed:
            page = nibble
        s = spec.pages[page][0]
        if name == "PLANT_MOTOR":
            values = _pack_motor(values)
        b1 = (counter & 0xF) | ((nibble & 0xF) << 4)
        body = s.pack(0, b1, *values)
        crc = e2e_p2_crc(memoryview(body)[1:], spec.data_ids[counter & 0xF])
        return bytes((crc,)) + body[1:]

    def unpack(self, name: str, data: bytes) -> tuple[int, int, tuple]:
        """(counter, nibble, raw values) of a frame; no checks (see :class:`Receiver`)."""
        spec = self.specs[name]
        b1 = data[1]
        nib = b1 >> 4
        s = spec.pages[nib if spec.multiplexed else None][0]
        vals = s.unpack(data)[2:]
        if name == "PLANT_MOTOR":
            vals = _unpack_motor(vals)
        return b1 & 0xF, nib, vals

    # ---------------- cantools reference (slow; tests, tools) ----------------
    def encode_cantools(self, name: str, counter: int, nibble: int, values: tuple) -> bytes:
        """Same frame as :meth:`pack`, encoded by cantools from the DBC plus cantools' E2E CRC."""
        from cantools.autosar import apply_profile2_crc
        spec = self.specs[name]
        page = nibble if spec.multiplexed else None
        fields_ = spec.pages[page][1]
        sig = {f"{name_prefix(spec)}_CRC": 0, f"{name_prefix(spec)}_Counter": counter, spec.nibble: nibble}
        sig.update(zip(fields_, values))
        msg = self.db.get_message_by_name(name)
        raw = msg.encode(sig, scaling=False, strict=True)
        return bytes(apply_profile2_crc(raw, spec.data_ids[counter]))

    def decode_cantools(self, frame_id: int, data: bytes) -> dict:
        """Physical values of a frame, decoded by cantools (for humans and reports)."""
        return self.db.decode_message(frame_id, data, decode_choices=False)


def name_prefix(spec: FrameSpec) -> str:
    """Signal-name prefix of a message: ``FB`` for ``FB_Tag`` etc."""
    return spec.nibble.split("_", 1)[0]


def _pack_motor(values: tuple) -> tuple:
    out = []
    for v in values:
        u = v & 0xFFFFFF
        out += [u & 0xFFFF, u >> 16]
    return tuple(out)


def _unpack_motor(vals: tuple) -> tuple:
    res = []
    for lo, hi in zip(vals[0::2], vals[1::2]):
        u = lo | (hi << 16)
        res.append(u - 0x1000000 if u & 0x800000 else u)
    return tuple(res)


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
# senders and receivers
# ----------------------------------------------------------------------------------------------
class Sender:
    """Alive counters of the messages one node sends; :meth:`pack` returns frame bytes."""

    def __init__(self, proto: Protocol, names: Iterable[str]):
        self.proto = proto
        self.counters = {n: 0 for n in names}
        for n in self.counters:
            proto.spec(n)

    def pack(self, name: str, nibble: int, *values: int) -> bytes:
        c = self.counters[name]
        self.counters[name] = (c + 1) & 0xF
        return self.proto.pack(name, c, nibble, values)


@dataclass
class RxStats:
    """Frames a receiver dropped, by reason (and how many it accepted)."""
    accepted: int = 0
    bad_dlc: int = 0
    bad_crc: int = 0
    stale: int = 0
    skipped: int = 0
    unknown_id: int = 0
    ignored: int = 0     # valid DBC frames this node does not consume (not an error)

    def dropped(self) -> int:
        return self.bad_dlc + self.bad_crc + self.stale + self.skipped + self.unknown_id

    def as_dict(self) -> dict:
        return {"accepted": self.accepted, "bad_dlc": self.bad_dlc, "bad_crc": self.bad_crc,
                "stale": self.stale, "skipped": self.skipped, "unknown_id": self.unknown_id,
                "ignored": self.ignored}


class Receiver:
    """Checks and decodes the frames one node consumes; counts and drops bad ones.

    ``accept`` lists the message names the node consumes; other DBC frames are
    ignored (counted in ``stats.ignored``, not as errors) without checking.
    ``resync_s``: after this long without a valid frame of an ID the next
    counter value is accepted as is (a restarted sender).
    """

    def __init__(self, proto: Protocol, accept: Iterable[str], resync_s: float = 0.5):
        self.proto = proto
        self.stats = RxStats()
        self.resync_s = resync_s
        self._accept: dict[int, FrameSpec] = {}
        for n in accept:
            s = proto.spec(n)
            self._accept[s.frame_id] = s
        self._known = set(proto.by_id)
        self._last: dict[int, int] = {}        # frame id -> last accepted counter
        self._last_t: dict[int, float] = {}

    def reset_counters(self) -> None:
        """Forget the alive counters (accept any next value), e.g. at the start of a run."""
        self._last.clear()
        self._last_t.clear()

    def feed(self, msg) -> tuple[str, int, tuple] | None:
        """Check one python-can message; return (name, nibble, raw values) or None if dropped/ignored."""
        st = self.stats
        fid = msg.arbitration_id
        spec = self._accept.get(fid)
        if spec is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            if fid in self._known and not (msg.is_extended_id or msg.is_remote_frame
                                           or msg.is_error_frame or msg.is_fd):
                st.ignored += 1
            else:
                st.unknown_id += 1
            return None
        data = msg.data
        if len(data) != spec.dlc or msg.dlc != spec.dlc:
            st.bad_dlc += 1
            return None
        b1 = data[1]
        ctr = b1 & 0xF
        nib = b1 >> 4
        if spec.multiplexed and nib not in spec.pages:
            st.unknown_id += 1
            return None
        if e2e_p2_crc(memoryview(data)[1:], spec.data_ids[ctr]) != data[0]:
            st.bad_crc += 1
            return None
        now = time.monotonic()
        last = self._last.get(fid)
        if last is not None and now - self._last_t[fid] <= self.resync_s:
            delta = (ctr - last) & 0xF
            if delta == 0:
                st.stale += 1
                return None
            if delta != 1:
                st.skipped += 1
                self._last[fid] = ctr
                self._last_t[fid] = now
                return None
        self._last[fid] = ctr
        self._last_t[fid] = now
        st.accepted += 1
        s = spec.pages[nib if spec.multiplexed else None][0]
        vals = s.unpack(data)[2:]
        if fid == self.proto.ID_MOTOR:
            vals = _unpack_motor(vals)
        return spec.name, nib, vals


# ----------------------------------------------------------------------------------------------
# bus load
# ----------------------------------------------------------------------------------------------
def frame_bits(dlc: int, extended: bool = False, stuffing: str = "worst") -> int:
    """Bits a classic CAN data frame occupies on the bus, including the 3-bit intermission.

    Standard (11-bit) frame: 47 + 8 n bits without stuffing; worst-case stuff bits
    floor((34 + 8 n - 1) / 4) (Davis et al. 2007), i.e. 135 bits for n = 8.
    Extended (29-bit) frame: 67 + 8 n, stuff bits floor((54 + 8 n - 1) / 4).
    """
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN DLC must be 0..8, got {dlc!r}")
    if stuffing not in ("worst", "none"):
        raise ValueError(f"stuffing must be 'worst' or 'none', got {stuffing!r}")
    base, stuffed = (67, 54) if extended else (47, 34)
    bits = base + 8 * dlc
    if stuffing == "worst":
        bits += (stuffed + 8 * dlc - 1) // 4
    return bits


@dataclass
class BusLoadRow:
    name: str
    frame_id: int
    dlc: int
    period_s: float
    bits_worst: int
    bits_nominal: int

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.period_s


@dataclass
class BusLoad:
    bitrate: float
    Ts: float
    rows: list[BusLoadRow] = field(default_factory=list)

    @property
    def bits_per_s_worst(self) -> float:
        return sum(r.bits_worst / r.period_s for r in self.rows)

    @property
    def bits_per_s_nominal(self) -> float:
        return sum(r.bits_nominal / r.period_s for r in self.rows)

    @property
    def load_worst(self) -> float:
        """Bus load with worst-case bit stuffing, fraction of the bitrate."""
        return self.bits_per_s_worst / self.bitrate

    @property
    def load_nominal(self) -> float:
        return self.bits_per_s_nominal / self.bitrate

    def as_dict(self) -> dict:
        return {"bitrate": self.bitrate, "Ts": self.Ts, "load_worst": self.load_worst,
                "load_nominal": self.load_nominal,
                "frames": [{"name": r.name, "id": r.frame_id, "dlc": r.dlc, "rate_hz": r.rate_hz,
                            "bits_worst": r.bits_worst} for r in self.rows]}

    def format(self) -> str:
        lines = [f"CAN bus load at {self.bitrate / 1e6:g} Mbit/s, control cycle {self.Ts * 1e3:g} ms "
                 f"(worst-case bit stuffing):",
                 f"  {'frame':<16} {'id':>5} {'dlc':>3} {'rate/Hz':>8} {'bits':>5} {'load':>7}"]
        for r in self.rows:
            lines.append(f"  {r.name:<16} {r.frame_id:#5x} {r.dlc:>3} {r.rate_hz:>8.1f} {r.bits_worst:>5} "
                         f"{100 * r.bits_worst / r.period_s / self.bitrate:>6.2f}%")
        lines.append(f"  total {100 * self.load_worst:.1f} % worst case, {100 * self.load_nominal:.1f} % "
                     f"without stuffing (limit 50 %)")
        return "\n".join(lines)


def bus_load(proto: Protocol | None = None, bitrate: float = 1_000_000.0, Ts: float = 1.0e-3,
             status_every: int | None = None) -> BusLoad:
    """Bus load of the bench's frame schedule.

    Cyclic frames are sent every ``divider`` control cycles (DBC cycle time at
    the 1 kHz base cycle), so their period scales with ``Ts`` [s]; heartbeats
    (100 ms) are wall-clock periodic.  ``status_every`` overrides the
    PLANT_STATUS divider (a plant node option).
    """
    proto = proto or default_protocol()
    if bitrate <= 0 or Ts <= 0:
        raise ValueError(f"bitrate and Ts must be > 0, got {bitrate!r}, {Ts!r}")
    out = BusLoad(bitrate=float(bitrate), Ts=float(Ts))
    for s in sorted(proto.specs.values(), key=lambda s: s.frame_id):
        if "HEARTBEAT" in s.name:
            period = s.cycle_ms * 1e-3
        else:
            div = proto.divider(s.name)
            if s.name == "PLANT_STATUS" and status_every is not None:
                div = int(status_every)
            period = div * Ts
        out.rows.append(BusLoadRow(s.name, s.frame_id, s.dlc, period,
                                   frame_bits(s.dlc), frame_bits(s.dlc, stuffing="none")))
    return out


# ----------------------------------------------------------------------------------------------
# modular tag arithmetic
# ----------------------------------------------------------------------------------------------
def tag_ahead(tag: int, ref: int) -> int:
    """How many cycles ``tag`` is ahead of ``ref`` modulo 16, in -8..7."""
    d = (tag - ref) & 0xF
    return d - 16 if d >= 8 else d
