"""The bridge's SecOC end: authenticated run control for a board behind the serial link.

A serial board's CAN controller is the bridge, so with a key (``backlash-hil bridge
--secoc-key FILE``) the bridge terminates SecOC for it (hil/wire/secoc.py): it relays the
board's run control only from a ``HOST_HEARTBEAT_SEC`` that passes E2E and whose
authenticator and freshness verify (in that order: a refused frame never
touches the alive-counter state of the genuine ones), as a plain ``HOST_HEARTBEAT`` it builds itself (its own
alive counter, the same state and uptime).  A plain ``HOST_HEARTBEAT`` from the bus is then
dropped and counted as unauthenticated.  The link behind the bridge is the board's own wire
(CRC-16, length and sequence checked, docs/serial-link.md), so the firmware keeps its plain
E2E heartbeat check and needs no AES.
"""
from __future__ import annotations

import can

from hil.wire import protocol as P
from hil.wire.secoc import PLAIN_RUN_CONTROL as PLAIN, SECURED_RUN_CONTROL as SECURED, SecOC

__all__ = ["RunControlGate"]

class RunControlGate:
    """``admit(msg)``: the frame to relay down (``msg`` itself, or the plain heartbeat rebuilt from an
    authentic secured one) or None (refused, counted in :attr:`stats`; E2E drops in :attr:`rx_stats`)."""

    def __init__(self, secoc: SecOC, proto: P.Protocol | None = None):
        proto = proto or P.default_protocol()
        self.secoc = secoc
        self._rx = P.Receiver(proto, [SECURED], secured={SECURED: secoc})
        self._tx = P.Sender(proto, [PLAIN])
        self._plain_id = proto.spec(PLAIN).frame_id
        self._sec_id = proto.spec(SECURED).frame_id

    @property
    def stats(self):
        return self.secoc.stats

    @property
    def rx_stats(self) -> P.RxStats:
        return self._rx.stats

    def admit(self, msg: can.Message) -> can.Message | None:
        fid = msg.arbitration_id
        if fid == self._plain_id and not msg.is_extended_id:
            self.secoc.stats.unauthenticated += 1
            return None
        if fid != self._sec_id or msg.is_extended_id:
            return msg
        r = self._rx.feed(msg)            # CRC, then SecOC, then the alive counter
        if r is None:
            return None
        _name, state, vals = r
        return can.Message(arbitration_id=self._plain_id, data=self._tx.pack(PLAIN, state, vals[0]),
                           is_extended_id=False, timestamp=msg.timestamp)

    def report(self) -> dict:
        return {**self.stats.as_dict(), "e2e_dropped": self._rx.stats.dropped()}
