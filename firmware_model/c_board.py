"""The C board (``firmware_model/c/board.c``) from Python: the API of :mod:`firmware_model.board_q`, in C.

``board_init(coeffs)``, ``board_reset(st)`` and ``board_step(st, coeffs, phi_c, phi_l) -> (w1, w2)``
behave exactly like their :mod:`~firmware_model.board_q` namesakes (bit-exact: outputs, every
state, every counter; tests/firmware_model/test_c_board.py); the state object has the attributes
of :class:`~firmware_model.board_q.BoardStateQ` (``x_acc``, ``lag1.acc``, ``lag1.y``, ``theta``,
``v``, ``th1``, ``th2``, ``w1``, ``w2``, ``n_steps``, ``sat_*``, :meth:`BoardStateC.counters`).
:func:`run` is the batch entry point: one call loops in C over arrays of inputs (n steps) and
optionally returns the full trace (signals, states and counters after every step).

The shared library is built on first use with the system C compiler
(:func:`firmware_model.c_build.build_shared`, cached by source hash) and loaded with
**ctypes**: it is in the standard library (no dependency, no CPython headers, no per-Python
build), the same ``.so`` serves ctypes, a fuzzer and the sanitizer harness, and its call
overhead (about 1 us per step call, ``benchmarks/bench_firmware.py``) is 0.1 % of a 1 ms
period; bulk work goes through :func:`run`, where the per-call cost is paid once per array.

``BACKLASH_C_VARIANT=sanitize`` selects the build with ``-fsanitize=undefined,address
-fno-sanitize-recover=all``; it loads only in a process started by
:func:`firmware_model.c_build.run_sanitized` (ASan must be preloaded).

Python integers wider than int64 are clamped to int64 before the call (they saturate and
count ``phi_c`` / ``phi_l`` in C exactly as any value beyond int32 does).
"""
from __future__ import annotations

import ctypes as C
import os
from functools import lru_cache

from .board_q import COUNTERS, BoardCoeffs, compile_board  # noqa: F401  (compile_board: same API as board_q)
from .c_build import SANITIZE_FLAGS, SRC_DIR, BuildError, asan_loaded, build_shared
from .c_header import FIELDS, coeffs_version

__all__ = ["SOURCES", "INCLUDE_DIRS", "TRACE_COLUMNS", "BOARD_OK", "BOARD_E_VERSION", "BOARD_E_COEFFS", "CoeffsC",
           "LagC", "BoardStateC", "W1_OFFSET", "W2_OFFSET", "variant", "variant_flags", "library_path", "coeffs_struct",
           "CBoard", "default", "lib", "check_coeffs", "board_init", "board_reset", "board_step", "run", "run_case"]

SOURCES = (SRC_DIR / "board.c", SRC_DIR / "host" / "board_host.c", SRC_DIR / "host" / "fixedpoint_export.c")
INCLUDE_DIRS = (SRC_DIR, SRC_DIR / "host")
#: columns of :func:`run`'s trace (BOARD_TRACE_COLS in board_host.h); counters as ``sat_<name>``
TRACE_COLUMNS = ("w1", "w2", "theta", "v", "th1", "th2", "x_acc", "acc1", "y1", "acc2", "y2") + tuple(
    "sat_" + c for c in COUNTERS)
BOARD_OK, BOARD_E_VERSION, BOARD_E_COEFFS = 0, -1, -2
_I64_MIN, _I64_MAX = -(1 << 63), (1 << 63) - 1


class CoeffsC(C.Structure):
    """``board_coeffs_t`` (board.h)."""
    _fields_ = [("x_max_q", C.c_int64), ("version", C.c_uint32)] + \
               [(f, C.c_int32) for f in FIELDS[1:]]


class LagC(C.Structure):
    """``board_lag_t``: ``acc``, ``y``, ``sat_e``, ``sat_acc`` (LagStateQ)."""
    _fields_ = [("acc", C.c_int64), ("y", C.c_int32), ("sat_e", C.c_uint32), ("sat_acc", C.c_uint32),
                ("reserved", C.c_uint32)]


class BoardStateC(C.Structure):
    """``board_state_t``: the attributes of :class:`~firmware_model.board_q.BoardStateQ`."""
    _fields_ = [("x_acc", C.c_int64), ("lag1", LagC), ("lag2", LagC), ("theta", C.c_int32), ("v", C.c_int32),
                ("th1", C.c_int32), ("th2", C.c_int32), ("w1", C.c_int16), ("w2", C.c_int16),
                ("n_steps", C.c_uint32)] + \
               [(f"sat_{n}", C.c_uint32) for n in ("phi_c", "phi_l", "v", "x", "th1", "th2", "w1", "w2")]

    def counters(self) -> dict:
        """The saturation counters by signal name (the order of :data:`~firmware_model.board_q.COUNTERS`)."""
        return {"phi_c": self.sat_phi_c, "phi_l": self.sat_phi_l, "v": self.sat_v, "x": self.sat_x,
                "e1": self.lag1.sat_e, "e2": self.lag2.sat_e, "acc1": self.lag1.sat_acc,
                "acc2": self.lag2.sat_acc, "th1": self.sat_th1, "th2": self.sat_th2,
                "w1": self.sat_w1, "w2": self.sat_w2}


