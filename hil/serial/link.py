"""Message types of the serial link and their binding to the DBC.

Layer 3 of the link (the full description and the decisions are in ``docs/serial-link.md``;
the frame format below it is :mod:`hil.serial.framing`): **message types**
(:data:`MessageType`), the CAN frames that reach or leave the board (feedback, setpoint,
motor encoders, heartbeats in; commands, status, heartbeat out) plus the link-local HELLO
and DIAG.  The payload of a CAN-mirroring type is the CAN frame's data field, byte for
byte: the layout (signal names, widths, order, scalings, alive counter, CRC-8) has ONE
home, the DBC / :mod:`hil.wire.protocol`; this module never repeats it, it only binds
each type to its DBC message by name (:data:`CAN_NAMES`, checked by :class:`LinkMap`).

Everything here is tables (no I/O); the transports live in :mod:`hil.serial.serial_bus`,
:mod:`hil.serial.bridge` and :mod:`hil.serial.board`.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass

from hil.serial.framing import MAX_PAYLOAD

__all__ = ["MessageType", "CAN_NAMES", "TERMINATED_AT_BRIDGE", "BOARD_NODE", "DOWN", "UP", "LinkEntry", "LinkMap",
           "ROLE_HOST", "ROLE_BOARD"]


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
#: DBC messages the board receives that do not cross the link: the bridge, the board's CAN end,
#: terminates them (message -> what it does instead).  See hil/wire/secoc.py and docs/serial-link.md.
TERMINATED_AT_BRIDGE: dict[str, str] = {
    "HOST_HEARTBEAT_SEC": "the bridge verifies SecOC (--secoc-key) and relays the run control as HOST_HEARTBEAT",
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
        missing = board_msgs - set(CAN_NAMES.values()) - set(TERMINATED_AT_BRIDGE)
        if missing:
            raise ValueError(f"DBC messages {sorted(missing)} are sent or received by {BOARD_NODE} "
                             f"but have no serial message type (add them to CAN_NAMES)")

    def entries(self, direction: str) -> list[LinkEntry]:
        return [e for e in self.by_type.values() if e.direction == direction]


#: link-local roles in the HELLO payload
ROLE_HOST, ROLE_BOARD = 0x48, 0x42    # 'H', 'B'
