"""Float reference of the board: position PI + BCD (none / bias / cross).

This is the model the integer firmware is judged against.  The step is one
flat function of floats (:func:`controller_step`) so that it reads like C, can
be compiled unchanged with numba for batch simulation (``hil.sim.loop``), and is
the single definition used everywhere (simulation, equivalence, HIL shadow).

Equations, per control period Ts (k = sample index; angles in rad at the
output shaft, speeds in rad/s at the motor):

    theta[k]  = wrap(phi_c[k] - phi_L[k])                 dynamic error, wrapped to [-pi, pi); half a turn -> -pi
    v[k]      = theta[k] + x[k]                           PI output (angle units)
    x[k+1]    = clamp(x[k] + (Ts/Ti) theta[k], +-x_max)   ONE integrator shared by both channels
    BCD:
      none :  theta1 = theta2 = v
      bias :  theta1 = v + delta,  theta2 = v - delta
      cross:  p = max(v, 0), n = min(v, 0)
              y1[k] = (1 - a1) y1[k-1] + a1 n[k]          Lag_T1(n)
              y2[k] = (1 - a2) y2[k-1] + a2 p[k]          Lag_T2(p)
              theta1 = p + y1[k],  theta2 = n + y2[k]
      fade :  b = k_f (v_f - min(|v|, v_f)),  k_f = delta / v_f     (delta at v = 0, 0 for |v| >= v_f)
              theta1 = v + b,  theta2 = v - b
      envfade: y1[k] = (1 - a_f) y1[k-1] + a_f |v[k]|          e = Lag_Tf(|v|), the envelope of |v|
              b = k_f (v_f - min(y1[k], v_f)),  theta1 = v + b,  theta2 = v - b
      crossfade: y1[k] = (1 - a1) y1[k-1] + a1 v[k]            one cross lag, Lag_T1(v)
              y2[k] = max(|v[k]|, (1 - a_E) y2[k-1])          E: peak envelope of |v|, decay T_E
              w = max(v_f, r_f y2[k]),  b = delta (w - min(|v|, w)) / w
              theta1 = p + min(y1, 0) + b,  theta2 = n + max(y1, 0) - b
    omega_ref_i = clip(N Kv theta_i, +-omega_max)         held until the next sample

Lag discretisation (the same everywhere, float and integer): matched pole with
no extra delay, a = 1 - exp(-Ts/T); T = 0 gives a = 1, i.e. unity.  The
integrator clamp x_max = omega_max / (N Kv) is the integrator value that
alone drives the output to its limit (a larger value only winds up).
See docs/compensators.md for the derivation of the cross scheme.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .design import (COMP_BIAS, COMP_CROSS, COMP_CROSSFADE, COMP_ENVFADE, COMP_FADE, COMP_NONE, ControllerDesign,
                     compensator_code)

__all__ = ["TWO_PI", "lag_coeff", "controller_step", "ReferenceCoeffs", "ReferenceController"]

TWO_PI = 2.0 * math.pi


def lag_coeff(T: float, Ts: float) -> float:
    """Matched-pole coefficient of Lag_T = 1/(T s + 1) at period Ts: a = 1 - exp(-Ts/T); 1 if T == 0."""
    if T < 0 or Ts <= 0:
        raise ValueError(f"lag needs T >= 0 and Ts > 0, got T={T!r}, Ts={Ts!r}")
    return 1.0 if T == 0.0 else 1.0 - math.exp(-Ts / T)


def controller_step(phi_c, phi_l, x, y1, y2, mode, ki_ts, x_max, delta, a1, a2, gain, w_max,
                    vf=1.0, kf=0.0, af=1.0, rf=0.0, ae=1.0):
    """One control period of the float reference.

    Args (floats unless stated): phi_c, phi_l guidance / load angle [rad];
    x integrator state [rad]; y1, y2 lag states [rad] (envfade: y1 is the envelope);
    mode (int) COMP_*; ki_ts = Ts/Ti [-]; x_max integrator clamp [rad]; delta bias [rad];
    a1, a2 lag coefficients [-]; gain = N Kv [1/s]; w_max speed limit [rad/s];
    vf fade width [rad]; kf = delta / vf fade slope [-]; af envelope lag coefficient [-];
    rf crossfade width share [-]; ae crossfade peak-envelope decay coefficient [-] (y2 is E).

    Returns (w1, w2, x_next, y1, y2, theta, v): speed references [rad/s],
    next states, dynamic error and PI output [rad].
    """
    d = phi_c - phi_l
    theta = d - TWO_PI * math.floor((d + math.pi) / TWO_PI)
    if theta > math.pi - 1e-14 * (abs(phi_c) + abs(phi_l) + 4.0):   # half-turn tie -> -pi, as the integer model
        theta -= TWO_PI                                               # (docs/fixed-point.md, "wrap rule")
    v = theta + x
    xn = x + ki_ts * theta
    if xn > x_max:
        xn = x_max
    elif xn < -x_max:
        xn = -x_max
    if mode == 2:            # COMP_CROSS
        p = v if v > 0.0 else 0.0
        n = v if v < 0.0 else 0.0
        y1 = (1.0 - a1) * y1 + a1 * n     # this form makes T = 0 (a = 1) exactly unity
        y2 = (1.0 - a2) * y2 + a2 * p
        th1 = p + y1
        th2 = n + y2
    elif mode == 1:          # COMP_BIAS
        th1 = v + delta
        th2 = v - delta
    elif mode == 3 or mode == 4:    # COMP_FADE, COMP_ENVFADE
        av = v if v >= 0.0 else -v
        if mode == 4:
            y1 = (1.0 - af) * y1 + af * av
            av = y1
        b = kf * (vf - (av if av < vf else vf))
        th1 = v + b
        th2 = v - b
    elif mode == 5:          # COMP_CROSSFADE
        av = v if v >= 0.0 else -v
        y1 = (1.0 - a1) * y1 + a1 * v
        y2 = (1.0 - ae) * y2
        if av > y2:
            y2 = av
        w = rf * y2
        if w < vf:
            w = vf
        b = delta * (w - (av if av < w else w)) / w
        p = v if v > 0.0 else 0.0
        n = v if v < 0.0 else 0.0
        th1 = p + (y1 if y1 < 0.0 else 0.0) + b
        th2 = n + (y1 if y1 > 0.0 else 0.0) - b
    else:                    # COMP_NONE
        th1 = v
        th2 = v
    w1 = gain * th1
    w2 = gain * th2
    if w1 > w_max:
        w1 = w_max
    elif w1 < -w_max:
        w1 = -w_max
    if w2 > w_max:
        w2 = w_max
    elif w2 < -w_max:
        w2 = -w_max
    return w1, w2, xn, y1, y2, theta, v


assert (COMP_NONE, COMP_BIAS, COMP_CROSS, COMP_FADE, COMP_ENVFADE, COMP_CROSSFADE) == (0, 1, 2, 3, 4, 5)  # literals used


@dataclass(frozen=True)
class ReferenceCoeffs:
    """Coefficients of the float reference, computed once from the design (``init``)."""
    mode: int
    ki_ts: float
    x_max: float
    delta: float
    a1: float
    a2: float
    gain: float
    w_max: float
    vf: float = 1.0      # fade width [rad]
    kf: float = 0.0      # fade slope delta / vf [-]
    af: float = 1.0      # envelope lag coefficient [-]
    rf: float = 0.0      # crossfade: fade width share of the peak envelope [-]
    ae: float = 1.0      # crossfade: peak-envelope decay coefficient [-]

    @classmethod
    def from_design(cls, design: ControllerDesign, gear_ratio: float, omega_max: float) -> "ReferenceCoeffs":
        """Derive coefficients; gear_ratio N [-] and omega_max [rad/s] come from the plant section."""
        if gear_ratio <= 0 or omega_max <= 0:
            raise ValueError(f"gear_ratio and omega_max must be > 0, got {gear_ratio!r}, {omega_max!r}")
        gain = gear_ratio * design.Kv
        return cls(mode=compensator_code(design.compensator), ki_ts=design.Ts / design.Ti,
                   x_max=omega_max / gain, delta=design.delta,
                   a1=lag_coeff(design.T1, design.Ts), a2=lag_coeff(design.T2, design.Ts),
                   gain=gain, w_max=omega_max, vf=design.v_f, kf=design.delta / design.v_f,
                   af=lag_coeff(design.T_f, design.Ts), rf=design.r_f, ae=lag_coeff(design.T_E, design.Ts))

    def as_tuple(self) -> tuple:
        return (self.mode, self.ki_ts, self.x_max, self.delta, self.a1, self.a2, self.gain, self.w_max,
                self.vf, self.kf, self.af, self.rf, self.ae)


class ReferenceController:
    """Stateful wrapper: ``init`` (constructor / :meth:`reset`) apart from :meth:`step`."""

    def __init__(self, design: ControllerDesign, gear_ratio: float, omega_max: float):
        self.coeffs = ReferenceCoeffs.from_design(design, gear_ratio, omega_max)
        self.reset()

    def reset(self) -> None:
        self.x = 0.0
        self.y1 = 0.0
        self.y2 = 0.0
        self.theta = 0.0
        self.v = 0.0

    def step(self, phi_c: float, phi_l: float) -> tuple[float, float]:
        """Sample guidance and load angle [rad]; return the speed references (w1, w2) [rad/s]."""
        w1, w2, self.x, self.y1, self.y2, self.theta, self.v = controller_step(
            phi_c, phi_l, self.x, self.y1, self.y2, *self.coeffs.as_tuple())
        return w1, w2
