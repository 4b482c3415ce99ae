"""The DBC as the one home of the wire: layouts, flag bits and enumerations derived from it; the DBC
as cantools users see it (value tables, named flag bits, units, E2E data IDs)."""
from __future__ import annotations

import math
import re
import subprocess
import sys

import cantools
import pytest
from cantools.autosar import check_profile2_crc

from hil.params import Params
from hil.wire import protocol as P
from hil.wire.protocol import DBC_PATH, Protocol

PROTO = P.default_protocol()
DB = PROTO.db

#: the struct layouts as they were written by hand before they were derived (issue 10): the
#: derived ones must be these, byte for byte, or the frames on the wire would change
HAND_WRITTEN = {
    "PLANT_FEEDBACK": {None: "<BBI"}, "BOARD_COMMAND": {None: "<BBhhB"}, "HOST_SETPOINT": {None: "<BBi"},
    "PLANT_STATUS": {0: "<BBhhH", 1: "<BBhhh", 2: "<BBhhH"}, "PLANT_MOTOR": {None: "<BBHBHB"},
    "PLANT_DIAG": {0: "<BBHHH", 1: "<BBHHH", 2: "<BBHHBB"},
    "BOARD_STATUS": {0: "<BBBBHH", 1: "<BBHHH", 2: "<BBHHH", 3: "<BBHHH"},
    "HOST_HEARTBEAT": {None: "<BBH"}, "BOARD_HEARTBEAT": {None: "<BBH"}, "PLANT_HEARTBEAT": {None: "<BBH"},
}
#: added with SecOC (issue 13): the secured heartbeat and the SECOC counter pages, sent only with a key
ADDED_FOR_SECOC = {"HOST_HEARTBEAT_SEC": {None: "<BBHBHB"}, "PLANT_DIAG": {3: "<BBHHH"}, "BOARD_STATUS": {4: "<BBHHH"}}


def _proto_from(text: str) -> Protocol:
    return Protocol(cantools.database.load_string(text, database_format="dbc", strict=True))


def test_layouts_are_derived_from_the_dbc_and_equal_the_former_hand_written_ones():
    got = {n: {p: s.format for p, (s, _f) in spec.pages.items()} for n, spec in PROTO.specs.items()}
    want = {n: dict(pages) for n, pages in HAND_WRITTEN.items()}
    for n, pages in ADDED_FOR_SECOC.items():
        want.setdefault(n, {}).update(pages)
    assert got == want
    assert PROTO.fields("BOARD_COMMAND") == ("CMD_W1", "CMD_W2", "CMD_Flags")
    assert PROTO.fields("PLANT_STATUS", 2) == ("PS_TauG1", "PS_TauG2", "PS_Faults")


def test_a_changed_dbc_changes_the_codec():
    """The layouts follow the DBC: widen a field there and the struct follows (nothing hand-written)."""
    text = DBC_PATH.read_text().replace("SG_ BS_Mode m0 : 16|8@1+ (1,0) [0|255]", "SG_ BS_Mode m0 : 16|16@1+ (1,0) [0|65535]") \
        .replace("SG_ BS_State m0 : 24|8@1+", "SG_ BS_State m0 : 32|8@1+") \
        .replace("SG_ BS_SatW1 m0 : 32|16@1+", "SG_ BS_SatW1 m0 : 40|16@1+") \
        .replace('SG_ BS_SatW2 m0 : 48|16@1+ (1,0) [0|65535]', 'SG_ BS_SatW2 m0 : 56|8@1+ (1,0) [0|255]')
    pr = _proto_from(text)
    assert pr.specs["BOARD_STATUS"].pages[0][0].format == "<BBHBHB"
    data = pr.pack("BOARD_STATUS", 3, 0, (513, 2, 1000, 7))
    assert data == pr.encode_cantools("BOARD_STATUS", 3, 0, (513, 2, 1000, 7))


def test_flag_masks_and_enumerations_come_from_the_dbc():
    assert (P.CMD_FLAG_SP_HELD, P.CMD_FLAG_SAT_W1, P.CMD_FLAG_SAT_W2, P.CMD_FLAG_WATCHDOG) == (1, 2, 4, 8)
    assert (P.FAULT_ILIM1, P.FAULT_ILIM2, P.FAULT_ULIM1, P.FAULT_ULIM2, P.FAULT_CLIPPED, P.FAULT_CMD_HELD,
            P.FAULT_AMP_OFF) == (1, 2, 4, 8, 16, 32, 64)
    assert (P.STATE_BOOT, P.STATE_READY, P.STATE_RUN, P.STATE_STOP, P.STATE_FAULT) == (0, 1, 2, 3, 4)
    assert P.STATE_NAMES[P.STATE_RUN] == "RUN" and (P.CLOCK_LOCKSTEP, P.CLOCK_REALTIME) == (0, 1)
    # move the watchdog bit in the DBC: the constant moves with it
    text = DBC_PATH.read_text().replace("CMD_Flags_Watchdog : 51|1@1+", "CMD_Flags_Watchdog : 53|1@1+")
    assert _proto_from(text).constants["CMD_FLAG_WATCHDOG"] == 0x20
    text = DBC_PATH.read_text().replace('VAL_ 1793 HH_State 0 "BOOT" 1 "READY" 2 "RUN"',
                                        'VAL_ 1793 HH_State 0 "BOOT" 1 "READY" 5 "RUN"')
    with pytest.raises(ValueError, match="value table of BH_State differs"):
        _proto_from(text)


