"""The node side of the codec: :class:`Sender` (alive counters, frame bytes) and :class:`Receiver`
(the checks of every received frame, counted by reason in :class:`RxStats`).

The frame layout itself lives in the DBC and :class:`hil.wire.protocol.Protocol`; these classes are
re-exported by :mod:`hil.wire.protocol` (``P.Sender``, ``P.Receiver``), where the order of the checks
is described.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterable, Mapping

from hil.wire.e2e import e2e_p2_crc
from hil.wire.layout import join_wide

if TYPE_CHECKING:
    from hil.wire.protocol import FrameSpec, Protocol

__all__ = ["Sender", "RxStats", "Receiver"]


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

    def pack_named(self, name: str, page: int, mapping: Mapping[str, int]) -> bytes:
        """:meth:`pack` of a multiplexed page from raw values by field name (other keys ignored)."""
        return self.pack(name, page, *self.proto.values_of(name, page, mapping))

    def pack_secured(self, name: str, nibble: int, secoc, *values: int) -> bytes:
        """:meth:`pack` of a secured PDU (``HOST_HEARTBEAT_SEC``): ``values`` are its fields but the last
        two, which are the freshness byte and the truncated MAC that ``secoc`` (:class:`hil.wire.secoc.SecOC`)
        computes over the authentic bytes 1..DLC-5 (see hil/wire/secoc.py)."""
        c = self.counters[name]
        self.counters[name] = (c + 1) & 0xF
        fv = secoc.next_freshness()
        draft = self.proto.pack(name, c, nibble, (*values, fv & 0xFF, 0))
        mac = secoc.mac(draft[1:-4], fv)
        return self.proto.pack(name, c, nibble, (*values, fv & 0xFF, int.from_bytes(mac, "little")))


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
    ``secured``: message name -> :class:`hil.wire.secoc.SecOC` of the secured PDUs among
    ``accept``; their authenticator and freshness are verified after the CRC and before the
    alive counter, so a refused frame (counted in that SecOC's ``stats``) never touches the
    counter state of the genuine sender's frames.
    """

    def __init__(self, proto: Protocol, accept: Iterable[str], resync_s: float = 0.5,
                 secured: Mapping[str, object] | None = None):
        self.proto = proto
        self.stats = RxStats()
        self.resync_s = resync_s
        self._secured = {proto.spec(n).frame_id: sec for n, sec in (secured or {}).items()}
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
        if self._secured and fid in self._secured:
            verdict = self._secured[fid].verify(data[1:-4], data[-4], data[-3:])
            if verdict != "ok":            # counted by reason in the SecOC's stats
                if verdict == "late":      # the genuine sender's frame, refused: its counter still counts
                    self._last[fid] = ctr
                    self._last_t[fid] = now
                return None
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
        page = nib if spec.multiplexed else None
        vals = spec.pages[page][0].unpack(data)[2:]
        if spec.wide:
            vals = join_wide(vals, spec.layouts[page])
        return spec.name, nib, vals
