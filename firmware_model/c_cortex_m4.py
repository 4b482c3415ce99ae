"""The C board on the Cortex-M4: cross build, integer-only proof, size, stack, and the Thumb-2 code run in unicorn.

``arm-none-eabi-gcc -mcpu=cortex-m4 -mthumb -mfloat-abi=soft -O2`` (:data:`firmware_model.c_build.CROSS_FLAGS`)
with the strict warnings.  Everything below reads the *object* the compiler produced:

* :func:`build` -> :class:`Build`: ``board.o`` (the firmware's object, what a port links) and an
  emulator ELF (``board.o`` + ``host/board_host.o`` linked at :data:`TEXT_BASE`, no library).
* :func:`integer_only` -> list of violations: every mnemonic of ``objdump -d`` that is a VFP/NEON
  instruction (``v*``) or names a VFP register, and every undefined symbol (a soft-float
  ``__aeabi_f*``/``__aeabi_d*``, a 64-bit division ``__aeabi_ldivmod``/``__aeabi_uldivmod``, or
  anything else: the board links against nothing at all).
* :func:`sizes` -> ``{".text", ".rodata", ".data", ".bss"}`` bytes of ``board.o``.
* :func:`stack_usage` -> per function ``-fstack-usage`` bytes and the worst case of each entry
  point through the call graph of the object (``bl`` targets).
* :class:`Emulator`: unicorn (Cortex-M4 CPU model) runs ``board_init`` / ``board_step`` /
  ``board_step_i64`` of the emulator ELF on a state and coefficient block in emulated RAM, and
  counts the Thumb instructions of each call (a block hook adds the number of instructions of
  each translated block from a table built from ``objdump``; instructions skipped inside an IT
  block count, as on the core).  :meth:`Emulator.run_case` is a golden-vector runner.
"""
from __future__ import annotations

import bisect
import re
import struct
import subprocess
from dataclasses import dataclass
from pathlib import Path

from .board_q import BoardCoeffs
from .c_build import SRC_DIR, cross_compile, tool

__all__ = ["TEXT_BASE", "RAM_BASE", "RAM_SIZE", "STACK_TOP", "RETURN_ADDR", "EMU_LINK", "SOURCES", "FORBIDDEN", "Build",
           "build", "disassembly", "undefined_symbols", "integer_only", "sizes", "stack_usage", "symbols", "Emulator"]

TEXT_BASE = 0x00001000
RAM_BASE = 0x20000000
RAM_SIZE = 0x00100000
STACK_TOP = RAM_BASE + RAM_SIZE
RETURN_ADDR = 0x00000100            # a mapped address holding a nop: the emulated call returns here
EMU_LINK = ["-nostdlib", "-nostartfiles", f"-Wl,-Ttext=0x{TEXT_BASE:x}", f"-Wl,-Tdata=0x{RAM_BASE + 0x80000:x}",
            "-Wl,-e,board_step"]
SOURCES = (SRC_DIR / "board.c", SRC_DIR / "host" / "board_host.c")
#: undefined symbols that would mean float or 64-bit division on the step path
FORBIDDEN = re.compile(r"^__aeabi_(f|d|[lu]*div|[lu]*mod|l2f|l2d|ul2f|ul2d|i2f|i2d|ui2f|ui2d)")


@dataclass
class Build:
    board_o: Path
    host_o: Path
    elf: Path
    stack_files: list


def build(flags=()) -> Build:
    """Cross-compile the board (cached); see the module docstring."""
    r = cross_compile(SOURCES, flags, (SRC_DIR, SRC_DIR / "host"), name="board-m4", link=EMU_LINK)
    return Build(r["objects"][0], r["objects"][1], r["elf"], r["stack_usage"])


def _out(argv) -> str:
    return subprocess.run(argv, capture_output=True, text=True, check=True).stdout


def disassembly(path: Path) -> list[tuple[int, str, str]]:
    """(address, mnemonic, operands) of every instruction of ``objdump -d``."""
    out = []
    for ln in _out([tool("objdump"), "-d", "--no-show-raw-insn", str(path)]).splitlines():
        m = re.match(r"^\s+([0-9a-f]+):\s+(\S+)\s*(.*)$", ln)
        if m and not m.group(2).startswith("."):
            out.append((int(m.group(1), 16), m.group(2), m.group(3)))
    return out


def undefined_symbols(path: Path) -> list[str]:
    return [ln.split()[-1] for ln in _out([tool("nm"), "-u", str(path)]).splitlines() if ln.strip()]


