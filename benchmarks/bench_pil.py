"""Processor in the loop: every PIL figure in one run (docs/pil.md).

Run:  python benchmarks/bench_pil.py [--cycles 3000] [--boots 10] [--fuzz 1000000] [--skip-vectors]
      python benchmarks/bench_pil.py --lean-ab 5 [--cycles 3000]   (only: the PIL link, lean vs full bytes)
Needs arm-none-eabi-gcc + newlib and qemu-system-arm (unicorn for section 4).

1. boot: QEMU spawn -> first HELLO from the firmware (median, max over --boots boots);
2. UART cost host -> guest per byte (a block of idle-fill zeros ahead of a small request) and the
   round trip of one FEEDBACK-sized request;
3. `backlash-hil pil` lockstep per compensator (icount on) and cross without icount: cycles/s,
   UART bytes per cycle each way, board round trip seen by the bridge, instructions per step on
   the target (the firmware's SysTick window around board_step_i64), pass/fail;
4. instructions per board_step on the target (vector service, -icount shift=10) against the
   unicorn count of the C port (firmware_model.c_cortex_m4.Emulator), step by step over the
   golden vectors;
5. link fuzz: the Python and the C receiver on --fuzz mutated frames: wrong deliveries, time.
"""
from __future__ import annotations

import argparse
import socket
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil.params import Params  # noqa: E402
from hil.serial import firmware as fw  # noqa: E402
from hil.serial.link import MessageType  # noqa: E402
from hil.serial.stream import FrameEncoder, StreamDecoder  # noqa: E402
from hil.serial.qemu import QemuBoard  # noqa: E402


def _connect(q: QemuBoard) -> socket.socket:
    q.wait_listening()
    s = socket.create_connection(("127.0.0.1", q.port))
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return s


def _wait(s, dec, types, timeout=5.0):
    t_end = time.perf_counter() + timeout
    while time.perf_counter() < t_end:
        s.settimeout(max(1e-3, t_end - time.perf_counter()))
        for f in dec.feed(s.recv(4096)):
            if f.type in types:
                return f
    raise TimeoutError(f"no frame of type {types} within {timeout} s")


def boot(n: int) -> dict:
    img = fw.build_image(Params())
    ts = []
    for _ in range(n):
        q = QemuBoard(img.elf).start()
        s = _connect(q)
        _wait(s, StreamDecoder(), (MessageType.HELLO,))
        ts.append(time.perf_counter() - q.t_spawn)
        s.close()
        q.stop()
    return {"n": n, "median_ms": 1e3 * statistics.median(ts), "max_ms": 1e3 * max(ts)}


def uart_cost(zeros: int = 2000, rounds: int = 200) -> dict:
    """Host -> guest: (T(zeros + request) - T(request)) / zeros; the request is a VEC_STEP before any
    VEC_LOAD, which the firmware answers at once with VEC_ACK (a 19-byte frame down, 11 up)."""
    img = fw.build_image(Params())
    q = QemuBoard(img.elf).start()
    s = _connect(q)
    dec, enc = StreamDecoder(), FrameEncoder()
    _wait(s, dec, (MessageType.HELLO,))
    req = enc.encode(0x71, bytes(16))
    t_req, t_big = [], []
    for i in range(rounds):
        w = enc.encode(0x71, bytes(16))
        t0 = time.perf_counter()
        s.sendall(w)
        _wait(s, dec, (0x73,))
        t_req.append(time.perf_counter() - t0)
        if i % 20 == 0:
            w = bytes(zeros) + enc.encode(0x71, bytes(16))
            t0 = time.perf_counter()
            s.sendall(w)
            _wait(s, dec, (0x73,))
            t_big.append(time.perf_counter() - t0)
    s.close()
    q.stop()
    rt = statistics.median(t_req)
    per_byte = (statistics.median(t_big) - rt) / zeros
    return {"request_bytes": len(req), "round_trip_median_us": 1e6 * rt,
            "round_trip_p90_us": 1e6 * sorted(t_req)[int(0.9 * len(t_req))],
            "down_us_per_byte": 1e6 * per_byte}


def pil_runs(cycles: int) -> list[dict]:
    from hil.serial.pil import run_pil
    rows = []
    for comp, icount in [(c, True) for c in ("none", "bias", "cross", "ideal", "fade", "envfade")] + \
            [("cross", False)]:
        p = Params().replace(controller={"compensator": comp})
        try:
            fw.check_supported(p)
        except ValueError as e:
            rows.append({"compensator": comp, "error": str(e)})
            continue
        r = run_pil(p, f"/tmp/bench-pil-{comp}", n_cycles=cycles, record=False, report=False, icount=icount)
        t = r.target
        step = (t["firmware"] or {}).get("step", {})
        rows.append({"compensator": comp, "icount": icount, "pass": r.passed,
                     "mismatches": r.bench.results["shadow"]["integer_exact_mismatches"],
                     "cycles_per_s": t["cycles_per_s"], "down_B": t["bytes_per_cycle"]["down"],
                     "up_B": t["bytes_per_cycle"]["up"], "board_rt_mean_ms": r.bridge["latency_board"]["mean_ms"],
                     "board_rt_p99_ms": r.bridge["latency_board"]["p99_ms"],
                     "step_insn": (step.get("min"), step.get("max")) if icount else None,
                     "boot_ms": None if t["boot_to_hello_s"] is None else 1e3 * t["boot_to_hello_s"]})
    return rows


