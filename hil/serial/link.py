"""Serial link protocol between the bench host and a board on a UART.

Layers, bottom up (the full description and the decisions are in
``docs/serial-link.md``):

1. **Byte framing: COBS** (Consistent Overhead Byte Stuffing) with a ``0x00``
   delimiter before and after every frame.  The encoded frame contains no zero byte, so a
   receiver that lost sync (noise, a cable plugged in mid-frame, a board reset)
   resynchronises at the next ``0x00``: at most one frame is lost.  Overhead is
   one byte per started 254 bytes plus the two delimiters.
2. **Frame**: ``type:u8 | seq:u8 | ack:u8 | len:u8 | payload[len] | crc:u16 big-endian``
   (link version 2; ``len`` = payload bytes, checked against the decoded length, so a lost
   trailing byte can never pass as a shorter frame, see docs/serial-link.md).
   ``seq`` counts the sender's frames modulo 256 (gaps = lost frames); ``ack``
   is the ``seq`` of the last frame the sender received from the other side
   (the bridge matches a command to the feedback that caused it and measures
   the round trip with it).  ``crc`` is **CRC-16/CCITT-FALSE** (poly 0x1021,
   init 0xFFFF, no reflection, xorout 0; check value 0x29B1 over ``b"123456789"``)
   computed over type, seq, ack, len and payload.  A frame whose seq repeats one of the last
   :data:`REPLAY_WINDOW` sequence numbers is a replay: counted and dropped.
3. **Message types** (:data:`MessageType`): the CAN frames that reach or
   leave the board (feedback, setpoint, motor encoders, heartbeats in;
   commands, status, heartbeat out) plus the link-local HELLO.
   The payload of a CAN-mirroring type is the CAN frame's data field, byte for
   byte: the layout (signal names, widths, order, scalings, alive counter,
   CRC-8) has ONE home, the DBC / :mod:`hil.wire.protocol`; this module never
   repeats it.

Everything here is pure bytes-in / bytes-out (no I/O); the transports live in
:mod:`hil.serial.bridge` and :mod:`hil.serial.board`.
"""
from __future__ import annotations

import enum
from binascii import crc_hqx as _crc_hqx
from dataclasses import dataclass, field

from cobs import cobs as _cobs

# --------------------------------------------------------------------------- CRC-16

#: CRC-16/CCITT-FALSE parameters (Rocksoft model): width 16, poly 0x1021, init 0xFFFF,
#: refin = refout = False, xorout 0x0000, check 0x29B1, residue 0x0000.
CRC16_POLY = 0x1021
CRC16_INIT = 0xFFFF
CRC16_CHECK = 0x29B1


def crc16_ccitt_false(data: bytes | bytearray | memoryview, crc: int = CRC16_INIT) -> int:
    """CRC-16/CCITT-FALSE of ``data``; ``crc`` continues a running CRC.

    Library, not hand-written: the standard library's ``binascii.crc_hqx`` is the CRC-CCITT
    (poly 0x1021, MSB first, no reflection, no xorout) with the start value as argument, so
    ``crc_hqx(data, 0xFFFF)`` is CRC-16/CCITT-FALSE.  It replaced a table-driven Python loop:
    0.11 vs 0.88 us over a FEEDBACK frame's 11 bytes (``python benchmarks/bench_link_codec.py``),
    equal on 12 000 vectors (``tests/serial/test_link_libraries.py``).  The firmware's C link
    keeps its table (link.c); the two are compared byte for byte by tests/serial/test_clink.py.
    """
    return _crc_hqx(data, crc)


# --------------------------------------------------------------------------- COBS


class FramingError(ValueError):
    """A byte string that is not a valid COBS block / frame."""


def cobs_encode(data: bytes | bytearray) -> bytes:
    """COBS-encode ``data`` (no delimiter appended); the result contains no zero byte.

    Cheshire & Baker's encoding: a run of 254 non-zero bytes closes a block with
    code 0xFF, and no empty block is added when the data ends right there, so the
    output length is len(data) + max(1, ceil(len(data) / 254)) at most.

    Library, not hand-written: the maintained ``cobs`` package (its C extension), 15x faster
    than the hand-written loop it replaced (0.07 vs 1.09 us per 13-byte frame, ``python
    benchmarks/bench_link_codec.py``) and byte-identical to it on 12 500 vectors (empty input,
    zeros, 253/254/255/508/509-byte runs, random data; ``tests/serial/test_link_libraries.py``,
    which keeps the hand-written code as the oracle).
    """
    return _cobs.encode(data)