def integer_only(path: Path) -> list[str]:
    """Violations of 'integer-only, links against nothing' in the object ``path`` (empty: proven)."""
    bad = [f"VFP instruction {a:#x}: {m} {o}" for a, m, o in disassembly(path)
           if m.startswith("v") or re.search(r"\b(fpscr|fpexc|p10|p11)\b", o)
           or re.match(r"(ldc|stc|mcr|mrc|cdp)", m)]
    for sym in undefined_symbols(path):
        why = "soft-float or 64-bit division helper" if FORBIDDEN.match(sym) else "library call"
        bad.append(f"undefined symbol {sym} ({why})")
    return bad


def sizes(path: Path) -> dict:
    """Bytes of .text, .rodata, .data, .bss of an object (function/data sections summed)."""
    tot = {".text": 0, ".rodata": 0, ".data": 0, ".bss": 0}
    for ln in _out([tool("size"), "-A", str(path)]).splitlines():
        parts = ln.split()
        if len(parts) >= 2 and parts[1].isdigit():
            for k in tot:
                if parts[0] == k or parts[0].startswith(k + "."):
                    tot[k] += int(parts[1])
    return tot


def stack_usage(b: Build) -> dict:
    """{"frames": {fn: bytes}, "worst": {entry: bytes through its callees}} from -fstack-usage + bl targets."""
    frames = {}
    for su in b.stack_files:
        for ln in Path(su).read_text().splitlines():
            loc, n, kind = ln.split("\t")
            if kind.strip() != "static":
                raise ValueError(f"{su}: {loc} has a {kind} stack frame")
            frames[loc.split(":")[-1]] = int(n)
    calls: dict[str, set] = {}
    fn = None
    for ln in _out([tool("objdump"), "-d", "--no-show-raw-insn", str(b.elf)]).splitlines():
        m = re.match(r"^[0-9a-f]+ <(\w+)>:", ln)
        if m:
            fn = m.group(1)
            calls.setdefault(fn, set())
        m = re.search(r"\bb(?:l|\.w)?\s+[0-9a-f]+ <(\w+)>", ln)
        if m and fn and m.group(1) != fn and m.group(1) in frames:
            calls[fn].add(m.group(1))

    def worst(f, seen=()):
        if f in seen:
            raise ValueError(f"recursion through {f}")
        return frames.get(f, 0) + max((worst(g, seen + (f,)) for g in calls.get(f, ())), default=0)
    return {"frames": frames, "worst": {f: worst(f) for f in frames}}


# ====================================================================== unicorn
def _elf_segments(path: Path) -> list[tuple[int, bytes, int]]:
    """(vaddr, file bytes, memsz) of the PT_LOAD segments of a 32-bit little-endian ELF."""
    data = path.read_bytes()
    if data[:4] != b"\x7fELF" or data[4] != 1 or data[5] != 1:
        raise ValueError(f"{path}: not a 32-bit little-endian ELF")
    phoff, = struct.unpack_from("<I", data, 28)
    phentsize, phnum = struct.unpack_from("<HH", data, 42)
    segs = []
    for i in range(phnum):
        p_type, off, vaddr, _pa, filesz, memsz, _fl, _al = struct.unpack_from("<8I", data, phoff + i * phentsize)
        if p_type == 1:
            segs.append((vaddr, data[off:off + filesz], memsz))
    return segs


def symbols(path: Path) -> dict:
    out = {}
    for ln in _out([tool("nm"), str(path)]).splitlines():
        parts = ln.split()
        if len(parts) == 3 and parts[1] in "TtDdBbRr":
            out[parts[2]] = int(parts[0], 16)
    return out


