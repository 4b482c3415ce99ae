"""Closed-loop simulation of board + plant: a fast compiled batch path and a Python loop.

Both paths implement the same sampled-data loop, at t_k = k Ts:

    phi_c[k]    = A sin(w t_k)                       guidance [rad], sent as load-encoder counts
    c_c[k]      = round(phi_c[k] / lsb)              (host side; multi-turn counts)
    c_L[k]      = absolute_counts(phi_L(t_k), bits)  the load encoder (floor, mod 2^bits)
    w_ref[k]    = board(c_c[k], c_L[k])              speed references [rad/s], held on [t_k, t_k+1)
    plant       integrates [t_k, t_k+1) (RK4, ``sim.substeps`` steps)

Sample k of a :class:`Trace` holds the guidance, the plant at t_k, the commands
computed at t_k and the armature voltages applied right after them.  The
dynamic error ``theta`` is the physical one, phi_c - phi_L (not quantised).

- :func:`simulate_batch` runs many scenarios (``Params``) with the float
  reference board compiled in (numba, parallel over scenarios).
- :func:`run_loop` runs one scenario with any board given as a Python
  callable ``board_step(c_c, c_L) -> (w1, w2)``: the fixed-point model, a
  shadow, anything; it is the path equivalence checks and HIL cross-checks use.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import os
from concurrent.futures import ThreadPoolExecutor

from numba import njit

from firmware_model import reference
from virtual_plant import encoders
from virtual_plant import model as m
from virtual_plant.plant import Plant

from hil.params import Params
from hil.sim.reference import reference_coeffs, reference_controller

__all__ = ["SIGNALS", "Trace", "n_steps_for", "guidance_angles", "guidance_counts", "effective_plant",
           "batch_board", "KERNELS", "register_board", "simulate_batch", "simulate", "reference_board", "run_loop"]

#: Trace columns recorded per sample (in this order in the compiled kernel).
SIGNALS = ("phi_c", "phi_load", "w_load", "w_m1", "w_m2", "i1", "i2", "u1", "u2",
           "tau_g1", "tau_g2", "w1_ref", "w2_ref")
_COL = {name: j for j, name in enumerate(SIGNALS)}

_controller_step = njit(cache=True)(reference.controller_step)
_absolute_counts = njit(cache=True)(encoders.absolute_counts)


@dataclass
class Trace:
    """Sampled signals of one closed-loop run (SI, output side for phi/tau, motor side for w_m/i/u).

    Arrays have shape (n,), sample k at t = k Ts.  ``energy_in`` / ``energy_lost`` are
    the plant's integrals over the whole run [J]; ``energy_stored`` at the end [J].
    """
    params: Params
    t: np.ndarray
    data: dict = field(repr=False)
    energy_in: float = float("nan")
    energy_lost: float = float("nan")
    energy_stored: float = float("nan")

    def __getattr__(self, name):
        data = self.__dict__.get("data")
        if data is not None and name in data:
            return data[name]
        raise AttributeError(name)

    @property
    def theta(self) -> np.ndarray:
        """Dynamic error phi_c - phi_L [rad]."""
        return self.data["phi_c"] - self.data["phi_load"]

    @property
    def tau_m1(self) -> np.ndarray:
        """Electromagnetic torque of motor 1 [N m, motor side] = k i1."""
        return self.params.plant.k * self.data["i1"]

    @property
    def tau_m2(self) -> np.ndarray:
        return self.params.plant.k * self.data["i2"]

    def as_columns(self) -> dict:
        cols = {"t": self.t, **self.data, "theta": self.theta, "tau_m1": self.tau_m1, "tau_m2": self.tau_m2}
        return cols


def n_steps_for(params: Params) -> int:
    """Number of control periods covering the guidance's run length."""
    return int(round(params.guidance.duration_s / params.controller.Ts))


def guidance_angles(params: Params, n: int) -> np.ndarray:
    """phi_c[k] = A sin(w k Ts) [rad], k = 0..n-1."""
    g = params.guidance
    t = np.arange(n) * params.controller.Ts
    return g.amplitude * np.sin(g.omega_rad_s * t)


def _guidance(params: Params, n: int, guidance: np.ndarray | None) -> np.ndarray:
    """phi_c [rad] per sample: the harmonic guidance, or ``guidance`` checked to have shape (n,)."""
    phi = guidance_angles(params, n) if guidance is None else np.asarray(guidance, dtype=float)
    if phi.shape != (n,):
        raise ValueError(f"guidance must have shape ({n},), got {phi.shape}")
    return phi


