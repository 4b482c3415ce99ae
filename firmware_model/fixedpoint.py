"""Integer primitives of the board firmware, written the way C / CMSIS-DSP writes them.

Every arithmetic operation of the integer board (:mod:`firmware_model.board_q`)
goes through one of these helpers, so that Python's unbounded integers can
never hide an overflow: each helper either *saturates* (and says so in its
contract) or *raises* :class:`OverflowError` when it is handed an operand that
is wider than its C type (that is a bug in the caller, never a data case: the
board only ever passes values that an earlier helper has already saturated).

Conventions (C99 / CMSIS-DSP; the C port must follow them literally):

* ``q31`` = ``int32_t``, ``q15`` = ``int16_t``, ``q63`` = ``int64_t``.  A product
  of two q31 is formed exactly in q63 (``(int64_t)a * b``); nothing is wider.
* ``>>`` here is an *arithmetic* shift right, i.e. floor(x / 2^n) (Python's
  ``>>`` on ints).  C99 leaves ``>>`` of a negative signed value
  implementation-defined; the port must use a compiler that shifts
  arithmetically (GCC, Clang, IAR, armcc all do: check it with the golden
  vectors) or spell it as :func:`asr_q63` does.
* Python ``//`` floors, C99 ``/`` truncates toward zero: there is no division on
  the step path, so the difference never matters here.
* Python ``round()`` rounds half to even; it is *not* used.  The one rounding
  rule on the step path is **round half up** (toward +infinity) of a right shift,
  ``(x >> n) + ((x >> (n-1)) & 1)``, which cannot overflow (:func:`rshift_rnd_q63`).

Helpers whose name is the CMSIS name without ``arm_`` (``mult_q31``,
``add_q31`` ...) have exactly the CMSIS-DSP semantics and are tested
bit-exact against the ``cmsisdsp`` package.  Helpers whose rounding differs on
purpose carry a different name (``mult_rnd_q31``: rounded, not truncated, product).
"""
from __future__ import annotations

__all__ = ["INT16_MIN", "INT16_MAX", "INT32_MIN", "INT32_MAX", "INT64_MIN", "INT64_MAX", "Q15_ONE", "Q15_MAX",
           "as_int", "ssat", "ssat32", "ssat64", "clip_sym", "clip_int",
           "add_q31", "sub_q31", "mult_q31", "mult_rnd_q31", "shift_q31", "clip_q31", "negate_q31", "abs_q31",
           "offset_q31", "scale_q31", "add_q15", "sub_q15", "mult_q15", "shift_q15", "clip_q15", "negate_q15",
           "mul_q31_q63", "add_sat_q63", "mac_q63", "mul_shift_rnd_q63", "asr_q63", "rshift_rnd_q63",
           "wrap_diff_counts", "lag_q63", "mul_shift_rnd_clip", "pi_q63", "add_mul_shift_rnd_clip"]

# ----------------------------------------------------------------- widths
# (the hot helpers below spell these limits as literals: a global lookup per comparison
#  would double their cost in CPython; tests check the literals against these names)
INT16_MIN, INT16_MAX = -(1 << 15), (1 << 15) - 1
INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1
INT64_MIN, INT64_MAX = -(1 << 63), (1 << 63) - 1
#: Q15 format facts (of the int16 format itself, not of the project): 1.0 = 2^15 LSB,
#: largest symmetric magnitude 2^15 - 1.
Q15_ONE = 1 << 15
Q15_MAX = INT16_MAX


def _need(x: int, lo: int, hi: int, what: str) -> None:
    if x < lo or x > hi:
        raise OverflowError(f"{what} operand {x} does not fit [{lo}, {hi}]")


# ----------------------------------------------------------------- inputs
def as_int(x, what: str) -> int:
    """An integer input as a Python ``int``: numpy integers are converted (no wrap, the value is kept).

    Python ints pass unchanged; anything without ``__index__`` (float, str, None, numpy floats) raises
    TypeError naming ``what``.  Needed because numpy int32 arithmetic wraps silently where these
    helpers rely on Python's unbounded ints to see an overflow (C: the caller's types are fixed).
    """
    if type(x) is int:
        return x
    index = getattr(type(x), "__index__", None)            # operator.index without the import
    if index is None:
        raise TypeError(f"{what} must be an integer, got {type(x).__name__} {x!r}")
    return int(index(x))


