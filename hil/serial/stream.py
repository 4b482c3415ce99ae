"""The two ends of one link direction: the sender's frame numbering, the receiver's stream decoder.

:class:`FrameEncoder` numbers the frames it sends (seq modulo 256) and stamps the seq of the
last frame received as ack; :class:`StreamDecoder` turns arbitrary chunks of the byte stream
into whole frames (:mod:`hil.serial.framing`), counts every bad block, gap and replay in
:class:`LinkStats`, and re-bases its sequence tracking at a HELLO (docs/serial-link.md).
Pure bytes-in / bytes-out (no I/O).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from hil.serial.framing import (LINK_VERSION, MAX_ENCODED_LEN, CrcError, Frame, FramingError, decode_frame,
                                encode_frame)
from hil.serial.link import MessageType

__all__ = ["REPLAY_WINDOW", "LinkStats", "StreamDecoder", "FrameEncoder"]

#: A frame whose seq equals one of the last REPLAY_WINDOW accepted sequence numbers (the last
#: one included) is a replay: counted in ``replays`` and dropped.  A true gap of more than
#: 256 - REPLAY_WINDOW frames aliases onto the window and costs at most REPLAY_WINDOW more frames.
REPLAY_WINDOW = 32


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
