"""Serial transport and the CAN <-> UART bridge of the bench.

* :func:`open_port` opens a byte port: anything :func:`serial.serial_for_url`
  opens (``/dev/ttyUSB0``, ``socket://127.0.0.1:PORT``, a pty path,
  ``loop://``) plus ``pty`` = create a fresh pseudo-terminal pair here and be
  its master side (:class:`PtyPort`; the slave path is printed for the peer).
* :class:`SerialBus` is a python-can bus (``can.BusABC``) over that port with
  the framing of :mod:`hil.serial.link`: ``send`` / ``recv`` carry the bench's
  CAN frames unchanged, so a node written for CAN (the board node) runs on a
  UART as is.  It reconnects by itself when the port fails (cable pulled, USB
  adapter gone, board emulator restarted) and counts everything.
* :class:`Bridge` relays between a CAN bus (any python-can interface) and a
  host-side :class:`SerialBus`: frames the board consumes go down, frames the
  board sends come up, everything else is left alone.  It keeps the link
  statistics and latencies (:meth:`Bridge.report`).

Threads: a bridge runs two relay threads (CAN -> UART, UART -> CAN), each
blocked in I/O almost all of the time.  Times are ``time.perf_counter``.
"""
from __future__ import annotations

import fcntl
import logging
import os
import select
import struct
import termios
import threading
import time
import tty
from collections import deque
from collections.abc import Collection
from dataclasses import dataclass, field

import can
import serial

from hil.serial.budget import baud_budget
from hil.serial.framing import DELIMITER, LINK_VERSION, MAX_PAYLOAD
from hil.serial.link import DOWN, UP, LinkMap, MessageType
from hil.serial.link import ROLE_BOARD as HELLO_ROLE_BOARD
from hil.serial.link import ROLE_HOST as HELLO_ROLE_HOST
from hil.serial.stream import FrameEncoder, StreamDecoder

log = logging.getLogger("hil.serial.bridge")

ROLE_HOST, ROLE_BOARD = "host", "board"
#: poll interval of blocking reads [s] (an upper bound on shutdown latency, not on frame latency)
POLL_S = 0.05


# ============================================================================ byte ports


class PtyPort:
    """The master side of a new pseudo-terminal pair, with pyserial's read/write/close.

    ``slave_path`` (e.g. ``/dev/pts/7``) is what the peer opens with
    :func:`serial.serial_for_url`.  The slave is put in raw mode and one slave
    descriptor is kept open here, so that the pair stays usable while the peer
    closes and reopens it (a bridge reconnecting); :meth:`hangup` closes the
    master, which is what the peer sees when a USB adapter is pulled.
    """

    def __init__(self) -> None:
        self.fd, self._slave_fd = os.openpty()
        tty.setraw(self._slave_fd)
        attrs = termios.tcgetattr(self._slave_fd)
        attrs[3] &= ~termios.ECHO
        termios.tcsetattr(self._slave_fd, termios.TCSANOW, attrs)
        os.set_blocking(self.fd, False)
        self.slave_path = os.ttyname(self._slave_fd)
        self.timeout: float | None = POLL_S
        self.write_timeout: float | None = 0.1
        self.is_open = True
        self.name = f"pty:{self.slave_path}"

    def fileno(self) -> int:
        return self.fd

    @property
    def in_waiting(self) -> int:
        return struct.unpack("I", fcntl.ioctl(self.fd, termios.FIONREAD, b"\0\0\0\0"))[0]

    def read(self, size: int = 1) -> bytes:
        """Up to ``size`` bytes; waits at most ``timeout`` for the first one."""
        if not self.is_open:
            raise serial.PortNotOpenError()
        r, _, _ = select.select([self.fd], [], [], self.timeout)
        if not r:
            return b""
        try:
            return os.read(self.fd, size)
        except BlockingIOError:
            return b""
        except OSError as e:
            raise serial.SerialException(f"pty read failed: {e}") from None

    def write(self, data: bytes) -> int:
        if not self.is_open:
            raise serial.PortNotOpenError()
        view = memoryview(bytes(data))
        deadline = None if self.write_timeout is None else time.perf_counter() + self.write_timeout
        while view:
            try:
                n = os.write(self.fd, view)
                view = view[n:]
                continue
            except BlockingIOError:
                pass
            except OSError as e:
                raise serial.SerialException(f"pty write failed: {e}") from None
            left = None if deadline is None else deadline - time.perf_counter()
            if left is not None and left <= 0:
                raise serial.SerialTimeoutException("pty write timeout (nobody reads the other side)")
            select.select([], [self.fd], [], left)
        return len(data)

    def reset_input_buffer(self) -> None:
        termios.tcflush(self.fd, termios.TCIFLUSH)

    def hangup(self) -> None:
        """Close the master: the peer's reads fail as when a cable is pulled."""
        self.close()

    def close(self) -> None:
        if self.is_open:
            self.is_open = False
            for fd in (self.fd, self._slave_fd):
                try:
                    os.close(fd)
                except OSError:
                    pass

    def __enter__(self) -> "PtyPort":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_port(url: str, baudrate: int, timeout: float = POLL_S, write_timeout: float = 0.1):
    """Open a byte port: ``pty`` (new pair, master side) or anything ``serial.serial_for_url`` opens.

    ``baudrate`` matters for real UARTs only (ptys, sockets and ``loop://`` do not pace).
    Raises ``serial.SerialException`` (an ``OSError``) if the port cannot be opened.
    """
    if url == "pty":
        p = PtyPort()
        p.timeout, p.write_timeout = timeout, write_timeout
        return p
    if "://" in url:                  # socket://, rfc2217://, ...: loopback only unless --allow-remote
        from hil.wire.transport import check_loopback_url
        check_loopback_url(url)
    port = serial.serial_for_url(url, baudrate=baudrate, timeout=timeout, write_timeout=write_timeout)
    sock = getattr(port, "_socket", None)
    if sock is not None:              # pyserial does not: without it every small write waits for an ACK (Nagle)
        import socket
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return port


