"""Elementary functions that give the same bits on every machine: exp, expm1, log, log1p,
tanh, sin, cos and atan2 built from correctly rounded operations only.

IEEE 754 binary64 defines +, −, ×, ÷ and √ to be correctly rounded, so they give the same
bits on every x86-64 and arm64 machine; comparisons, ``rint``, ``frexp``, ``ldexp``, ``abs``,
``copysign`` and ``where`` are exact. The elementary functions are not defined so: numpy
takes them from the C library or, on x86 with AVX2 or AVX-512, from its own SIMD code (Intel's
SVML among it), and these differ from one another in the last bit (``np.tanh`` here already
changes with ``NPY_DISABLE_CPU_FEATURES=X86_V3``). One differing bit in an agent's decision
sends a chaotic trial elsewhere within seconds, so an agent whose decisions must be the same
everywhere computes them with these functions instead.

How: each function reduces its argument exactly (or with a known, tiny error) to a small
interval and evaluates a Taylor polynomial there by Horner's rule, every operation a separate
numpy ufunc on float64 arrays (so no fused multiply-add can form), every constant a float
literal or computed here with Python's ``decimal`` (software arithmetic, the same everywhere).
Accuracy: within a few units in the last place of the C library for finite arguments
(``tests/herding/test_portable.py`` measures it); sin and cos reduce by a four-part π/2,
accurate for |x| < 2¹⁹·π/2 and still the same bits beyond. Cost: 20–40 ufunc calls each, a
few µs on a batch of one.

``NATIVE`` and ``PORTABLE`` bundle each set behind one interface, so code that may run either
way (``herding.frames``, the trained agents) takes a ``Math`` and calls ``math.atan2``.
"""

from __future__ import annotations

import decimal
import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from herding.jit import active, ensure, jit, on_warm_up

__all__ = [
    "NATIVE",
    "PORTABLE",
    "Math",
    "atan2",
    "atan2_array",
    "atan2_scalar",
    "cos",
    "cos_array",
    "cos_scalar",
    "exp",
    "expm1",
    "log",
    "log1p",
    "sin",
    "sin_array",
    "sin_scalar",
    "tanh",
    "tanh_array",
    "tanh_scalar",
]

# ln 2 split so that k·LN2_HI is exact for |k| < 2²⁰ (its low 32 bits are zero), + the rest.
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_INV_LN2 = 1.44269504088896338700e00
# π/2 in three parts of 33 bits each (the first two multiply an integer n < 2²⁰ exactly) and
# the rest, so that a result near a zero of sin or cos keeps its relative accuracy.
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
_PIO2_3T = 8.47842766036889956997e-32
_TWO_OVER_PI = 6.36619772367581382433e-01
_PIO2_HI = 1.57079632679489655800e00
_PIO2_LO = 6.12323399573676603587e-17
_PI_HI = 3.14159265358979311600e00
_PI_LO = 1.22464679914735317723e-16


def _reciprocals(values: list[int]) -> tuple[float, ...]:
    """1/v for each integer v, correctly rounded (exact decimal arithmetic, then one rounding)."""
    with decimal.localcontext() as ctx:
        ctx.prec = 40
        return tuple(float(decimal.Decimal(1) / decimal.Decimal(v)) for v in values)


def _factorials(n: int) -> list[int]:
    out = [1]
    for k in range(1, n + 1):
        out.append(out[-1] * k)
    return out


_FACT = _factorials(20)
_EXPM1_C = _reciprocals(_FACT[2:15])  # 1/2!, ..., 1/14!  (|r| ≤ ln2/2: the next term < 2⁻⁵⁶)
_SIN_C = tuple(-c if i % 2 == 0 else c for i, c in enumerate(_reciprocals(_FACT[3:18:2])))
_COS_C = tuple(c if i % 2 else -c for i, c in enumerate(_reciprocals(_FACT[2:19:2])))
_ATANH_C = _reciprocals(list(range(3, 22, 2)))  # 1/3, 1/5, ..., 1/21 (|s| ≤ 0.172)
_ATAN_C = tuple(c if i % 2 else -c for i, c in enumerate(_reciprocals(list(range(3, 18, 2)))))
_ATAN_STEPS = 8
"""atan reduces t ∈ [0, 1] to u = (t − c)/(1 + t·c) about the nearest c = k/8: |u| < 1/16."""


def _atan_decimal(x: decimal.Decimal) -> decimal.Decimal:
    """atan(x) for 0 ≤ x ≤ 1 in decimal arithmetic (the table of atan(k/8))."""
    # atan x = 2 atan(x / (1 + sqrt(1 + x²))) brings x below 0.42; then the Taylor series.
    y = x / (1 + (1 + x * x).sqrt())
    total, term, k, y2 = decimal.Decimal(0), y, 0, y * y
    while abs(term) > decimal.Decimal(10) ** -45:
        total += term / (2 * k + 1)
        term = -term * y2
        k += 1
    return 2 * total