#: byte offsets of ``w1`` and ``w2`` in :class:`BoardStateC` (the output pointers of ``board_step_i64``)
W1_OFFSET = BoardStateC.w1.offset
W2_OFFSET = BoardStateC.w2.offset


def variant() -> str:
    """``release`` or ``sanitize`` (``$BACKLASH_C_VARIANT``)."""
    v = os.environ.get("BACKLASH_C_VARIANT", "release")
    if v not in ("release", "sanitize"):
        raise BuildError(f"BACKLASH_C_VARIANT must be release or sanitize, got {v!r}")
    return v


def variant_flags(var: str | None = None) -> tuple:
    """The extra compiler flags of a variant (the sanitizers for ``sanitize``)."""
    return SANITIZE_FLAGS if (var or variant()) == "sanitize" else ()


def library_path(var: str | None = None) -> str:
    """Build (first use) and return the path of the board library of variant ``var``."""
    var = var or variant()
    return str(build_shared(SOURCES, variant_flags(var), INCLUDE_DIRS, name=f"board-{var}"))


def _load(path: str) -> C.CDLL:
    if "sanitize" in os.path.basename(path) and not asan_loaded():
        raise BuildError("the sanitizer build loads only with ASan preloaded: run the process through "
                         "firmware_model.c_build.run_sanitized (LD_PRELOAD=libasan.so)")
    L = C.CDLL(path)
    P = C.POINTER
    L.board_init.argtypes = [P(BoardStateC), P(CoeffsC)]
    L.board_init.restype = C.c_int32
    L.board_reset.argtypes = [P(BoardStateC)]
    L.board_reset.restype = None
    L.board_step_i64.argtypes = [P(BoardStateC), P(CoeffsC), C.c_int64, C.c_int64, C.c_void_p, C.c_void_p]
    L.board_step_i64.restype = None
    L.board_run_i64.argtypes = [P(BoardStateC), P(CoeffsC), C.c_size_t, C.c_void_p, C.c_void_p, C.c_void_p,
                                C.c_void_p]
    L.board_run_i64.restype = None
    L.board_sizeof.argtypes = [C.c_int32]
    L.board_sizeof.restype = C.c_uint32
    for i, cls in enumerate((CoeffsC, BoardStateC, LagC)):
        if L.board_sizeof(i) != C.sizeof(cls):
            raise BuildError(f"{cls.__name__}: ctypes size {C.sizeof(cls)} != C size {L.board_sizeof(i)}")
    return L


def coeffs_struct(k: BoardCoeffs, version: int | None = None) -> CoeffsC:
    """The ``board_coeffs_t`` of ``k`` (stamped with board.h's version); ValueError if it does not fit."""
    c = CoeffsC()
    c.version = coeffs_version() if version is None else version
    for f in FIELDS:
        v = int(getattr(k, f))
        lo, hi = ((_I64_MIN, _I64_MAX) if f == "x_max_q" else (-(1 << 31), (1 << 31) - 1))
        if not lo <= v <= hi:
            raise ValueError(f"coefficient {f} = {v} does not fit its C type")
        setattr(c, f, v)
    return c


