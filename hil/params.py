"""The project's parameters: one dataclass, loadable from and dumpable to TOML.

``Params`` is composed of sections, each a frozen dataclass that validates
itself and names the offending parameter:

    [plant]       virtual_plant.params.PlantParams   nameplate + calibration
    [controller]  firmware_model.design.ControllerDesign   PI + BCD design values
    [interface]   Interface   encoder resolution and the speed-word scaling (the wire facts)
    [guidance]    Guidance    phi_c = A sin(w t)
    [sim]         SimSettings integration step and run length
    [watchdog]    Watchdog    node watchdog periods (CAN/serial bench)

Every number has exactly one home here; modules receive the values they need
as arguments (the firmware never imports the plant, nor the plant the firmware).
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import tomli_w

from firmware_model.design import ControllerDesign
from virtual_plant.params import PlantParams

__all__ = ["SPEED_WORD_FULLSCALE", "SPEED_WORD_MAX", "Interface", "Guidance", "SimSettings", "Watchdog", "Bound",
           "BOUNDS", "RK4_LIMIT", "MIN_CYCLES", "MAX_CYCLES", "CROSS_CHECKS", "Params", "SECTIONS", "check_bounds"]

#: Speed words: signed 16 bit, 2^15 LSB = rated speed, clipped symmetric to +-32767.
SPEED_WORD_FULLSCALE = 32768
SPEED_WORD_MAX = 32767


@dataclass(frozen=True)
class Interface:
    """What crosses the board/plant seam: encoder resolutions and the speed-word scaling."""
    load_encoder_bits: int = 24             # absolute, single-turn counts per output turn = 2^bits
    motor_encoder_counts: int = 16384       # incremental, counts per motor revolution

    def __post_init__(self) -> None:
        if isinstance(self.load_encoder_bits, bool) or not isinstance(self.load_encoder_bits, int) \
                or not 8 <= self.load_encoder_bits <= 30:
            raise ValueError(f"parameter interface.load_encoder_bits must be an integer in 8..30, "
                             f"got {self.load_encoder_bits!r}")
        if isinstance(self.motor_encoder_counts, bool) or not isinstance(self.motor_encoder_counts, int) \
                or not 4 <= self.motor_encoder_counts <= 2 ** 24:
            raise ValueError(f"parameter interface.motor_encoder_counts must be an integer in 4..2^24, "
                             f"got {self.motor_encoder_counts!r}")

    @property
    def load_counts_per_turn(self) -> int:
        return 1 << self.load_encoder_bits

    @property
    def load_lsb_rad(self) -> float:
        """One load-encoder count [rad]."""
        return 2.0 * math.pi / self.load_counts_per_turn


@dataclass(frozen=True)
class Guidance:
    """Harmonic guidance phi_c(t) = A sin(w t) at the output."""
    amplitude_deg: float = 1.0
    omega_rad_s: float = 0.2
    periods: float = 4.0            # run length in guidance periods
    steady_periods: float = 2.0     # metrics window: the last ... periods

    def __post_init__(self) -> None:
        for name in ("amplitude_deg", "omega_rad_s", "periods", "steady_periods"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"parameter guidance.{name} must be a finite number, got {v!r}")
        if self.amplitude_deg < 0:
            raise ValueError(f"parameter guidance.amplitude_deg must be >= 0, got {self.amplitude_deg!r}")
        for name in ("omega_rad_s", "periods", "steady_periods"):
            if getattr(self, name) <= 0:
                raise ValueError(f"parameter guidance.{name} must be > 0, got {getattr(self, name)!r}")
        if self.steady_periods > self.periods:
            raise ValueError(f"parameter guidance.steady_periods must be <= guidance.periods "
                             f"({self.periods!r}), got {self.steady_periods!r}")

    @property
    def amplitude(self) -> float:
        return math.radians(self.amplitude_deg)

    @property
    def period_s(self) -> float:
        return 2.0 * math.pi / self.omega_rad_s

    @property
    def duration_s(self) -> float:
        return self.periods * self.period_s


@dataclass(frozen=True)
class SimSettings:
    """Fixed-step integration: RK4 with ``substeps`` steps per control period."""
    substeps: int = 1

    def __post_init__(self) -> None:
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, int) or not 1 <= self.substeps <= 1000:
            raise ValueError(f"parameter sim.substeps must be an integer in 1..1000, got {self.substeps!r}")


@dataclass(frozen=True)
class Watchdog:
    """Node watchdogs, in control periods (docs/faults.md; 0 disables a watchdog).

    board: periods without valid feedback before the board's commands go to zero.  5
    tolerates one lost or corrupted frame (it costs the receiver 2 periods: the frame after it
    re-synchronises the alive counter) and a second one close behind, and bounds the time the
    drive runs on stale commands to 5 Ts.  plant: periods without a valid command before the
    amplifiers are disabled: twice the board's, so the board reacts first when feedback is
    lost (its zero commands are valid commands); the plant's is the last line for a silent
    board.  *_recover: consecutive valid frames before leaving the fault (as many as it took
    to trip).
    """
    board_periods: int = 5
    board_recover: int = 5
    plant_periods: int = 10
    plant_recover: int = 10

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            lo = 1 if f.name.endswith("recover") else 0
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= 100_000:
                raise ValueError(f"parameter watchdog.{f.name} must be an integer in {lo}..100000, got {v!r}")


@dataclass(frozen=True)
class Bound:
    """Physical range of one parameter: lo <= value <= hi (``lo_open``: lo < value), with the reason."""
    lo: float
    hi: float
    unit: str
    why: str
    lo_open: bool = False

    def holds(self, v: float) -> bool:
        return (v > self.lo if self.lo_open else v >= self.lo) and v <= self.hi

    def interval(self) -> str:
        return f"{'(' if self.lo_open else '['}{_num(self.lo)}, {_num(self.hi)}]"

    def text(self) -> str:
        return self.interval() + (f" {self.unit}" if self.unit else "")


def _num(x: float) -> str:
    """A bound as the docs print it: exact (ints as ints, floats in the shortest exact form)."""
    if isinstance(x, int):
        return str(x)
    g = f"{x:g}"
    return g if float(g) == x else repr(x)


#: Every numeric parameter's physical range (one table; docs/parameters.md "Bounds" shows it and a
#: test checks the two agree).  The ranges are wide on purpose: they refuse values no drive of this
#: kind (a DC motor pair behind gears on a large load) can have, and values the model's numerics
#: cannot carry; the cross-checks in :data:`CROSS_CHECKS` add the limits that depend on several.
BOUNDS: dict[str, Bound] = {
    "plant.U_rated_V": Bound(1.0, 1e4, "V", "DC armatures: 6 V servos to 1.5 kV mill motors"),
    "plant.I_rated_A": Bound(1e-3, 2e4, "A", "servo motors to the largest mill motors (about 15 kA)"),
    "plant.P_rated_W": Bound(1e-3, 2e7, "W", "the largest DC machines are about 10 MW; must also be below U I"),
    "plant.n_rated_rpm": Bound(1.0, 1e5, "rpm", "gearmotors to high-speed spindles"),
    "plant.J_motor_kgm2": Bound(1e-8, 1e4, "kg m^2", "micro servo rotor to a 10 MW rotor"),
    "plant.copper_loss_share": Bound(0.01, 1.0, "", "copper losses are a real share of a DC machine's losses"),
    "plant.L_over_R_s": Bound(1e-4, 1.0, "s", "armature time constants are 1-100 ms"),
    "plant.gear_ratio": Bound(1.0, 1e5, "", "a reduction gear: 1 is direct drive, 1e5 a multi-stage worm"),
    "plant.backlash_deg": Bound(0.0, 5.0, "deg", "a worn gear has under 1 deg; beyond 5 deg it is no gear"),
    "plant.gear_resonance_hz": Bound(0.01, 1e3, "Hz", "structural modes of a mount; the RK4 step limits it further"),
    "plant.gear_damping_ratio": Bound(0.0, 2.0, "", "contact damping, up to twice critical"),
    "plant.J_load_kgm2": Bound(1e-6, 1e11, "kg m^2", "a small turntable to a 100 m dish (about 1e10)"),
    "plant.coulomb_Nm": Bound(0.0, 1e10, "N m", "at the output; also below both motors' rated torque"),
    "plant.viscous_load_Nms": Bound(0.0, 1e12, "N m s/rad", "at the output; also below both motors' torque at rated speed"),
    "plant.coulomb_smoothing_rad_s": Bound(1e-9, 1.0, "rad/s", "a smoothing speed far below any motion; RK4 limits the slope"),
    "plant.current_loop_rad_s": Bound(1.0, 1e5, "rad/s", "current loops close at 100 Hz-10 kHz; RK4 limits it further"),
    "plant.Ks_A_per_rad_s": Bound(1e-6, 1e6, "A/(rad/s)", "proportional speed loop; RK4 limits its bandwidth"),
    "plant.current_limit_factor": Bound(0.1, 10.0, "", "amplifier current limit in units of the rated current"),
    "plant.voltage_limit_V": Bound(1.0, 2e4, "V", "amplifier output voltage"),
    "controller.Ts": Bound(1e-5, 0.1, "s", "a digital position loop: 10 us to 100 ms"),
    "controller.Kv": Bound(1e-3, 1e3, "1/s", "position loop gain; also Kv Ts <= 0.5"),
    "controller.Ti": Bound(1e-3, 1e5, "s", "integral time; also Ts / Ti <= 0.5"),
    "controller.delta_deg": Bound(0.0, 10.0, "deg", "a bias displacement of the order of the backlash"),
    "controller.T1": Bound(0.0, 1e3, "s", "lag time constant (0: unity)"),
    "controller.T2": Bound(0.0, 1e3, "s", "lag time constant (0: unity)"),
    "controller.v_f_deg": Bound(0.0, 90.0, "deg", "fade width: beyond a quarter turn it is the integrator clamp", lo_open=True),
    "controller.T_f": Bound(0.0, 1e3, "s", "envelope lag time constant (0: unity)"),
    "controller.r_f": Bound(0.0, 1.0, "", "crossfade: fade width as a share of the peak envelope"),
    "controller.T_E": Bound(0.0, 1e4, "s", "crossfade: decay time constant of the peak envelope", lo_open=True),
    "interface.load_encoder_bits": Bound(8, 30, "bit", "absolute encoders have 8-30 bit; 2^b must divide the int32 guidance"),
    "interface.motor_encoder_counts": Bound(4, 2 ** 24, "counts/rev", "incremental encoders, 1 line to 2^22 interpolated"),
    "guidance.amplitude_deg": Bound(0.0, 3600.0, "deg", "10 turns; also within the int32 guidance counts"),
    "guidance.omega_rad_s": Bound(1e-5, 100.0, "rad/s", "guidance frequency; also >= 20 samples per period"),
    "guidance.periods": Bound(0.0, 1e4, "", "run length in periods; also <= 1e7 control cycles", lo_open=True),
    "guidance.steady_periods": Bound(0.0, 1e4, "", "metrics window; also <= periods", lo_open=True),
    "sim.substeps": Bound(1, 1000, "", "RK4 steps per control period"),
    "watchdog.board_periods": Bound(0, 100_000, "periods", "0 disables; 100000 periods is 100 s at 1 kHz"),
    "watchdog.board_recover": Bound(1, 100_000, "periods", "valid frames before leaving the fault"),
    "watchdog.plant_periods": Bound(0, 100_000, "periods", "0 disables"),
    "watchdog.plant_recover": Bound(1, 100_000, "periods", "valid frames before leaving the fault"),
}

#: RK4's stability limit on the real axis is 2.785 / |lambda| (2.83 on the imaginary axis); each
#: fast mode of the plant must stay below this margin at the integration step h = Ts / substeps.
RK4_LIMIT = 2.5
#: the shortest and the largest run (trace memory: about 20 float64 columns per control cycle)
MIN_CYCLES, MAX_CYCLES = 10, 10_000_000


def _h(p: "Params") -> float:
    return p.controller.Ts / p.sim.substeps


#: Limits that involve several parameters: (parameters named in the error, rule, reason,
#: value function, largest allowed value or (smallest, largest)).  h = Ts / substeps is the RK4 step.
_RK4 = "RK4 is stable to 2.785 / |lambda| (real axis), 2.83 (imaginary): margin 2.5"
CROSS_CHECKS: tuple[tuple[str, str, str, Any, Any], ...] = (
    ("plant.current_loop_rad_s, controller.Ts, sim.substeps", "w_c h <= 2.5", _RK4 + "; current loop",
     lambda p: p.plant.current_loop_rad_s * _h(p), lambda p: RK4_LIMIT),
    ("plant.L_over_R_s, controller.Ts, sim.substeps", "h / (L/R) <= 2.5", _RK4 + "; armature pole",
     lambda p: _h(p) / p.plant.L_over_R_s, lambda p: RK4_LIMIT),
    ("plant.L_over_R_s, plant.copper_loss_share, plant.J_motor_kgm2, controller.Ts, sim.substeps",
     "sqrt(k^2 / (J_m L)) h <= 2.5", _RK4 + "; electromechanical mode (back-EMF on L)",
     lambda p: math.sqrt(p.plant.k ** 2 / (p.plant.J_motor_kgm2 * p.plant.L)) * _h(p), lambda p: RK4_LIMIT),
    ("plant.Ks_A_per_rad_s, plant.J_motor_kgm2, controller.Ts, sim.substeps", "K_s k / J_m h <= 2.5",
     _RK4 + "; speed loop",
     lambda p: p.plant.Ks_A_per_rad_s * p.plant.k / p.plant.J_motor_kgm2 * _h(p), lambda p: RK4_LIMIT),
    ("plant.gear_resonance_hz, plant.J_motor_kgm2, plant.gear_ratio, controller.Ts, sim.substeps",
     "sqrt(c / (N^2 J_m)) h <= 2.5", _RK4 + "; motor on its gear",
     lambda p: math.sqrt(p.plant.c_gear / (p.plant.gear_ratio ** 2 * p.plant.J_motor_kgm2)) * _h(p),
     lambda p: RK4_LIMIT),
    ("plant.gear_resonance_hz, controller.Ts, sim.substeps", "2 pi f_res h <= 2.5", _RK4 + "; load on both gears",
     lambda p: 2 * math.pi * p.plant.gear_resonance_hz * _h(p), lambda p: RK4_LIMIT),
    ("plant.gear_damping_ratio, plant.J_motor_kgm2, plant.gear_ratio, controller.Ts, sim.substeps",
     "d / (N^2 J_m) h <= 2.5", _RK4 + "; gear damping on the motor",
     lambda p: p.plant.d_gear / (p.plant.gear_ratio ** 2 * p.plant.J_motor_kgm2) * _h(p), lambda p: RK4_LIMIT),
    ("plant.U_rated_V, plant.I_rated_A, plant.P_rated_W, plant.n_rated_rpm, plant.copper_loss_share, "
     "plant.J_motor_kgm2, controller.Ts, sim.substeps", "b_m / J_m h <= 2.5", _RK4 + "; motor viscous friction",
     lambda p: p.plant.b_motor / p.plant.J_motor_kgm2 * _h(p), lambda p: RK4_LIMIT),
    ("plant.viscous_load_Nms, plant.J_load_kgm2, controller.Ts, sim.substeps", "b_L / J_L h <= 2.5",
     _RK4 + "; load viscous friction", lambda p: p.plant.viscous_load_Nms / p.plant.J_load_kgm2 * _h(p),
     lambda p: RK4_LIMIT),
    ("plant.gear_damping_ratio, plant.J_load_kgm2, controller.Ts, sim.substeps", "2 d / J_L h <= 2.5",
     _RK4 + "; gear damping on the load", lambda p: 2 * p.plant.d_gear / p.plant.J_load_kgm2 * _h(p),
     lambda p: RK4_LIMIT),
    ("plant.coulomb_Nm, plant.coulomb_smoothing_rad_s, plant.J_load_kgm2, controller.Ts, sim.substeps",
     "T_c / (w_s J_L) h <= 2.5", _RK4 + "; slope of the smoothed friction",
     lambda p: p.plant.coulomb_Nm / (p.plant.coulomb_smoothing_rad_s * p.plant.J_load_kgm2) * _h(p),
     lambda p: RK4_LIMIT),
    ("plant.coulomb_Nm, plant.P_rated_W, plant.n_rated_rpm, plant.gear_ratio", "T_c <= 2 N T_rated",
     "both motors at rated torque must break the load away",
     lambda p: p.plant.coulomb_Nm, lambda p: 2 * p.plant.T_rated_out),
    ("plant.viscous_load_Nms, plant.P_rated_W, plant.n_rated_rpm, plant.gear_ratio",
     "b_L omega_rated / N <= 2 N T_rated", "both motors at rated torque must reach rated speed",
     lambda p: p.plant.viscous_load_Nms * p.plant.omega_rated / p.plant.gear_ratio,
     lambda p: 2 * p.plant.T_rated_out),
    ("controller.Kv, controller.Ts", "Kv Ts <= 0.5", "a sampled position loop: the error may not be "
     "overcorrected within one period", lambda p: p.controller.Kv * p.controller.Ts, lambda p: 0.5),
    ("controller.Ti, controller.Ts", "Ts / Ti <= 0.5", "a sampled integrator",
     lambda p: p.controller.Ts / p.controller.Ti, lambda p: 0.5),
    ("guidance.amplitude_deg, interface.load_encoder_bits", "A 2^b / 360 deg <= 2^30",
     "the guidance goes to the board as int32 counts (struct 'i'); half the range is left for offsets",
     lambda p: p.guidance.amplitude_deg / 360.0 * p.interface.load_counts_per_turn, lambda p: 2.0 ** 30),
    ("guidance.omega_rad_s, controller.Ts", "w Ts <= 2 pi / 20", "at least 20 samples per guidance period",
     lambda p: p.guidance.omega_rad_s * p.controller.Ts, lambda p: 2 * math.pi / 20),
    ("guidance.periods, guidance.omega_rad_s, controller.Ts", "10 <= periods 2 pi / (w Ts) <= 1e7",
     "run length in control cycles (trace memory: about 20 float64 columns per cycle)",
     lambda p: p.guidance.duration_s / p.controller.Ts, lambda p: (MIN_CYCLES, MAX_CYCLES)),
    ("guidance.steady_periods, guidance.omega_rad_s, controller.Ts", "steady_periods 2 pi / (w Ts) >= 10",
     "the metrics window needs samples", lambda p: p.guidance.steady_periods * p.guidance.period_s / p.controller.Ts,
     lambda p: (MIN_CYCLES, math.inf)),
)


@dataclass(frozen=True)
class Params:
    plant: PlantParams = field(default_factory=PlantParams)
    controller: ControllerDesign = field(default_factory=ControllerDesign)
    interface: Interface = field(default_factory=Interface)
    guidance: Guidance = field(default_factory=Guidance)
    sim: SimSettings = field(default_factory=SimSettings)
    watchdog: Watchdog = field(default_factory=Watchdog)

    def __post_init__(self) -> None:
        check_bounds(self)

    # ----- derived interface facts used by several nodes -----
    @property
    def speed_word_lsb(self) -> float:
        """One speed-word LSB [rad/s at the motor] = omega_rated / 2^15."""
        return self.plant.omega_rated / SPEED_WORD_FULLSCALE

    def replace(self, **sections: Any) -> "Params":
        """Return a copy with some fields replaced: ``replace(plant={"backlash_deg": 0.0})``."""
        kw = {}
        for name, value in sections.items():
            if name not in SECTIONS:
                raise ValueError(f"unknown parameter section {name!r} (known: {', '.join(SECTIONS)})")
            cur = getattr(self, name)
            if isinstance(value, dict):
                known = [f.name for f in fields(cur)]
                for n, v in value.items():
                    if n not in known:
                        raise ValueError(f"unknown parameter {name}.{n} (known: {', '.join(known)})")
                    _check_value(name, n, v)
                value = dataclasses.replace(cur, **value)
            kw[name] = value
        return dataclasses.replace(self, **kw)

    # ----- TOML -----
    def to_dict(self) -> dict:
        return {name: dataclasses.asdict(getattr(self, name)) for name in SECTIONS}

    def dumps(self) -> str:
        return tomli_w.dumps(self.to_dict())

    def dump(self, path: str | Path) -> None:
        Path(path).write_text(self.dumps())

    @classmethod
    def from_dict(cls, data: dict, base: "Params | None" = None) -> "Params":
        """Build from nested dicts; unknown sections or names are refused, naming them."""
        base = base or cls()
        kw = {}
        for sec, values in data.items():
            if sec not in SECTIONS:
                raise ValueError(f"unknown parameter section [{sec}] (known: {', '.join(SECTIONS)})")
            if not isinstance(values, dict):
                raise ValueError(f"parameter section [{sec}] must be a table")
            cur = getattr(base, sec)
            known = {f.name: f for f in fields(cur)}
            for name, v in values.items():
                if name not in known:
                    raise ValueError(f"unknown parameter {sec}.{name} (known: {', '.join(known)})")
            kw[sec] = dataclasses.replace(cur, **{n: _coerce(sec, n, known[n], v) for n, v in values.items()})
        return dataclasses.replace(base, **kw)

    @classmethod
    def loads(cls, text: str) -> "Params":
        return cls.from_dict(tomllib.loads(text))

    @classmethod
    def load(cls, path: str | Path) -> "Params":
        """Read a TOML file; every error is one line that names the file."""
        p = Path(path)
        if not p.exists():
            raise FileNotFoundError(f"parameter file not found: {p}")
        if not p.is_file():
            raise ValueError(f"parameter file {p} is not a regular file")
        try:
            text = p.read_bytes().decode("utf-8")
        except UnicodeDecodeError as e:
            raise ValueError(f"parameter file {p} is not a UTF-8 text (TOML) file: byte 0x{e.object[e.start]:02x} "
                             f"at offset {e.start}") from None
        except OSError as e:
            raise ValueError(f"parameter file {p}: cannot read it: {e.strerror or e}") from None
        if "\x00" in text:
            raise ValueError(f"parameter file {p} is not a text (TOML) file: it contains NUL bytes")
        try:
            return cls.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"parameter file {p} is not valid TOML: {e}") from None
        except ValueError as e:
            raise ValueError(f"parameter file {p}: {e}") from None


#: the section names of :class:`Params`, in field order (the TOML tables)
SECTIONS = tuple(f.name for f in fields(Params))


def _check_value(sec: str, name: str, v: Any) -> None:
    """One value against its bound (numbers only: types are the sections' business)."""
    b = BOUNDS.get(f"{sec}.{name}")
    if b is None or isinstance(v, (bool, str)) or not isinstance(v, (int, float)):
        return
    if not math.isfinite(v) or not b.holds(v):
        raise ValueError(f"parameter {sec}.{name} = {v!r} is outside its physical range {b.text()} "
                         f"({b.why}; docs/parameters.md)")


def check_bounds(p: Params) -> None:
    """Refuse a value outside its :data:`BOUNDS` or a violated :data:`CROSS_CHECKS` rule, naming it."""
    for sec in SECTIONS:
        obj = getattr(p, sec)
        for f in fields(obj):
            _check_value(sec, f.name, getattr(obj, f.name))
    for names, rule, _why, value, limit in CROSS_CHECKS:
        try:
            v, lim = value(p), limit(p)
        except (ArithmeticError, ValueError):
            v, lim = math.inf, 0.0
        lo, hi = lim if isinstance(lim, tuple) else (-math.inf, lim)
        if not lo <= v <= hi:
            raise ValueError(f"parameters {names}: the rule {rule} does not hold (got {v:.4g}; "
                             f"docs/parameters.md)")


def _coerce(sec: str, name: str, f: dataclasses.Field, v: Any) -> Any:
    """TOML ints may stand for floats; anything else must have the field's type."""
    default = getattr(f, "default", None)
    _check_value(sec, name, v)
    if isinstance(default, float) and isinstance(v, int) and not isinstance(v, bool):
        return float(v)
    if isinstance(default, str) and not isinstance(v, str):
        raise ValueError(f"parameter {sec}.{name} must be a string, got {v!r}")
    if isinstance(default, (int, float)) and not isinstance(default, bool) and \
            (isinstance(v, bool) or not isinstance(v, (int, float))):
        raise ValueError(f"parameter {sec}.{name} must be a number, got {v!r}")
    return v
