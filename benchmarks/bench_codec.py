"""Speed of the fast CAN codec (hil.wire.protocol): pack, unpack and Receiver.feed per frame.

    /work/venv/bin/python benchmarks/bench_codec.py            # 200k frames per figure
    /work/venv/bin/python benchmarks/bench_codec.py -n 50000
    /work/venv/bin/python benchmarks/bench_codec.py --against aa169ac~1   # beside a former codec (git rev)

Prints us per call for the frames of one control cycle (BOARD_COMMAND, PLANT_FEEDBACK) and a
multiplexed one (PLANT_STATUS page 2), the best of 5 repeats, and the cantools encode of the same
frame for scale.  The struct layouts are built from the DBC at load time; this measures that the
hot path did not get slower for it.

Then the ``udp_loopback`` transport, open and authenticated (per-bus secret, keyed BLAKE2s tag):
CPU time per frame to send (to 3 peers) and to receive a queued frame, and two-thread ping-pong
round trips/s (best of 3); and the tag itself against hmac-sha256.
"""
from __future__ import annotations

import argparse
import hashlib
import hmac
import sys
import time
from pathlib import Path

import can

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_can import pingpong   # noqa: E402  (one ping-pong for both benchmarks)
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
    ap.add_argument("--against", metavar="REV", help="also time hil/wire/protocol.py + backlash.dbc of this git "
                                                     "revision, side by side (codec table only)")
    args = ap.parse_args(argv)
    if args.against:
        return against(args.against, args.n)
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
    bench_udp()
    return 0


def _codec_times(mod, n: int) -> dict:
    proto = mod.default_protocol()
    out = {}
    for name, nib, vals in CASES:
        data = proto.pack(name, 0, nib, vals)
        rx = mod.Receiver(proto, [name])
        msgs = [can.Message(arbitration_id=proto.spec(name).frame_id, is_extended_id=False,
                            data=proto.pack(name, c, nib, vals)) for c in range(16)]
        out[name] = (best_us(lambda k: [proto.pack(name, i & 15, nib, vals) for i in range(k)], n, 3),
                     best_us(lambda k: [proto.unpack(name, data) for _ in range(k)], n, 3),
                     best_us(lambda k: [rx.feed(msgs[i & 15]) for i in range(k)], n, 3))
    return out


def against(rev: str, n: int) -> int:
    """The codec table for this tree and for ``rev`` (its protocol.py and DBC, imported from a temp dir)."""
    import importlib.util
    import subprocess
    import tempfile
    root = Path(__file__).resolve().parents[1]
    tmp = Path(tempfile.mkdtemp())
    for f in ("protocol.py", "backlash.dbc"):
        text = subprocess.run(["git", "show", f"{rev}:hil/wire/{f}"], cwd=root, capture_output=True, text=True,
                              check=True).stdout
        (tmp / f).write_text(text)
    spec = importlib.util.spec_from_file_location("protocol_at_rev", tmp / "protocol.py")
    old = importlib.util.module_from_spec(spec)
    sys.modules["protocol_at_rev"] = old
    spec.loader.exec_module(old)
    a, b = {}, {}
    for _ in range(3):                     # interleaved, best of each: the load of a shared machine drifts
        for mod, acc in ((old, a), (P, b)):
            for name, times in _codec_times(mod, n).items():
                acc[name] = tuple(min(x, y) for x, y in zip(acc.get(name, times), times))
    print(f"us per call, {rev} / this tree (best of 3 x 3 x {n}, interleaved)")
    for name in a:
        print(f"{name:<16} " + "  ".join(f"{k} {x:.3f} / {y:.3f}" for k, x, y in zip(("pack", "unpack", "feed"),
                                                                                   a[name], b[name])))
    return 0


def bench_udp(n: int = 3000) -> None:
    from hil.wire.udp_loopback import LoopbackUdpBus, free_udp_block
    msg = can.Message(arbitration_id=0x110, data=bytes(7), is_extended_id=False)
    print(f"\nudp_loopback  {'send/us CPU':>11} {'recv/us CPU':>11} {'ping-pong/s':>11}")
    for label, kw in (("open", {}), ("authenticated", {"secret": "ab" * 32})):
        best_s = best_r = float("inf")
        best_pp = 0.0
        for _ in range(3):
            base = free_udp_block(4)
            a, b = (LoopbackUdpBus(channel=f"127.0.0.1:{base}", **kw) for _ in range(2))
            try:
                t0 = time.process_time()
                for _ in range(n):
                    a.send(msg)
                t1 = time.process_time()
                for _ in range(n):
                    b.recv(1.0)
                t2 = time.process_time()
                best_s, best_r = min(best_s, (t1 - t0) / n * 1e6), min(best_r, (t2 - t1) / n * 1e6)
            finally:
                a.shutdown()
                b.shutdown()
            pp_base = free_udp_block(4)            # bench_can's ping-pong, on a fresh pair of this kind of bus
            best_pp = max(best_pp, pingpong(n, lambda: LoopbackUdpBus(channel=f"127.0.0.1:{pp_base}", **kw)))
        print(f"{label:<13} {best_s:>11.2f} {best_r:>11.2f} {best_pp:>11.0f}")
    key, body = b"k" * 32, bytes(30)
    tag = best_us(lambda k: [hashlib.blake2s(body, key=key, digest_size=8).digest() for _ in range(k)], 50_000)
    ref = best_us(lambda k: [hmac.digest(key, body, "sha256")[:8] for _ in range(k)], 50_000)
    print(f"tag of a 30-byte datagram: keyed BLAKE2s-64 {tag:.2f} us, hmac-sha256/64 {ref:.2f} us")


if __name__ == "__main__":
    sys.exit(main())
