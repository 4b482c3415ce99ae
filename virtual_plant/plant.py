"""``Plant``: the drive as a sampled system, one control period per :meth:`Plant.step`.

    plant = Plant(PlantParams(), Ts=1e-3, substeps=1)
    s = plant.step(w1_ref, w2_ref)     # speed references [rad/s] held for one period
    s.phi_load, s.tau_g1, ...           # the state at the END of the period (SI)

The returned sample describes the plant at time t_{k+1} (after the period);
``Plant.sample()`` gives the same for the current time without stepping.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import model as m
from .params import PlantParams

__all__ = ["PlantSample", "Plant"]


@dataclass(frozen=True)
class PlantSample:
    """Plant signals at one instant (SI; motor angles/speeds motor side, torques at the output)."""
    t: float
    phi_load: float
    w_load: float
    phi_m1: float
    phi_m2: float
    w_m1: float
    w_m2: float
    i1: float
    i2: float
    u1: float
    u2: float
    tau_g1: float
    tau_g2: float
    tau_m1: float       # electromagnetic torque k i1 [N m, motor side]
    tau_m2: float


class Plant:
    """Stateful wrapper around :mod:`virtual_plant.model` for one scenario."""

    def __init__(self, pp: PlantParams, Ts: float, substeps: int = 1):
        if not (Ts > 0):
            raise ValueError(f"parameter Ts must be > 0, got {Ts!r}")
        if not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"parameter substeps must be an integer >= 1, got {substeps!r}")
        self.params = pp
        self.Ts = float(Ts)
        self.substeps = substeps
        self.p = m.pack_params(pp)
        self._work = np.zeros((5, m.N_STATE))
        self._out = np.zeros(6)
        self.reset()

    def reset(self, preload: float = 0.0) -> None:
        """At rest at zero (see :func:`virtual_plant.model.initial_state`)."""
        self.x = m.initial_state(self.p, preload)
        self.t = 0.0
        self.k = 0
        self._w = (0.0, 0.0)

    def hold(self, w_ref1: float, w_ref2: float) -> None:
        """Apply new speed references [rad/s] now; they are held until the next :meth:`hold`/:meth:`step`.

        :meth:`sample` taken right after shows the voltages the amplifiers apply with them.
        """
        w1, w2 = float(w_ref1), float(w_ref2)
        if not (np.isfinite(w1) and np.isfinite(w2)):
            raise ValueError(f"speed references must be finite, got {w_ref1!r}, {w_ref2!r}")
        self._w = (w1, w2)

    @property
    def w_ref(self) -> tuple[float, float]:
        """The speed references held now [rad/s]."""
        return self._w

    def step(self, w_ref1: float, w_ref2: float) -> PlantSample:
        """Hold the speed references [rad/s] for one period Ts and integrate; return the new sample."""
        self.hold(w_ref1, w_ref2)
        w1, w2 = self._w
        m.advance(self.x, w1, w2, self.Ts, self.substeps, self.p, self._work)
        self.k += 1
        self.t = self.k * self.Ts
        return self.sample()

    def sample(self) -> PlantSample:
        """Signals at the current time; voltages are those the amplifiers apply with the last references."""
        x, o = self.x, self._out
        m.outputs(x, self._w[0], self._w[1], self.p, o)
        k = self.p[m.P_K]
        xs = x.tolist()
        return PlantSample(
            t=self.t, phi_load=xs[m.X_THL], w_load=xs[m.X_WL],
            phi_m1=xs[m.X_TH1], phi_m2=xs[m.X_TH2], w_m1=xs[m.X_W1], w_m2=xs[m.X_W2],
            i1=xs[m.X_I1], i2=xs[m.X_I2], u1=float(o[2]), u2=float(o[3]),
            tau_g1=float(o[0]), tau_g2=float(o[1]),
            tau_m1=float(k * xs[m.X_I1]), tau_m2=float(k * xs[m.X_I2]))

    # energy bookkeeping (for tests and reports)
    @property
    def energy_in(self) -> float:
        """Electrical energy delivered to both armatures since reset [J] (signed)."""
        return float(self.x[m.X_EEL])

    @property
    def energy_lost(self) -> float:
        """Energy dissipated since reset [J]."""
        return float(self.x[m.X_ELOSS])

    @property
    def energy_stored(self) -> float:
        return m.stored_energy(self.x, self.p)
