"""The PIL link (docs/serial-link.md "The PIL link"): the host side may leave out the leading
delimiter and relay only the DOWN frames the firmware consumes; receivers are unchanged."""
from __future__ import annotations

import can
import pytest

from hil.serial.bridge import Bridge
from hil.serial import firmware as fw
from hil.serial.link import MessageType
from hil.serial.serial_bus import SerialBus
from hil.serial.stream import FrameEncoder, StreamDecoder


def test_frames_without_the_leading_delimiter_decode_identically_one_byte_shorter():
    payloads = [bytes((i & 0xFF, 0, 0, i * 7 & 0xFF, 0, 0)) for i in range(300)]   # zeros inside, seq wraps
    enc_a, enc_b = FrameEncoder(), FrameEncoder()
    full = [enc_a.encode(MessageType.FEEDBACK, p) for p in payloads]
    lean = [enc_b.encode(MessageType.FEEDBACK, p)[1:] for p in payloads]
    assert all(len(f) == len(g) + 1 and f[0] == 0 for f, g in zip(full, lean))
    da, db = StreamDecoder(), StreamDecoder()
    fa, fb = da.feed(b"".join(full)), db.feed(b"\x00" + b"".join(lean))     # the HELLO keeps its delimiter
    assert fa == fb and len(fa) == 300
    stats_b = db.stats.as_dict()
    assert stats_b["bytes"] == da.stats.bytes - 299
    assert {k: v for k, v in stats_b.items() if k != "bytes"} == {k: v for k, v in da.stats.as_dict().items()
                                                                  if k != "bytes"}


def test_serialbus_lead_delimiter_false_drops_only_that_byte():
    a, b = SerialBus("loop://", role="host"), SerialBus("loop://", role="host", lead_delimiter=False)
    try:
        msg = can.Message(arbitration_id=a.link.by_type[MessageType.FEEDBACK].frame_id,
                          data=bytes(range(6)), is_extended_id=False)
        a.send(msg)
        b.send(msg)
        assert a.port_stats.tx_bytes == b.port_stats.tx_bytes + 1
    finally:
        a.shutdown()
        b.shutdown()


def test_the_bridge_forward_list_relays_only_the_named_frames_and_refuses_unknown_names():
    bus_plant = can.Bus(interface="virtual", channel="pil-link-test")
    bus_bridge = can.Bus(interface="virtual", channel="pil-link-test")
    host = SerialBus("loop://", role="host")
    with pytest.raises(ValueError, match="BOARD_COMMAND"):
        Bridge(bus_bridge, host, forward=("PLANT_FEEDBACK", "BOARD_COMMAND"))
    br = Bridge(bus_bridge, host, forward=fw.NODE_CONSUMES).start()
    try:
        by_type = host.link.by_type
        sent = {}
        for t in (MessageType.FEEDBACK, MessageType.MOTOR, MessageType.PLANT_HEARTBEAT,
                  MessageType.SETPOINT, MessageType.HOST_HEARTBEAT):
            e = by_type[t]
            bus_plant.send(can.Message(arbitration_id=e.frame_id, data=bytes(e.dlc), is_extended_id=False))
            sent[e.name] = 1
        import time
        t_end = time.monotonic() + 2
        while br.stats.down + br.stats.filtered < 5 and time.monotonic() < t_end:
            time.sleep(0.01)
        assert br.stats.down == 3 and br.stats.filtered == 2 and br.report()["filtered"] == 2
    finally:
        br.stop()
        host.shutdown()
        bus_plant.shutdown()
        bus_bridge.shutdown()


def test_node_consumes_is_exactly_what_node_c_dispatches():
    """The list the PIL bridge forwards is the node's: node.c hands these three types to rx_check
    and counts every other one as ignored."""
    from pathlib import Path
    src = (Path(fw.__file__).resolve().parents[2] / "firmware_model/c/target/node.c").read_text()
    body = src[src.index("void node_on_frame"):src.index("n->rx.ignored++")]
    c_names = {"NODE_T_FEEDBACK": "PLANT_FEEDBACK", "NODE_T_SETPOINT": "HOST_SETPOINT",
               "NODE_T_HOST_HB": "HOST_HEARTBEAT", "NODE_T_MOTOR": "PLANT_MOTOR", "NODE_T_PLANT_HB": "PLANT_HEARTBEAT"}
    dispatched = {msg for macro, msg in c_names.items() if macro in body}
    assert dispatched == set(fw.NODE_CONSUMES)
