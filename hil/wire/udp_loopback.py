"""``udp_loopback``: a hub-less python-can bus among a block of UDP ports on 127.0.0.1 (or ::1).

Channel ``"HOST:PORT[+SLOTS]"`` (``"127.0.0.1:47100+6"``, ``"[::1]:47100"``): each bus binds the
first free port of PORT..PORT+SLOTS-1 and sends every frame to all the other ports of the block,
one datagram each (first to the ports it has heard from; ports nobody holds drop it).  SLOTS (default 4, 2..64) is the peer count:
the bench's three nodes plus observers such as ``python -m can.logger``.  Frames of one sender
stay in order; nothing leaves the loopback interface.

Datagram (little endian)::

    version u8 = 2 | timestamp f64 | arbitration id u32 | dlc u8 | flags u8 | n u8 | data[n] | tag[8]

flags: 1 extended, 2 remote, 4 error, 8 FD, 16 bit-rate switch, 32 error-state indicator.
``tag``: with a per-bus **secret**, a keyed BLAKE2s (RFC 7693) MAC of everything before it,
truncated to 8 bytes; without one the datagram ends after the data.  The secret comes from the
``secret`` keyword (hex) or ``secret_file`` (a file holding it), else the environment ``BACKLASH_HIL_UDP_SECRET_<PORT>`` (PORT = the
block's base; :func:`new_udp_channel` creates one for a bench run and its children inherit
it), else ``BACKLASH_HIL_UDP_SECRET``; none: an open bus (any local process may join).

Received datagrams are checked and **counted and dropped** (``bus.rx_stats``): from a port
outside the block or with a wrong tag (``foreign``), of the wrong size or version
(``bad_size``), with a non-finite or absurd timestamp (``bad_timestamp``), FD frames on a
classic bus (``fd_dropped``); ``kernel_drops`` is the socket's receive-buffer overflow count
(``SO_RXQ_OVFL``; the kernel reports it with the next datagram it queues after a drop).  python-can's BusABC contract: ``fd=True`` carries FD frames (up to 64
bytes), a classic bus refuses to send one (``CanOperationError``, never a silent downgrade);
``receive_own_messages=True`` returns each sent frame to its sender too.
"""
from __future__ import annotations

import collections
import hashlib
import ipaddress
import math
import os
import secrets
import select
import socket
import struct
import time
from pathlib import Path

import can

__all__ = ["LOOPBACK", "LoopbackUdpBus", "new_udp_channel", "parse_channel", "free_udp_block", "SECRET_ENV"]

LOOPBACK = "127.0.0.1"
SECRET_ENV = "BACKLASH_HIL_UDP_SECRET"
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)        # Linux <asm-generic/socket.h>
_HDR = struct.Struct("<BdIBBB")
_VERSION = 2
_TAG = 8
_BUF = _HDR.size + 64 + _TAG + 1     # one byte more than the largest datagram: longer ones show as wrong size
_ANC = socket.CMSG_SPACE(4)
_MAX_TS = 1e11               # s: stamps beyond year 5138 (or NaN/inf) are garbage, not frames


def parse_channel(channel) -> tuple[str, int, int | None]:
    """``"HOST:PORT[+SLOTS]"`` -> (host, port, slots or None); host defaults to 127.0.0.1."""
    text = str(channel).strip()
    slots = None
    if "+" in text.rsplit(":", 1)[-1]:
        text, _, s = text.rpartition("+")
        slots = int(s)
    host, _, port = text.rpartition(":")
    host = host.strip("[]") or LOOPBACK
    try:
        ok = ipaddress.ip_address(host).is_loopback
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(f"udp_loopback binds loopback addresses only (127.0.0.1, ::1), got {host!r}")
    return host, int(port), slots


def _secret(base: int, secret) -> bytes | None:
    if secret is None:
        secret = os.environ.get(f"{SECRET_ENV}_{base}") or os.environ.get(SECRET_ENV)
    if secret in (None, ""):
        return None
    if isinstance(secret, (bytes, bytearray)):
        key = bytes(secret)
    else:
        try:
            key = bytes.fromhex(str(secret))
        except ValueError:
            raise ValueError("udp_loopback secret must be hex digits") from None
    if not 16 <= len(key) <= 32:
        raise ValueError(f"udp_loopback secret must be 16..32 bytes (32..64 hex digits), got {len(key)}")
    return key


def _read_secret_file(path) -> str:
    try:
        return Path(path).read_text().strip()
    except OSError as e:
        raise ValueError(f"udp_loopback: cannot read the secret file {path}: {e.strerror}") from None


