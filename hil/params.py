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
class Params:
    plant: PlantParams = field(default_factory=PlantParams)
    controller: ControllerDesign = field(default_factory=ControllerDesign)
    interface: Interface = field(default_factory=Interface)
    guidance: Guidance = field(default_factory=Guidance)
    sim: SimSettings = field(default_factory=SimSettings)
    watchdog: Watchdog = field(default_factory=Watchdog)

    # ----- derived interface facts used by several nodes -----
    @property
    def speed_word_lsb(self) -> float:
        """One speed-word LSB [rad/s at the motor] = omega_rated / 2^15."""
        return self.plant.omega_rated / SPEED_WORD_FULLSCALE

    def replace(self, **sections: Any) -> "Params":
        """Return a copy with some fields replaced: ``replace(plant={"backlash_deg": 0.0})``."""
        kw = {}
        for name, value in sections.items():
            if name not in _SECTIONS:
                raise ValueError(f"unknown parameter section {name!r} (known: {', '.join(_SECTIONS)})")
            cur = getattr(self, name)
            kw[name] = dataclasses.replace(cur, **value) if isinstance(value, dict) else value
        return dataclasses.replace(self, **kw)

    # ----- TOML -----
    def to_dict(self) -> dict:
        return {name: dataclasses.asdict(getattr(self, name)) for name in _SECTIONS}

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
            if sec not in _SECTIONS:
                raise ValueError(f"unknown parameter section [{sec}] (known: {', '.join(_SECTIONS)})")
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
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"parameter file not found: {p}")
        try:
            return cls.loads(p.read_text())
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"parameter file {p} is not valid TOML: {e}") from None


_SECTIONS = tuple(f.name for f in fields(Params))


def _coerce(sec: str, name: str, f: dataclasses.Field, v: Any) -> Any:
    """TOML ints may stand for floats; anything else must have the field's type."""
    default = getattr(f, "default", None)
    if isinstance(default, float) and isinstance(v, int) and not isinstance(v, bool):
        return float(v)
    if isinstance(default, str) and not isinstance(v, str):
        raise ValueError(f"parameter {sec}.{name} must be a string, got {v!r}")
    if isinstance(default, (int, float)) and not isinstance(default, bool) and \
            (isinstance(v, bool) or not isinstance(v, (int, float))):
        raise ValueError(f"parameter {sec}.{name} must be a number, got {v!r}")
    return v
