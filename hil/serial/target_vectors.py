"""Golden vectors replayed *on the target*, through the serial link (``vectors --check FILE --serial URL``).

The firmware's vector service (``firmware_model/c/target/vec.h``: VEC_LOAD / VEC_STEP /
VEC_OUT / VEC_ACK, link-local frames) loads each board's coefficient block exactly as the
vectors file stores it, runs every case from ``board_init`` with ``board_step_i64`` and
answers each step with the speed words, the signals, the states and the counter sum, which
:func:`hil.equiv.vectors.replay` compares column by column.  ``url`` is anything
:func:`hil.serial.port.open_port` opens (``/dev/ttyUSB0`` for a real board,
``socket://127.0.0.1:PORT``), or ``qemu``: build and boot the PIL image here.
"""
from __future__ import annotations

import struct
import time

from .framing import LINK_VERSION, Frame
from .link import ROLE_HOST, MessageType
from .stream import FrameEncoder, StreamDecoder

__all__ = ["VEC_LOAD", "VEC_STEP", "VEC_OUT", "VEC_ACK", "STEPS_PER_FRAME", "WINDOW", "NOT_MEASURED",
           "TargetError", "TargetLink", "replay_on_target"]

VEC_LOAD, VEC_STEP, VEC_OUT, VEC_ACK = 0x70, 0x71, 0x72, 0x73
STEPS_PER_FRAME = 4
WINDOW = 8                     # VEC_STEP frames in flight
_OUT = struct.Struct("<hhiiiiqqqII")
_OUT_NAMES = ("w1", "w2", "theta", "v", "th1", "th2", "x_acc", "acc1", "acc2", "sat", "insns")
NOT_MEASURED = 0xFFFFFFFF      # insns of a step run with board_step_i64 (inputs beyond int32)
_I64 = (-(1 << 63), (1 << 63) - 1)


class TargetError(RuntimeError):
    """The target did not answer as the vector service should (one line)."""


class TargetLink:
    """A blocking client of the firmware's vector service over one serial port."""

    def __init__(self, url: str, timeout: float = 2.0):
        from .port import open_port, port_reader
        from .serial_bus import default_baud
        self.url = url
        self.port = open_port(url, default_baud())
        self._read = port_reader(self.port)
        self.enc = FrameEncoder()
        self.dec = StreamDecoder()
        self.timeout = timeout
        self._q: list[Frame] = []
        self._send(MessageType.HELLO, bytes((LINK_VERSION, ROLE_HOST)))

    def _send(self, mtype: int, payload: bytes) -> None:
        self.port.write(self.enc.encode(mtype, payload))

    def _next(self, types: tuple[int, ...]) -> Frame:
        t_end = time.monotonic() + self.timeout
        while True:
            while self._q:
                f = self._q.pop(0)
                if f.type in types:
                    return f
            left = t_end - time.monotonic()
            if left <= 0:
                raise TargetError(f"{self.url}: no answer from the vector service within {self.timeout:g} s "
                                  f"(is the PIL firmware running there? link rx {self.dec.stats.as_dict()})")
            self._q += self.dec.feed(self._read(min(left, 0.05)))

    def load(self, coeffs) -> None:
        from firmware_model.c_board import coeffs_struct
        block = bytes(coeffs_struct(coeffs))      # board_coeffs_t as board.h lays it out (ARM and x86: LE)
        for page in range((len(block) + 39) // 40):
            self._send(VEC_LOAD, bytes((page,)) + block[40 * page:40 * page + 40])
        f = self._next((VEC_ACK,))
        status = struct.unpack("<i", f.payload[:4])[0]
        if status != 0:
            raise TargetError(f"{self.url}: the target refused the coefficient block (board_init {status})")

    def run_case(self, coeffs, phi_c, phi_l) -> dict:
        """From init over one input sequence on the target: the golden-vector columns."""
        self.load(coeffs)
        steps = [(max(_I64[0], min(_I64[1], int(c))), max(_I64[0], min(_I64[1], int(l))))
                 for c, l in zip(phi_c, phi_l)]
        frames = [steps[i:i + STEPS_PER_FRAME] for i in range(0, len(steps), STEPS_PER_FRAME)]
        cols = {k: [] for k in _OUT_NAMES}
        sent = done = 0
        while done < len(steps):
            while sent < len(frames) and sent * STEPS_PER_FRAME - done < WINDOW * STEPS_PER_FRAME:
                self._send(VEC_STEP, b"".join(struct.pack("<qq", c, l) for c, l in frames[sent]))
                sent += 1
            f = self._next((VEC_OUT, VEC_ACK))
            if f.type == VEC_ACK:
                raise TargetError(f"{self.url}: step refused (status {struct.unpack('<i', f.payload[:4])[0]})")
            for k, v in zip(_OUT_NAMES, _OUT.unpack(f.payload)):
                cols[k].append(v)
            done += 1
        cols["phi_c"] = [int(c) for c in phi_c]
        cols["phi_l"] = [int(l) for l in phi_l]
        return cols

    def close(self) -> None:
        self.port.close()


def replay_on_target(vec: dict, url: str, progress=None) -> tuple[list[str], dict]:
    """Replay a vectors file on the target at ``url`` (or ``qemu``); returns (mismatches, info)."""
    from ..equiv.vectors import replay
    qemu = None
    info: dict = {"url": url}
    if url == "qemu":
        from ..params import Params
        from .firmware import build_image
        from .qemu import QemuBoard
        img = build_image(Params())
        qemu = QemuBoard(img.elf).start()
        qemu.wait_listening()
        url = qemu.url
        info["image"] = str(img.elf)
    t0 = time.perf_counter()
    link = TargetLink(url)
    n = [0]

    def runner(k, c, l):
        out = link.run_case(k, c, l)
        n[0] += len(c)
        if progress:
            progress(n[0])
        return out
    try:
        bad = replay(vec, runner)
    finally:
        link.close()
        if qemu is not None:
            qemu.stop()
    dt = time.perf_counter() - t0
    info.update(steps=n[0], seconds=dt, steps_per_s=n[0] / dt if dt > 0 else None,
                link_rx=link.dec.stats.as_dict())
    return bad, info
