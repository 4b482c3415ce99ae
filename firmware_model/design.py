"""Design values of the board's controller: one section (``[controller]``) of the parameters.

The interface facts the board also needs (gear ratio N, rated motor speed,
encoder resolution) are *not* repeated here: they live in the plant and
interface sections and are passed in explicitly where needed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["COMPENSATORS", "COMP_NONE", "COMP_BIAS", "COMP_CROSS", "COMP_FADE", "COMP_ENVFADE", "COMP_CROSSFADE",
           "V_F_MAX_DEG", "compensator_code", "ControllerDesign"]

#: BCD variants by name.  ``ideal`` is the paper's reference characteristic: the
#: drive with zero backlash; on the board it is the same as ``none``.
COMPENSATORS = ("none", "bias", "cross", "ideal", "fade", "envfade", "crossfade")
#: Integer codes of the variants, shared by the float reference and the integer model.
COMP_NONE, COMP_BIAS, COMP_CROSS = 0, 1, 2
#: beyond the paper (docs/compensators.md): load-dependent bias, the same driven by the envelope of |v|,
#: and a single-lag cross scheme with a bias whose fade width follows the motion's amplitude
COMP_FADE, COMP_ENVFADE, COMP_CROSSFADE = 3, 4, 5
#: largest fade width v_f [deg]: a quarter turn (v beyond it is the integrator clamp, not a motion demand)
V_F_MAX_DEG = 90.0


def compensator_code(name: str) -> int:
    """Map a compensator name to its integer code (``ideal`` runs as ``none``)."""
    if name not in COMPENSATORS:
        raise ValueError(f"parameter controller.compensator must be one of {COMPENSATORS}, got {name!r}")
    return {"none": COMP_NONE, "ideal": COMP_NONE, "bias": COMP_BIAS, "cross": COMP_CROSS,
            "fade": COMP_FADE, "envfade": COMP_ENVFADE, "crossfade": COMP_CROSSFADE}[name]


@dataclass(frozen=True)
class ControllerDesign:
    """Position PI + BCD design values (float, SI except where the name says deg).

    Position loop: v = theta + x,  x <- x + (Ts/Ti) theta  (shared integrator),
    omega_ref_i = N * Kv * theta_i, clipped to +-omega_max.
    """
    Ts: float = 1.0e-3           # control period [s]
    Kv: float = 3.0              # position loop gain [1/s]
    Ti: float = 2.0              # integral time of the position PI [s]
    compensator: str = "cross"   # none | bias | cross | ideal | fade | envfade | crossfade
    delta_deg: float = 0.02      # bias scheme: displacement signal; fade, envfade: the bias at v = 0 [deg, output side]
    T1: float = 0.2              # cross scheme: lag time constant, channel 1; crossfade: its one lag [s]
    T2: float = 0.2              # cross scheme: lag time constant, channel 2 [s]
    v_f_deg: float = 0.03        # fade, envfade: |v| (envfade: its envelope) where the bias has faded to 0 [deg], (0, 90]
    #                              crossfade: the smallest fade width [deg]
    T_f: float = 0.5             # envfade: time constant of the envelope lag e = Lag_Tf(|v|) [s]
    r_f: float = 0.6             # crossfade: fade width as a share of the peak envelope E of |v|, [0, 1]
    T_E: float = 20.0            # crossfade: decay time constant of the peak envelope E [s], > 0

    def __post_init__(self) -> None:
        for name in ("Ts", "Kv", "Ti", "delta_deg", "T1", "T2", "v_f_deg", "T_f", "r_f", "T_E"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"parameter controller.{name} must be a finite number, got {v!r}")
        for name in ("Ts", "Kv", "Ti", "T_E"):
            if getattr(self, name) <= 0:
                raise ValueError(f"parameter controller.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("delta_deg", "T1", "T2", "T_f"):
            if getattr(self, name) < 0:
                raise ValueError(f"parameter controller.{name} must be >= 0, got {getattr(self, name)!r}")
        if not 0 <= self.r_f <= 1:
            raise ValueError(f"parameter controller.r_f must be in [0, 1], got {self.r_f!r}")
        if not 0 < self.v_f_deg <= V_F_MAX_DEG:
            raise ValueError(f"parameter controller.v_f_deg must be in (0, {V_F_MAX_DEG:g}] deg, got {self.v_f_deg!r}")
        compensator_code(self.compensator)

    @property
    def delta(self) -> float:
        """Bias displacement [rad]."""
        return math.radians(self.delta_deg)

    @property
    def v_f(self) -> float:
        """Fade width [rad]."""
        return math.radians(self.v_f_deg)
