"""Processor in the loop: the firmware image, QEMU's lifetime, and short PIL runs per compensator."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from firmware_model.design import COMPENSATORS
from hil.params import Params

ROOT = Path(__file__).resolve().parents[2]
arm = pytest.mark.needs("arm-gcc")
qemu = pytest.mark.needs("qemu-arm")
#: the default run keeps one PIL run (cross, the longest step); the others run in the slow set (.ci/run)
PIL_COMPS = [c if c == "cross" else pytest.param(c, marks=pytest.mark.slow) for c in COMPENSATORS]


def _params(comp: str) -> Params:
    return Params().replace(controller={"compensator": comp})


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:                                 # a zombie is dead for our purpose
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


@arm
def test_image_is_integer_only_and_its_layouts_match_the_dbc():
    from hil.serial import firmware as fw
    img = fw.build_image(_params("cross"))
    assert fw.check_integer_only(img.elf) == {"vfp": [], "helpers": []}
    sizes = fw.image_sizes(img.elf)
    assert 0 < sizes["text"] < 32_768 and sizes["bss"] < 4096
    assert fw.diag_fields()[:3] == ["diag_version", "steps_measured", "step_insn_last"]


def test_a_compensator_missing_from_the_c_board_is_refused_with_its_name(monkeypatch):
    """board.h's BOARD_COMP_* list decides; a compensator the C port lacks is refused before any build."""
    from hil.serial import firmware as fw
    assert {"none", "bias", "cross"} <= set(fw.c_modes())
    monkeypatch.setattr(fw, "c_modes", lambda: {"none": 0, "bias": 1})
    with pytest.raises(ValueError, match="'cross' is not in the C board"):
        fw.build_image(_params("cross"))


@arm
@qemu
@pytest.mark.parametrize("comp", PIL_COMPS)
def test_pil_run_is_bit_exact(tmp_path, comp):
    """2000 lockstep cycles on the emulated Cortex-M4: every command equals the integer model."""
    from hil.serial.pil import run_pil
    r = run_pil(_params(comp), tmp_path, n_cycles=2000, record=False, report=False)
    checks = {c["name"]: c for c in r.bench.results["checks"]}
    assert r.passed, [c for c in checks.values() if not c["ok"]]
    assert r.bench.results["shadow"]["integer_exact_mismatches"] == 0
    at = r.target["attribution"]                # the bridge's journal agrees with the harness's tags
    assert at["used"] and at["differs"] == 0 and at["commands"] >= 2000, at
    fwf = r.target["firmware"]
    # the plant may send one feedback more than the host judges (its STOP crosses it)
    assert 2000 <= fwf["step"]["measured"] == fwf["node"]["node_steps"] <= 2001
    assert 50 < fwf["step"]["max"] < 1000 and fwf["node"]["rx_bad_crc"] == 0
    assert fwf["node"]["rx_ignored"] == 0 and r.bridge["filtered"] > 0      # the PIL link: nothing it ignores
    link = fwf["link"]
    assert link["crc_errors"] == link["framing_errors"] == link["replays"] == link["frames_lost"] == 0
    assert r.target["qemu_exit"] == 0
    assert r.target["boot_to_hello_s"] is not None and r.target["boot_to_hello_s"] < 5.0, r.bridge["link"]


@arm
@qemu
def test_killing_qemu_mid_run_is_a_board_loss_and_leaves_no_orphan(tmp_path):
    from hil.serial.pil import run_pil
    seen = {}

    def during(q, bridge):
        time.sleep(1.0)
        seen["pid"] = q.proc.pid
        q.kill()
    r = run_pil(_params("cross"), tmp_path, n_cycles=20_000, record=False, report=True, during=during,
                cmd_timeout=0.2)
    assert not r.passed
    assert "QEMU exited" in (r.target["board_lost"] or "")
    names = {c["name"]: c["ok"] for c in r.bench.results["checks"]}
    assert names["board alive (QEMU)"] is False and names["every cycle answered"] is False
    assert r.bridge["board_silences"] >= 1
    assert not _alive(seen["pid"])
    assert (tmp_path / "report.json").exists()
    assert "BOARD LOST" in (tmp_path / "summary.txt").read_text()