def guidance_counts(phi: np.ndarray | float, bits: int):
    """Host side: angle [rad] -> multi-turn counts, rounded to nearest (half away from zero)."""
    scale = (1 << bits) / (2.0 * math.pi)
    a = np.asarray(phi, dtype=float) * scale
    c = np.sign(a) * np.floor(np.abs(a) + 0.5)
    return c.astype(np.int64) if np.ndim(c) else int(c)


def effective_plant(params: Params):
    """The ``ideal`` compensator is the drive without backlash: zero the gap for it."""
    if params.controller.compensator == "ideal":
        return params.replace(plant={"backlash_deg": 0.0}).plant
    return params.plant


@njit(cache=True)
def batch_board(phi_c, thl, bits, lsb, S, b, C):
    """The float reference board of scenario b: encoder counts of thl, one controller step.

    S[3, B] holds the controller states (integrator, lag 1, lag 2), updated in place;
    C[b] the coefficients (ReferenceCoeffs.as_tuple).  Returns (w1, w2) [rad/s].
    """
    cl = _absolute_counts(thl, bits)
    w1, w2, S[0, b], S[1, b], S[2, b], th, v = _controller_step(
        phi_c, cl * lsb, S[0, b], S[1, b], S[2, b], int(C[b, 0]), C[b, 1], C[b, 2], C[b, 3],
        C[b, 4], C[b, 5], C[b, 6], C[b, 7], C[b, 8], C[b, 9], C[b, 10], C[b, 11], C[b, 12])
    return w1, w2


# Serial kernels, released GIL: batches are split across threads by the caller.  (numba's
# parallel=True lowering changed floating-point results against the Python loop, so the
# compiled path would no longer be bit-identical to run_loop; threads keep it identical.)
@njit(cache=True, nogil=True, error_model="numpy")
def _batch_kernel_vec(X0, P, C, cc, lsb, bits, Ts, nsub, out, xend):
    """The batch in the inner loop (model.*_lanes): SIMD across groups of model.LANES scenarios.

    A short last group is padded with copies of its last scenario (results dropped); lanes
    never mix, so every scenario is bit-identical to _batch_kernel whatever the grouping.
    """
    B = X0.shape[0]
    n = cc.shape[0]
    L = m.LANES
    M = np.zeros(m.N_ROWS * L)
    S = np.zeros((3, L))
    C_g = np.zeros((L, C.shape[1]))
    for g0 in range(0, B, L):
        nb = min(L, B - g0)
        M[:] = 0.0
        S[:, :] = 0.0
        for b in range(L):
            src = g0 + (b if b < nb else nb - 1)
            for j in range(m.N_STATE):
                M[(m.R_X + j) * L + b] = X0[src, j]
            for j in range(m.N_PARAM):
                M[(m.R_P + j) * L + b] = P[src, j]
            C_g[b, :] = C[src, :]
        for k in range(n):
            phi = cc[k] * lsb
            for b in range(L):
                w1, w2 = batch_board(phi, M[(m.R_X + m.X_THL) * L + b], bits, lsb, S, b, C_g)
                M[m.R_W1 * L + b] = w1
                M[m.R_W2 * L + b] = w2
            m.outputs_lanes(M)
            for b in range(nb):              # columns in the order of SIGNALS (no view per row: cheaper)
                j = g0 + b
                out[j, k, 0] = phi
                out[j, k, 1] = M[(m.R_X + m.X_THL) * L + b]
                out[j, k, 2] = M[(m.R_X + m.X_WL) * L + b]
                out[j, k, 3] = M[(m.R_X + m.X_W1) * L + b]
                out[j, k, 4] = M[(m.R_X + m.X_W2) * L + b]
                out[j, k, 5] = M[(m.R_X + m.X_I1) * L + b]
                out[j, k, 6] = M[(m.R_X + m.X_I2) * L + b]
                out[j, k, 7] = M[(m.R_O + 2) * L + b]
                out[j, k, 8] = M[(m.R_O + 3) * L + b]
                out[j, k, 9] = M[m.R_O * L + b]
                out[j, k, 10] = M[(m.R_O + 1) * L + b]
                out[j, k, 11] = M[m.R_W1 * L + b]
                out[j, k, 12] = M[m.R_W2 * L + b]
            m.advance_lanes(M, Ts, nsub)
        for b in range(nb):
            for j in range(m.N_STATE):
                xend[g0 + b, j] = M[(m.R_X + j) * L + b]


