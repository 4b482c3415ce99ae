"""Plant parameters: nameplate data from the paper plus the documented calibration.

One dataclass section of :class:`hil.params.Params` (TOML table ``[plant]``).
Fields are the values a user knows (nameplate, datasheet, calibration
choices); everything the equations need is a derived property in SI units
(rad, rad/s, N m, kg m^2, V, A, ohm, H).  Derivations are documented in
``docs/parameters.md``; each property's docstring states its equation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

__all__ = ["PlantParams"]


def _check_finite(obj) -> None:
    for f in fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        if not math.isfinite(v):
            raise ValueError(f"parameter {type(obj).__name__}.{f.name} must be finite, got {v!r}")


def _require(cond: bool, name: str, msg: str, value) -> None:
    if not cond:
        raise ValueError(f"parameter {name} {msg}, got {value!r}")


@dataclass(frozen=True)
class PlantParams:
    """Two DC motors + amplifiers, two gears with backlash, one load.

    Nameplate values (the paper): 440 V, 115 A, 45 kW, 750 rpm, rotor inertia
    2.575 kg m^2, gear ratio 400, backlash 0.017 deg (total, output side).
    """
    # --- motor nameplate (paper) ---
    U_rated_V: float = 440.0
    I_rated_A: float = 115.0
    P_rated_W: float = 45_000.0
    n_rated_rpm: float = 750.0
    J_motor_kgm2: float = 2.575
    # --- calibration of the motor (docs/parameters.md) ---
    copper_loss_share: float = 0.5      # share of rated losses (U I - P) that is copper loss
    L_over_R_s: float = 0.028           # armature time constant L/R
    # --- gear ---
    gear_ratio: float = 400.0
    backlash_deg: float = 0.017         # total backlash at the output (half each side)
    gear_resonance_hz: float = 3.0      # locked-rotor resonance of the load on both gears
    gear_damping_ratio: float = 0.05
    # --- load ---
    J_load_kgm2: float = 5.0e6
    coulomb_Nm: float = 5.0e3           # at the output
    viscous_load_Nms: float = 1.0e5     # N m s/rad at the output
    coulomb_smoothing_rad_s: float = 1.0e-5   # tanh smoothing speed of Coulomb friction (output)
    # --- power amplifier (per channel) ---
    current_loop_rad_s: float = 400.0   # closed-loop bandwidth of the PI current loop
    Ks_A_per_rad_s: float = 25.0        # proportional speed loop gain
    current_limit_factor: float = 2.25  # current limit = factor * I_rated
    voltage_limit_V: float = 440.0      # armature voltage limit (+-)

    def __post_init__(self) -> None:
        _check_finite(self)
        for name in ("U_rated_V", "I_rated_A", "P_rated_W", "n_rated_rpm", "J_motor_kgm2",
                     "L_over_R_s", "gear_ratio", "gear_resonance_hz", "J_load_kgm2",
                     "coulomb_smoothing_rad_s", "current_loop_rad_s", "Ks_A_per_rad_s",
                     "current_limit_factor", "voltage_limit_V"):
            v = getattr(self, name)
            _require(v > 0, f"plant.{name}", "must be > 0", v)
        for name in ("backlash_deg", "gear_damping_ratio", "coulomb_Nm", "viscous_load_Nms"):
            v = getattr(self, name)
            _require(v >= 0, f"plant.{name}", "must be >= 0", v)
        _require(0 < self.copper_loss_share <= 1, "plant.copper_loss_share", "must be in (0, 1]",
                 self.copper_loss_share)
        _require(self.U_rated_V * self.I_rated_A > self.P_rated_W, "plant.P_rated_W",
                 "must be below U_rated_V * I_rated_A (losses must be positive)", self.P_rated_W)

    # ---------------- derived values (SI) ----------------
    @property
    def omega_rated(self) -> float:
        """Rated motor speed [rad/s] = n_rated * 2 pi / 60."""
        return self.n_rated_rpm * 2.0 * math.pi / 60.0

    @property
    def losses_rated_W(self) -> float:
        """Rated losses [W] = U I - P."""
        return self.U_rated_V * self.I_rated_A - self.P_rated_W

    @property
    def R(self) -> float:
        """Armature resistance [ohm] = share * (U I - P) / I^2."""
        return self.copper_loss_share * self.losses_rated_W / self.I_rated_A ** 2

    @property
    def k(self) -> float:
        """Back-EMF = torque constant [V s/rad = N m/A] = (U - I R) / omega_rated."""
        return (self.U_rated_V - self.I_rated_A * self.R) / self.omega_rated

    @property
    def b_motor(self) -> float:
        """Motor viscous friction [N m s/rad] = (1 - share)(U I - P) / omega_rated^2."""
        return (1.0 - self.copper_loss_share) * self.losses_rated_W / self.omega_rated ** 2

    @property
    def L(self) -> float:
        """Armature inductance [H] = (L/R) * R."""
        return self.L_over_R_s * self.R

    @property
    def T_rated(self) -> float:
        """Rated motor shaft torque [N m] = P / omega_rated."""
        return self.P_rated_W / self.omega_rated

    @property
    def T_rated_out(self) -> float:
        """Rated torque of one motor referred to the output [N m] = N * T_rated."""
        return self.gear_ratio * self.T_rated

    @property
    def backlash(self) -> float:
        """Total backlash at the output [rad]."""
        return math.radians(self.backlash_deg)

    @property
    def c_gear(self) -> float:
        """Stiffness of one gear at the output [N m/rad] = J_L (2 pi f)^2 / 2.

        Locked rotors: the load swings on both gears in parallel, J_L w^2 = 2 c.
        """
        return self.J_load_kgm2 * (2.0 * math.pi * self.gear_resonance_hz) ** 2 / 2.0

    @property
    def d_gear(self) -> float:
        """Contact damping of one gear at the output [N m s/rad] = zeta sqrt(2 c J_L).

        Locked rotors: J_L x'' + 2 d x' + 2 c x = 0, zeta = 2 d / (2 sqrt(2 c J_L)).
        """
        return self.gear_damping_ratio * math.sqrt(2.0 * self.c_gear * self.J_load_kgm2)

    @property
    def i_max(self) -> float:
        """Current limit [A] = factor * I_rated."""
        return self.current_limit_factor * self.I_rated_A

    @property
    def kp_current(self) -> float:
        """Current PI proportional gain [V/A] = L * w_c (pole-zero cancellation)."""
        return self.L * self.current_loop_rad_s

    @property
    def ki_current(self) -> float:
        """Current PI integral gain [V/(A s)] = R * w_c."""
        return self.R * self.current_loop_rad_s

    @property
    def k_antiwindup(self) -> float:
        """Back-calculation gain [1/s] = 1 / T_t with tracking time T_t = kp/ki = L/R."""
        return self.ki_current / self.kp_current