# ----------------------------------------------------------------- saturation
def ssat(x: int, bits: int) -> int:
    """CMSIS ``__SSAT(x, bits)``: saturate to signed ``bits`` width [-2^(bits-1), 2^(bits-1)-1]. Never raises."""
    hi = (1 << (bits - 1)) - 1
    if x > hi:
        return hi
    lo = -hi - 1
    if x < lo:
        return lo
    return x


def ssat32(x: int) -> int:
    """Saturate any integer to q31 [-2^31, 2^31-1]. Never raises."""
    return 2147483647 if x > 2147483647 else (-2147483648 if x < -2147483648 else x)


def ssat64(x: int) -> int:
    """Saturate any integer to q63 [-2^63, 2^63-1] (C: the result of a checked int64 add). Never raises."""
    if x > INT64_MAX:
        return INT64_MAX
    if x < INT64_MIN:
        return INT64_MIN
    return x


def clip_sym(x: int, m: int) -> int:
    """Symmetric clip to [-m, m] (``m >= 0``); e.g. speed words to +-32767. Never raises."""
    if x > m:
        return m
    if x < -m:
        return -m
    return x


def clip_int(x: int, lo: int, hi: int) -> int:
    """Clip any integer to [lo, hi] (the scalar of ``arm_clip_q31`` without a width). Never raises."""
    if x > hi:
        return hi
    if x < lo:
        return lo
    return x


# ----------------------------------------------------------------- CMSIS-DSP q31 (bit-exact)
def add_q31(a: int, b: int) -> int:
    """``arm_add_q31``: saturating add, __QADD. Operands q31 (raises otherwise); result saturated to q31."""
    if not (-2147483648 <= a <= 2147483647 and -2147483648 <= b <= 2147483647):
        raise OverflowError(f"add_q31 operands {a}, {b} are not q31")
    s = a + b
    return 2147483647 if s > 2147483647 else (-2147483648 if s < -2147483648 else s)


def sub_q31(a: int, b: int) -> int:
    """``arm_sub_q31``: saturating subtract, __QSUB. Operands q31 (raises otherwise); result saturated."""
    if not (-2147483648 <= a <= 2147483647 and -2147483648 <= b <= 2147483647):
        raise OverflowError(f"sub_q31 operands {a}, {b} are not q31")
    s = a - b
    return 2147483647 if s > 2147483647 else (-2147483648 if s < -2147483648 else s)


def mult_q31(a: int, b: int) -> int:
    """``arm_mult_q31``: ``__SSAT((q63)a*b >> 32, 31) << 1``: truncating (floor), saturated Q31 product.

    Note the CMSIS result loses the LSB and (-1)*(-1) = 0x7FFFFFFE.  Operands q31 (raises otherwise).
    """
    _need(a, INT32_MIN, INT32_MAX, "mult_q31")
    _need(b, INT32_MIN, INT32_MAX, "mult_q31")
    return ssat((a * b) >> 32, 31) << 1


def mult_rnd_q31(a: int, b: int) -> int:
    """NOT CMSIS: Q31 product rounded half up, ``ssat32(((q63)a*b + 2^30) >> 31)``; (-1)*(-1) -> 2^31-1."""
    _need(a, INT32_MIN, INT32_MAX, "mult_rnd_q31")
    _need(b, INT32_MIN, INT32_MAX, "mult_rnd_q31")
    return ssat32(rshift_rnd_q63(a * b, 31))


def shift_q31(a: int, n: int) -> int:
    """``arm_shift_q31``: n > 0 saturating shift left; n < 0 arithmetic shift right (floor, truncating)."""
    if not -2147483648 <= a <= 2147483647:
        raise OverflowError(f"shift_q31 operand {a} is not q31")
    if n >= 0:
        s = a << n
        return 2147483647 if s > 2147483647 else (-2147483648 if s < -2147483648 else s)
    return a >> (-n)


def clip_q31(a: int, lo: int, hi: int) -> int:
    """``arm_clip_q31``: clip a q31 to [lo, hi]. Operand q31 (raises otherwise)."""
    _need(a, INT32_MIN, INT32_MAX, "clip_q31")
    return clip_int(a, lo, hi)


def negate_q31(a: int) -> int:
    """``arm_negate_q31``: -a saturated; -(-2^31) = 2^31-1."""
    _need(a, INT32_MIN, INT32_MAX, "negate_q31")
    return ssat32(-a)