def cobs_decode(data: bytes | bytearray) -> bytes:
    """Inverse of :func:`cobs_encode` (``data`` without delimiter); raises :class:`FramingError`.

    A strict wrapper of the ``cobs`` package's decoder: the package returns ``b""`` for an
    empty block, which is not the encoding of anything (``cobs_encode(b"")`` is ``01``), so
    the wrapper refuses it; every other block is accepted or refused exactly as by the
    hand-written decoder it replaced (12 500 valid and mutated blocks; 0.08 vs 0.82 us per
    14-byte block), the package's ``DecodeError`` becoming :class:`FramingError`.
    """
    if not data:
        raise FramingError("empty COBS block")
    try:
        return _cobs.decode(data)
    except _cobs.DecodeError as e:
        raise FramingError(f"invalid COBS block: {e}") from None


def cobs_max_encoded_len(n: int) -> int:
    """Worst-case COBS output length for ``n`` input bytes (no delimiter): n + max(1, ceil(n/254))."""
    return n + max(1, -(-n // 254))


# --------------------------------------------------------------------------- frames

HEADER_LEN = 4          # type, seq, ack, len
CRC_LEN = 2
#: Largest payload: a CAN FD data field.  Classic CAN frames use at most 8.
MAX_PAYLOAD = 64
MAX_RAW_LEN = HEADER_LEN + MAX_PAYLOAD + CRC_LEN
#: Longest encoded frame the receiver accepts before declaring overflow (excl. delimiter).
MAX_ENCODED_LEN = cobs_max_encoded_len(MAX_RAW_LEN)
DELIMITER = b"\x00"
#: Version carried in the HELLO payload; a receiver refuses (counts) other versions.
#: 2: explicit length byte (version 1 delivered a frame whose CRC low byte is 0 one byte short
#: when its last wire byte was lost).
LINK_VERSION = 2
#: A frame whose seq equals one of the last REPLAY_WINDOW accepted sequence numbers (the last
#: one included) is a replay: counted in ``replays`` and dropped.  A true gap of more than
#: 256 - REPLAY_WINDOW frames aliases onto the window and costs at most REPLAY_WINDOW more frames.
REPLAY_WINDOW = 32


class MessageType(enum.IntEnum):
    """Frame types: one per CAN frame that crosses the board's link, plus HELLO.

    0x0_ travel host -> board (frames the board consumes), 0x1_ board -> host
    (frames the board sends).  Each CAN-mirroring type carries that CAN frame's
    data field verbatim; :data:`CAN_NAMES` binds it to its DBC message by NAME
    and :class:`LinkMap` checks the binding against the DBC, so the layout
    itself is never written down here.
    """
    FEEDBACK = 0x01         # PLANT_FEEDBACK: load encoder of cycle k (the board's input)
    SETPOINT = 0x02         # HOST_SETPOINT: guidance phi_c
    MOTOR = 0x03            # PLANT_MOTOR: motor encoders
    HOST_HEARTBEAT = 0x04   # HOST_HEARTBEAT: run / stop
    PLANT_HEARTBEAT = 0x05  # PLANT_HEARTBEAT
    COMMAND = 0x11          # BOARD_COMMAND: speed words (the board's output)
    STATUS = 0x12           # BOARD_STATUS: mode, state, counters
    HEARTBEAT = 0x13        # BOARD_HEARTBEAT
    DIAG = 0x7E             # link-local, board -> host: firmware diagnostics (docs/pil.md; layout in target_diag.h)
    HELLO = 0x7F            # link-local: "(re)started"; payload = LINK_VERSION, role; re-bases seq tracking


#: DBC message carried by each CAN-mirroring type (names only: the layout lives in the DBC).
CAN_NAMES: dict[MessageType, str] = {
    MessageType.FEEDBACK: "PLANT_FEEDBACK",
    MessageType.SETPOINT: "HOST_SETPOINT",
    MessageType.MOTOR: "PLANT_MOTOR",
    MessageType.HOST_HEARTBEAT: "HOST_HEARTBEAT",
    MessageType.PLANT_HEARTBEAT: "PLANT_HEARTBEAT",
    MessageType.COMMAND: "BOARD_COMMAND",
    MessageType.STATUS: "BOARD_STATUS",
    MessageType.HEARTBEAT: "BOARD_HEARTBEAT",
}
#: the DBC node the serial link leads to
BOARD_NODE = "BOARD"
DOWN, UP = "down", "up"       # host -> board, board -> host


def _direction(mtype: int) -> str:
    return DOWN if mtype < 0x10 else UP


@dataclass(frozen=True)
class LinkEntry:
    """One CAN-mirroring message type bound to its DBC message."""
    mtype: MessageType
    name: str
    frame_id: int
    dlc: int
    direction: str            # DOWN (host -> board) or UP (board -> host)


class LinkMap:
    """The binding of :data:`CAN_NAMES` to the DBC, checked both ways.

    Refuses (ValueError) a binding whose DBC message is missing, whose
    direction disagrees with the DBC (UP types must be sent by BOARD, DOWN
    types received by it), and a DBC message the board sends or receives
    that has no type: a frame added to the DBC cannot silently miss the link.
    """

    def __init__(self, proto=None):
        if proto is None:
            from hil.wire.protocol import default_protocol
            proto = default_protocol()
        self.proto = proto
        db = proto.db
        self.by_type: dict[int, LinkEntry] = {}
        self.by_id: dict[int, LinkEntry] = {}
        board_msgs = set()
        for m in db.messages:
            rx = {r for sig in m.signals for r in sig.receivers}
            if BOARD_NODE in m.senders or BOARD_NODE in rx:
                board_msgs.add(m.name)
        for mtype, name in CAN_NAMES.items():
            try:
                m = db.get_message_by_name(name)
            except KeyError:
                raise ValueError(f"serial type {mtype.name} names DBC message {name!r}, "
                                 f"which the DBC does not have") from None
            rx = {r for sig in m.signals for r in sig.receivers}
            d = _direction(mtype)
            if d == UP and BOARD_NODE not in m.senders:
                raise ValueError(f"serial type {mtype.name} travels board -> host but the DBC says "
                                 f"{name} is sent by {m.senders}")
            if d == DOWN and (BOARD_NODE not in rx or BOARD_NODE in m.senders):
                raise ValueError(f"serial type {mtype.name} travels host -> board but the DBC says "
                                 f"{name} is sent by {m.senders} to {sorted(rx)}")
            if m.length > MAX_PAYLOAD:
                raise ValueError(f"DBC message {name} is {m.length} bytes, the link carries {MAX_PAYLOAD}")
            e = LinkEntry(mtype, name, m.frame_id, m.length, d)
            self.by_type[int(mtype)] = e
            self.by_id[m.frame_id] = e
        missing = board_msgs - set(CAN_NAMES.values())
        if missing:
            raise ValueError(f"DBC messages {sorted(missing)} are sent or received by {BOARD_NODE} "
                             f"but have no serial message type (add them to CAN_NAMES)")

    def entries(self, direction: str) -> list[LinkEntry]:
        return [e for e in self.by_type.values() if e.direction == direction]


#: link-local roles in the HELLO payload
ROLE_HOST, ROLE_BOARD = 0x48, 0x42    # 'H', 'B'


@dataclass(frozen=True)
class Frame:
    """One link frame (decoded): message type, sequence number, ack, payload bytes."""
    type: int
    seq: int
    ack: int
    payload: bytes = b""

    def __post_init__(self) -> None:
        for name in ("type", "seq", "ack"):
            v = getattr(self, name)
            if not isinstance(v, int) or not 0 <= v <= 0xFF:
                raise ValueError(f"frame {name} must be an integer in 0..255, got {v!r}")
        if len(self.payload) > MAX_PAYLOAD:
            raise ValueError(f"frame payload is {len(self.payload)} bytes, at most {MAX_PAYLOAD} allowed")


def encode_frame(frame: Frame) -> bytes:
    """Frame -> wire bytes: 0x00 + COBS(type seq ack len payload crc16) + 0x00.

    The leading delimiter ends whatever noise reached the line since the last
    frame, so that noise on an idle line costs no frame; back to back frames
    thus have an empty block (``00 00``) between them, which receivers ignore.
    """
    raw = bytes((frame.type, frame.seq, frame.ack, len(frame.payload))) + bytes(frame.payload)
    crc = crc16_ccitt_false(raw)
    return DELIMITER + cobs_encode(raw + bytes((crc >> 8, crc & 0xFF))) + DELIMITER


def decode_frame(block: bytes | bytearray) -> Frame:
    """One COBS block (without delimiter) -> Frame; raises :class:`FramingError` or :class:`CrcError`."""
    raw = cobs_decode(block)
    if len(raw) < HEADER_LEN + CRC_LEN:
        raise FramingError(f"frame of {len(raw)} bytes is shorter than header + CRC ({HEADER_LEN + CRC_LEN})")
    if len(raw) > MAX_RAW_LEN:
        raise FramingError(f"frame of {len(raw)} bytes exceeds {MAX_RAW_LEN}")
    if crc16_ccitt_false(raw) != 0:          # residue of CRC-16/CCITT-FALSE with the CRC appended is 0
        raise CrcError("CRC-16 mismatch")
    if raw[3] != len(raw) - HEADER_LEN - CRC_LEN:   # truncated (or padded) under a good CRC
        raise FramingError(f"length field {raw[3]} but {len(raw) - HEADER_LEN - CRC_LEN} payload bytes")
    return Frame(raw[0], raw[1], raw[2], bytes(raw[HEADER_LEN:-CRC_LEN]))


class CrcError(FramingError):
    """A well-formed COBS block whose CRC-16 does not match."""


def wire_len(payload_len: int) -> int:
    """Bytes on the wire for one frame with ``payload_len`` payload bytes (worst case, both delimiters)."""
    if not 0 <= payload_len <= MAX_PAYLOAD:
        raise ValueError(f"payload length must be in 0..{MAX_PAYLOAD}, got {payload_len!r}")
    return cobs_max_encoded_len(HEADER_LEN + payload_len + CRC_LEN) + 2 * len(DELIMITER)


# --------------------------------------------------------------------------- stream decoder


@dataclass
class LinkStats:
    """Receive-side counters of one link direction (all monotonic)."""
    frames: int = 0             # valid frames delivered
    bytes: int = 0              # bytes fed in
    crc_errors: int = 0         # COBS-valid blocks whose CRC-16 failed
    framing_errors: int = 0     # invalid COBS / too short / too long blocks
    overflows: int = 0          # blocks longer than MAX_ENCODED_LEN (discarded up to the next 0x00)
    resyncs: int = 0            # times the decoder threw bytes away and restarted at a delimiter
    discarded_bytes: int = 0    # bytes thrown away by resyncs
    seq_gaps: int = 0           # times a frame's seq was not last + 1
    frames_lost: int = 0        # sum of the gaps (frames missing by sequence number)
    hellos: int = 0             # HELLO frames received (peer (re)starts)
    replays: int = 0            # valid frames dropped because their seq was seen recently

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class StreamDecoder:
    """Incremental decoder: feed arbitrary chunks of the byte stream, get whole frames.

    Survives split reads (a frame across several chunks), merged reads (several
    frames in one chunk), garbage between frames, truncated frames and
    overlong runs without a delimiter: every bad block is counted in
    :attr:`stats` and skipped; decoding resumes after the next ``0x00``.
    Empty blocks (``0x00 0x00``) are idle fill and ignored.
    """
    stats: LinkStats = field(default_factory=LinkStats)
    _buf: bytearray = field(default_factory=bytearray)
    _overflow: bool = False
    _last_seq: int | None = None
    _last_hello: bool = False

    def reset_sequence(self) -> None:
        """Forget the last sequence number (the next frame starts a new count)."""
        self._last_seq = None
        self._last_hello = False

    def feed(self, chunk: bytes | bytearray | memoryview) -> list[Frame]:
        """Consume ``chunk``; return the frames it completed, in order."""
        out: list[Frame] = []
        st = self.stats
        st.bytes += len(chunk)
        start = 0
        chunk = bytes(chunk)
        while True:
            z = chunk.find(0, start)
            if z < 0:
                self._append(chunk[start:])
                return out
            self._append(chunk[start:z])
            start = z + 1
            if self._overflow:
                self._overflow = False
                continue
            block = bytes(self._buf)
            self._buf.clear()
            if not block:
                continue
            try:
                frame = decode_frame(block)
            except CrcError:
                st.crc_errors += 1
                self._resync(len(block) + 1)
                continue
            except FramingError:
                st.framing_errors += 1
                self._resync(len(block) + 1)
                continue
            if self._track(frame):
                out.append(frame)

    def _append(self, data: bytes) -> None:
        if self._overflow or not data:
            if self._overflow:
                self.stats.discarded_bytes += len(data)
            return
        self._buf += data
        if len(self._buf) > MAX_ENCODED_LEN:
            self.stats.overflows += 1
            self._resync(len(self._buf))
            self._buf.clear()
            self._overflow = True

    def _resync(self, n: int) -> None:
        self.stats.resyncs += 1
        self.stats.discarded_bytes += n

    def _track(self, frame: Frame) -> bool:
        """Sequence bookkeeping of a valid frame; False for a replay (counted, not delivered).

        A HELLO re-bases the count (the peer restarted) unless it repeats the HELLO just
        accepted; any other frame whose seq is within the last :data:`REPLAY_WINDOW` accepted
        numbers is a replay.
        """
        st = self.stats
        last = self._last_seq
        d = None if last is None else (frame.seq - last) & 0xFF
        if frame.type == MessageType.HELLO:
            if d == 0 and self._last_hello:
                st.replays += 1
                return False
            st.hellos += 1
        elif d is not None:
            if d == 0 or d > 256 - REPLAY_WINDOW:
                st.replays += 1
                return False
            if d != 1:
                st.seq_gaps += 1
                st.frames_lost += d - 1
        st.frames += 1
        self._last_seq = frame.seq
        self._last_hello = frame.type == MessageType.HELLO
        return True


@dataclass
class FrameEncoder:
    """Send side: numbers frames (seq modulo 256) and stamps the last received seq as ack."""
    seq: int = 0
    ack: int = 0
    frames: int = 0

    def encode(self, mtype: int, payload: bytes = b"") -> bytes:
        frame = Frame(int(mtype), self.seq, self.ack, bytes(payload))
        self.seq = (self.seq + 1) & 0xFF
        self.frames += 1
        return encode_frame(frame)

    def hello(self, role: int) -> bytes:
        """A HELLO frame (link version, role); call after opening / reconnecting the port."""
        return self.encode(MessageType.HELLO, bytes((LINK_VERSION, role)))


# --------------------------------------------------------------------------- baud rate

#: Common UART rates (USB-serial adapters and MCU UARTs reach these), ascending.
STANDARD_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000,
                  921600, 1000000, 1500000, 2000000, 3000000)
#: UART 8N1: start + 8 data + stop bits per byte.
BITS_PER_BYTE_8N1 = 10
#: Share of the control period the lockstep round trip may spend on the wire
#: (the rest is for the board's step, the bridge and the CAN hop).
WIRE_BUDGET = 0.5


def cycle_wire_bytes(down_payloads: list[int], up_payloads: list[int]) -> tuple[int, int]:
    """Wire bytes (host->board, board->host) of frames with the given payload lengths."""
    return sum(wire_len(n) for n in down_payloads), sum(wire_len(n) for n in up_payloads)


@dataclass(frozen=True)
class BaudBudget:
    """What the lockstep cycle asks of the UART (see :func:`baud_budget`)."""
    period_s: float
    critical_down: int        # wire bytes of FEEDBACK
    critical_up: int          # wire bytes of COMMAND
    busiest_down: int         # wire bytes of every DOWN frame that can fall in one period
    busiest_up: int           # wire bytes of every UP frame that can fall in one period
    mean_down: float          # average wire bytes per period, host -> board
    mean_up: float            # average wire bytes per period, board -> host
    bits_per_byte: int
    budget: float

    @property
    def required_critical(self) -> float:
        """[bit/s]: FEEDBACK down + COMMAND up within ``budget`` * Ts."""
        return (self.critical_down + self.critical_up) * self.bits_per_byte / (self.budget * self.period_s)

    @property
    def required_busiest(self) -> float:
        """[bit/s]: the busiest period's frames, both ways in sequence, within one Ts."""
        return (self.busiest_down + self.busiest_up) * self.bits_per_byte / self.period_s

    @property
    def required(self) -> float:
        return max(self.required_critical, self.required_busiest)

    @property
    def baud(self) -> int:
        """The smallest standard rate meeting :attr:`required`."""
        return pick_baud(self.required)

    def utilisation(self, baud: float) -> tuple[float, float]:
        """Mean line load (down, up) at ``baud``, fraction of capacity."""
        cap = baud / self.bits_per_byte * self.period_s
        return self.mean_down / cap, self.mean_up / cap

    def format(self, baud: float | None = None) -> str:
        baud = baud or self.baud
        ud, uu = self.utilisation(baud)
        return (f"serial link budget at Ts = {self.period_s * 1e3:g} ms (8N1):\n"
                f"  critical path FEEDBACK {self.critical_down} B + COMMAND {self.critical_up} B "
                f"in {self.budget:.0%} of Ts -> {self.required_critical / 1e3:.0f} kbit/s\n"
                f"  busiest period {self.busiest_down} B down + {self.busiest_up} B up in Ts "
                f"-> {self.required_busiest / 1e3:.0f} kbit/s\n"
                f"  required {self.required / 1e3:.0f} kbit/s; standard rate {self.baud} baud; "
                f"at {baud:.0f} baud mean load {ud:.0%} down, {uu:.0%} up")


def baud_budget(period_s: float, link: LinkMap | None = None, budget: float = WIRE_BUDGET,
                bits_per_byte: int = BITS_PER_BYTE_8N1) -> BaudBudget:
    """The UART rate the lockstep cycle of period ``period_s`` [s] needs, from the DBC schedule.

    Two conditions, the larger wins:

    * critical path: the board can only answer after FEEDBACK arrived, so
      (B_FEEDBACK + B_COMMAND) * bits_per_byte / baud <= budget * Ts;
    * busiest period: every frame that can fall into one period (cyclic frames
      at their DBC cycle time, heartbeats once) may be queued ahead of the
      critical pair, and the round trip must still close within the period:
      (B_down,max + B_up,max) * bits_per_byte / baud <= Ts.

    Frame sizes are :func:`wire_len` of the DBC lengths (COBS worst case, both delimiters).
    """
    link = link or LinkMap()
    proto = link.proto
    if period_s <= 0 or not 0 < budget <= 1:
        raise ValueError(f"period must be > 0 and budget in (0, 1], got {period_s!r}, {budget!r}")
    busiest = {DOWN: 0, UP: 0}
    mean = {DOWN: 0.0, UP: 0.0}
    for e in link.by_type.values():
        spec = proto.spec(e.name)
        n = wire_len(e.dlc)
        busiest[e.direction] += n
        if "HEARTBEAT" in e.name:          # wall-clock periodic (DBC cycle time in ms)
            per_period = period_s / (spec.cycle_ms * 1e-3)
        else:                              # every ``divider`` control periods
            per_period = 1.0 / proto.divider(e.name)
        mean[e.direction] += n * per_period
    fb = link.by_type[MessageType.FEEDBACK]
    cmd = link.by_type[MessageType.COMMAND]
    return BaudBudget(period_s=period_s, critical_down=wire_len(fb.dlc), critical_up=wire_len(cmd.dlc),
                      busiest_down=busiest[DOWN], busiest_up=busiest[UP], mean_down=mean[DOWN],
                      mean_up=mean[UP], bits_per_byte=bits_per_byte, budget=budget)


def required_baud(period_s: float, down_payloads: list[int], up_payloads: list[int],
                  budget: float = WIRE_BUDGET, bits_per_byte: int = BITS_PER_BYTE_8N1) -> float:
    """[bit/s] at which the given frames, down then up, fit ``budget`` * ``period_s``.

    (B_down + B_up) * bits_per_byte / baud <= budget * Ts.
    """
    if period_s <= 0 or not 0 < budget <= 1:
        raise ValueError(f"period must be > 0 and budget in (0, 1], got {period_s!r}, {budget!r}")
    down, up = cycle_wire_bytes(down_payloads, up_payloads)
    return (down + up) * bits_per_byte / (budget * period_s)


def pick_baud(required: float) -> int:
    """The smallest standard rate >= ``required``; ValueError if none is fast enough."""
    for b in STANDARD_BAUDS:
        if b >= required:
            return b
    raise ValueError(f"no standard UART rate reaches {required:.0f} bit/s "
                     f"(fastest: {STANDARD_BAUDS[-1]}); lengthen the period or shorten the frames")
