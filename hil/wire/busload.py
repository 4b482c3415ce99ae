"""CAN bus load of the bench's frame schedule, from the DBC (frame lengths and cycle times).

Frame bits with worst-case stuffing after Davis et al. (2007); see docs/can-protocol.md.
"""
from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["frame_bits", "BusLoadRow", "BusLoad", "bus_load"]


def frame_bits(dlc: int, extended: bool = False, stuffing: str = "worst") -> int:
    """Bits a classic CAN data frame occupies on the bus, including the 3-bit intermission.

    Standard (11-bit) frame: 47 + 8 n bits without stuffing; worst-case stuff bits
    floor((34 + 8 n - 1) / 4) (Davis et al. 2007), i.e. 135 bits for n = 8.
    Extended (29-bit) frame: 67 + 8 n, stuff bits floor((54 + 8 n - 1) / 4).
    """
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN DLC must be 0..8, got {dlc!r}")
    if stuffing not in ("worst", "none"):
        raise ValueError(f"stuffing must be 'worst' or 'none', got {stuffing!r}")
    base, stuffed = (67, 54) if extended else (47, 34)
    bits = base + 8 * dlc
    if stuffing == "worst":
        bits += (stuffed + 8 * dlc - 1) // 4
    return bits


@dataclass
class BusLoadRow:
    name: str
    frame_id: int
    dlc: int
    period_s: float
    bits_worst: int
    bits_nominal: int

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.period_s


@dataclass
class BusLoad:
    bitrate: float
    Ts: float
    rows: list[BusLoadRow] = field(default_factory=list)

    @property
    def bits_per_s_worst(self) -> float:
        return sum(r.bits_worst / r.period_s for r in self.rows)

    @property
    def bits_per_s_nominal(self) -> float:
        return sum(r.bits_nominal / r.period_s for r in self.rows)

    @property
    def load_worst(self) -> float:
        """Bus load with worst-case bit stuffing, fraction of the bitrate."""
        return self.bits_per_s_worst / self.bitrate

    @property
    def load_nominal(self) -> float:
        return self.bits_per_s_nominal / self.bitrate

    def as_dict(self) -> dict:
        return {"bitrate": self.bitrate, "Ts": self.Ts, "load_worst": self.load_worst,
                "load_nominal": self.load_nominal,
                "frames": [{"name": r.name, "id": r.frame_id, "dlc": r.dlc, "rate_hz": r.rate_hz,
                            "bits_worst": r.bits_worst} for r in self.rows]}

    def format(self) -> str:
        w = max([16] + [len(r.name) for r in self.rows])
        lines = [f"CAN bus load at {self.bitrate / 1e6:g} Mbit/s, control cycle {self.Ts * 1e3:g} ms "
                 f"(worst-case bit stuffing):",
                 f"  {'frame':<{w}} {'id':>5} {'dlc':>3} {'rate/Hz':>8} {'bits':>5} {'load':>7}"]
        for r in self.rows:
            lines.append(f"  {r.name:<{w}} {r.frame_id:#5x} {r.dlc:>3} {r.rate_hz:>8.1f} {r.bits_worst:>5} "
                         f"{100 * r.bits_worst / r.period_s / self.bitrate:>6.2f}%")
        lines.append(f"  total {100 * self.load_worst:.1f} % worst case, {100 * self.load_nominal:.1f} % "
                     f"without stuffing (limit 50 %)")
        return "\n".join(lines)


def bus_load(proto=None, bitrate: float = 1_000_000.0, Ts: float = 1.0e-3,
             status_every: int | None = None, secured: bool = False) -> BusLoad:
    """Bus load of the bench's frame schedule.

    Cyclic frames are sent every ``divider`` control cycles (DBC cycle time at
    the 1 kHz base cycle), so their period scales with ``Ts`` [s]; heartbeats
    (100 ms) are wall-clock periodic.  ``status_every`` overrides the
    PLANT_STATUS divider (a plant node option).  ``secured``: a SecOC key is configured, so
    the host sends HOST_HEARTBEAT_SEC (8 bytes) instead of HOST_HEARTBEAT (4 bytes); the
    SECOC counter pages take turns with the other pages and add no load.
    """
    if proto is None:
        from hil.wire.protocol import default_protocol
        proto = default_protocol()
    if bitrate <= 0 or Ts <= 0:
        raise ValueError(f"bitrate and Ts must be > 0, got {bitrate!r}, {Ts!r}")
    out = BusLoad(bitrate=float(bitrate), Ts=float(Ts))
    left_out = "HOST_HEARTBEAT" if secured else "HOST_HEARTBEAT_SEC"
    for s in sorted(proto.specs.values(), key=lambda s: s.frame_id):
        if s.name == left_out:
            continue
        if "HEARTBEAT" in s.name:
            period = s.cycle_ms * 1e-3
        else:
            div = proto.divider(s.name)
            if s.name == "PLANT_STATUS" and status_every is not None:
                div = int(status_every)
            period = div * Ts
        out.rows.append(BusLoadRow(s.name, s.frame_id, s.dlc, period,
                                   frame_bits(s.dlc), frame_bits(s.dlc, stuffing="none")))
    return out