def abs_q31(a: int) -> int:
    """``arm_abs_q31``: |a| saturated; |-2^31| = 2^31-1."""
    _need(a, INT32_MIN, INT32_MAX, "abs_q31")
    return ssat32(-a if a < 0 else a)


def offset_q31(a: int, off: int) -> int:
    """``arm_offset_q31``: a + off saturated to q31."""
    return add_q31(a, off)


def scale_q31(a: int, scale_fract: int, shift: int) -> int:
    """``arm_scale_q31``: ``((q63)a*scale_fract >> 32)`` then saturating shift by ``shift + 1``.

    Left shifts saturate; right shifts (shift + 1 < 0) are arithmetic (floor).
    """
    _need(a, INT32_MIN, INT32_MAX, "scale_q31")
    _need(scale_fract, INT32_MIN, INT32_MAX, "scale_q31")
    k = shift + 1
    p = (a * scale_fract) >> 32
    if k >= 0:
        return ssat32(p << k)
    return p >> (-k)


# ----------------------------------------------------------------- CMSIS-DSP q15 (bit-exact)
def add_q15(a: int, b: int) -> int:
    """``arm_add_q15``: saturating add, __QADD16. Operands q15 (raises otherwise)."""
    _need(a, INT16_MIN, INT16_MAX, "add_q15")
    _need(b, INT16_MIN, INT16_MAX, "add_q15")
    return ssat(a + b, 16)


def sub_q15(a: int, b: int) -> int:
    """``arm_sub_q15``: saturating subtract, __QSUB16. Operands q15 (raises otherwise)."""
    _need(a, INT16_MIN, INT16_MAX, "sub_q15")
    _need(b, INT16_MIN, INT16_MAX, "sub_q15")
    return ssat(a - b, 16)


def mult_q15(a: int, b: int) -> int:
    """``arm_mult_q15``: ``__SSAT((q31)a*b >> 15, 16)``: truncating (floor), saturated Q15 product."""
    _need(a, INT16_MIN, INT16_MAX, "mult_q15")
    _need(b, INT16_MIN, INT16_MAX, "mult_q15")
    return ssat((a * b) >> 15, 16)


def shift_q15(a: int, n: int) -> int:
    """``arm_shift_q15``: n > 0 saturating shift left; n < 0 arithmetic shift right (floor)."""
    _need(a, INT16_MIN, INT16_MAX, "shift_q15")
    if n >= 0:
        return ssat(a << n, 16)
    return a >> (-n)


def clip_q15(a: int, lo: int, hi: int) -> int:
    """``arm_clip_q15``: clip a q15 to [lo, hi]."""
    _need(a, INT16_MIN, INT16_MAX, "clip_q15")
    return clip_int(a, lo, hi)


def negate_q15(a: int) -> int:
    """``arm_negate_q15``: -a saturated; -(-2^15) = 2^15-1."""
    _need(a, INT16_MIN, INT16_MAX, "negate_q15")
    return ssat(-a, 16)


# ----------------------------------------------------------------- q63 (products, accumulators)
def mul_q31_q63(a: int, b: int) -> int:
    """``(int64_t)a * b``: exact product of two q31 in q63 (|result| <= 2^62). Raises if an operand is not q31."""
    if not (-2147483648 <= a <= 2147483647 and -2147483648 <= b <= 2147483647):
        raise OverflowError(f"mul_q31_q63 operands {a}, {b} are not q31")
    return a * b


def add_sat_q63(a: int, b: int) -> int:
    """q63 + q63 saturated to q63 (C: ``__builtin_add_overflow`` then clamp). Raises if an operand is not q63."""
    if not (-9223372036854775808 <= a <= 9223372036854775807 and -9223372036854775808 <= b <= 9223372036854775807):
        raise OverflowError(f"add_sat_q63 operands {a}, {b} are not q63")
    s = a + b
    return 9223372036854775807 if s > 9223372036854775807 else (
        -9223372036854775808 if s < -9223372036854775808 else s)


