"""python-can socketcan round trips on vcan0 (run it in the guest: tools/vcan-guest -- python THIS).

Two sockets in one process, an echo thread: the figure is round trips per second
(send, the echo thread receives and answers, the sender receives).  Prints one line.
"""
from __future__ import annotations

import argparse
import threading
import time

import can


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-n", type=int, default=2000, help="round trips (default 2000)")
    ap.add_argument("--channel", default="vcan0")
    a = ap.parse_args()
    ping = can.Bus(interface="socketcan", channel=a.channel,
                   can_filters=[{"can_id": 0x2, "can_mask": 0x7FF, "extended": False}])
    pong = can.Bus(interface="socketcan", channel=a.channel,
                   can_filters=[{"can_id": 0x1, "can_mask": 0x7FF, "extended": False}])
    stop = threading.Event()

    def echo():
        while not stop.is_set():
            m = pong.recv(0.1)
            if m is not None:
                pong.send(can.Message(arbitration_id=0x2, is_extended_id=False, data=m.data))
    t = threading.Thread(target=echo, daemon=True)
    t.start()
    lost = 0
    t0 = time.perf_counter()
    for i in range(a.n):
        ping.send(can.Message(arbitration_id=0x1, is_extended_id=False, data=i.to_bytes(4, "little")))
        if ping.recv(1.0) is None:
            lost += 1
    dt = time.perf_counter() - t0
    stop.set()
    t.join(1)
    ping.shutdown()
    pong.shutdown()
    print(f"socketcan {a.channel}: {a.n} round trips in {dt:.2f} s = {a.n / dt:.0f} per second "
          f"({dt / a.n * 1e6:.0f} us each), {lost} lost")


if __name__ == "__main__":
    main()