@njit(cache=True, nogil=True)
def _batch_kernel(X0, P, C, cc, lsb, bits, Ts, nsub, out, xend):
    """One scenario after the other (model.advance): the scalar reference of _batch_kernel_vec."""
    B = X0.shape[0]
    n = cc.shape[0]
    S = np.zeros((3, B))
    for b in range(B):
        x = X0[b].copy()
        p = P[b]
        work = np.zeros((5, X0.shape[1]))
        o = np.zeros(6)
        for k in range(n):
            w1, w2 = batch_board(cc[k] * lsb, x[m.X_THL], bits, lsb, S, b, C)
            m.outputs(x, w1, w2, p, o)
            r = out[b, k]
            r[0] = cc[k] * lsb             # columns in the order of SIGNALS
            r[1] = x[m.X_THL]
            r[2] = x[m.X_WL]
            r[3] = x[m.X_W1]
            r[4] = x[m.X_W2]
            r[5] = x[m.X_I1]
            r[6] = x[m.X_I2]
            r[7] = o[2]
            r[8] = o[3]
            r[9] = o[0]
            r[10] = o[1]
            r[11] = w1
            r[12] = w2
            m.advance(x, w1, w2, Ts, nsub, p, work)
        xend[b] = x


#: batch kernels by name: "vec" (default, SIMD across scenarios) and "scalar" (one after the other)
KERNELS = {"vec": _batch_kernel_vec, "scalar": _batch_kernel}


def register_board(name: str, board) -> str:
    """Add kernel ``name``: the "vec" kernel's code compiled with another board step (study variants).

    ``board(phi_c, thl, bits, lsb, S, b, C) -> (w1, w2)`` is a numba function with the signature
    of :func:`batch_board` (S[3, B] its states, C the ReferenceCoeffs rows).  Compiled on first use, not
    cached on disk.  Returns ``name`` (pass it as ``simulate_batch(..., kernel=name)``).
    """
    import types
    if name in ("vec", "scalar"):
        raise ValueError(f"kernel name {name!r} is reserved")
    py = _batch_kernel_vec.py_func
    fn = types.FunctionType(py.__code__, dict(py.__globals__, batch_board=board), f"_batch_kernel_{name}")
    KERNELS[name] = njit(nogil=True, error_model="numpy")(fn)
    return name