def test_the_nodes_flag_names_are_the_dbc_masks():
    from hil.bench import board_node, plant_node
    assert board_node.CMD_FLAG_WATCHDOG == P.CMD_FLAG_WATCHDOG
    assert plant_node.FAULT_AMP_OFF == P.FAULT_AMP_OFF


@pytest.mark.parametrize("old,new,match", [
    ("CMD_Flags_SatW1 : 49|1@1+", "CMD_SatW1 : 49|1@1+", "not a flag bit"),              # no <WORD>_<Bit> name
    ("SG_ CMD_W2 : 32|16@1-", "SG_ CMD_W2 : 33|15@1-", "byte aligned"),                   # unaligned field
    ("SG_ FB_LoadPos : 16|32@1+", "SG_ FB_LoadPos : 16|20@1+", "no 20-bit field"),
    ("SG_ FB_Tag : 12|4@1+ (1,0) [0|15]", "SG_ FB_Tag : 12|3@1+ (1,0) [0|7]", "byte 0/1 must hold"),
])
def test_a_dbc_the_codec_cannot_follow_is_refused_in_one_line(old, new, match):
    text = DBC_PATH.read_text()
    assert old in text
    with pytest.raises(ValueError, match=match):
        _proto_from(text.replace(old, new))


def test_pages_by_signal_name():
    vals = PROTO.values_of("PLANT_DIAG", 2, {"PD_MissingCmd": 3, "PD_DeadlineMiss": 4, "PD_ClockMode": 1,
                                             "PD_State": 2, "PD_BadDlc": 99})
    assert vals == (3, 4, 1, 2)
    assert PROTO.named("PLANT_DIAG", 2, vals) == {"PD_MissingCmd": 3, "PD_DeadlineMiss": 4,
                                                  "PD_ClockMode": 1, "PD_State": 2}
    with pytest.raises(ValueError, match="no value for field PD_State"):
        PROTO.values_of("PLANT_DIAG", 2, {"PD_MissingCmd": 3, "PD_DeadlineMiss": 4, "PD_ClockMode": 1})
    with pytest.raises(ValueError, match="no page 5"):
        PROTO.fields("PLANT_DIAG", 5)
    f = P.FAULT_CMD_HELD | P.FAULT_ILIM2
    named = PROTO.named("PLANT_STATUS", 2, (10, -20, f), bits=True)
    assert named["PS_Faults"] == f and named["PS_Faults_CmdHeld"] == 1 and named["PS_Faults_ILim2"] == 1
    assert named["PS_Faults_ILim1"] == 0 and named["PS_Faults_AmpOff"] == 0
    phys = PROTO.physical("PLANT_STATUS", 1, (100, -50, 2000))
    assert phys == pytest.approx({"PS_U1": 2.0, "PS_U2": -1.0, "PS_WLoad": 0.02})
    tx = P.Sender(PROTO, ["PLANT_DIAG"])
    data = tx.pack_named("PLANT_DIAG", 2, {"PD_MissingCmd": 3, "PD_DeadlineMiss": 4, "PD_ClockMode": 1,
                                           "PD_State": 2})
    assert data == PROTO.pack("PLANT_DIAG", 0, 2, (3, 4, 1, 2))
    assert DB.decode_message(PROTO.ID_DIAG, data)["PD_State"] == "RUN"


def test_raw_limits_come_from_the_dbc_ranges():
    assert PROTO.raw_limits("PS_I1") == (-32768, 32767)
    assert PROTO.raw_limits("CMD_W1") == (-32767, 32767)          # the symmetric speed-word clip
    assert PROTO.raw_limits("FB_LoadPos") == (0, (1 << 24) - 1)
    assert PROTO.raw_limits("PD_BadCrc") == (0, 65535)


