"""Interop with can-utils (candump, cansend) on a real SocketCAN kernel (the guest in CI).

The frame-level facts here are independent of our protocol; the bench-specific checks
(our nodes accept or reject cansend frames, cantools decodes a candump log with our DBC)
are in test_bench_can_utils.py.
"""
from __future__ import annotations

import os
import re
import select
import shutil
import subprocess
import time

import can
import pytest

pytestmark = pytest.mark.vcan

SYNC_ID = 0x7FE
END_ID = 0x7FD
#: candump -L lines: "(1700000000.123456) vcan0 123#DEADBEEF"
LOG_LINE = re.compile(r"^\((\d+\.\d+)\) (\S+) ([0-9A-F]+)#(R\d?|[0-9A-F]*)$")


def _tool(name):
    exe = shutil.which(name)
    if exe is None:
        pytest.fail(f"{name} not found: apt-get install can-utils (the CI installs it)", pytrace=False)
    return exe


class Candump:
    """``candump -L CHANNEL`` in the background, synchronised: frames sent after start() are seen."""

    def __init__(self, channel, *extra):
        self.proc = subprocess.Popen([_tool("candump"), "-L", *extra, channel],
                                     stdout=subprocess.PIPE)
        self.channel = channel
        self.lines = []
        self._buf = b""

    def start(self, bus):
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:           # poll with a sync frame until candump prints it
            bus.send(can.Message(arbitration_id=SYNC_ID, is_extended_id=False))
            if self._read_until(f"{SYNC_ID:03X}#", 0.3):
                return self
        self.proc.kill()
        raise AssertionError("candump printed nothing within 10 s")

    def _read_until(self, needle, timeout):
        """Read candump's stdout (raw fd, no Python buffering) until a line contains needle."""
        fd = self.proc.stdout.fileno()
        end = time.monotonic() + timeout
        while True:
            while b"\n" in self._buf:
                line, self._buf = self._buf.split(b"\n", 1)
                self.lines.append(line.decode())
                if needle in self.lines[-1]:
                    return True
            left = end - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                return False
            chunk = os.read(fd, 65536)
            if not chunk:
                return False
            self._buf += chunk

    def stop(self, bus):
        bus.send(can.Message(arbitration_id=END_ID, is_extended_id=False))
        assert self._read_until(f"{END_ID:03X}#", 5.0), "candump did not print the end marker"
        self.proc.terminate()
        self.proc.wait(5)
        body = []
        for line in self.lines:
            m = LOG_LINE.match(line)
            assert m, f"not a candump -L line: {line!r}"
            if int(m.group(3), 16) not in (SYNC_ID, END_ID):
                body.append(line)
        return body


def test_candump_reads_our_frames_exactly(vcan_channel):
    with can.Bus(interface="socketcan", channel=vcan_channel) as bus:
        dump = Candump(vcan_channel).start(bus)
        bus.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\xde\xad\xbe\xef"))
        bus.send(can.Message(arbitration_id=0x1ABCDE42, is_extended_id=True, data=b""))
        bus.send(can.Message(arbitration_id=0x010, is_extended_id=False, data=bytes(range(8))))
        bus.send(can.Message(arbitration_id=0x0F0, is_extended_id=False, is_remote_frame=True, dlc=0))
        lines = dump.stop(bus)
    frames = [" ".join(l.split(" ")[1:]) for l in lines]
    assert frames == ["vcan0 123#DEADBEEF", "vcan0 1ABCDE42#", "vcan0 010#0001020304050607",
                      "vcan0 0F0#R"]