def lean_vs_full(cycles: int, rounds: int, comp: str = "cross") -> dict:
    """The PIL link (lean: only the frames the firmware consumes, no leading delimiter) against the
    bytes `backlash-hil bridge` sends a real board (full), alternately, ``rounds`` times each."""
    from hil.serial.pil import run_pil
    p = Params().replace(controller={"compensator": comp})
    runs: dict = {"lean": [], "full": []}
    for _ in range(rounds):
        for mode in ("lean", "full"):
            r = run_pil(p, f"/tmp/bench-pil-{mode}", n_cycles=cycles, record=False, report=False,
                        lean=(mode == "lean"))
            t = r.target
            runs[mode].append({"pass": r.passed, "cycles_per_s": t["cycles_per_s"],
                               "down_B": t["bytes_per_cycle"]["down"], "up_B": t["bytes_per_cycle"]["up"],
                               "board_rt_mean_ms": r.bridge["latency_board"]["mean_ms"]})
    out = {}
    for mode, rows in runs.items():
        out[mode] = {k: statistics.median(r[k] for r in rows) for k in ("cycles_per_s", "down_B", "up_B",
                                                                         "board_rt_mean_ms")}
        out[mode]["all_passed"] = all(r["pass"] for r in rows)
        out[mode]["cycles_per_s_each"] = [round(r["cycles_per_s"]) for r in rows]
    return out


def insn_vs_unicorn() -> list[dict]:
    from firmware_model.c_cortex_m4 import Emulator
    from hil.equiv import vectors as vx
    from hil.serial.target_vectors import NOT_MEASURED, TargetLink
    from firmware_model.design import COMPENSATORS
    comps = [c for c in COMPENSATORS if c != "ideal" and c in fw.c_modes()]
    vec = vx.golden_vectors(Params(), "quick", compensators=tuple(comps))
    img = fw.build_image(Params())
    q = QemuBoard(img.elf).start()
    q.wait_listening()
    link = TargetLink(q.url)
    emu = Emulator()
    rows = []
    try:
        for b in vec["boards"]:
            k = vx.coeffs_from(b)
            tgt, uni = [], []
            for case in b["cases"]:
                c, l = case["columns"]["phi_c"], case["columns"]["phi_l"]
                on = link.run_case(k, c, l)["insns"]
                em = emu.run_case(k, [max(-(1 << 31), min((1 << 31) - 1, x)) for x in c],
                                  [max(-(1 << 31), min((1 << 31) - 1, x)) for x in l])["insns"]
                for a, e in zip(on, em):
                    if a != NOT_MEASURED:
                        tgt.append(a)
                        uni.append(e)
            diff = sum(1 for a, e in zip(tgt, uni) if a != e)
            rows.append({"compensator": b["compensator"], "steps": len(tgt), "target_max": max(tgt),
                         "target_median": statistics.median(tgt), "unicorn_max": max(uni),
                         "unicorn_median": statistics.median(uni), "steps_differing": diff})
    finally:
        link.close()
        q.stop()
    return rows


def fuzz(n: int) -> list[dict]:
    from hil.serial import linkfuzz as lf
    from hil.serial.clink import CStreamDecoder
    t0 = time.perf_counter()
    s = lf.make_stream(n, seed=99)
    t_gen = time.perf_counter() - t0
    out = []
    for name, dec in (("python", StreamDecoder()), ("c", CStreamDecoder())):
        t0 = time.perf_counter()
        got = []
        for i in range(0, len(s.wire), 65536):
            got += dec.feed(s.wire[i:i + 65536])
        dt = time.perf_counter() - t0
        v = lf.judge(s, got)
        out.append({"receiver": name, "frames": n, "wire_MB": len(s.wire) / 1e6, "delivered": v.delivered,
                    "wrong": v.wrong, "missed_clean": v.missed_clean, "seconds": dt, "gen_seconds": t_gen,
                    "replays": dec.stats.replays, "crc_errors": dec.stats.crc_errors,
                    "framing_errors": dec.stats.framing_errors})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--boots", type=int, default=10)
    ap.add_argument("--fuzz", type=int, default=1_000_000)
    ap.add_argument("--skip-vectors", action="store_true", help="skip section 4 (about 2 minutes)")
    ap.add_argument("--lean-ab", type=int, default=0, metavar="ROUNDS",
                    help="only compare the PIL link (lean) with the full bridge bytes, ROUNDS runs each")
    a = ap.parse_args()
    if a.lean_ab:
        print(f"PIL link lean vs full, cross, {a.cycles} lockstep cycles, {a.lean_ab} alternate rounds (medians):")
        for mode, r in lean_vs_full(a.cycles, a.lean_ab).items():
            print(f"  {mode}: {r}", flush=True)
        return 0
    print("1. boot to first HELLO:", boot(a.boots), flush=True)
    print("2. UART:", uart_cost(), flush=True)
    print(f"3. PIL lockstep, {a.cycles} cycles per run:", flush=True)
    for r in pil_runs(a.cycles):
        print("  ", r, flush=True)
    if not a.skip_vectors:
        print("4. instructions per board_step, target (QEMU -icount + SysTick) vs unicorn, golden vectors:")
        for r in insn_vs_unicorn():
            print("  ", r, flush=True)
    if a.fuzz:
        print(f"5. link fuzz, {a.fuzz} frames:")
        for r in fuzz(a.fuzz):
            print("  ", r, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
