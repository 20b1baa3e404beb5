"""The registry of compiled kernels (numba): which path runs, and compiling the kernels.

The numpy code of ``herding`` and ``policies`` is the reference. Where numba is installed, the
hot loops also exist as compiled kernels, each defined beside the numpy code it mirrors
(``herding.rng``, ``herding.dynamics``, ``herding.portable``, ``policies.selection``,
``policies.dpmp``) and marked with ``jit``. They do the same floating-point operations in the
same order (no fastmath, no fused multiply-add, Intel SVML off). Only +, −, ×, ÷, √,
comparisons, fmod and sin/cos (which numpy takes from the C library as numba does) are
compiled; the functions numpy vectorises with its own SIMD code and that differ from the C
library in the last bit (``arctan2`` and ``power`` on x86 with AVX-512) stay numpy calls
between the compiled parts. So a trial gives the same bits with either kernel, recordings need
not name one, and a trial alone still equals the same trial inside a batch (every world is
computed on its own). ``tests/herding/test_kernels.py`` checks the two paths against each other.

Which path runs: ``active()``. The environment variable ``HERDING_KERNEL`` picks it at import
(``numba``: require numba; ``numpy``: never import numba; unset or ``auto``: numba where
installed); ``use(name)`` switches it for a block (tests, benchmarks). numba is imported and
the kernels compiled (or loaded from numba's on-disk cache) at their first use (``ensure``).
Without numba the project works unchanged on the numpy path. This module imports nothing of
``herding``: every module of kernels imports it, never the other way round.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import ModuleType
from typing import Any, TypeVar

__all__ = ["KERNELS", "active", "available", "ensure", "jit", "on_warm_up", "use", "warm_up"]

KERNELS = ("numpy", "numba")
"""The kernel names: the numpy reference and the compiled loops."""

_choice = os.environ.get("HERDING_KERNEL", "auto").strip().lower() or "auto"
if _choice not in ("auto", *KERNELS):
    raise ValueError(f"HERDING_KERNEL={_choice!r}: choose auto, numpy or numba")

numba: ModuleType | None = None
"""The numba module once the kernels are compiled (imported on first use: ``import herding``
does not pay for it)."""


def _findable() -> bool:
    try:
        return importlib.util.find_spec("numba") is not None
    except (ImportError, ValueError):  # e.g. sys.modules["numba"] = None
        return False


if _choice == "numba" and not _findable():
    raise ImportError("HERDING_KERNEL=numba, but numba is not installed")
_active = "numba" if _choice != "numpy" and _findable() else "numpy"
_KERNELS: list[tuple[str, str, Callable[..., Any]]] = []
"""(module, name, function) of every kernel, in definition order (callees first)."""
_compiled: dict[int, Any] = {}
"""id(function) → its compiled dispatcher."""


def available() -> bool:
    """Whether the compiled kernels can run (numba installed and allowed)."""
    return _choice != "numpy" and _findable()


def active() -> str:
    """The kernel in use: 'numba' or 'numpy'."""
    return _active


@contextmanager
def use(name: str) -> Iterator[None]:
    """Run a block with kernel ``name`` ('numpy' or 'numba'); 'numba' needs numba."""
    global _active
    if name not in KERNELS:
        raise ValueError(f"unknown kernel {name!r}; choose one of {KERNELS}")
    if name == "numba" and not available():
        raise RuntimeError("the numba kernel needs numba (pip install numba)")
    before, _active = _active, name
    try:
        yield
    finally:
        _active = before


_Kernel = TypeVar("_Kernel", bound=Callable[..., Any])


def jit(fn: _Kernel) -> _Kernel:
    """Mark ``fn`` as a kernel: ``ensure`` compiles it with numba.njit, with the settings
    that keep numpy's bits (no fastmath), and puts the compiled function in its place."""
    _KERNELS.append((fn.__module__, fn.__name__, fn))
    return fn


def ensure() -> None:
    """Import numba and compile (or load from numba's cache) every kernel defined so far; a
    module of kernels imported later has its kernels compiled at the next call."""
    global numba
    if len(_compiled) == len(_KERNELS):
        return
    if numba is None:
        # numba vectorises math calls with Intel's SVML when it finds it; those differ from
        # the C library in the last bit, so it stays off (before numba is first imported).
        os.environ.setdefault("NUMBA_DISABLE_INTEL_SVML", "1")
        import numba as nb

        numba = nb
    for _module, _name, fn in _KERNELS:
        if id(fn) not in _compiled:
            _compiled[id(fn)] = numba.njit(cache=True, fastmath=False, error_model="numpy",
                                           nogil=True)(fn)
    for module in {m for m, _, _ in _KERNELS}:  # every binding, imported names included
        space = vars(sys.modules[module])
        for name, value in list(space.items()):
            if id(value) in _compiled:
                space[name] = _compiled[id(value)]


_WarmUp = TypeVar("_WarmUp", bound=Callable[[], None])
_WARM_UPS: list[Callable[[], None]] = []
_warmed = 0
"""How many of ``_WARM_UPS`` have run."""


def on_warm_up(fn: _WarmUp) -> _WarmUp:
    """Register ``fn()`` to be run by ``warm_up`` (a module of kernels registers its own)."""
    _WARM_UPS.append(fn)
    return fn


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel now, by running each once on a tiny
    input, so that none does so later inside a real-time loop (a first call costs 0.1–0.5 s
    from the cache, seconds without it). Each warm-up runs once per process (those of a
    module of kernels imported later at the next call); nothing on the numpy path.
    ``herding.world.reset`` calls it, and the co-play server before it answers."""
    global _warmed
    if _warmed == len(_WARM_UPS) or active() != "numba":
        return
    ensure()
    while _warmed < len(_WARM_UPS):
        _warmed += 1
        _WARM_UPS[_warmed - 1]()
