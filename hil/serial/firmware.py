"""The PIL firmware image: the C board + the C link + the board node on QEMU's mps2-an386.

``build_image(params, sync=True) -> Image`` generates two headers into a cached directory,

* ``board_coeffs.h``: the coefficient block of these parameters
  (:func:`firmware_model.c_header.coeffs_header`, the same generator as ``backlash-hil
  firmware header``);
* ``node_config.h``: what the C node needs from the DBC (link type codes, DLCs, E2E data ID
  lists, the CRC-8H2F table, the BOARD_STATUS divider) and from the parameters (compensator
  code, watchdog periods, Ts), plus the node's mode (``sync``: lockstep waits for late
  setpoints);

then cross-compiles ``firmware_model/c/board.c`` (unchanged), ``firmware_model/c/link/link.c``
and ``firmware_model/c/target/*.c`` with :func:`firmware_model.c_build.cross_compile` (cached
by the hash of every source, header, flag and the linker script) and proves the ELF
integer-only (:func:`check_integer_only`).  The byte layouts the node packs by hand are
checked here against ``hil.wire.protocol`` at generation time, so a DBC change that moves a
field stops the build with a message instead of producing a wrong image.
"""
from __future__ import annotations

import hashlib
import os
import re
import subprocess
from dataclasses import dataclass
from pathlib import Path

from ..params import Params
from . import link as sl

__all__ = ["ROOT", "C_DIR", "LINK_DIR", "TARGET_DIR", "LINKER_SCRIPT", "BOARD_DIR", "SOURCES", "TICK_HZ",
           "DIAG_TYPE", "NODE_LAYOUTS", "FORBIDDEN", "NODE_CONSUMES", "diag_fields", "decode_diag",
           "check_layouts", "node_config_h", "c_modes", "check_supported", "board_coeffs_h", "Image",
           "gen_headers", "build_image", "check_integer_only", "image_sizes"]

ROOT = Path(__file__).resolve().parents[2]
C_DIR = ROOT / "firmware_model" / "c"
LINK_DIR = C_DIR / "link"
TARGET_DIR = C_DIR / "target"
LINKER_SCRIPT = TARGET_DIR / "link.ld"
#: the C board's sources (board.c, board.h, fixedpoint.h); $BACKLASH_PIL_BOARD_DIR points elsewhere
#: (another checkout, a port under test)
BOARD_DIR = Path(os.environ.get("BACKLASH_PIL_BOARD_DIR") or C_DIR)
SOURCES = (BOARD_DIR / "board.c", LINK_DIR / "link.c", TARGET_DIR / "node.c", TARGET_DIR / "uart.c",
           TARGET_DIR / "startup.c", TARGET_DIR / "vec.c", TARGET_DIR / "main.c")
#: SysTick clock of mps2-an386 (QEMU: 25 MHz processor clock)
TICK_HZ = 25_000_000
#: link type of the firmware's diagnostics frames (board -> host, link-local)
DIAG_TYPE = 0x7E
#: the struct layouts node.c packs and unpacks by hand (checked against hil.wire.protocol)
NODE_LAYOUTS = {("PLANT_FEEDBACK", None): ("<BBI", ("FB_LoadPos",)),
                 ("HOST_SETPOINT", None): ("<BBi", ("SP_PhiC",)),
                 ("HOST_HEARTBEAT", None): ("<BBH", ("HH_Uptime",)),
                 ("BOARD_COMMAND", None): ("<BBhhB", ("CMD_W1", "CMD_W2", "CMD_Flags")),
                 ("BOARD_STATUS", 0): ("<BBBBHH", ("BS_Mode", "BS_State", "BS_SatW1", "BS_SatW2")),
                 ("BOARD_STATUS", 1): ("<BBHHH", ("BS_BadDlc", "BS_BadCrc", "BS_Stale")),
                 ("BOARD_STATUS", 2): ("<BBHHH", ("BS_Skipped", "BS_UnknownId", "BS_MissingSp")),
                 ("BOARD_STATUS", 3): ("<BBHHH", ("BS_LateSp", "BS_SatInt", "BS_Steps")),
                 ("BOARD_HEARTBEAT", None): ("<BBH", ("BH_Uptime",))}
#: symbols whose presence means float or 64-bit division code (the integer-only proof)
FORBIDDEN = re.compile(r"__aeabi_(f|d|[lu]*l?div|[lu]*ldivmod|i2f|i2d|l2f|l2d)|__(add|sub|mul|div)[sd]f3|"
                       r"__udivdi3|__divdi3|__moddi3|__umoddi3")


#: The DOWN messages the firmware's node (node.c: RX_FB, RX_SP, RX_HH) consumes.  It counts every
#: other DOWN frame (PLANT_MOTOR, PLANT_HEARTBEAT) in rx_ignored and does nothing else with it, so
#: the PIL bridge relays only these (``Bridge(forward=...)``, docs/serial-link.md "PIL link").
NODE_CONSUMES = ("PLANT_FEEDBACK", "HOST_SETPOINT", "HOST_HEARTBEAT")

