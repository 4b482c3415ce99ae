"""``PLANT_STATUS`` pages from the plant's physical state: quantised to the DBC's scalings, with the
fault bits (current and voltage limits, a clipped field, a held command, amplifiers off).

One snapshot ``(PlantSample, cycle k0, held bits)`` is sent as pages 0, 1, 2: currents and the
cycle, voltages and the load speed, gear torques and the faults.  A field outside its signal's raw
range is saturated there and flagged ``FAULT_CLIPPED``; ``held`` bit 0 is a command held this cycle
(``FAULT_CMD_HELD``), bit 1 the amplifiers disabled by the watchdog (``FAULT_AMP_OFF``).
"""
from __future__ import annotations

from hil.wire import protocol as P

__all__ = ["StatusQuantiser"]


class StatusQuantiser:
    """The raw values of each ``PLANT_STATUS`` page (scalings and ranges read from the DBC of ``proto``).

    ``pp``: the plant's parameters (``i_max`` [A], ``voltage_limit_V`` [V]): a current or voltage at
    99.9 % of its limit sets the limit's fault bit.
    """

    def __init__(self, proto: P.Protocol, pp):
        ps = proto.db.get_message_by_name("PLANT_STATUS")
        self.inv = {s.name: 1.0 / s.scale for s in ps.signals if s.scale != 1}
        self.lim = {n: proto.raw_limits(n) for n in self.inv}      # the DBC's raw range of each field
        self.i_lim = 0.999 * pp.i_max
        self.u_lim = 0.999 * pp.voltage_limit_V

    def values(self, page: int, snap) -> tuple:
        s, k0, held = snap
        inv, lim = self.inv, self.lim
        clipped = False

        def q(v: float, name: str) -> int:
            nonlocal clipped
            r = int(round(v * inv[name]))
            lo, hi = lim[name]
            if r > hi:
                clipped = True
                return hi
            if r < lo:
                clipped = True
                return lo
            return r
        if page == 0:
            vals = (q(s.i1, "PS_I1"), q(s.i2, "PS_I2"), k0 & 0xFFFF)
        elif page == 1:
            vals = (q(s.u1, "PS_U1"), q(s.u2, "PS_U2"), q(s.w_load, "PS_WLoad"))
        else:
            t1, t2 = q(s.tau_g1, "PS_TauG1"), q(s.tau_g2, "PS_TauG2")
            f = 0
            if abs(s.i1) >= self.i_lim:
                f |= P.FAULT_ILIM1
            if abs(s.i2) >= self.i_lim:
                f |= P.FAULT_ILIM2
            if abs(s.u1) >= self.u_lim:
                f |= P.FAULT_ULIM1
            if abs(s.u2) >= self.u_lim:
                f |= P.FAULT_ULIM2
            # any field of this snapshot clipped (pages 0 and 1 are re-quantised to know)
            for v, n in ((s.i1, "PS_I1"), (s.i2, "PS_I2"), (s.u1, "PS_U1"), (s.u2, "PS_U2"),
                         (s.w_load, "PS_WLoad")):
                q(v, n)
            if clipped:
                f |= P.FAULT_CLIPPED
            if held & 1:
                f |= P.FAULT_CMD_HELD
            if held & 2:
                f |= P.FAULT_AMP_OFF
            vals = (t1, t2, f)
        return vals