def test_physical_factors_hold_for_the_default_parameters():
    p = Params()
    assert PROTO.scale("CMD_W1") == PROTO.scale("CMD_W2") == pytest.approx(p.plant.n_rated_rpm / 32768, rel=1e-15)
    assert DB.get_message_by_name("BOARD_COMMAND").get_signal_by_name("CMD_W1").unit == "rpm"
    assert math.radians(PROTO.scale("FB_LoadPos")) == pytest.approx(p.interface.load_lsb_rad, rel=1e-15)
    assert math.radians(PROTO.scale("SP_PhiC")) == pytest.approx(p.interface.load_lsb_rad, rel=1e-15)
    assert PROTO.scale("PM_Pos1") == pytest.approx(360 / p.interface.motor_encoder_counts, rel=1e-15)
    for sig in ("FB_LoadPos", "SP_PhiC", "CMD_W1", "CMD_W2", "PM_Pos1", "PM_Pos2"):
        assert "default parameters" in PROTO.signal(sig).comment, sig


def test_value_tables_match_the_firmware_codes():
    from firmware_model.design import COMPENSATORS, compensator_code
    bs = DB.get_message_by_name("BOARD_STATUS").get_signal_by_name("BS_Mode").choices
    expected = {compensator_code(n): n.upper() for n in COMPENSATORS if n != "ideal"}   # ideal runs as none
    assert {int(k): str(v) for k, v in bs.items()} == expected
    for msg, sig in (("PLANT_DIAG", "PD_State"), ("BOARD_STATUS", "BS_State"), ("HOST_HEARTBEAT", "HH_State"),
                     ("BOARD_HEARTBEAT", "BH_State"), ("PLANT_HEARTBEAT", "PH_State")):
        ch = DB.get_message_by_name(msg).get_signal_by_name(sig).choices
        assert {str(v): int(k) for k, v in ch.items()} == {n: v for v, n in P.STATE_NAMES.items()}


def test_e2e_data_ids_where_cantools_users_look():
    for m in DB.messages:
        spec = PROTO.specs[m.name]
        assert m.autosar.e2e.data_ids == list(spec.data_ids)
        data = PROTO.pack(m.name, 5, min(p for p in spec.pages) if spec.multiplexed else 1,
                          (0,) * len(PROTO.fields(m.name, min(spec.pages) if spec.multiplexed else None)))
        assert check_profile2_crc(data, m) is True                 # cantools picks the data ID itself
        crc_comment = m.get_signal_by_name(f"{P.name_prefix(spec)}_CRC").comment
        lo, hi = re.search(r"= (0x[0-9A-F]+)\.\.(0x[0-9A-F]+)", crc_comment).groups()
        assert (int(lo, 16), int(hi, 16)) == (spec.data_ids[0], spec.data_ids[-1])
        assert list(spec.data_ids) == list(range(spec.data_ids[0], spec.data_ids[0] + 16))