def diag_fields() -> list[str]:
    """Field names of the DIAG frame, in order, read from target_diag.h (their one home)."""
    text = (TARGET_DIR / "target_diag.h").read_text()
    body = text.split("#define TARGET_DIAG_FIELDS(X)", 1)[1].split("\n\n", 1)[0]
    return re.findall(r"X\((\w+)\)", body)


def decode_diag(pages: dict[int, bytes]) -> dict[str, int]:
    """DIAG pages (page -> payload after the page byte) -> {field: value}."""
    names = diag_fields()
    vals: list[int] = []
    for p in sorted(pages):
        b = pages[p]
        vals += [int.from_bytes(b[i:i + 4], "little") for i in range(0, len(b) - 3, 4)]
    return dict(zip(names, vals))


def check_layouts(proto) -> None:
    """The byte layouts node.c packs by hand (struct format and field order) against the DBC's."""
    for (name, page), want in NODE_LAYOUTS.items():
        spec = proto.spec(name)
        st, names = spec.pages[page if spec.multiplexed else None]
        got = (st.format, tuple(names))
        if got != want:
            raise ValueError(f"the PIL node packs {name} page {page} as {want}, the DBC says {got}: "
                             f"update firmware_model/c/target/node.c and this table")


def _c_list(vals) -> str:
    return "{ " + ", ".join(str(int(v)) for v in vals) + " }"


def node_config_h(params: Params, sync: bool, sync_timeout: float = 0.5) -> str:
    """Text of node_config.h (see the module docstring)."""
    from firmware_model.design import compensator_code

    from ..wire import protocol as P
    proto = P.default_protocol()
    check_layouts(proto)
    T = sl.MessageType
    s = proto.specs
    Ts = params.controller.Ts
    lines = ["/* node_config.h - generated by hil/serial/firmware.py from the DBC and the parameters; do not edit. */",
             "#ifndef NODE_CONFIG_H", "#define NODE_CONFIG_H", ""]
    d = lines.append
    for nm, t in (("FEEDBACK", T.FEEDBACK), ("SETPOINT", T.SETPOINT), ("MOTOR", T.MOTOR), ("HOST_HB", T.HOST_HEARTBEAT),
                  ("PLANT_HB", T.PLANT_HEARTBEAT), ("COMMAND", T.COMMAND), ("STATUS", T.STATUS),
                  ("HEARTBEAT", T.HEARTBEAT)):
        d(f"#define NODE_T_{nm} 0x{int(t):02X}u")
    d(f"#define NODE_T_DIAG 0x{DIAG_TYPE:02X}u")
    for nm, msg in (("FEEDBACK", "PLANT_FEEDBACK"), ("SETPOINT", "HOST_SETPOINT"), ("HOST_HB", "HOST_HEARTBEAT"),
                    ("COMMAND", "BOARD_COMMAND"), ("STATUS", "BOARD_STATUS"), ("HEARTBEAT", "BOARD_HEARTBEAT")):
        d(f"#define NODE_DLC_{nm} {s[msg].dlc}u")
        d(f"#define NODE_DID_{nm} {_c_list(s[msg].data_ids)}")
    # T[i] = the CRC-8H2F register after byte i from 0: read off the protocol's own function
    d(f"#define NODE_CRC8_TABLE {_c_list(P.crc8_h2f(bytes((i,)), 0) for i in range(256))}")
    for nm in ("BOOT", "READY", "RUN", "STOP", "FAULT"):
        d(f"#define NODE_STATE_{nm} {getattr(P, 'STATE_' + nm)}u")
    from ..bench.board_node import CMD_FLAG_WATCHDOG
    d(f"#define NODE_CMD_FLAG_SP_HELD {P.CMD_FLAG_SP_HELD}u")
    d(f"#define NODE_CMD_FLAG_SAT_W1 {P.CMD_FLAG_SAT_W1}u")
    d(f"#define NODE_CMD_FLAG_SAT_W2 {P.CMD_FLAG_SAT_W2}u")
    d(f"#define NODE_CMD_FLAG_WATCHDOG {CMD_FLAG_WATCHDOG}u")
    d(f"#define NODE_MODE {compensator_code(params.controller.compensator)}u")
    d(f"#define NODE_SYNC {1 if sync else 0}")
    d(f"#define NODE_WD_PERIODS {int(params.watchdog.board_periods)}u")
    d(f"#define NODE_WD_RECOVER {int(params.watchdog.board_recover)}u")
    d(f"#define NODE_TICK_HZ {TICK_HZ}u")
    d(f"#define NODE_TS_TICKS {round(Ts * TICK_HZ)}u")
    d(f"#define NODE_SYNC_TIMEOUT_TICKS {round(sync_timeout * TICK_HZ)}u   /* BoardNode sync_timeout [s] */")
    d(f"#define NODE_RESYNC_TICKS {round(0.5 * TICK_HZ)}u   /* protocol.Receiver resync_s 0.5 s */")
    d(f"#define NODE_HB_TICKS {round(0.1 * TICK_HZ)}u   /* heartbeat every 100 ms */")
    d(f"#define NODE_STATUS_DIV {proto.divider('BOARD_STATUS')}u")
    lines += ["", "#endif", ""]
    return "\n".join(lines)