def test_cansend_frames_reach_python_can(vcan_channel):
    cansend = _tool("cansend")
    cases = [("123#DEADBEEF", 0x123, False, b"\xde\xad\xbe\xef", False),
             ("1ABCDE42#11.22", 0x1ABCDE42, True, b"\x11\x22", False),   # 8 hex digits = extended
             ("7FF#", 0x7FF, False, b"", False),
             ("321#R", 0x321, False, b"", True)]
    with can.Bus(interface="socketcan", channel=vcan_channel) as bus:
        for text, fid, ext, data, rtr in cases:
            subprocess.run([cansend, vcan_channel, text], check=True, timeout=10)
            m = bus.recv(2.0)
            assert m is not None, f"cansend {text}: nothing received"
            assert (m.arbitration_id, m.is_extended_id, bytes(m.data), m.is_remote_frame) == \
                (fid, ext, data, rtr), text


@pytest.mark.parametrize("bad", ["12345#00", "123$00", "G23#00", "123#1"])
def test_cansend_refuses_malformed_frames(vcan_channel, bad):
    """cansend's own parser rejects these (exit 1: 5-digit id, no '#', non-hex, odd nibble)."""
    with can.Bus(interface="socketcan", channel=vcan_channel) as bus:
        r = subprocess.run([_tool("cansend"), vcan_channel, bad], capture_output=True, text=True,
                           timeout=10)
        assert r.returncode != 0
        assert bus.recv(0.2) is None


@pytest.mark.parametrize("odd", ["123#DEADBEEF0102030405", "800#00", "123#R9"])
def test_cansend_never_puts_an_invalid_classic_frame_on_the_bus(vcan_channel, odd):
    """Input cansend (can-utils 2020.11) does not reject but silently fixes up: more than 8
    data bytes are cut to 8, a 3-digit id above 0x7FF is masked to 11 bits, an RTR length
    above 8 becomes 0.  Whatever it does, what reaches the bus is a well-formed classic frame,
    so judging content (id, DLC, counter, CRC) is the nodes' job."""
    with can.Bus(interface="socketcan", channel=vcan_channel) as bus:
        r = subprocess.run([_tool("cansend"), vcan_channel, odd], capture_output=True, timeout=10)
        m = bus.recv(0.5)
        if r.returncode != 0:
            assert m is None
        else:
            assert m is not None and not m.is_fd and not m.is_extended_id
            assert 0 <= m.arbitration_id <= 0x7FF and 0 <= m.dlc <= 8 and len(m.data) <= 8


def test_cansend_fd_frames_reach_only_fd_sockets(vcan_channel):
    """vcan's MTU is CANFD_MTU, so ``cansend 123##0...`` puts an FD frame on vcan0; the kernel
    delivers it only to sockets that enabled CAN_RAW_FD_FRAMES (python-can ``fd=True``).
    Our nodes open classic sockets and so never see FD frames."""
    with can.Bus(interface="socketcan", channel=vcan_channel) as classic, \
            can.Bus(interface="socketcan", channel=vcan_channel, fd=True) as fd:
        subprocess.run([_tool("cansend"), vcan_channel, "123##0112233445566778899"], check=True,
                       timeout=10)
        m = fd.recv(1.0)
        assert m is not None and m.is_fd and m.arbitration_id == 0x123
        assert bytes(m.data[:9]) == bytes.fromhex("112233445566778899") and m.dlc == 12
        assert classic.recv(0.2) is None


def test_candump_log_replays_through_python_can_reader(vcan_channel, tmp_path):
    """candump -l writes a log file that python-can's CanutilsLogReader reads back frame for frame."""
    with can.Bus(interface="socketcan", channel=vcan_channel) as bus:
        dump = Candump(vcan_channel).start(bus)
        sent = [can.Message(arbitration_id=0x300 + i, is_extended_id=False, data=bytes([i, 255 - i]))
                for i in range(5)]
        for m in sent:
            bus.send(m)
        lines = dump.stop(bus)
    log = tmp_path / "dump.log"
    log.write_text("\n".join(lines) + "\n")
    back = list(can.CanutilsLogReader(str(log)))
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == \
        [(m.arbitration_id, bytes(m.data)) for m in sent]
