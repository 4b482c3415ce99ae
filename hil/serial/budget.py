"""The UART rate the lockstep cycle needs: wire bytes per period from the DBC schedule.

:func:`baud_budget` sizes the link for a control period (the critical FEEDBACK -> COMMAND
round trip and the busiest period); :func:`pick_baud` rounds up to a standard rate.  Rates
are in bit/s, periods in s, sizes in wire bytes (:func:`hil.serial.framing.wire_len`).
"""
from __future__ import annotations

from dataclasses import dataclass

from hil.serial.framing import wire_len
from hil.serial.link import DOWN, UP, LinkMap, MessageType

__all__ = ["STANDARD_BAUDS", "BITS_PER_BYTE_8N1", "WIRE_BUDGET", "cycle_wire_bytes", "BaudBudget",
           "baud_budget", "required_baud", "pick_baud"]

#: Common UART rates (USB-serial adapters and MCU UARTs reach these), ascending.
STANDARD_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000,
                  921600, 1000000, 1500000, 2000000, 3000000)
#: UART 8N1: start + 8 data + stop bits per byte.
BITS_PER_BYTE_8N1 = 10
#: Share of the control period the lockstep round trip may spend on the wire
#: (the rest is for the board's step, the bridge and the CAN hop).
WIRE_BUDGET = 0.5


def cycle_wire_bytes(down_payloads: list[int], up_payloads: list[int]) -> tuple[int, int]:
    """Wire bytes (host->board, board->host) of frames with the given payload lengths."""
    return sum(wire_len(n) for n in down_payloads), sum(wire_len(n) for n in up_payloads)


@dataclass(frozen=True)
class BaudBudget:
    """What the lockstep cycle asks of the UART (see :func:`baud_budget`)."""
    period_s: float
    critical_down: int        # wire bytes of FEEDBACK
    critical_up: int          # wire bytes of COMMAND
    busiest_down: int         # wire bytes of every DOWN frame that can fall in one period
    busiest_up: int           # wire bytes of every UP frame that can fall in one period
    mean_down: float          # average wire bytes per period, host -> board
    mean_up: float            # average wire bytes per period, board -> host
    bits_per_byte: int
    budget: float

    @property
    def required_critical(self) -> float:
        """[bit/s]: FEEDBACK down + COMMAND up within ``budget`` * Ts."""
        return (self.critical_down + self.critical_up) * self.bits_per_byte / (self.budget * self.period_s)

    @property
    def required_busiest(self) -> float:
        """[bit/s]: the busiest period's frames, both ways in sequence, within one Ts."""
        return (self.busiest_down + self.busiest_up) * self.bits_per_byte / self.period_s

    @property
    def required(self) -> float:
        return max(self.required_critical, self.required_busiest)

    @property
    def baud(self) -> int:
        """The smallest standard rate meeting :attr:`required`."""
        return pick_baud(self.required)

    def utilisation(self, baud: float) -> tuple[float, float]:
        """Mean line load (down, up) at ``baud``, fraction of capacity."""
        cap = baud / self.bits_per_byte * self.period_s
        return self.mean_down / cap, self.mean_up / cap

    def format(self, baud: float | None = None) -> str:
        baud = baud or self.baud
        ud, uu = self.utilisation(baud)
        return (f"serial link budget at Ts = {self.period_s * 1e3:g} ms (8N1):\n"
                f"  critical path FEEDBACK {self.critical_down} B + COMMAND {self.critical_up} B "
                f"in {self.budget:.0%} of Ts -> {self.required_critical / 1e3:.0f} kbit/s\n"
                f"  busiest period {self.busiest_down} B down + {self.busiest_up} B up in Ts "
                f"-> {self.required_busiest / 1e3:.0f} kbit/s\n"
                f"  required {self.required / 1e3:.0f} kbit/s; standard rate {self.baud} baud; "
                f"at {baud:.0f} baud mean load {ud:.0%} down, {uu:.0%} up")


def baud_budget(period_s: float, link: LinkMap | None = None, budget: float = WIRE_BUDGET,
                bits_per_byte: int = BITS_PER_BYTE_8N1) -> BaudBudget:
    """The UART rate the lockstep cycle of period ``period_s`` [s] needs, from the DBC schedule.

    Two conditions, the larger wins:

    * critical path: the board can only answer after FEEDBACK arrived, so
      (B_FEEDBACK + B_COMMAND) * bits_per_byte / baud <= budget * Ts;
    * busiest period: every frame that can fall into one period (cyclic frames
      at their DBC cycle time, heartbeats once) may be queued ahead of the
      critical pair, and the round trip must still close within the period:
      (B_down,max + B_up,max) * bits_per_byte / baud <= Ts.

    Frame sizes are :func:`wire_len` of the DBC lengths (COBS worst case, both delimiters).
    """
    link = link or LinkMap()
    proto = link.proto
    if period_s <= 0 or not 0 < budget <= 1:
        raise ValueError(f"period must be > 0 and budget in (0, 1], got {period_s!r}, {budget!r}")
    busiest = {DOWN: 0, UP: 0}
    mean = {DOWN: 0.0, UP: 0.0}
    for e in link.by_type.values():
        spec = proto.spec(e.name)
        n = wire_len(e.dlc)
        busiest[e.direction] += n
        if "HEARTBEAT" in e.name:          # wall-clock periodic (DBC cycle time in ms)
            per_period = period_s / (spec.cycle_ms * 1e-3)
        else:                              # every ``divider`` control periods
            per_period = 1.0 / proto.divider(e.name)
        mean[e.direction] += n * per_period
    fb = link.by_type[MessageType.FEEDBACK]
    cmd = link.by_type[MessageType.COMMAND]
    return BaudBudget(period_s=period_s, critical_down=wire_len(fb.dlc), critical_up=wire_len(cmd.dlc),
                      busiest_down=busiest[DOWN], busiest_up=busiest[UP], mean_down=mean[DOWN],
                      mean_up=mean[UP], bits_per_byte=bits_per_byte, budget=budget)


def required_baud(period_s: float, down_payloads: list[int], up_payloads: list[int],
                  budget: float = WIRE_BUDGET, bits_per_byte: int = BITS_PER_BYTE_8N1) -> float:
    """[bit/s] at which the given frames, down then up, fit ``budget`` * ``period_s``.

    (B_down + B_up) * bits_per_byte / baud <= budget * Ts.
    """
    if period_s <= 0 or not 0 < budget <= 1:
        raise ValueError(f"period must be > 0 and budget in (0, 1], got {period_s!r}, {budget!r}")
    down, up = cycle_wire_bytes(down_payloads, up_payloads)
    return (down + up) * bits_per_byte / (budget * period_s)


def pick_baud(required: float) -> int:
    """The smallest standard rate >= ``required``; ValueError if none is fast enough."""
    for b in STANDARD_BAUDS:
        if b >= required:
            return b
    raise ValueError(f"no standard UART rate reaches {required:.0f} bit/s "
                     f"(fastest: {STANDARD_BAUDS[-1]}); lengthen the period or shorten the frames")