class LoopbackUdpBus(can.BusABC):
    """python-can bus over UDP among up to ``slots`` peers on the loopback interface (module doc)."""

    def __init__(self, channel: str = "127.0.0.1:47100", slots: int | None = None, rcvbuf: int = 4 << 20,
                 secret: str | bytes | None = None, secret_file: str | None = None,
                 receive_own_messages: bool = False, fd: bool = False, **kwargs):
        host, base, ch_slots = parse_channel(channel)
        slots = int(slots if slots is not None else ch_slots if ch_slots is not None else 4)
        if ch_slots is not None and slots != ch_slots:
            raise ValueError(f"udp_loopback: slots={slots} disagrees with the channel {channel!r}")
        if not 2 <= slots <= 64 or not 1024 <= base <= 65535 - slots:
            raise ValueError(f"udp_loopback needs 2..64 slots above port 1024, got {channel!r}, slots={slots}")
        if secret is None and secret_file is not None:
            secret = _read_secret_file(secret_file)
        self._key = _secret(base, secret)
        fam = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = self._bind(fam, host, base, slots, rcvbuf)
        self.port = self._sock.getsockname()[1]
        self._block = range(base, base + slots)
        self._peers = [(host, q) for q in self._block if q != self.port]
        self._heard: set[int] = set()        # ports a valid datagram came from: they are sent to first
        self._own = collections.deque() if receive_own_messages else None
        self._fd = bool(fd)
        self.rx_stats = {"received": 0, "foreign": 0, "bad_size": 0, "bad_timestamp": 0, "fd_dropped": 0,
                         "kernel_drops": 0}
        auth = "authenticated" if self._key else "open"
        self.channel_info = f"udp_loopback {host}:{base}+{slots} (port {self.port}, {auth})"
        self.channel = channel
        super().__init__(channel=channel, **kwargs)
        self._can_protocol = can.CanProtocol.CAN_FD if self._fd else can.CanProtocol.CAN_20

    @staticmethod
    def _bind(fam: int, host: str, base: int, slots: int, rcvbuf: int) -> socket.socket:
        sock = socket.socket(fam, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(rcvbuf))
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
        except OSError:
            pass
        for p in range(base, base + slots):
            try:
                sock.bind((host, p))
                return sock
            except OSError as e:
                if e.errno != 98:                     # EADDRINUSE: try the next slot; anything else is real
                    sock.close()
                    raise ValueError(f"udp_loopback: cannot bind {host} port {p}: {e.strerror}") from None
        sock.close()
        raise ValueError(f"udp_loopback: all {slots} ports from {base} are taken on {host} "
                         f"(a larger block: channel {host}:{base}+{slots + 2})")

    def fileno(self) -> int:
        return self._sock.fileno()

    def _encode(self, msg: can.Message) -> bytes:
        flags = (1 if msg.is_extended_id else 0) | (2 if msg.is_remote_frame else 0) | \
            (4 if msg.is_error_frame else 0) | (8 if msg.is_fd else 0) | \
            (16 if msg.bitrate_switch else 0) | (32 if msg.error_state_indicator else 0)
        data = bytes(msg.data)
        ts = msg.timestamp if msg.timestamp else time.time()
        pkt = _HDR.pack(_VERSION, ts, msg.arbitration_id, msg.dlc, flags, len(data)) + data
        if self._key is not None:
            pkt += hashlib.blake2s(pkt, key=self._key, digest_size=_TAG).digest()
        return pkt

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.is_fd and not self._fd:
            raise can.CanOperationError("udp_loopback: an FD frame on a classic CAN bus (open it with fd=True)")
        if len(msg.data) > (64 if msg.is_fd else 8):
            raise can.CanOperationError(f"udp_loopback: {len(msg.data)} data bytes do not fit one frame")
        pkt = self._encode(msg)
        sendto = self._sock.sendto
        for peer in self._peers:
            try:
                sendto(pkt, peer)
            except ConnectionRefusedError:      # an ICMP from an earlier datagram to a free port
                pass
        if self._own is not None:
            own = can.Message(timestamp=time.time(), arbitration_id=msg.arbitration_id,
                              is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                              is_error_frame=msg.is_error_frame, is_fd=msg.is_fd,
                              bitrate_switch=msg.bitrate_switch, error_state_indicator=msg.error_state_indicator,
                              dlc=msg.dlc, data=bytes(msg.data), is_rx=False, channel=self.channel)
            self._own.append(own)

    def _decode(self, pkt: bytes, src) -> can.Message | None:
        st = self.rx_stats
        if src[1] not in self._block:
            st["foreign"] += 1
            return None
        if len(pkt) < _HDR.size or pkt[0] != _VERSION:
            st["bad_size"] += 1
            return None
        plain = _HDR.size + pkt[_HDR.size - 1]
        size = plain + (_TAG if self._key is not None else 0)
        if len(pkt) != size:
            # a datagram of the other kind (tagged on an open bus, untagged on an authenticated one)
            st["foreign" if len(pkt) in (plain, plain + _TAG) else "bad_size"] += 1
            return None
        if self._key is not None and \
                hashlib.blake2s(pkt[:plain], key=self._key, digest_size=_TAG).digest() != pkt[plain:]:
            st["foreign"] += 1
            return None
        _v, ts, fid, dlc, flags, n = _HDR.unpack_from(pkt)
        if not math.isfinite(ts) or not 0.0 <= ts < _MAX_TS:
            st["bad_timestamp"] += 1
            return None
        if flags & 8 and not self._fd:
            st["fd_dropped"] += 1
            return None
        if n > (64 if flags & 8 else 8) or fid > 0x1FFFFFFF:
            st["bad_size"] += 1
            return None
        st["received"] += 1
        if src[1] not in self._heard:
            self._heard.add(src[1])
            self._peers.sort(key=lambda peer: peer[1] not in self._heard)    # stable: block order otherwise
        return can.Message(timestamp=ts, arbitration_id=fid, is_extended_id=bool(flags & 1),
                           is_remote_frame=bool(flags & 2), is_error_frame=bool(flags & 4), is_fd=bool(flags & 8),
                           bitrate_switch=bool(flags & 16), error_state_indicator=bool(flags & 32),
                           dlc=dlc if not flags & 8 else n, data=pkt[_HDR.size:_HDR.size + n], is_rx=True,
                           check=False)

    def _recv_internal(self, timeout: float | None):
        if self._own:
            return self._own.popleft(), False
        sock = self._sock
        left = None if timeout is None else max(timeout, 0.0)
        deadline = None if timeout is None else time.monotonic() + left
        while True:
            if not select.select([sock], [], [], left)[0]:
                return None, False
            try:
                pkt, anc, _flags, src = sock.recvmsg(_BUF, _ANC, socket.MSG_DONTWAIT)
            except (BlockingIOError, ConnectionRefusedError):    # ICMP of an earlier datagram to a free port
                pkt = None
            if pkt is not None:
                if anc:
                    self._kernel_drops(anc)
                msg = self._decode(pkt, src)
                if msg is not None:
                    return msg, False
            if deadline is not None:          # a dropped datagram: go on with what is queued, up to the deadline
                left = max(0.0, deadline - time.monotonic())

    def _kernel_drops(self, anc) -> None:
        for level, kind, val in anc:
            if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(val) >= 4:
                self.rx_stats["kernel_drops"] = struct.unpack_from("<I", val)[0]

    def shutdown(self) -> None:
        super().shutdown()
        self._sock.close()