@qemu
@arm
def test_qemu_dies_with_its_parent_even_on_sigkill(tmp_path):
    """PR_SET_PDEATHSIG: SIGKILL the process that started QEMU, QEMU follows within a second."""
    from hil.serial import firmware as fw
    elf = fw.build_image(_params("none")).elf
    code = textwrap.dedent(f"""
        import sys, time
        from hil.serial.qemu import QemuBoard
        q = QemuBoard({str(elf)!r}).start()
        print(q.proc.pid, flush=True)
        time.sleep(60)
    """)
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    pid = int(child.stdout.readline())
    assert _alive(pid)
    child.send_signal(signal.SIGKILL)
    child.wait(5)
    t_end = time.monotonic() + 3
    while _alive(pid) and time.monotonic() < t_end:
        time.sleep(0.02)
    assert not _alive(pid), "QEMU outlived its parent"


@qemu
@arm
def test_sigterm_stops_the_pil_command_cleanly(tmp_path):
    """SIGTERM mid-run: QEMU stopped, the report written, no orphan, a prompt exit."""
    out = tmp_path / "pil"
    p = subprocess.Popen([sys.executable, "-m", "hil.cli", "pil", "--cycles", "200000", "--out", str(out),
                          "--no-record"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    qemu_pids = []
    t_end = time.monotonic() + 60
    while time.monotonic() < t_end and not qemu_pids:
        time.sleep(0.2)
        qemu_pids = _children(p.pid, "qemu-system-arm")
    assert qemu_pids, "QEMU never started"
    time.sleep(1.5)
    p.send_signal(signal.SIGTERM)
    try:
        text, _ = p.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        p.kill()
        raise
    assert p.returncode in (0, 1), text[-2000:]
    assert "interrupted" in text and (out / "report.json").exists(), text[-2000:]
    assert not any(_alive(q) for q in qemu_pids)


def _children(pid: int, name: str) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            comm = (d / "comm").read_text().strip()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid and name.startswith(comm):
            out.append(int(d.name))
    return out


def _trimmed_vectors(n: int) -> dict:
    """The golden vectors of the default parameters, every case cut to its first n steps (a run from
    init: a prefix of the expected columns is the expected result of the shorter run)."""
    from hil.equiv import vectors as vx
    vec = vx.golden_vectors(Params(), "quick")
    for b in vec["boards"]:
        for c in b["cases"]:
            c["columns"] = {k: v[:n] for k, v in c["columns"].items()}
    return vec


@arm
@qemu
@pytest.mark.slow
def test_golden_vectors_replay_bit_exact_on_the_target():
    """Every board (all compensators) and case of the golden vectors, 100 steps each, on the Thumb code."""
    from hil.serial.target_vectors import replay_on_target
    vec = _trimmed_vectors(100)
    bad, info = replay_on_target(vec, "qemu")
    assert bad == [], bad[:5]
    assert info["steps"] == sum(len(c["columns"]["phi_c"]) for b in vec["boards"] for c in b["cases"]) > 3000


@arm
@qemu
def test_a_corrupted_vector_is_reported_as_a_mismatch():
    """The target replay can fail: one expected speed word changed, exactly that case is reported."""
    from hil.serial.target_vectors import replay_on_target
    vec = _trimmed_vectors(20)
    vec["boards"] = vec["boards"][:1]
    case = vec["boards"][0]["cases"][0]
    case["columns"]["w1"][7] += 1
    bad, _ = replay_on_target(vec, "qemu")
    assert len(bad) == 1 and "column w1 first differs at k=7" in bad[0]


@pytest.mark.slow
@arm
@qemu
def test_full_golden_vectors_file_on_the_target(tmp_path):
    f = tmp_path / "gv.json"
    assert subprocess.run([sys.executable, "-m", "hil.cli", "vectors", "--out", str(f)], cwd=ROOT).returncode == 0
    r = subprocess.run([sys.executable, "-m", "hil.cli", "vectors", "--check", str(f), "--serial", "qemu"],
                       cwd=ROOT, capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0 and "all cases bit-exact" in r.stdout, r.stdout + r.stderr


def test_the_image_build_refuses_a_dbc_whose_fields_moved(monkeypatch):
    """node.c packs by offset: a reordered DBC page stops the header generation with a message."""
    from hil.serial import firmware as fw
    from hil.wire import protocol as P
    fw.check_layouts(P.default_protocol())                       # the DBC of today passes
    moved = dict(fw.NODE_LAYOUTS)
    moved[("BOARD_STATUS", 1)] = ("<BBHHH", ("BS_BadCrc", "BS_BadDlc", "BS_Stale"))
    monkeypatch.setattr(fw, "NODE_LAYOUTS", moved)
    with pytest.raises(ValueError, match="BOARD_STATUS page 1"):
        fw.check_layouts(P.default_protocol())


@arm
@qemu
@pytest.mark.slow
def test_a_link_fault_trips_and_recovers_the_firmware_watchdog():
    """faults --board qemu-m4, one row: 30 corrupted feedback frames; the firmware counts them
    (BS_BadCrc), its watchdog trips and recovers (heartbeat FAULT then RUN), the run stays safe."""
    from hil.faults.campaign import Fault, run_fault
    from hil.serial.pil import QemuBoardNode
    p = _params("cross")
    kw = dict(n_cycles=1200, board_factory=QemuBoardNode)
    base = run_fault(p, [], **kw)
    r = run_fault(p, [Fault("corrupt_crc", "PLANT_FEEDBACK", start=500, stop=530)], baseline=base, **kw)
    a = r.assessment
    assert a["detected"] and a["safe"], a
    assert [e for e, _ in a["board_watchdog"]][:2] == ["trip", "recover"], a["board_watchdog"]
    assert a["report_counters"].get("board.bad_crc", 0) >= 25, a["report_counters"]
    assert not a["final_board_fault"]


@arm
@qemu
@pytest.mark.slow
def test_the_firmware_link_counts_a_fuzzed_stream_exactly_as_the_python_link(tmp_path):
    """5000 mutated frames (random, truncated, duplicated, bit-flipped, garbage) into UART0: the
    firmware's link counters (DIAG) equal the Python receiver's on the same bytes, and it still
    answers afterwards (a clean VEC round trip)."""
    import socket
    from hil.serial import firmware as fw
    from hil.serial.link import ROLE_HOST, MessageType
    from hil.serial.stream import FrameEncoder, StreamDecoder
    from hil.serial import linkfuzz as lf
    from hil.serial.qemu import QemuBoard
    stream = lf.make_stream(5000, seed=5)
    enc = FrameEncoder(seq=200)
    head = enc.hello(ROLE_HOST)                     # re-bases the firmware's count
    ref = StreamDecoder()
    ref.feed(head + stream.wire)
    img = fw.build_image(_params("none"))
    with QemuBoard(img.elf) as q:
        q.wait_listening()
        s = socket.create_connection(("127.0.0.1", q.port))
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        dec, pages = StreamDecoder(), {}
        s.sendall(head + stream.wire)
        t_end = time.monotonic() + 120
        diag = {}
        while time.monotonic() < t_end:
            s.settimeout(1.0)
            try:
                frames = dec.feed(s.recv(65536))
            except socket.timeout:
                continue
            for f in frames:
                if f.type == MessageType.DIAG:
                    pages[f.payload[0]] = f.payload[1:]
            diag = fw.decode_diag(pages) if len(pages) == 3 else {}
            if diag.get("link_bytes") == len(head) + len(stream.wire):
                break
        assert diag.get("link_bytes") == len(head) + len(stream.wire), diag
        want = ref.stats.as_dict()
        got = {k: diag["link_" + k] for k in want}
        assert got == want
        assert min(want["crc_errors"], want["framing_errors"], want["replays"], want["overflows"]) > 0
        again = FrameEncoder()
        s.sendall(again.hello(ROLE_HOST) + again.encode(0x71, bytes(16)))    # VEC_STEP before VEC_LOAD
        t_end = time.monotonic() + 5
        ack = None
        while ack is None and time.monotonic() < t_end:
            ack = next((f for f in dec.feed(s.recv(4096)) if f.type == 0x73), None)
        assert ack is not None and ack.payload[:4] == (-101).to_bytes(4, "little", signed=True)
        s.close()


@arm
@qemu
def test_a_watchdog_trip_in_lockstep_is_replayed_exactly_and_blamed_on_the_lost_feedback():
    """Nine feedback frames dropped where they enter the bridge (its CAN side): the firmware's
    watchdog trips, answers with CMD_FLAG_WATCHDOG zero commands, resumes from the frozen state.
    The shadow replays it with 0 mismatches; the verdict fails for the missing cycles only (the
    dropped frames), and the firmware does what the Python BoardNode does on the same fault."""
    from hil.faults.campaign import Fault, run_fault
    from hil.serial.pil import QemuBoardNode
    p = _params("cross")
    fault = [Fault("drop", "PLANT_FEEDBACK", start=500, stop=508)]
    runs = {"python": run_fault(p, fault, n_cycles=1000),
            "firmware": run_fault(p, fault, n_cycles=1000, board_factory=QemuBoardNode)}
    for who, r in runs.items():
        sh, a = r.results["shadow"], r.assessment
        assert sh["integer_exact_mismatches"] == 0 and sh["float_violations"] == 0, (who, sh["first_mismatch"])
        no_fb = set(range(1000)) - set(r.record.fb)
        no_cmd = set(range(1000)) - {c[0] for c in r.record.cmd}
        assert a["injected"] >= 8 and no_cmd == no_fb and len(no_fb) >= 8, (who, sorted(no_fb), sorted(no_cmd))
        assert sh["missing_commands"] == len(no_fb)
        failing = {c["name"] for c in r.results["checks"] if c["ok"] is False}
        assert failing == {"every cycle answered", "no bad frames on the bus"}, (who, failing)
        assert [e for e, _ in a["board_watchdog"]][:2] == ["trip", "recover"], (who, a["board_watchdog"])
    zero = {who: r.results["shadow"]["watchdog_zero"] for who, r in runs.items()}
    assert zero["firmware"] == zero["python"] == p.watchdog.board_recover - 1, zero


@arm
@qemu
@pytest.mark.slow
def test_realtime_pil_judges_every_command_on_the_feedback_it_answered(tmp_path):
    """--clock realtime on this emulator: the firmware falls behind the 1 kHz plant (misses), its
    watchdog trips on the wall clock, commands come 16+ periods late (the 4-bit tag aliases).
    Judged on the cycle the bridge's journal gives each command, the firmware equals the integer
    model on every command, watchdog zero commands included: a failing verdict is the misses'."""
    from hil.serial.pil import run_pil
    r = run_pil(_params("cross"), tmp_path, clock="realtime", n_cycles=2000, record=False, report=False)
    at, sh = r.target["attribution"], r.bench.results["shadow"]
    assert at["used"], at
    assert sh["checked"] > 500 and sh["integer_exact_mismatches"] == 0, (sh["first_mismatch"], at)
    assert sh["float_violations"] == 0
    failing = {c["name"] for c in r.bench.results["checks"] if c["ok"] is False}
    assert failing <= {"deadline-miss rate"}, failing


@arm
@qemu
@pytest.mark.slow
def test_the_full_bridge_bytes_give_the_firmware_the_same_run(tmp_path):
    """lean=False: every DOWN frame the DBC sends the board, each with its leading delimiter, as
    `backlash-hil bridge` sends a real board.  The firmware counts the extra frames as ignored and
    answers exactly as on the lean PIL link: the same command integers, cycle by cycle."""
    from hil.serial.pil import run_pil
    p = _params("bias")
    runs = {lean: run_pil(p, tmp_path / str(lean), n_cycles=1500, record=False, report=False, lean=lean)
            for lean in (True, False)}
    for r in runs.values():
        assert r.passed and r.bench.results["shadow"]["integer_exact_mismatches"] == 0
    full, lean = runs[False], runs[True]
    # PLANT_MOTOR every 10 cycles (plus PLANT_HEARTBEAT every 100 ms of wall time, run-length dependent)
    assert full.bridge["filtered"] == 0 and full.target["firmware"]["node"]["rx_ignored"] >= 150
    assert lean.bridge["filtered"] >= 150 and lean.target["firmware"]["node"]["rx_ignored"] == 0
    assert full.target["bytes_per_cycle"]["down"] > lean.target["bytes_per_cycle"]["down"] + 3
    assert [c[:4] for c in full.bench.record.cmd] == [c[:4] for c in lean.bench.record.cmd]


@arm
@qemu
@pytest.mark.slow
def test_pil_command_full_link_sends_every_frame(tmp_path):
    import json
    for flag, filtered_zero in (([], False), (["--full-link"], True)):
        out = tmp_path / ("full" if flag else "lean")
        r = subprocess.run([sys.executable, "-m", "hil.cli", "pil", "--cycles", "300", "--no-record", "--out",
                            str(out), *flag], cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        pil = json.loads((out / "report.json").read_text())["pil"]
        assert (pil["bridge"]["filtered"] == 0) == filtered_zero, pil["bridge"]


@arm
@qemu
def test_pil_run_with_secoc_run_control(tmp_path):
    """``secoc_key``: the host sends HOST_HEARTBEAT_SEC, the plant and the bridge (the firmware's CAN
    end) verify it; the firmware still gets a plain heartbeat and the run is bit-exact."""
    from hil.serial.pil import run_pil
    r = run_pil(_params("cross"), tmp_path, n_cycles=600, record=False, report=False,
                secoc_key=bytes(range(16)))
    assert r.passed, [c for c in r.bench.results["checks"] if not c["ok"]]
    gate = r.bridge["secoc"]
    assert gate["accepted"] >= 2 and gate["auth_failed"] == gate["unauthenticated"] == 0, gate
    assert r.bench.results["nodes"]["plant"]["secoc_auth_failed"] == 0
    assert r.target["firmware"]["node"]["rx_bad_crc"] == 0
