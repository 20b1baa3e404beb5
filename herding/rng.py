"""Counter-based random numbers: a value depends only on (seed, stream, counter, index).

A trial's randomness is keyed by its seed and the frame number, never by a shared generator's
position, so a trial draws the same numbers whether it runs alone, inside a batch of any size or
under any driver. The hash is SplitMix64's finaliser applied to a combined key; every operation
is a vectorised uint64 operation, so a batch needs no per-world Python loop. ``uniform_row``
is the same for one world, compiled (``herding.jit``) for the kernels' loops.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import numpy as np

from herding.errors import InputError
from herding.jit import jit

__all__ = ["STREAMS", "as_seeds", "uniform", "uniform_row"]

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S32 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(32)
_LOW32 = np.uint64(0xFFFFFFFF)
_TO_UNIT = 2.0**-32

#: Independent streams: one name per use, so that adding a use never shifts another's numbers.
STREAMS: dict[str, int] = {
    "spawn": 1,
    "target_noise": 2,
    "dpmp_noise": 3,
    "dpmp_delay": 4,
    "agent_delay": 5,
    "agent_decision": 6,
}


def _mix(z: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser on uint64 values (wrapping arithmetic)."""
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return cast(np.ndarray, z ^ (z >> _S31))


def as_seeds(seeds: int | np.ndarray | Sequence[int]) -> np.ndarray:
    """Seeds as a 1-D uint64 array; negative or non-integer seeds raise ValueError."""
    arr = np.atleast_1d(np.asarray(seeds))
    if arr.ndim != 1 or arr.size == 0:
        raise InputError(f"seeds must be an integer or a non-empty 1-D list, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.integer):
        raise InputError(f"seeds must be integers, got dtype {arr.dtype}")
    if np.any(arr < 0):
        raise InputError(f"seeds must be >= 0, got {arr[arr < 0][0]}")
    return arr.astype(np.uint64)


def uniform(seeds: np.ndarray, stream: str, counter: np.ndarray | int, n: int) -> np.ndarray:
    """Uniform floats in [0, 1) with 32 random bits each, shape (B, n), one row per world.

    seeds: (B,) uint64 trial seeds. stream: a name of STREAMS. counter: (B,) or scalar, usually
    the frame number (or a herder index folded in by the caller). n: values per world.
    """
    key = _mix(seeds * _GOLDEN + np.uint64(STREAMS[stream]))
    ctr = np.atleast_1d(np.asarray(counter)).astype(np.uint64)
    key = _mix(key ^ (ctr * _M2 + _GOLDEN))
    half = (n + 1) // 2
    if half == 1:  # the key is itself a full hash
        bits = key[:, None]
    else:
        bits = _mix(key[:, None] + np.arange(1, half + 1, dtype=np.uint64) * _GOLDEN)
    # Each 64-bit hash gives two values of 32 bits: its high and its low half.
    out = np.empty((bits.shape[0], 2 * half))
    out[:, :half] = (bits >> _S32).astype(np.float64)
    out[:, half:] = (bits & _LOW32).astype(np.float64)
    out *= _TO_UNIT
    return out[:, :n] if n % 2 else out


# ------------------------------------------------------------------ the kernel (numba)
# The same hash for one world, in wrapping uint64 scalar arithmetic: bit for bit ``uniform``.
@jit
def _mix_word(z: np.uint64) -> np.uint64:
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@jit
def uniform_row(seed: np.uint64, stream: np.uint64, counter: np.uint64, out: np.ndarray) -> None:
    """One world's row of ``uniform`` into out (n,), for compiled loops: seed and counter are
    uint64 scalars, stream is the number ``STREAMS[name]``."""
    n = out.shape[0]
    key = _mix_word(seed * _GOLDEN + stream)
    key = _mix_word(key ^ (counter * _M2 + _GOLDEN))
    half = (n + 1) // 2
    if half == 1:
        out[0] = np.float64(key >> _S32) * _TO_UNIT
        if n > 1:
            out[1] = np.float64(key & _LOW32) * _TO_UNIT
        return
    for i in range(half):
        bits = _mix_word(key + np.uint64(i + 1) * _GOLDEN)
        out[i] = np.float64(bits >> _S32) * _TO_UNIT
        if half + i < n:
            out[half + i] = np.float64(bits & _LOW32) * _TO_UNIT