def free_udp_block(slots: int = 4, lo: int = 40000, hi: int = 60000) -> int:
    """A base port whose ``slots`` UDP ports on 127.0.0.1 are all free right now."""
    import random
    for _ in range(200):
        base = random.randrange(lo, hi - slots)
        socks = []
        try:
            for p in range(base, base + slots):
                s_ = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s_)
                s_.bind((LOOPBACK, p))
            return base
        except OSError:
            continue
        finally:
            for s_ in socks:
                s_.close()
    raise RuntimeError("no free block of UDP ports on 127.0.0.1")


def new_udp_channel(slots: int = 5, *, authenticated: bool = True, secret_file=None) -> str:
    """A channel ``"127.0.0.1:BASE+SLOTS"`` on a free block, with a fresh secret for it.

    The secret (32 random bytes) goes into this process's environment as
    ``BACKLASH_HIL_UDP_SECRET_<BASE>``: every bus this process or its children open on the
    block authenticates with it, and a process that was not handed it cannot inject.  The
    default 5 slots leave room for two observers besides the plant, board and host (every
    slot costs each sender one datagram per frame).
    ``secret_file``: also write the secret there (mode 0600), for observers the user starts
    (``--bus-kwargs secret_file=PATH``).
    """
    base = free_udp_block(slots)
    if authenticated:
        key = secrets.token_hex(32)
        os.environ[f"{SECRET_ENV}_{base}"] = key
        if secret_file is not None:
            fd = os.open(secret_file, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            os.fchmod(fd, 0o600)
            with os.fdopen(fd, "w") as fh:
                fh.write(key + "\n")
    return f"{LOOPBACK}:{base}+{slots}"