def _reader(port):
    """A function ``read(timeout) -> bytes`` that returns as soon as any byte is there.

    Empty result = timeout.  Raises ``serial.SerialException`` / ``OSError``
    when the port is gone (EOF on a socket, EIO on a hung-up pty).
    """
    fd = getattr(port, "fd", None)
    if isinstance(port, PtyPort):
        def read(timeout: float) -> bytes:
            port.timeout = timeout
            return port.read(4096)
        return read
    if isinstance(fd, int):                                  # posix Serial (tty, pty slave)
        def read(timeout: float) -> bytes:
            r, _, _ = select.select([fd], [], [], timeout)
            if not r:
                return b""
            try:
                data = os.read(fd, 4096)
            except BlockingIOError:
                return b""
            except OSError as e:
                raise serial.SerialException(f"read failed: {e}") from None
            if not data:
                raise serial.SerialException("device reports readiness to read but returned no data "
                                             "(disconnected)")
            return data
        return read
    sock = getattr(port, "_socket", None)
    if sock is not None:                                     # socket://
        def read(timeout: float) -> bytes:
            r, _, _ = select.select([sock], [], [], timeout)
            if not r:
                return b""
            data = sock.recv(4096)
            if not data:
                raise serial.SerialException("socket closed by the peer")
            return data
        return read

    def read(timeout: float) -> bytes:                       # loop:// and other pure-Python ports
        if port.timeout != timeout:
            port.timeout = timeout
        return port.read(port.in_waiting or 1)
    return read


# ============================================================================ statistics


class LatencyStats:
    """min / mean / p99 / max of a latency [s]; percentiles over the last ``window`` samples."""

    def __init__(self, window: int = 100_000):
        self.n = 0
        self.total = 0.0
        self.min = float("inf")
        self.max = 0.0
        self._recent: deque[float] = deque(maxlen=window)

    def add(self, dt: float) -> None:
        self.n += 1
        self.total += dt
        if dt < self.min:
            self.min = dt
        if dt > self.max:
            self.max = dt
        self._recent.append(dt)

    def percentile(self, q: float) -> float:
        if not self._recent:
            return float("nan")
        s = sorted(self._recent)
        k = min(len(s) - 1, max(0, int(round(q / 100.0 * (len(s) - 1)))))
        return s[k]

    def as_dict(self) -> dict:
        if not self.n:
            return {"n": 0}
        return {"n": self.n, "min_ms": self.min * 1e3, "mean_ms": self.total / self.n * 1e3,
                "p99_ms": self.percentile(99) * 1e3, "max_ms": self.max * 1e3}

    def format(self) -> str:
        d = self.as_dict()
        if not d["n"]:
            return "no samples"
        return (f"n={d['n']} min {d['min_ms']:.3f} mean {d['mean_ms']:.3f} p99 {d['p99_ms']:.3f} "
                f"max {d['max_ms']:.3f} ms")


