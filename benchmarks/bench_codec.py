"""Speed of the fast CAN codec (hil.wire.protocol): pack, unpack and Receiver.feed per frame.

    /work/venv/bin/python benchmarks/bench_codec.py            # 200k frames per figure
    /work/venv/bin/python benchmarks/bench_codec.py -n 50000

Prints us per call for the frames of one control cycle (BOARD_COMMAND, PLANT_FEEDBACK) and a
multiplexed one (PLANT_STATUS page 2), the best of 5 repeats, and the cantools encode of the same
frame for scale.  The struct layouts are built from the DBC at load time; this measures that the
hot path did not get slower for it.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import can

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil.wire import protocol as P   # noqa: E402

CASES = (("BOARD_COMMAND", 3, (1234, -4321, 0x05)),
         ("PLANT_FEEDBACK", 7, (123456,)),
         ("PLANT_STATUS", 2, (-120, 340, 0x21)),
         ("PLANT_MOTOR", 4, (-5000000, 4000000)))


def best_us(fn, n: int, repeat: int = 5) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(n)
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=200_000, help="calls per repeat (default 200000)")
    args = ap.parse_args(argv)
    proto = P.default_protocol()
    print(f"{'frame':<16} {'pack/us':>8} {'unpack/us':>9} {'feed/us':>8} {'cantools/us':>11}")
    for name, nib, vals in CASES:
        data = proto.pack(name, 0, nib, vals)
        spec = proto.spec(name)
        rx = P.Receiver(proto, [name])
        msgs = [can.Message(arbitration_id=spec.frame_id, is_extended_id=False,
                            data=proto.pack(name, c, nib, vals)) for c in range(16)]

        def pack(n, f=proto.pack):
            for i in range(n):
                f(name, i & 15, nib, vals)

        def unpack(n, f=proto.unpack):
            for _ in range(n):
                f(name, data)

        def feed(n, f=rx.feed):
            for i in range(n):
                f(msgs[i & 15])

        def ref(n):
            for i in range(n):
                proto.encode_cantools(name, i & 15, nib, vals)
        print(f"{name:<16} {best_us(pack, args.n):>8.3f} {best_us(unpack, args.n):>9.3f} "
              f"{best_us(feed, args.n):>8.3f} {best_us(ref, max(1, args.n // 100), 2):>11.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
