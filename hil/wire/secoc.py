"""Authenticated run control: AUTOSAR SecOC profile 1 style protection of HOST_HEARTBEAT_SEC.

E2E (byte 0 and the alive counter) protects against faults; it is no protection against a
sender that knows the DBC.  When a key is configured the host sends ``HOST_HEARTBEAT_SEC``
instead of ``HOST_HEARTBEAT``, and the plant and the board act on a RUN or STOP only when it
carries a valid authenticator with a fresh freshness value (docs/can-protocol.md, "Threat
model of the wire").

Profile ("24Bit-CMAC-8Bit-FV", as AUTOSAR SecOC profile 1):

    authenticator = CMAC-AES-128(key, DataId[16 bit BE] | authentic PDU | FV[64 bit BE])
    wire          = authentic PDU (bytes 1..3) | FV mod 256 (byte 4) | authenticator[0:3] (bytes 5..7)

with DataId the CAN identifier (0x0704) and the E2E CRC of byte 0 computed last over bytes
1..7.  The freshness value is time based: milliseconds since the Unix epoch, strictly
increasing per sender (two frames in one millisecond get consecutive values).  A receiver
rebuilds the full value from its own clock: the latest value not more than ``future_ms`` ahead
of its ``now`` whose low byte is the one received.  It accepts a frame when the authenticator
matches that value, the value is at most ``past_ms`` old (a frame's delay in queues, a slow
receiver) and at most ``future_ms`` ahead (clock skew), and it is greater than the last value it
accepted.
So a replay within the window is refused as *not fresh*, and a forgery as *failed
authentication*.  An authentic frame older than the 8 wire bits reach (delayed, or replayed
up to about 2 s later) is still named *not fresh*: after a failed check the MAC is tried
against the :data:`LOOK_BACK` earlier values with the same low byte, only to name the cause.  The sender
and the receivers need clocks that agree to well within ``future_ms`` (one machine, or PTP/NTP
on a bench of several).

Keys are 16 bytes, stored as 32 hexadecimal digits in a file (:func:`load_key`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC

__all__ = ["PLAIN_RUN_CONTROL", "SECURED_RUN_CONTROL", "KEY_BYTES", "MAC_BYTES", "DEFAULT_PAST_MS", "DEFAULT_FUTURE_MS", "SecOC", "SecocStats", "load_key",
           "cmac_aes128", "for_run_control", "KeyFile", "key_file", "add_secoc_argument", "secoc_of"]

#: the host's run-control frame, plain and secured (the DBC names; one home for both)
PLAIN_RUN_CONTROL = "HOST_HEARTBEAT"
SECURED_RUN_CONTROL = "HOST_HEARTBEAT_SEC"
#: AES-128 key length [bytes]
KEY_BYTES = 16
#: truncated authenticator on the wire [bytes] (24 bits)
MAC_BYTES = 3
#: freshness acceptance window [ms]: a frame may be this old on arrival (queues, a loaded receiver:
#: 100 ms was too tight for a TCG guest) ...
DEFAULT_PAST_MS = 200
#: ... and its sender's clock this far ahead of the receiver's; past + future < 256 (8 wire bits)
DEFAULT_FUTURE_MS = 30
#: earlier 256-ms epochs a failed frame is also tried against, to tell an old authentic frame
#: (not fresh) from a forgery (auth failed); costs at most this many more CMACs per refused frame
LOOK_BACK = 8


def cmac_aes128(key: bytes, data: bytes) -> bytes:
    """The full 16-byte CMAC-AES-128 (RFC 4493) of ``data``."""
    c = CMAC(algorithms.AES(key))
    c.update(data)
    return c.finalize()


def load_key(path: str | Path) -> bytes:
    """The 16-byte key in ``path`` (32 hex digits, whitespace ignored); ValueError naming the file otherwise."""
    p = Path(path)
    try:
        text = p.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"SecOC key file {p}: cannot read it ({e.__class__.__name__}: {e})") from None
    digits = "".join(text.split())
    try:
        key = bytes.fromhex(digits)
    except ValueError:
        raise ValueError(f"SecOC key file {p}: not hexadecimal (want {2 * KEY_BYTES} hex digits)") from None
    if len(key) != KEY_BYTES:
        raise ValueError(f"SecOC key file {p}: {len(key)} bytes, want {KEY_BYTES} ({2 * KEY_BYTES} hex digits)")
    return key


@dataclass
class SecocStats:
    """Run-control frames a receiver checked, by outcome."""
    accepted: int = 0
    auth_failed: int = 0       # authenticator wrong: forged, or replayed outside the window
    not_fresh: int = 0         # authenticator right, freshness value not newer / outside the window
    unauthenticated: int = 0   # plain HOST_HEARTBEAT while a key is configured

    def refused(self) -> int:
        return self.auth_failed + self.not_fresh + self.unauthenticated

    def as_dict(self) -> dict:
        return {"accepted": self.accepted, "auth_failed": self.auth_failed, "not_fresh": self.not_fresh,
                "unauthenticated": self.unauthenticated}


class SecOC:
    """Sender and receiver side of one secured PDU (``data_id``) under one key.

    ``clock``: seconds since the Unix epoch (``time.time``); injectable for tests.
    """

    def __init__(self, key: bytes, data_id: int, *, past_ms: int = DEFAULT_PAST_MS,
                 future_ms: int = DEFAULT_FUTURE_MS, clock=time.time):
        if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_BYTES:
            raise ValueError(f"SecOC key must be {KEY_BYTES} bytes")
        if not 0 <= data_id <= 0xFFFF:
            raise ValueError(f"SecOC data id must be 16 bits, got {data_id!r}")
        if not (0 < past_ms and 0 <= future_ms and past_ms + future_ms < 256):
            raise ValueError(f"SecOC window: past_ms > 0, future_ms >= 0 and past_ms + future_ms < 256 "
                             f"(8 freshness bits on the wire), got {past_ms!r}, {future_ms!r}")
        self._key = bytes(key)
        self._id = data_id.to_bytes(2, "big")
        self.past_ms, self.future_ms = int(past_ms), int(future_ms)
        self.clock = clock
        self._last_sent = 0
        self._last_accepted = 0
        self.stats = SecocStats()

    def mac(self, authentic: bytes, fv: int) -> bytes:
        """The truncated authenticator (:data:`MAC_BYTES` bytes) of ``authentic`` under freshness value ``fv``."""
        return cmac_aes128(self._key, self._id + bytes(authentic) + fv.to_bytes(8, "big"))[:MAC_BYTES]

    def _now_ms(self) -> int:
        return int(self.clock() * 1000.0)

    def next_freshness(self) -> int:
        """The sender's next freshness value: its clock in ms, strictly above the last one sent."""
        fv = max(self._now_ms(), self._last_sent + 1)
        self._last_sent = fv
        return fv

    def protect(self, authentic: bytes) -> tuple[int, bytes]:
        """(freshness byte, truncated authenticator) to send with ``authentic``."""
        fv = self.next_freshness()
        return fv & 0xFF, self.mac(authentic, fv)

    def _authentic_earlier(self, authentic: bytes, fv: int, mac: bytes) -> int | None:
        """The one of the :data:`LOOK_BACK` earlier values with the same low byte that the MAC fits (a frame
        delayed, e.g. queued before the receiver listened, or replayed, up to ~2 s old), or None: only so
        the counters name the cause; such a frame is refused all the same."""
        for k in range(1, LOOK_BACK + 1):
            if self.mac(authentic, fv - 256 * k) == mac:
                return fv - 256 * k
        return None

    def rebuild(self, fv8: int) -> int:
        """The full freshness value with low byte ``fv8``: the latest one at most ``future_ms`` ahead of
        the receiver's clock."""
        hi = self._now_ms() + self.future_ms
        return hi - ((hi - fv8) & 0xFF)

    def verify(self, authentic: bytes, fv8: int, mac: bytes) -> str:
        """Check one received frame: ``"ok"``, ``"auth_failed"``, ``"replayed"`` or ``"late"`` (the last two
        counted together as ``not_fresh`` in :attr:`stats`).

        ``"late"``: authentic and newer than every frame accepted so far, but older than ``past_ms`` (it
        waited in a queue or for a stalled receiver): the genuine sender's frame, refused, after which the
        caller may advance its alive-counter state (:class:`hil.wire.endpoint.Receiver` does).
        ``"replayed"``: authentic but not newer than the last accepted frame."""
        fv = self.rebuild(fv8)
        st = self.stats
        mac = bytes(mac)
        if self.mac(authentic, fv) != mac:
            old = self._authentic_earlier(authentic, fv, mac)
            if old is None:
                st.auth_failed += 1
                return "auth_failed"
            fv = old                        # authentic, older than the 8 wire bits reach
        elif fv >= self._now_ms() - self.past_ms and fv > self._last_accepted:
            self._last_accepted = fv
            st.accepted += 1
            return "ok"
        st.not_fresh += 1
        if fv > self._last_accepted:
            self._last_accepted = fv
            return "late"
        return "replayed"