@dataclass
class PortStats:
    """Transmit side and connection counters of one :class:`SerialBus`."""
    tx_frames: int = 0
    tx_bytes: int = 0
    tx_dropped: int = 0          # frames not sent: port down or write timeout
    tx_timeouts: int = 0
    tx_unmapped: int = 0         # CAN frames the link has no type for (or the wrong direction)
    rx_unknown_type: int = 0     # valid frames of an unknown / wrong-direction type
    rx_bad_hello: int = 0
    opens: int = 0
    open_failures: int = 0
    disconnects: int = 0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


# ============================================================================ the python-can bus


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

    Args: channel = the port URL (see :func:`open_port`) unless ``port`` (an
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
            self._read = _reader(port)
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


# ============================================================================ the bridge


@dataclass
class BridgeStats:
    down: int = 0                # CAN -> UART frames relayed
    up: int = 0                  # UART -> CAN frames relayed
    ignored: int = 0             # CAN frames not for the board (other nodes' traffic)
    filtered: int = 0            # frames for the board that it does not use, not relayed (``forward``)
    can_send_errors: int = 0
    board_resets: int = 0        # HELLOs from a board already heard from
    board_silences: int = 0      # times the board stopped answering for longer than silence_s
    silent_since: float | None = None
    latency_board: LatencyStats = field(default_factory=LatencyStats)   # FEEDBACK to the UART -> COMMAND decoded
    latency_down: LatencyStats = field(default_factory=LatencyStats)    # CAN recv -> UART written
    latency_up: LatencyStats = field(default_factory=LatencyStats)      # UART frame decoded -> CAN sent
    latency_cycle: LatencyStats = field(default_factory=LatencyStats)   # down(FEEDBACK k) + up(COMMAND k)


class Bridge:
    """Relay between ``can_bus`` (python-can) and ``link`` (a host-side :class:`SerialBus`).

    Down: every CAN frame that :class:`~hil.serial.link.LinkMap` sends to the
    board is written to the UART as is; up: every frame the board sends is put
    on the CAN bus as is.  The E2E protection (CRC-8, alive counter) travels
    inside the payload end to end: the bridge does not check or rewrite it.

    Latencies: ``latency_board`` = FEEDBACK of tag k written to the UART ->
    COMMAND with tag k decoded (board + link round trip); ``latency_down`` /
    ``latency_up`` = the bridge's own forwarding time per frame;
    ``latency_cycle`` = what the bridge adds to one lockstep cycle: forwarding
    FEEDBACK k down plus forwarding COMMAND k up.
    ``silence_s``: the board counts as silent after this long without a frame
    while feedback flows (logged, counted in ``board_silences``).

    ``journal=True`` (PIL runs) records which FEEDBACK each COMMAND answers, exactly: the
    board's link ``ack`` is the seq of the frame it was handling when it answered, and the
    bridge knows which FEEDBACK (n-th forwarded, counted from 0) it sent under that seq.
    :attr:`journal` gets one ``(n or None, CMD_Tag)`` per COMMAND relayed up, in order
    (None: the ack names no FEEDBACK, e.g. a command released by a late SETPOINT).  Unlike
    the 4-bit cycle tag it does not alias when the board falls more than 16 periods behind.

    ``forward`` (PIL runs): the DBC names of the DOWN messages to relay; the other DOWN frames
    (ones that board does not use, e.g. PLANT_MOTOR for the PIL firmware) are counted in
    ``filtered`` and not written.  None (``backlash-hil bridge``): every DOWN frame, as the DBC says.
    """

    def __init__(self, can_bus, link: SerialBus, silence_s: float = 0.05, journal: bool = False,
                 forward: Collection[str] | None = None):
        if link.role != ROLE_HOST:
            raise ValueError("the bridge needs the host side of the serial link (role='host')")
        self.can_bus = can_bus
        self.link = link
        self.silence_s = float(silence_s)
        self.stats = BridgeStats()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._fb_sent: dict[int, float] = {}             # FEEDBACK tag -> time written
        self._fb_fwd: dict[int, tuple] = {}              # tag -> (0 down | 1 up, forwarding time) half done
        self._cycle_lock = threading.Lock()
        self._board_seen = False
        self._last_up = time.perf_counter()
        self._last_down_fb = 0.0
        self._cmd_id = link.link.by_type[MessageType.COMMAND].frame_id
        self._fb_id = link.link.by_type[MessageType.FEEDBACK].frame_id
        if forward is not None:
            names = {e.name: e.frame_id for e in link.link.entries(DOWN)}
            unknown = set(forward) - set(names)
            if unknown:
                raise ValueError(f"forward: {sorted(unknown)} are not messages the link sends to the board")
            self._forward = {names[n] for n in forward}
        else:
            self._forward = None
        self.journal: list[tuple[int | None, int]] | None = [] if journal else None
        self._n_fb = 0                                   # FEEDBACK frames forwarded so far
        self._fb_of_frame: dict[int, int] = {}           # unwrapped link seq -> n of the FEEDBACK sent under it
        self._sent_abs = -1                              # unwrapped seq of the last frame sent down
        self._ack_abs: int | None = None                 # unwrapped ack of the last COMMAND
        link.on_hello = self._on_hello
        link.on_frame = self._on_frame

    # ------------------------------------------------------------------ callbacks
    def _on_hello(self, frame) -> None:
        """A HELLO after the board was already heard from (HELLO or any frame) is a board reset."""
        if self._board_seen:
            self.stats.board_resets += 1
            log.warning("bridge: board reset (HELLO, reset #%d)", self.stats.board_resets)
        self._board_seen = True
        self._fb_sent.clear()

    def _on_frame(self, frame, t: float) -> None:
        self._last_up = t
        self._board_seen = True
        if self.stats.silent_since is not None:
            log.warning("bridge: board answering again after %.3f s", t - self.stats.silent_since)
            self.stats.silent_since = None
        if frame.type == MessageType.COMMAND and len(frame.payload) >= 2:
            t0 = self._fb_sent.pop(frame.payload[1] >> 4, None)     # CMD_Tag echoes FB_Tag (DBC)
            if t0 is not None:
                self.stats.latency_board.add(t - t0)
            if self.journal is not None:
                tag = frame.payload[1] >> 4
                n = self._journal_ack(frame.ack)
                # a command for another cycle than the frame handled (lockstep: a pending step released)
                self.journal.append((n if n is not None and n & 0xF == tag else None, tag))

    # ------------------------------------------------------------------ relays
    def _down_loop(self) -> None:
        by_id = self.link.link.by_id
        st = self.stats
        while not self._stop.is_set():
            try:
                msg = self.can_bus.recv(POLL_S)
            except can.CanError as e:
                log.warning("bridge: CAN receive error: %s", e)
                time.sleep(POLL_S)
                continue
            now = time.perf_counter()
            if msg is None:
                self._check_silence(now)
                continue
            e = by_id.get(msg.arbitration_id)
            if e is None or e.direction != DOWN or msg.is_extended_id or msg.is_remote_frame \
                    or msg.is_error_frame:
                st.ignored += 1
                continue
            if self._forward is not None and msg.arbitration_id not in self._forward:
                st.filtered += 1
                continue
            data = bytes(msg.data)
            is_fb = msg.arbitration_id == self._fb_id and len(data) >= 2
            if is_fb:
                # stamped before the write: the board may answer before send_raw returns
                self._fb_sent[data[1] >> 4] = time.perf_counter()      # FB_Tag (DBC: byte 1 bits 4..7)
                if len(self._fb_sent) > 16:
                    try:
                        self._fb_sent.pop(next(iter(self._fb_sent)), None)
                    except (RuntimeError, StopIteration):      # the up thread popped meanwhile
                        pass
            seq = self.link.send_raw(e.mtype, data, None if self.journal is None else
                                     (self._journal_fb if is_fb else self._journal_other))
            t1 = time.perf_counter()
            if seq is None:
                continue
            st.down += 1
            st.latency_down.add(t1 - now)
            if is_fb:
                self._cycle_part(data[1] >> 4, t1 - now, 0)
                self._last_down_fb = t1
                self._check_silence(t1)

    def _journal_sent(self, seq: int) -> int:
        self._sent_abs += (seq - self._sent_abs) & 0xFF or 256
        return self._sent_abs

    def _journal_fb(self, seq: int) -> None:
        self._fb_of_frame[self._journal_sent(seq)] = self._n_fb
        self._n_fb += 1

    def _journal_other(self, seq: int) -> None:
        self._journal_sent(seq)

    def _journal_ack(self, ack: int) -> int | None:
        """The FEEDBACK (n) a command's ack names.  The board handles frames in order, so acks
        never go back: unwrapped against the last one (the first against the newest frame sent),
        the 8-bit seq does not alias however far the board falls behind.  The first is taken as the
        encoder's own count (its seq starts at 0 when the link opens): the board's first answer comes
        within 256 frames of that."""
        last = self._ack_abs
        a = ack if last is None else last + ((ack - last) & 0xFF)
        self._ack_abs = a
        for old in [f for f in self._fb_of_frame if f < a]:     # answered or passed: never named again
            del self._fb_of_frame[old]
        return self._fb_of_frame.get(a)

    def _check_silence(self, now: float) -> None:
        st = self.stats
        if st.silent_since is None and self._last_down_fb > self._last_up \
                and now - self._last_up > self.silence_s and now - self._last_down_fb < 1.0:
            st.silent_since = self._last_up
            st.board_silences += 1
            log.warning("bridge: board silent for %.3f s while feedback flows (link %s)",
                        now - self._last_up, "up" if self.link.connected else "down")

    def _up_loop(self) -> None:
        st = self.stats
        while not self._stop.is_set():
            msg = self.link.recv(POLL_S)
            if msg is None:
                continue
            t0 = time.perf_counter()
            try:
                self.can_bus.send(msg)
            except can.CanError as e:
                st.can_send_errors += 1
                log.warning("bridge: CAN send failed: %s", e)
                continue
            st.up += 1
            dt = time.perf_counter() - t0
            st.latency_up.add(dt)
            if msg.arbitration_id == self._cmd_id and len(msg.data) >= 2:
                self._cycle_part(msg.data[1] >> 4, dt, 1)       # CMD_Tag echoes FB_Tag

    def _cycle_part(self, tag: int, dt: float, which: int) -> None:
        """Join the down (0) and up (1) forwarding times of cycle ``tag``, whichever comes first."""
        with self._cycle_lock:
            part = self._fb_fwd.pop(tag, None)
            if part is not None and part[0] != which:
                self.stats.latency_cycle.add(part[1] + dt)
            else:
                self._fb_fwd[tag] = (which, dt)

    # ------------------------------------------------------------------ control
    def start(self) -> "Bridge":
        for name, fn in (("bridge-down", self._down_loop), ("bridge-up", self._up_loop)):
            t = threading.Thread(target=fn, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        log.info("bridge: %s <-> %s", getattr(self.can_bus, "channel_info", self.can_bus), self.link.channel_info)
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout)
        self._threads.clear()

    def __enter__(self) -> "Bridge":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def report(self) -> dict:
        st = self.stats
        return {"frames_down": st.down, "frames_up": st.up, "ignored": st.ignored, "filtered": st.filtered,
                "can_send_errors": st.can_send_errors, "board_resets": st.board_resets,
                "board_silences": st.board_silences, "board_silent": st.silent_since is not None,
                "latency_board": st.latency_board.as_dict(), "latency_down": st.latency_down.as_dict(),
                "latency_up": st.latency_up.as_dict(), "latency_cycle": st.latency_cycle.as_dict(),
                "link": self.link.stats()}

    def format_report(self) -> str:
        st = self.stats
        ls = self.link.stats()
        return "\n".join([
            f"bridge {self.link.url}: {st.down} frames down, {st.up} up, {st.ignored} CAN frames not for the board",
            f"  link rx: {ls['rx_frames']} frames, {ls['rx_crc_errors']} CRC errors, "
            f"{ls['rx_framing_errors']} framing errors, {ls['rx_resyncs']} resyncs, "
            f"{ls['rx_frames_lost']} lost by seq, {ls['rx_overflows']} overflows",
            f"  link tx: {ls['tx_frames']} frames, {ls['tx_dropped']} dropped ({ls['tx_timeouts']} write timeouts)",
            f"  connection: {'up' if ls['connected'] else 'DOWN'}, {ls['opens']} opens, "
            f"{ls['disconnects']} disconnects, {ls['open_failures']} failed opens; board resets "
            f"{st.board_resets}, silences {st.board_silences}",
            f"  latency board round trip: {st.latency_board.format()}",
            f"  latency bridge down:      {st.latency_down.format()}",
            f"  latency bridge up:        {st.latency_up.format()}",
            f"  bridge added per cycle:   {st.latency_cycle.format()}",
        ])
