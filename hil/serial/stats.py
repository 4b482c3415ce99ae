"""Counters and latency statistics of the serial link's ends: the serial bus and the bridge.

:class:`LatencyStats` keeps min / mean / p99 / max of a latency [s]; :class:`PortStats`
counts the transmit side and the connection of a :class:`~hil.serial.serial_bus.SerialBus`
(its receive side is :class:`hil.serial.stream.LinkStats`); :class:`BridgeStats` the
relay of a :class:`~hil.serial.bridge.Bridge`.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

__all__ = ["LatencyStats", "PortStats", "BridgeStats"]


class LatencyStats:
    """min / mean / p99 / max of a latency [s]; percentiles over the last ``window`` samples."""

    def __init__(self, window: int = 100_000):
        self.n = 0
        self.total = 0.0
        self.min = float("inf")
        self.max = 0.0
        self._recent: deque[float] = deque(maxlen=window)

    def add(self, dt: float) -> None:
        self.n += 1
        self.total += dt
        if dt < self.min:
            self.min = dt
        if dt > self.max:
            self.max = dt
        self._recent.append(dt)

    def percentile(self, q: float) -> float:
        if not self._recent:
            return float("nan")
        s = sorted(self._recent)
        k = min(len(s) - 1, max(0, int(round(q / 100.0 * (len(s) - 1)))))
        return s[k]

    def as_dict(self) -> dict:
        if not self.n:
            return {"n": 0}
        return {"n": self.n, "min_ms": self.min * 1e3, "mean_ms": self.total / self.n * 1e3,
                "p99_ms": self.percentile(99) * 1e3, "max_ms": self.max * 1e3}

    def format(self) -> str:
        d = self.as_dict()
        if not d["n"]:
            return "no samples"
        return (f"n={d['n']} min {d['min_ms']:.3f} mean {d['mean_ms']:.3f} p99 {d['p99_ms']:.3f} "
                f"max {d['max_ms']:.3f} ms")


@dataclass
class PortStats:
    """Transmit side and connection counters of one :class:`SerialBus`."""
    tx_frames: int = 0
    tx_bytes: int = 0
    tx_dropped: int = 0          # frames not sent: port down or write timeout
    tx_timeouts: int = 0
    tx_unmapped: int = 0         # CAN frames the link has no type for (or the wrong direction)
    rx_unknown_type: int = 0     # valid frames of an unknown / wrong-direction type
    rx_bad_hello: int = 0
    opens: int = 0
    open_failures: int = 0
    disconnects: int = 0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class BridgeStats:
    """Relay counters and latencies of one :class:`~hil.serial.bridge.Bridge` (times in s)."""
    down: int = 0                # CAN -> UART frames relayed
    up: int = 0                  # UART -> CAN frames relayed
    ignored: int = 0             # CAN frames not for the board (other nodes' traffic)
    filtered: int = 0            # frames for the board that it does not use, not relayed (``forward``)
    can_send_errors: int = 0
    board_resets: int = 0        # HELLOs from a board already heard from
    board_silences: int = 0      # times the board stopped answering for longer than silence_s
    silent_since: float | None = None
    latency_board: LatencyStats = field(default_factory=LatencyStats)   # FEEDBACK to the UART -> COMMAND decoded
    latency_down: LatencyStats = field(default_factory=LatencyStats)    # CAN recv -> UART written
    latency_up: LatencyStats = field(default_factory=LatencyStats)      # UART frame decoded -> CAN sent
    latency_cycle: LatencyStats = field(default_factory=LatencyStats)   # down(FEEDBACK k) + up(COMMAND k)