def for_run_control(key: bytes, proto=None, **kw) -> SecOC:
    """A :class:`SecOC` for the run-control frame ``HOST_HEARTBEAT_SEC`` (its DataId read from the DBC).

    Every node needs its own (each keeps its own freshness state and counters)."""
    if proto is None:
        from hil.wire.protocol import default_protocol
        proto = default_protocol()
    return SecOC(key, proto.spec(SECURED_RUN_CONTROL).frame_id, **kw)


@dataclass(frozen=True)
class KeyFile:
    """A key read from ``path`` (the path is kept to hand to child processes: never the key on a command line)."""
    path: str
    key: bytes

    def secoc(self, **kw) -> SecOC:
        """A new :func:`for_run_control` under this key."""
        return for_run_control(self.key, **kw)


def key_file(value: str) -> KeyFile:
    """argparse type of ``--secoc-key FILE``: the key, or a one-line error naming the file."""
    import argparse
    try:
        return KeyFile(str(Path(value).resolve()), load_key(value))
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_secoc_argument(parser) -> None:
    """``--secoc-key FILE`` on a command's parser (``args.secoc_key``: a :class:`KeyFile` or None)."""
    parser.add_argument("--secoc-key", type=key_file, metavar="FILE", default=None,
                        help="authenticate run control (RUN/STOP) with AUTOSAR SecOC profile 1 style "
                             "CMAC-AES-128 and this key (32 hex digits); every node of the bench needs the "
                             "same key (docs/can-protocol.md)")


def secoc_of(args) -> SecOC | None:
    """The node's :class:`SecOC` from ``args.secoc_key`` (None without ``--secoc-key``)."""
    kf = getattr(args, "secoc_key", None)
    return kf.secoc() if kf is not None else None