class Emulator:
    """The emulator ELF of :func:`build` in unicorn (Cortex-M4); one board state and one coefficient block."""
    STATE = RAM_BASE                 # board_state_t
    COEFFS = RAM_BASE + 0x200        # board_coeffs_t
    WORDS = RAM_BASE + 0x300         # int16_t w1, w2

    def __init__(self, b: Build | None = None):
        from unicorn import UC_ARCH_ARM, UC_HOOK_BLOCK, UC_MODE_MCLASS, UC_MODE_THUMB, Uc
        from unicorn import arm_const as A
        self.A = A
        b = b or build()
        self.build = b
        mu = Uc(UC_ARCH_ARM, UC_MODE_THUMB | UC_MODE_MCLASS)
        mu.ctl_set_cpu_model(A.UC_CPU_ARM_CORTEX_M4)
        mu.mem_map(0, 0x100000)
        mu.mem_map(RAM_BASE, RAM_SIZE)
        for vaddr, blob, memsz in _elf_segments(b.elf):
            mu.mem_write(vaddr, blob + bytes(memsz - len(blob)))
        mu.mem_write(RETURN_ADDR, b"\x00\xbf\x00\xbf")                  # nop; nop
        self.mu = mu
        self.sym = symbols(b.elf)
        self.insn = sorted(a for a, _m, _o in disassembly(b.elf))
        self.count = 0
        mu.hook_add(UC_HOOK_BLOCK, self._on_block)

    def _on_block(self, mu, address, size, _user):
        self.count += bisect.bisect_left(self.insn, address + size) - bisect.bisect_left(self.insn, address)

    def call(self, name: str, *args: int) -> tuple[int, int]:
        """Call ``name`` with up to 6 word arguments (AAPCS); returns (r0, instructions executed)."""
        A, mu = self.A, self.mu
        sp = STACK_TOP - 64
        regs = (A.UC_ARM_REG_R0, A.UC_ARM_REG_R1, A.UC_ARM_REG_R2, A.UC_ARM_REG_R3)
        words = [a & 0xFFFFFFFF for a in args]
        for r, v in zip(regs, words):
            mu.reg_write(r, v)
        mu.mem_write(sp, b"".join(struct.pack("<I", v) for v in words[4:]) or b"\0\0\0\0")
        mu.reg_write(A.UC_ARM_REG_SP, sp)
        mu.reg_write(A.UC_ARM_REG_LR, RETURN_ADDR | 1)
        self.count = 0
        mu.emu_start(self.sym[name] | 1, RETURN_ADDR)
        n = self.count - 0                        # the block at RETURN_ADDR is never executed (until=)
        return mu.reg_read(A.UC_ARM_REG_R0), n

    # ---------------------------------------------------------------- the board on the target
    def load_coeffs(self, k: BoardCoeffs, version: int | None = None) -> int:
        """Write k's board_coeffs_t and run board_init; returns its result (0 = BOARD_OK)."""
        from .c_board import coeffs_struct
        import ctypes
        c = coeffs_struct(k, version)
        self.mu.mem_write(self.COEFFS, bytes(ctypes.string_at(ctypes.addressof(c), ctypes.sizeof(c))))
        r0, _ = self.call("board_init", self.STATE, self.COEFFS)
        return r0 - (1 << 32) if r0 & 0x80000000 else r0

    def state(self):
        """The emulated board_state_t as a :class:`firmware_model.c_board.BoardStateC`."""
        from .c_board import BoardStateC
        import ctypes
        raw = bytes(self.mu.mem_read(self.STATE, ctypes.sizeof(BoardStateC)))
        return BoardStateC.from_buffer_copy(raw)

    def step(self, phi_c: int, phi_l: int) -> tuple[int, int, int]:
        """board_step (int32 inputs) or board_step_i64 (wider); returns (w1, w2, instructions)."""
        if -(1 << 31) <= phi_c < (1 << 31) and -(1 << 31) <= phi_l < (1 << 31):
            _, n = self.call("board_step", self.STATE, self.COEFFS, phi_c, phi_l, self.WORDS, self.WORDS + 2)
        else:
            raise ValueError("the emulated step takes int32 inputs (the firmware's types)")
        w1, w2 = struct.unpack("<hh", bytes(self.mu.mem_read(self.WORDS, 4)))
        return w1, w2, n

    def run_case(self, coeffs: BoardCoeffs, phi_c, phi_l) -> dict:
        """Golden-vector runner on the Thumb code; also ``insns`` = instructions of each step."""
        if self.load_coeffs(coeffs) != 0:
            raise ValueError(f"board_init on the target refused {coeffs}")
        cols = {k: [] for k in ("phi_c", "phi_l", "w1", "w2", "theta", "v", "th1", "th2", "x_acc", "acc1",
                                "acc2", "sat", "insns")}
        for c, l in zip(phi_c, phi_l):
            w1, w2, n = self.step(int(c), int(l))
            s = self.state()
            for key, v in (("phi_c", c), ("phi_l", l), ("w1", w1), ("w2", w2), ("theta", s.theta), ("v", s.v),
                           ("th1", s.th1), ("th2", s.th2), ("x_acc", s.x_acc), ("acc1", s.lag1.acc),
                           ("acc2", s.lag2.acc), ("sat", sum(s.counters().values())), ("insns", n)):
                cols[key].append(int(v))
        return cols