def mac_q63(acc: int, a: int, b: int) -> int:
    """Multiply-accumulate ``acc + (q63)a*b`` saturated to q63; a, b q31, acc q63 (raises otherwise).

    C: ``int64_t p = (int64_t)a * b;`` then ``__builtin_add_overflow(acc, p, &r)`` and clamp
    (the SMLAL instruction itself wraps: the port must check, or rely on the range analysis).
    """
    if not (-2147483648 <= a <= 2147483647 and -2147483648 <= b <= 2147483647
            and -9223372036854775808 <= acc <= 9223372036854775807):
        raise OverflowError(f"mac_q63 operands {acc}, {a}, {b} are not q63, q31, q31")
    s = acc + a * b
    return 9223372036854775807 if s > 9223372036854775807 else (
        -9223372036854775808 if s < -9223372036854775808 else s)


def mul_shift_rnd_q63(a: int, b: int, n: int) -> int:
    """Q multiply with rounding: ``rnd((q63)a*b >> n)`` for 1 <= n <= 62, round half up; a, b q31.

    The result is exact in q63 (|a*b| <= 2^62, no saturation needed); the caller clips it
    to its format.  Differs from ``arm_mult_q31`` (fixed n = 31, truncating, saturating).
    """
    if not (-2147483648 <= a <= 2147483647 and -2147483648 <= b <= 2147483647):
        raise OverflowError(f"mul_shift_rnd_q63 operands {a}, {b} are not q31")
    p = a * b
    return (p >> n) + ((p >> (n - 1)) & 1)


def asr_q63(x: int, n: int) -> int:
    """Arithmetic shift right of a q63 by 0 <= n <= 63: floor(x / 2^n).

    C99 port: ``x >> n`` on a compiler that shifts signed values arithmetically,
    or portably ``x < 0 ? ~(~x >> n) : x >> n``.  Raises if x is not q63.
    """
    if x < INT64_MIN or x > INT64_MAX:
        raise OverflowError(f"asr_q63 operand {x} is not q63")
    return x >> n


def rshift_rnd_q63(x: int, n: int) -> int:
    """Right shift by 1 <= n <= 62 with **round half up**: floor(x / 2^n + 1/2).

    Computed as ``(x >> n) + ((x >> (n - 1)) & 1)`` so that no intermediate can
    overflow (``x + 2^(n-1)`` could).  Python ``round()`` (half to even) is
    deliberately not used.  Raises if x is not q63.
    """
    if not -9223372036854775808 <= x <= 9223372036854775807:
        raise OverflowError(f"rshift_rnd_q63 operand {x} is not q63")
    return (x >> n) + ((x >> (n - 1)) & 1)


# ----------------------------------------------------------------- modular angles
def wrap_diff_counts(a: int, b: int, bits: int) -> int:
    """(a - b) modulo 2^bits, as a signed value in [-2^(bits-1), 2^(bits-1)); 1 <= bits <= 31.

    Operands q31.  C port (unsigned wrap-around is defined in C99)::

        uint32_t m = (1u << bits) - 1u, h = 1u << (bits - 1);
        return (int32_t)(((uint32_t)a - (uint32_t)b + h) & m) - (int32_t)h;

    Python's ``&`` on a negative int is the two's complement of infinite width,
    which equals the uint32 result because 2^bits divides 2^32.  Never overflows.
    """
    if not (-2147483648 <= a <= 2147483647 and -2147483648 <= b <= 2147483647):
        raise OverflowError(f"wrap_diff_counts operands {a}, {b} are not q31")
    h = 1 << (bits - 1)
    return ((a - b + h) & ((1 << bits) - 1)) - h


# ----------------------------------------------------------------- fused helpers (the step path)
# Each one is a few of the helpers above in one call (CPython pays ~50 ns per call; C inlines them
# anyway) and reports its saturation as a 0/1 flag, so the caller never recomputes the exact value.
# Tested against the composition of the primitive helpers (tests/test_fixedpoint_fused.py); the
# saturating add inside add_mul_shift_rnd_clip also bit-exact against cmsisdsp arm_add_q31.
def lag_q63(acc: int, y: int, a: int, x: int, n: int) -> tuple[int, int, int, int]:
    """Lag update: e = __QSUB(x, y); acc' = mac_q63(acc, a, e); y' = ssat32(rnd(acc' >> n)).

    Returns (acc', y', e saturated 0/1, acc' saturated 0/1).  x, y, a q31, acc q63 (raises
    otherwise), 1 <= n <= 62; ``rnd`` is :func:`rshift_rnd_q63` (round half up).
    """
    if not (-2147483648 <= x <= 2147483647 and -2147483648 <= y <= 2147483647
            and -2147483648 <= a <= 2147483647 and -9223372036854775808 <= acc <= 9223372036854775807):
        raise OverflowError(f"lag_q63 operands {acc}, {y}, {a}, {x} are not q63, q31, q31, q31")
    e = x - y
    se = 0
    if e > 2147483647:
        e = 2147483647
        se = 1
    elif e < -2147483648:
        e = -2147483648
        se = 1
    s = acc + a * e
    sa = 0
    if s > 9223372036854775807:
        s = 9223372036854775807
        sa = 1
    elif s < -9223372036854775808:
        s = -9223372036854775808
        sa = 1
    r = (s >> n) + ((s >> (n - 1)) & 1)
    if r > 2147483647:
        r = 2147483647
    elif r < -2147483648:
        r = -2147483648
    return s, r, se, sa