def _run_threads(X0, P, C, cc, lsb, bits, Ts, nsub, out, xend, kernel: str = "vec",
                 threads: int | None = None) -> None:
    """Run the kernel on contiguous slices of the batch, one thread per core (or ``threads``)."""
    kern = KERNELS[kernel]
    B = X0.shape[0]
    nthreads = max(1, min(B, threads or os.cpu_count() or 1))
    bounds = [(B * j // nthreads, B * (j + 1) // nthreads) for j in range(nthreads)]
    if kernel != "scalar":   # whole lane groups per thread, as even as possible
        ng = -(-B // m.LANES)
        cuts = [min(B, m.LANES * (ng * j // nthreads)) for j in range(nthreads + 1)]
        bounds = [(a, b) for a, b in zip(cuts, cuts[1:]) if b > a]
    if len(bounds) == 1:
        kern(X0, P, C, cc, lsb, bits, Ts, nsub, out, xend)
        return
    with ThreadPoolExecutor(len(bounds)) as ex:
        futs = [ex.submit(kern, X0[a:b], P[a:b], C[a:b], cc, lsb, bits, Ts, nsub,
                          out[a:b], xend[a:b]) for a, b in bounds]
        for f in futs:
            f.result()


def _check_common(scenarios: Sequence[Params]) -> None:
    p0 = scenarios[0]
    for s in scenarios[1:]:
        if (s.controller.Ts, s.guidance, s.interface, s.sim) != \
                (p0.controller.Ts, p0.guidance, p0.interface, p0.sim):
            raise ValueError("a batch shares Ts, guidance, interface and sim settings; "
                             "run scenarios that differ there in separate batches")


def simulate_batch(scenarios: Sequence[Params], n_steps: int | None = None,
                   max_bytes: int = 256 << 20, progress: Callable[[int], None] | None = None,
                   guidance: np.ndarray | None = None, kernel: str = "vec",
                   threads: int | None = None) -> list[Trace]:
    """Simulate scenarios with the float reference board; one :class:`Trace` each.

    Scenarios must share Ts, guidance, interface and sim settings (plant and
    controller may differ).  Runs in groups whose trace memory stays below
    ``max_bytes``; ``progress(k)`` is called with the number of scenarios done.
    ``guidance`` optionally replaces phi_c [rad] per sample (shape (n_steps,)).
    ``kernel``: "vec" (SIMD across scenarios) or "scalar"; both give bit-identical traces.
    ``threads``: kernel threads (default: one per core).
    """
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {sorted(KERNELS)}, got {kernel!r}")
    scenarios = list(scenarios)
    if not scenarios:
        return []
    _check_common(scenarios)
    p0 = scenarios[0]
    n = n_steps if n_steps is not None else (len(guidance) if guidance is not None else n_steps_for(p0))
    if n < 1:
        raise ValueError(f"n_steps must be >= 1, got {n}")
    Ts = p0.controller.Ts
    bits = p0.interface.load_encoder_bits
    lsb = p0.interface.load_lsb_rad
    cc = guidance_counts(_guidance(p0, n, guidance), bits).astype(np.float64)
    t = np.arange(n) * Ts
    group = max(1, int(max_bytes // (n * len(SIGNALS) * 8)))
    traces: list[Trace] = []
    for g0 in range(0, len(scenarios), group):
        chunk = scenarios[g0:g0 + group]
        P = np.stack([m.pack_params(effective_plant(s)) for s in chunk])
        C = np.stack([np.array(reference_coeffs(s).as_tuple(), dtype=float) for s in chunk])
        X0 = np.stack([m.initial_state(P[j]) for j in range(len(chunk))])
        out = np.empty((len(chunk), n, len(SIGNALS)))
        xend = np.empty_like(X0)
        _run_threads(X0, P, C, cc, lsb, bits, Ts, p0.sim.substeps, out, xend, kernel, threads)
        for j, s in enumerate(chunk):
            data = {name: out[j, :, c].copy() for name, c in _COL.items()}
            traces.append(Trace(params=s, t=t, data=data, energy_in=float(xend[j, m.X_EEL]),
                                energy_lost=float(xend[j, m.X_ELOSS]),
                                energy_stored=m.stored_energy(xend[j], P[j])))
        del out
        if progress is not None:
            progress(len(traces))
    return traces


def simulate(params: Params, n_steps: int | None = None) -> Trace:
    """One scenario with the float reference board (the compiled path)."""
    return simulate_batch([params], n_steps)[0]


def reference_board(params: Params) -> Callable[[int, int], tuple[float, float]]:
    """The float reference as a ``board_step(c_c, c_L) -> (w1, w2)`` callable (counts in, rad/s out).

    Speed limit and integrator clamp: :func:`hil.sim.reference.speed_limit` (the board's word limit).
    """
    ctrl = reference_controller(params)
    lsb = params.interface.load_lsb_rad

    def board_step(cc: int, cl: int) -> tuple[float, float]:
        return ctrl.step(cc * lsb, cl * lsb)
    board_step.controller = ctrl
    return board_step


def run_loop(params: Params, board_step: Callable[[int, int], tuple[float, float]],
             n_steps: int | None = None, guidance: np.ndarray | None = None) -> Trace:
    """Closed loop with any board callable (Python loop, one period per iteration).

    ``board_step(c_c, c_L)`` gets the guidance counts (multi-turn) and the load
    encoder counts (absolute, single turn) and returns (w1, w2) [rad/s].
    ``guidance`` optionally overrides phi_c [rad] per sample.
    """
    n = n_steps if n_steps is not None else n_steps_for(params)
    bits = params.interface.load_encoder_bits
    lsb = params.interface.load_lsb_rad
    cc = guidance_counts(_guidance(params, n, guidance), bits)
    plant = Plant(effective_plant(params), params.controller.Ts, params.sim.substeps)
    out = np.empty((n, len(SIGNALS)))
    s = plant.sample()
    for k in range(n):
        c = int(cc[k])
        w1, w2 = board_step(c, encoders.absolute_counts(s.phi_load, bits))
        plant.hold(w1, w2)
        s = plant.sample()
        out[k] = (c * lsb, s.phi_load, s.w_load, s.w_m1, s.w_m2, s.i1, s.i2, s.u1, s.u2,
                  s.tau_g1, s.tau_g2, w1, w2)
        s = plant.step(w1, w2)
    data = {name: out[:, c].copy() for name, c in _COL.items()}
    return Trace(params=params, t=np.arange(n) * params.controller.Ts, data=data,
                 energy_in=plant.energy_in, energy_lost=plant.energy_lost,
                 energy_stored=plant.energy_stored)
