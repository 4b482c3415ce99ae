"""Byte ports of the serial link: a pseudo-terminal pair, the port opener, a low-latency reader.

* :func:`open_port` opens a byte port: anything :func:`serial.serial_for_url`
  opens (``/dev/ttyUSB0``, ``socket://127.0.0.1:PORT``, a pty path,
  ``loop://``) plus ``pty`` = create a fresh pseudo-terminal pair here and be
  its master side (:class:`PtyPort`; the slave path is printed for the peer).
* :func:`port_reader` gives a ``read(timeout)`` for such a port that returns as soon
  as any byte is there (the framing is :mod:`hil.serial.framing`, the python-can bus
  over a port :mod:`hil.serial.serial_bus`).

Times are in seconds (``time.perf_counter``), rates in bit/s.
"""
from __future__ import annotations

import fcntl
import os
import select
import struct
import termios
import time
import tty

import serial

__all__ = ["POLL_S", "PtyPort", "open_port", "port_reader"]

#: poll interval of blocking reads [s] (an upper bound on shutdown latency, not on frame latency)
POLL_S = 0.05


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


def port_reader(port):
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