def c_modes() -> dict[str, int]:
    """Compensator codes the C board implements (``BOARD_COMP_*`` in board.h)."""
    text = (BOARD_DIR / "board.h").read_text()
    return {m.group(1).lower(): int(m.group(2)) for m in re.finditer(r"#define\s+BOARD_COMP_(\w+)\s+(\d+)", text)}


def check_supported(params: Params) -> None:
    """ValueError if the C board does not implement the compensator of ``params``."""
    from firmware_model.design import compensator_code
    name = params.controller.compensator
    if compensator_code(name) not in c_modes().values():
        raise ValueError(f"compensator {name!r} is not in the C board yet (board.h implements "
                         f"{', '.join(sorted(c_modes()))}); the PIL firmware cannot run it")


def board_coeffs_h(params: Params) -> str:
    from firmware_model.c_header import coeffs_header

    from ..bench.board_node import compile_for
    k, report = compile_for(params)
    return coeffs_header(k, report, source=f"hil.serial.firmware for compensator {params.controller.compensator}")


@dataclass(frozen=True)
class Image:
    elf: Path
    gen_dir: Path
    sync: bool
    objects: tuple[Path, ...]
    stack_usage: tuple[Path, ...]


def gen_headers(params: Params, sync: bool, sync_timeout: float = 0.5) -> Path:
    """Write the two generated headers into a cache directory keyed by their text; returns it."""
    from firmware_model.c_build import cache_dir
    texts = {"node_config.h": node_config_h(params, sync, sync_timeout), "board_coeffs.h": board_coeffs_h(params)}
    h = hashlib.sha256("\0".join(texts[k] for k in sorted(texts)).encode()).hexdigest()[:16]
    d = cache_dir() / f"pil-gen-{h}"
    d.mkdir(parents=True, exist_ok=True)
    for name, t in texts.items():
        p = d / name
        if not p.exists() or p.read_text() != t:
            p.write_text(t)
    return d


def build_image(params: Params | None = None, sync: bool = True, sync_timeout: float = 0.5) -> Image:
    """Build (if stale) the firmware ELF for these parameters; raises BuildError / ValueError.

    ``sync``: lockstep node (waits up to ``sync_timeout`` [s] for a late setpoint)."""
    from firmware_model.c_build import cross_compile
    params = params or Params()
    check_supported(params)
    gen = gen_headers(params, sync, sync_timeout)
    ld_hash = hashlib.sha256(LINKER_SCRIPT.read_bytes()).hexdigest()[:12]
    r = cross_compile(SOURCES, flags=("-fno-builtin",), include_dirs=(BOARD_DIR, LINK_DIR, TARGET_DIR, gen),
                      name=f"pil-{ld_hash}",
                      link=["-T", str(LINKER_SCRIPT), "-nostdlib", "-nostartfiles", "-Wl,--gc-sections", "-lgcc"])
    img = Image(Path(r["elf"]), gen, sync, tuple(r["objects"]), tuple(r["stack_usage"]))
    check_integer_only(img.elf)
    return img


def check_integer_only(elf: Path) -> dict:
    """Prove from the ELF that it is integer-only: no VFP instruction, no soft-float or 64-bit
    division helper.  Returns {"vfp": [], "helpers": []}; raises ValueError naming the finding."""
    from firmware_model.c_build import tool
    dis = subprocess.run([tool("objdump"), "-d", str(elf)], capture_output=True, text=True, check=True).stdout
    vfp = []
    for ln in dis.splitlines():
        parts = ln.split("\t")                   # address, encoding, mnemonic, operands
        if len(parts) >= 3 and re.fullmatch(r"v[a-z0-9]+(\.[a-z0-9.]+)?", parts[2].strip()):
            vfp.append(ln.strip())
    syms = subprocess.run([tool("nm"), str(elf)], capture_output=True, text=True, check=True).stdout
    helpers = sorted({m.group(0) for m in FORBIDDEN.finditer(syms)})
    if vfp or helpers:
        raise ValueError(f"{elf.name} is not integer-only: {len(vfp)} VFP instructions "
                         f"({vfp[:2]}), helpers {helpers}")
    return {"vfp": vfp, "helpers": helpers}


def image_sizes(elf: Path) -> dict[str, int]:
    """Section sizes (text, data, bss) from arm-none-eabi-size."""
    from firmware_model.c_build import tool
    out = subprocess.run([tool("size"), str(elf)], capture_output=True, text=True, check=True).stdout.splitlines()
    t, dt, b = (int(x) for x in out[1].split()[:3])
    return {"text": t, "data": dt, "bss": b}