def _dump(*args: str) -> str:
    r = subprocess.run([sys.executable, "-m", "cantools", "dump", *args, str(DBC_PATH)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_cantools_dump_shows_value_tables_named_flags_and_units():
    out = _dump()
    for name in ("CMD_Flags_SpHeld", "CMD_Flags_SatW1", "CMD_Flags_SatW2", "CMD_Flags_Watchdog",
                 "PS_Faults_ILim1", "PS_Faults_Clipped", "PS_Faults_CmdHeld", "PS_Faults_AmpOff"):
        assert f"+-- {name}" in out
    choices = out.split("Signal choices:")
    assert len(choices) > 5
    assert re.search(r"BS_Mode\s+0 NONE\s+1 BIAS\s+2 CROSS", out)
    assert re.search(r"PD_State\s+0 BOOT\s+1 READY\s+2 RUN\s+3 STOP\s+4 FAULT", out)
    assert re.search(r"BH_State\s+0 BOOT", out) and re.search(r"PD_ClockMode\s+0 LOCKSTEP\s+1 REALTIME", out)
    # cantools prints units and comments with --with-comments
    out = _dump("--with-comments")
    plain = re.sub(r"\x1b\[[0-9;]*m", "", out)
    for unit in ("[rpm]", "[deg]", "[A]", "[V]", "[rad/s]", "[N.m]", "[s]"):
        assert unit in plain, unit
    assert "DataIDList of BOARD_COMMAND = 0x20..0x2F" in re.sub(r"\s+", " ", plain)


def test_the_dbc_loads_strictly_and_cantools_decodes_the_flag_bits():
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    data = PROTO.pack("BOARD_COMMAND", 2, 9, (32767, -32767, P.CMD_FLAG_SP_HELD | P.CMD_FLAG_WATCHDOG))
    dec = db.decode_message(PROTO.ID_COMMAND, data)
    assert dec["CMD_Flags_SpHeld"] == 1 and dec["CMD_Flags_Watchdog"] == 1 and dec["CMD_Flags_SatW1"] == 0
    assert dec["CMD_W1"] == pytest.approx(749.977, abs=1e-3) and dec["CMD_W2"] == pytest.approx(-749.977, abs=1e-3)


class _Capture:
    """A bus that keeps what a node sends."""

    def __init__(self):
        self.sent = []

    def send(self, msg, timeout=None):
        self.sent.append(msg)

    def recv(self, timeout=None):
        return None

    def shutdown(self):
        pass


def _swapped_protocol() -> Protocol:
    """The DBC with the first and last field of PLANT_DIAG page 0 and BOARD_STATUS page 1 swapped."""
    text = DBC_PATH.read_text()
    for a, b in (("PD_BadDlc m0 : 16|", "PD_Stale m0 : 48|"), ("BS_BadDlc m1 : 16|", "BS_Stale m1 : 48|")):
        a2, b2 = a.replace("16|", "48|"), b.replace("48|", "16|")
        assert a in text and b in text
        text = text.replace(a, "@@A").replace(b, "@@B").replace("@@A", a2).replace("@@B", b2)
    return _proto_from(text)


def test_the_nodes_pages_and_the_analysis_go_by_signal_name(monkeypatch):
    """Reorder fields in the DBC: the nodes' frames still decode (cantools) to the right counters, and the
    analysis reads them back under the right report keys (positional code would swap them)."""
    from hil.bench import analysis, board_node, plant_node
    from hil.bench.record import HostRecord
    proto = _swapped_protocol()
    assert proto.fields("PLANT_DIAG", 0) == ("PD_Stale", "PD_BadCrc", "PD_BadDlc")
    params = Params()
    plant = plant_node.PlantNode(_Capture(), params, proto=proto)
    plant.rx.stats.bad_dlc, plant.rx.stats.stale = 3, 7
    board = board_node.BoardNode(_Capture(), params, proto=proto)
    board.rx.stats.bad_dlc, board.rx.stats.stale = 5, 11
    for page in (0, 1, 2):
        plant._diag(page)
    for page in (0, 1, 2, 3):
        board._status(page)
    rec = HostRecord(n_cycles=1, setpoints=[0])
    for m in plant.bus.sent + board.bus.sent:
        dec = proto.db.decode_message(m.arbitration_id, bytes(m.data), decode_choices=False)
        if "PD_BadDlc" in dec:
            assert (dec["PD_BadDlc"], dec["PD_Stale"]) == (3, 7)
        if "BS_BadDlc" in dec:
            assert (dec["BS_BadDlc"], dec["BS_Stale"]) == (5, 11)
        name = proto.by_id[m.arbitration_id].name
        _c, nib, vals = proto.unpack(name, bytes(m.data))
        (rec.plant_diag if name == "PLANT_DIAG" else rec.board_status)[nib] = vals
    monkeypatch.setattr(P, "default_protocol", lambda: proto)
    nodes = analysis.node_counters(rec)
    assert (nodes["plant"]["bad_dlc"], nodes["plant"]["stale"]) == (3, 7)
    assert (nodes["board"]["bad_dlc"], nodes["board"]["stale"]) == (5, 11)
    assert nodes["plant"]["clock"] == "lockstep"


def test_the_status_clamp_is_the_dbc_range():
    """Narrow PS_I1's range in the DBC: the plant clips the current there and flags it."""
    from hil.bench import plant_node
    text = DBC_PATH.read_text().replace("PS_I1 m0 : 16|16@1- (0.01,0) [-327.68|327.67]",
                                        "PS_I1 m0 : 16|16@1- (0.01,0) [-1|1]")
    proto = _proto_from(text)
    node = plant_node.PlantNode(_Capture(), Params(), proto=proto)

    class S:
        i1, i2, u1, u2, w_load, tau_g1, tau_g2 = 2.5, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0
    data = node._status(0, (S, 0, 0))
    assert proto.unpack("PLANT_STATUS", data)[2][:2] == (100, 50)           # 2.5 A clipped to 1.00 A
    faults = proto.unpack("PLANT_STATUS", node._status(2, (S, 0, 0)))[2][2]
    assert faults & P.FAULT_CLIPPED


def test_no_module_writes_a_flag_mask_or_state_value_by_hand():
    """The masks and enumeration values have one home, the DBC: no ``FAULT_X = 0x40`` anywhere in hil/."""
    from pathlib import Path
    root = Path(P.__file__).resolve().parents[1]
    pat = re.compile(r"^\s*(CMD_FLAG_\w+|FAULT_\w+|STATE_\w+|CLOCK_\w+)\s*=\s*(0x[0-9a-fA-F]+|\d+)\b", re.M)
    hits = [f"{f.relative_to(root.parent)}: {m.group(0).strip()}" for f in root.rglob("*.py")
            for m in pat.finditer(f.read_text())]
    assert hits == []
