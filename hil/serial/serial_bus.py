"""The python-can bus over a UART: :class:`SerialBus` carries the bench's CAN frames on the serial link.

:class:`SerialBus` is a python-can bus (``can.BusABC``) over a byte port
(:func:`hil.serial.port.open_port`) with the framing of :mod:`hil.serial.framing` and the
message types of :mod:`hil.serial.link`: ``send`` / ``recv`` carry the bench's CAN frames
unchanged, so a node written for CAN (the board node) runs on a UART as is.  It reconnects
by itself when the port fails (cable pulled, USB adapter gone, board emulator restarted) and
counts everything (:class:`hil.serial.stats.PortStats`, :class:`hil.serial.stream.LinkStats`).

Times are ``time.perf_counter`` seconds, rates bit/s.
"""
from __future__ import annotations

import logging
import os
import threading
import time
from collections import deque

import can
import serial

from hil.serial.budget import baud_budget
from hil.serial.framing import DELIMITER, LINK_VERSION, MAX_PAYLOAD
from hil.serial.link import DOWN, UP, LinkMap, MessageType
from hil.serial.link import ROLE_BOARD as HELLO_ROLE_BOARD
from hil.serial.link import ROLE_HOST as HELLO_ROLE_HOST
from hil.serial.port import POLL_S, PtyPort, open_port, port_reader
from hil.serial.stats import PortStats
from hil.serial.stream import FrameEncoder, StreamDecoder

__all__ = ["ROLE_HOST", "ROLE_BOARD", "SerialBus", "default_baud", "serial_bus"]

log = logging.getLogger(__name__)

#: the two ends of the link (``SerialBus(role=...)``)
ROLE_HOST, ROLE_BOARD = "host", "board"