def _atan_table() -> np.ndarray:
    with decimal.localcontext() as ctx:
        ctx.prec = 50
        return np.array([float(_atan_decimal(decimal.Decimal(k) / _ATAN_STEPS))
                         for k in range(_ATAN_STEPS + 1)])


_ATAN_K = _atan_table()


def _horner(z: np.ndarray, coefficients: tuple[float, ...]) -> np.ndarray:
    """c0 + z·(c1 + z·(c2 + ...)), one ufunc per operation."""
    acc = np.full_like(z, coefficients[-1])
    for c in coefficients[-2::-1]:
        acc = acc * z + c
    return acc


def _as_float(x: np.ndarray | float) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


def _expm1_reduced(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x = k·ln 2 + r with |r| ≤ ln2/2 (about): returns (expm1(r), k as int)."""
    k = np.rint(x * _INV_LN2)
    r = (x - k * _LN2_HI) - k * _LN2_LO
    return r + (r * r) * _horner(r, _EXPM1_C), k.astype(np.int64)


def expm1(x: np.ndarray | float) -> np.ndarray:
    """eˣ − 1, accurate for small x too; −1 below −50, inf above 709.78."""
    x = _as_float(x)
    e, k = _expm1_reduced(np.where(np.isnan(x), 0.0, np.clip(x, -50.0, 709.0)))
    out = np.ldexp(e, k) + (np.ldexp(1.0, k) - 1.0)
    out = np.where(x > 709.0, exp(x) - 1.0, out)
    return np.where(np.isnan(x), x, out)


def exp(x: np.ndarray | float) -> np.ndarray:
    """eˣ (0 below about −745, inf above about 709.78)."""
    x = _as_float(x)
    e, k = _expm1_reduced(np.where(np.isnan(x), 0.0, np.clip(x, -746.0, 710.0)))
    # 2^k in two steps: k = 1024 (x just under 710) and subnormal results round only once.
    half = k // 2
    with np.errstate(over="ignore"):
        out = np.ldexp(np.ldexp(e + 1.0, half), k - half)
    out = np.where(x > 710.0, np.inf, np.where(x < -746.0, 0.0, out))
    return np.where(np.isnan(x), x, out)


def log(x: np.ndarray | float) -> np.ndarray:
    """Natural logarithm; −inf at 0, nan below 0, inf at inf."""
    x = _as_float(x)
    ok = (x > 0.0) & np.isfinite(x)
    m, e = np.frexp(np.where(ok, x, 1.0))  # x = m·2^e, m ∈ [0.5, 1)
    low = m < 0.70710678118654752440
    m = np.where(low, m + m, m)
    e = np.where(low, e - 1, e).astype(np.float64)
    f = m - 1.0  # exact (Sterbenz)
    s = f / (2.0 + f)  # log(1 + f) = 2·atanh(s), |s| ≤ 0.172
    s2 = s * s
    two_s = s + s
    lf = two_s + two_s * (s2 * _horner(s2, _ATANH_C))
    out = e * _LN2_HI + (lf + e * _LN2_LO)
    out = np.where(x == 0.0, -np.inf, np.where(x == np.inf, np.inf, out))
    return np.where((x < 0.0) | np.isnan(x), np.nan, out)


def log1p(x: np.ndarray | float) -> np.ndarray:
    """log(1 + x), accurate for small x too (the rounding of 1 + x is corrected)."""
    x = _as_float(x)
    u = 1.0 + x
    d = u - 1.0
    return np.where(d == 0.0, x, log(u) * (x / np.where(d == 0.0, 1.0, d)))


def tanh(x: np.ndarray | float) -> np.ndarray:
    """Hyperbolic tangent: ±1 beyond |x| = 20, odd, tanh(±0) = ±0. On the compiled kernels
    (``herding.jit``) a loop of ``tanh_scalar`` (the same bits; 64 values in about 1 µs
    instead of 200 µs), else ``tanh_array``."""
    return _compiled_loop("_tanh_loop", x) if active() == "numba" else tanh_array(x)


def _compiled_loop(name: str, x: np.ndarray | float) -> np.ndarray:
    """This module's kernel ``name`` (a loop applying a scalar function element by element),
    compiled, on x, in x's shape (a float gives a 0-d array, as the numpy functions do)."""
    ensure()  # before the name is looked up: ensure() puts the compiled kernel there
    loop = globals()[name]
    x = _as_float(x)
    out = np.empty(x.shape)
    loop(np.ascontiguousarray(x.reshape(-1)), out.reshape(-1))
    return out


def tanh_array(x: np.ndarray | float) -> np.ndarray:
    """``tanh`` as numpy ufuncs, one per operation: the reference of ``tanh_scalar``."""
    x = _as_float(x)
    a = np.minimum(np.abs(x), 20.0)
    t = expm1(a + a)
    out = np.where(np.abs(x) >= 20.0, 1.0, t / (t + 2.0))
    return np.where(np.isnan(x), x, np.copysign(out, x))


def _sin_cos_reduced(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x = n·π/2 + r, |r| ≤ π/4 (about): (sin r, cos r, n mod 4)."""
    n = np.rint(x * _TWO_OVER_PI)
    r = (((x - n * _PIO2_1) - n * _PIO2_2) - n * _PIO2_3) - n * _PIO2_3T
    z = r * r
    s = r + (r * z) * _horner(z, _SIN_C)
    c = 1.0 + z * _horner(z, _COS_C)
    return s, c, np.mod(n, 4.0)


def sin(x: np.ndarray | float) -> np.ndarray:
    """Sine of x (rad). On the compiled kernels (``herding.jit``) a loop of ``sin_scalar``
    (the same bits), else ``sin_array``."""
    return _compiled_loop("_sin_loop", x) if active() == "numba" else sin_array(x)


def sin_array(x: np.ndarray | float) -> np.ndarray:
    """``sin`` as numpy ufuncs, one per operation: the reference of ``sin_scalar``."""
    x = _as_float(x)
    finite = np.isfinite(x)
    s, c, q = _sin_cos_reduced(np.where(finite, x, 0.0))
    out = np.where(q == 0.0, s, np.where(q == 1.0, c, np.where(q == 2.0, -s, -c)))
    return np.where(finite, out, np.nan)


def cos(x: np.ndarray | float) -> np.ndarray:
    """Cosine of x (rad). On the compiled kernels (``herding.jit``) a loop of ``cos_scalar``
    (the same bits), else ``cos_array``."""
    return _compiled_loop("_cos_loop", x) if active() == "numba" else cos_array(x)


def cos_array(x: np.ndarray | float) -> np.ndarray:
    """``cos`` as numpy ufuncs, one per operation: the reference of ``cos_scalar``."""
    x = _as_float(x)
    finite = np.isfinite(x)
    s, c, q = _sin_cos_reduced(np.where(finite, x, 0.0))
    out = np.where(q == 0.0, c, np.where(q == 1.0, -s, np.where(q == 2.0, -c, s)))
    return np.where(finite, out, np.nan)


def atan2(y: np.ndarray | float, x: np.ndarray | float) -> np.ndarray:
    """The angle of (x, y) in (−π, π], as ``np.arctan2(y, x)`` (signed zeros included);
    finite arguments. On the compiled kernels (``herding.jit``) a loop of ``atan2_scalar``
    (the same bits; a batch of one in about 6 µs instead of 50 µs), else ``atan2_array``."""
    if active() == "numba":
        ensure()
        y, x = np.broadcast_arrays(_as_float(y), _as_float(x))
        out = np.empty(y.shape)
        _atan2_loop(np.ascontiguousarray(y).reshape(-1), np.ascontiguousarray(x).reshape(-1),
                    out.reshape(-1))
        return out
    return atan2_array(y, x)


def atan2_array(y: np.ndarray | float, x: np.ndarray | float) -> np.ndarray:
    """``atan2`` as numpy ufuncs, one per operation: the reference of ``atan2_scalar``."""
    y, x = np.broadcast_arrays(_as_float(y), _as_float(x))
    ax, ay = np.abs(x), np.abs(y)
    swap = ay > ax
    num = np.where(swap, ax, ay)
    den = np.where(swap, ay, ax)
    t = num / np.where(den == 0.0, 1.0, den)  # in [0, 1]; 0 when both are 0
    k = np.rint(t * _ATAN_STEPS)
    c = k / _ATAN_STEPS
    u = (t - c) / (1.0 + t * c)
    z = u * u
    a = _ATAN_K[k.astype(np.int64)] + (u + (u * z) * _horner(z, _ATAN_C))  # atan(t)
    left = np.signbit(x)
    turned = np.where(left, (_PIO2_HI + a) + _PIO2_LO, (_PIO2_HI - a) + _PIO2_LO)
    a = np.where(swap, turned, np.where(left, (_PI_HI - a) + _PI_LO, a))
    out = np.copysign(a, y)
    return np.where(np.isnan(x) | np.isnan(y), np.nan, out)


class Math(NamedTuple):
    """A set of elementary functions on float64 arrays: numpy's own or the portable ones."""

    name: str
    sin: Callable[..., np.ndarray]
    cos: Callable[..., np.ndarray]
    atan2: Callable[..., np.ndarray]
    exp: Callable[..., np.ndarray]
    log1p: Callable[..., np.ndarray]
    tanh: Callable[..., np.ndarray]


NATIVE = Math("native", np.sin, np.cos, np.arctan2, np.exp, np.log1p, np.tanh)
"""numpy's functions: the C library's or numpy's SIMD code, as the machine dispatches."""
PORTABLE = Math("portable", sin, cos, atan2, exp, log1p, tanh)
"""This module's functions: the same bits on every machine."""


# ------------------------------------------------------------------ scalar kernels (numba)
# The same operations in the same order on one float, for compiled loops (``herding.jit``:
# no fastmath, so no fused multiply-add): bit for bit the array functions above.
@jit
def _horner_scalar(z: float, coefficients: tuple[float, ...]) -> float:
    n = len(coefficients)
    acc = coefficients[n - 1]
    for i in range(n - 2, -1, -1):
        acc = acc * z + coefficients[i]
    return acc


@jit
def _sin_cos_scalar(x: float) -> tuple[float, float, float]:
    n = np.rint(x * _TWO_OVER_PI)
    r = (((x - n * _PIO2_1) - n * _PIO2_2) - n * _PIO2_3) - n * _PIO2_3T
    z = r * r
    s = r + (r * z) * _horner_scalar(z, _SIN_C)
    c = 1.0 + z * _horner_scalar(z, _COS_C)
    return s, c, n - 4.0 * np.floor(n / 4.0)  # n mod 4, exact for these integers


@jit
def sin_scalar(x: float) -> float:
    """``sin`` of one float (compiled with the kernels)."""
    if not np.isfinite(x):
        return np.nan
    s, c, q = _sin_cos_scalar(x)
    return s if q == 0.0 else c if q == 1.0 else -s if q == 2.0 else -c


@jit
def cos_scalar(x: float) -> float:
    """``cos`` of one float (compiled with the kernels)."""
    if not np.isfinite(x):
        return np.nan
    s, c, q = _sin_cos_scalar(x)
    return c if q == 0.0 else -s if q == 1.0 else -c if q == 2.0 else s


@jit
def atan2_scalar(y: float, x: float) -> float:
    """``atan2_array`` of one pair of floats (compiled with the kernels), operation by
    operation."""
    if np.isnan(x) or np.isnan(y):
        return np.nan
    ax, ay = abs(x), abs(y)
    swap = ay > ax
    num = ax if swap else ay
    den = ay if swap else ax
    t = num / (1.0 if den == 0.0 else den)
    k = np.rint(t * _ATAN_STEPS)
    c = k / _ATAN_STEPS
    u = (t - c) / (1.0 + t * c)
    z = u * u
    a = _ATAN_K[int(k)] + (u + (u * z) * _horner_scalar(z, _ATAN_C))
    left = np.signbit(x)
    if swap:
        a = (_PIO2_HI + a) + _PIO2_LO if left else (_PIO2_HI - a) + _PIO2_LO
    elif left:
        a = (_PI_HI - a) + _PI_LO
    return float(np.copysign(a, y))


@jit
def _expm1_scalar(x: float) -> float:
    """``expm1`` of one float in [−50, 709] (compiled with the kernels), operation by
    operation: what ``tanh_scalar`` needs (its argument is in [0, 40])."""
    k = np.rint(x * _INV_LN2)
    r = (x - k * _LN2_HI) - k * _LN2_LO
    e = r + (r * r) * _horner_scalar(r, _EXPM1_C)
    n = int(k)
    return math.ldexp(e, n) + (math.ldexp(1.0, n) - 1.0)


@jit
def tanh_scalar(x: float) -> float:
    """``tanh_array`` of one float (compiled with the kernels), operation by operation."""
    if np.isnan(x):
        return x
    a = min(abs(x), 20.0)
    t = _expm1_scalar(a + a)
    out = 1.0 if abs(x) >= 20.0 else t / (t + 2.0)
    return float(np.copysign(out, x))


@jit
def _tanh_loop(x: np.ndarray, out: np.ndarray) -> None:
    for i in range(x.shape[0]):
        out[i] = tanh_scalar(x[i])


@jit
def _sin_loop(x: np.ndarray, out: np.ndarray) -> None:
    for i in range(x.shape[0]):
        out[i] = sin_scalar(x[i])


@jit
def _cos_loop(x: np.ndarray, out: np.ndarray) -> None:
    for i in range(x.shape[0]):
        out[i] = cos_scalar(x[i])


@jit
def _atan2_loop(y: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    for i in range(y.shape[0]):
        out[i] = atan2_scalar(y[i], x[i])


@on_warm_up
def _warm_loops() -> None:
    """Each compiled loop once, so that no live trial compiles one at its first use."""
    one = np.zeros(1)
    for fn in (sin, cos, tanh):
        fn(one)
    atan2(one, one)