def mul_shift_rnd_clip(a: int, b: int, n: int, m: int) -> tuple[int, int]:
    """Output scaling: w = clip_sym(mul_shift_rnd_q63(a, b, n), m); returns (w, 1 if it clipped else 0).

    a, b q31 (raises otherwise), 1 <= n <= 62, m >= 0 (speed words: m = SPEED_WORD_MAX, w fits q15).
    """
    if not (-2147483648 <= a <= 2147483647 and -2147483648 <= b <= 2147483647):
        raise OverflowError(f"mul_shift_rnd_clip operands {a}, {b} are not q31")
    p = a * b
    u = (p >> n) + ((p >> (n - 1)) & 1)
    if u > m:
        return m, 1
    if u < -m:
        return -m, 1
    return u, 0


def pi_q63(theta: int, f: int, acc: int, n: int, ki: int, lim: int) -> tuple[int, int, int, int]:
    """PI step: v = add_q31(shift_q31(theta, f), rshift_rnd_q63(acc, n)); acc' = clip_int(mac_q63(acc, ki, theta), -lim, lim).

    Returns (v, acc', v saturated 0/1, acc' clipped 0/1); v uses the accumulator *before* its
    update.  theta, ki q31, acc q63 (raises otherwise), f >= 0, 1 <= n <= 62, 0 <= lim < 2^63 - 1.
    """
    if not (-2147483648 <= theta <= 2147483647 and -2147483648 <= ki <= 2147483647
            and -9223372036854775808 <= acc <= 9223372036854775807):
        raise OverflowError(f"pi_q63 operands {theta}, {ki}, {acc} are not q31, q31, q63")
    t = theta << f
    if t > 2147483647:
        t = 2147483647
    elif t < -2147483648:
        t = -2147483648
    x = (acc >> n) + ((acc >> (n - 1)) & 1)
    if not -2147483648 <= x <= 2147483647:
        raise OverflowError(f"pi_q63: rnd(acc >> n) = {x} is not q31")
    v = t + x
    sv = 0
    if v > 2147483647:
        v = 2147483647
        sv = 1
    elif v < -2147483648:
        v = -2147483648
        sv = 1
    s = acc + ki * theta                 # the q63 saturation of mac_q63 is inside the clip (lim < INT64_MAX)
    sx = 0
    if s > lim:
        s = lim
        sx = 1
    elif s < -lim:
        s = -lim
        sx = 1
    return v, s, sv, sx


def add_mul_shift_rnd_clip(a: int, b: int, g: int, n: int, m: int) -> tuple[int, int, int, int]:
    """Output channel: th = add_q31(a, b); w = mul_shift_rnd_clip(g, th, n, m) (the clip of the rounded product).

    Returns (th, w, sat_th, sat_w).  a, b, g q31 (raises otherwise), 1 <= n <= 62, m >= 0.
    """
    if not (-2147483648 <= a <= 2147483647 and -2147483648 <= b <= 2147483647
            and -2147483648 <= g <= 2147483647):
        raise OverflowError(f"add_mul_shift_rnd_clip operands {a}, {b}, {g} are not q31")
    th = a + b
    st = 0
    if th > 2147483647:
        th = 2147483647
        st = 1
    elif th < -2147483648:
        th = -2147483648
        st = 1
    p = g * th
    u = (p >> n) + ((p >> (n - 1)) & 1)
    if u > m:
        return th, m, st, 1
    if u < -m:
        return th, -m, st, 1
    return th, u, st, 0