class SerialBus(can.BusABC):
    """A python-can bus over a UART (or pty, socket, ``loop://``) with the bench's link framing.

    ``role="host"`` sends the frames the board consumes and receives the ones
    it sends; ``role="board"`` the reverse.  Frames the link cannot carry in
    that direction are counted (``port_stats.tx_unmapped``) and dropped.

    The port is (re)opened on demand: if ``open`` or a read/write fails, the
    bus closes it, counts a disconnect and retries every ``reconnect_s`` while
    ``recv`` is being called; frames sent meanwhile are dropped and counted.
    Each (re)open sends a HELLO.  ``wait=False`` makes the first open failure
    an error (a mistyped device name); ``wait=True`` keeps trying.

    Args: channel = the port URL (see :func:`hil.serial.port.open_port`) unless ``port`` (an
    open port object) is given; baudrate [bit/s] (default: the link budget's
    rate for the default cycle); link = :class:`~hil.serial.link.LinkMap`.
    """

    def __init__(self, channel: str | None = None, *, role: str = ROLE_HOST, baudrate: int | None = None,
                 port=None, link: LinkMap | None = None, reconnect_s: float = 0.2, wait: bool = False,
                 write_timeout: float = 0.1, lead_delimiter: bool = True, **kwargs):
        if role not in (ROLE_HOST, ROLE_BOARD):
            raise ValueError(f"role must be {ROLE_HOST!r} or {ROLE_BOARD!r}, got {role!r}")
        if channel is None and port is None:
            raise ValueError("SerialBus needs a port URL (channel) or an open port")
        self.link = link or LinkMap()
        self.role = role
        self.url = channel if channel is not None else getattr(port, "name", repr(port))
        self.baudrate = int(baudrate) if baudrate is not None else default_baud()
        self.reconnect_s = float(reconnect_s)
        self.write_timeout = write_timeout
        # False: frames other than HELLO go out without their leading 0x00 (one byte less each; the
        # receivers are unchanged).  Only for a noiseless line (the PIL's TCP socket to QEMU): on a
        # UART the leading delimiter ends idle-line noise so that it costs no frame (docs/serial-link.md).
        self.lead_delimiter = bool(lead_delimiter)
        self.channel_info = f"serial {self.url} ({role} side, {self.baudrate} baud)"
        self._tx_dir, self._rx_dir = (DOWN, UP) if role == ROLE_HOST else (UP, DOWN)
        self._hello_role = HELLO_ROLE_HOST if role == ROLE_HOST else HELLO_ROLE_BOARD
        self.decoder = StreamDecoder()
        self.encoder = FrameEncoder()
        self.port_stats = PortStats()
        self._rxq: deque = deque()
        self._lock = threading.Lock()          # guards port swaps and writes
        self._port = None
        self._read = None
        self._wfd = None
        self._owns_port = port is None
        self._next_try = 0.0
        self._down_since: float | None = None
        self.connected = False
        self.on_hello = None                   # callback(frame) when the peer (re)starts
        self.on_frame = None                   # callback(frame, t) for every valid frame (bridge latency)
        self.diag_pages: dict[int, bytes] = {}  # firmware DIAG frames (link-local): page -> fields
        self.diag_frames = 0
        super().__init__(channel=self.url, **kwargs)
        if port is not None:
            self._attach(port)
        elif not self._try_open() and not wait:
            raise can.CanInitializationError(f"cannot open serial port {self.url}: {self._last_error}")

    # ------------------------------------------------------------------ connection
    def _attach(self, port) -> None:
        with self._lock:
            self._port = port
            self._read = port_reader(port)
            fd = port.fileno() if isinstance(port, PtyPort) else getattr(port, "fd", None)
            self._wfd = fd if isinstance(fd, int) and not os.get_blocking(fd) else None
            self.connected = True
        self.port_stats.opens += 1
        self.decoder.reset_sequence()
        if self._down_since is not None:
            log.warning("serial %s: reconnected after %.2f s", self.url, time.perf_counter() - self._down_since)
            self._down_since = None
        self._write(DELIMITER + self.encoder.hello(self._hello_role))

    def _try_open(self) -> bool:
        self._next_try = time.perf_counter() + self.reconnect_s
        try:
            port = open_port(self.url, self.baudrate, write_timeout=self.write_timeout)
        except (serial.SerialException, OSError, ValueError) as e:
            if isinstance(e, ValueError) and not isinstance(e, serial.SerialException):
                raise
            self.port_stats.open_failures += 1
            if self.port_stats.open_failures == 1 or self._last_error != str(e):
                log.warning("serial %s: cannot open (%s); retrying every %.2f s", self.url, e, self.reconnect_s)
            self._last_error = str(e)
            if self._down_since is None:
                self._down_since = time.perf_counter()
            return False
        self._last_error = ""
        self._attach(port)
        return True

    _last_error = ""

    def _lost(self, why: str) -> None:
        with self._lock:
            port, self._port, self._read, self._wfd = self._port, None, None, None
            was = self.connected
            self.connected = False
        if was:
            self.port_stats.disconnects += 1
            self._down_since = time.perf_counter()
            log.warning("serial %s: link lost (%s); reconnecting", self.url, why)
        if port is not None and self._owns_port:
            try:
                port.close()
            except Exception:   # noqa: BLE001 - closing a dead port may fail in any way
                pass
        self._next_try = time.perf_counter() + self.reconnect_s

    # ------------------------------------------------------------------ python-can API
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        e = self.link.by_id.get(msg.arbitration_id)
        if e is None or e.direction != self._tx_dir or msg.is_extended_id or msg.is_remote_frame \
                or msg.is_error_frame or len(msg.data) > MAX_PAYLOAD:
            self.port_stats.tx_unmapped += 1
            return
        self.send_raw(e.mtype, bytes(msg.data))

    def send_raw(self, mtype: int, payload: bytes, on_seq=None) -> int | None:
        """Frame and write one payload; returns the frame's seq, or None if it was dropped.
        ``on_seq(seq)`` is called with the frame's seq before the write (the peer may answer first)."""
        with self._lock:
            seq = self.encoder.seq
            wire = self.encoder.encode(mtype, payload)
            if not self.lead_delimiter:
                wire = wire[1:]
            if on_seq is not None:
                on_seq(seq)
        return seq if self._write(wire) else None

    def _write(self, wire: bytes) -> bool:
        st = self.port_stats
        with self._lock:
            port = self._port
            if port is None:
                st.tx_dropped += 1
                return False
            try:
                fd = self._wfd
                n = 0
                if fd is not None:                 # one syscall when the frame fits (it nearly always does)
                    try:
                        n = os.write(fd, wire)
                    except BlockingIOError:
                        n = 0
                if n < len(wire):
                    port.write(wire[n:])           # the port's own write: waits up to write_timeout
            except serial.SerialTimeoutException:
                st.tx_timeouts += 1
                st.tx_dropped += 1
                return False
            except (serial.SerialException, OSError) as e:
                err = e
            else:
                st.tx_frames += 1
                st.tx_bytes += len(wire)
                return True
        st.tx_dropped += 1
        self._lost(f"write: {err}")
        return False

    def _recv_internal(self, timeout: float | None):
        deadline = None if timeout is None else time.perf_counter() + timeout
        while True:
            if self._rxq:
                return self._rxq.popleft(), False
            left = POLL_S if deadline is None else min(POLL_S, deadline - time.perf_counter())
            if left < 0:
                return None, False
            read = self._read
            if read is None:
                now = time.perf_counter()
                if now >= self._next_try and self._owns_port:
                    if self._try_open():
                        continue
                time.sleep(max(0.0, min(left, self._next_try - now)) if self._owns_port else left)
                if deadline is not None and time.perf_counter() >= deadline:
                    return None, False
                continue
            try:
                data = read(left)
            except (serial.SerialException, OSError) as e:
                self._lost(f"read: {e}")
                continue
            if data:
                self._deliver(data)
            elif deadline is not None and time.perf_counter() >= deadline:
                return None, False

    def _deliver(self, data: bytes) -> None:
        t = time.perf_counter()
        for f in self.decoder.feed(data):
            self.encoder.ack = f.seq
            if f.type == MessageType.HELLO:
                if len(f.payload) < 1 or f.payload[0] != LINK_VERSION:
                    self.port_stats.rx_bad_hello += 1
                    log.warning("serial %s: HELLO of link version %s (this side speaks %d); ignored",
                                self.url, f.payload[:1].hex() or "?", LINK_VERSION)
                    continue
                log.info("serial %s: peer (re)started (HELLO, seq %d)", self.url, f.seq)
                if self.on_hello is not None:
                    self.on_hello(f)
                continue
            if f.type == MessageType.DIAG and self.role == ROLE_HOST and f.payload:
                self.diag_pages[f.payload[0]] = bytes(f.payload[1:])    # the PIL firmware's figures
                self.diag_frames += 1
                continue
            e = self.link.by_type.get(f.type)
            if e is None or e.direction != self._rx_dir:
                self.port_stats.rx_unknown_type += 1
                continue
            if self.on_frame is not None:
                self.on_frame(f, t)
            self._rxq.append(can.Message(arbitration_id=e.frame_id, data=f.payload, is_extended_id=False,
                                         timestamp=time.time(), channel=self.url, is_rx=True))

    def fileno(self) -> int:
        return -1          # no selectable handle: python-can's Notifier uses a thread

    def shutdown(self) -> None:
        with self._lock:
            port, self._port, self._read, self._wfd = self._port, None, None, None
            self.connected = False
        if port is not None and self._owns_port:
            try:
                port.close()
            except Exception:   # noqa: BLE001
                pass
        super().shutdown()

    def stats(self) -> dict:
        d = {"connected": self.connected, **self.port_stats.as_dict()}
        d.update({f"rx_{k}": v for k, v in self.decoder.stats.as_dict().items()})
        return d


def default_baud(period_s: float | None = None) -> int:
    """The standard UART rate the link budget asks for at ``period_s`` (default: the controller's Ts)."""
    if period_s is None:
        from hil.params import Params
        period_s = Params().controller.Ts
    return baud_budget(period_s).baud


def serial_bus(url: str, role: str = ROLE_HOST, **kwargs) -> SerialBus:
    """Factory (python-can style): ``serial_bus("/dev/ttyUSB0", baudrate=1_500_000)``."""
    return SerialBus(url, role=role, **kwargs)