class CBoard:
    """The board_q API on one loaded library (``path``: a build of :data:`SOURCES`)."""
    COUNTERS = COUNTERS
    compile_board = staticmethod(compile_board)

    def __init__(self, path: str):
        self.path = str(path)
        self.lib = _load(self.path)
        self._step = self.lib.board_step_i64

    def check_coeffs(self, c: CoeffsC) -> int:
        """``board_init`` on a scratch state: BOARD_OK, BOARD_E_VERSION or BOARD_E_COEFFS."""
        return self.lib.board_init(C.byref(BoardStateC()), C.byref(c))

    def _bind(self, st: BoardStateC, k: BoardCoeffs) -> CoeffsC:
        if getattr(st, "_k", None) is not k:
            c = coeffs_struct(k)
            rc = self.check_coeffs(c)
            if rc != BOARD_OK:
                why = "version stamp" if rc == BOARD_E_VERSION else "a coefficient outside what compile_board produces"
                raise ValueError(f"board_init refused the coefficients ({why}): {k}")
            st._k, st._kc = k, c
        return st._kc

    def board_init(self, coeffs: BoardCoeffs) -> BoardStateC:
        """New board state at rest (C ``board_init``); ValueError if C refuses the coefficients."""
        st = BoardStateC()
        self.lib.board_init(C.byref(st), C.byref(self._bind(st, coeffs)))
        return st

    def board_reset(self, st: BoardStateC) -> None:
        """Reset every state, signal and counter to zero (C ``board_reset``)."""
        self.lib.board_reset(C.byref(st))

    def board_step(self, st: BoardStateC, k: BoardCoeffs, phi_c_counts: int, phi_l_counts: int) -> tuple[int, int]:
        """One period in C (``board_step_i64``); the contract of :func:`firmware_model.board_q.board_step`."""
        kc = st._kc if getattr(st, "_k", None) is k else self._bind(st, k)
        c, l = int(phi_c_counts), int(phi_l_counts)
        if not _I64_MIN <= c <= _I64_MAX:
            c = _I64_MAX if c > 0 else _I64_MIN
        if not _I64_MIN <= l <= _I64_MAX:
            l = _I64_MAX if l > 0 else _I64_MIN
        self._step(C.byref(st), C.byref(kc), c, l, C.byref(st, W1_OFFSET), C.byref(st, W2_OFFSET))
        return st.w1, st.w2

    def run(self, st: BoardStateC, k: BoardCoeffs, phi_c, phi_l, trace: bool = False) -> dict:
        """Batch entry: n steps in one C call over int64 arrays ``phi_c``, ``phi_l`` (shape (n,)).

        Returns ``{"w1", "w2"}`` (int64 arrays (n,)) and with ``trace`` also every column of
        :data:`TRACE_COLUMNS` (after each step).  ``st`` carries over (call again to continue).
        """
        import numpy as np
        kc = self._bind(st, k)
        c = np.ascontiguousarray(phi_c, dtype=np.int64)
        l = np.ascontiguousarray(phi_l, dtype=np.int64)
        if c.shape != l.shape or c.ndim != 1:
            raise ValueError(f"phi_c and phi_l must be 1-d arrays of one length, got {c.shape} and {l.shape}")
        n = len(c)
        w = np.empty((n, 2), dtype=np.int16)
        tr = np.empty((n, len(TRACE_COLUMNS)), dtype=np.int64) if trace else None
        self.lib.board_run_i64(C.byref(st), C.byref(kc), n, c.ctypes.data, l.ctypes.data, w.ctypes.data,
                               tr.ctypes.data if trace else None)
        out = {"w1": w[:, 0].astype(np.int64), "w2": w[:, 1].astype(np.int64)}
        if trace:
            out.update({name: tr[:, i] for i, name in enumerate(TRACE_COLUMNS)})
        return out

    def run_case(self, coeffs: BoardCoeffs, phi_c, phi_l) -> dict:
        """From init over one input sequence: the columns of a golden-vector case (``hil.equiv.vectors``):
        inputs, every trace column, and ``sat`` = the sum of the counters."""
        import numpy as np
        out = self.run(self.board_init(coeffs), coeffs, phi_c, phi_l, trace=True)
        out["phi_c"] = np.asarray(phi_c, dtype=np.int64)
        out["phi_l"] = np.asarray(phi_l, dtype=np.int64)
        out["sat"] = sum(out["sat_" + c] for c in COUNTERS)
        return out


@lru_cache(maxsize=None)
def default() -> CBoard:
    """The board of this process's variant (built on first use)."""
    return CBoard(library_path())


def lib() -> C.CDLL:
    return default().lib


def check_coeffs(c: CoeffsC) -> int:
    """``board_init`` on a scratch state: BOARD_OK, BOARD_E_VERSION or BOARD_E_COEFFS."""
    return default().check_coeffs(c)


def board_init(coeffs: BoardCoeffs) -> BoardStateC:
    """New board state at rest (C ``board_init``); ValueError if C refuses the coefficients."""
    return default().board_init(coeffs)


def board_reset(st: BoardStateC) -> None:
    """Reset every state, signal and counter to zero (C ``board_reset``)."""
    default().board_reset(st)


def board_step(st: BoardStateC, k: BoardCoeffs, phi_c_counts: int, phi_l_counts: int) -> tuple[int, int]:
    """One control period in C; same contract as :func:`firmware_model.board_q.board_step`."""
    return default().board_step(st, k, phi_c_counts, phi_l_counts)


def run(st: BoardStateC, k: BoardCoeffs, phi_c, phi_l, trace: bool = False) -> dict:
    """Batch entry (:meth:`CBoard.run`)."""
    return default().run(st, k, phi_c, phi_l, trace)


def run_case(coeffs: BoardCoeffs, phi_c, phi_l) -> dict:
    """Golden-vector runner (:meth:`CBoard.run_case`), for ``hil.equiv.vectors.replay``."""
    return default().run_case(coeffs, phi_c, phi_l)
