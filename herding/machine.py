"""The platform a trial ran on, as a recording's header records it, and how two differ.

What decides a driver's last bits: the CPU (model and instruction-set flags), numpy's SIMD
dispatch (the baseline it was built for, the extensions it found and any the environment
disabled), the BLAS numpy links, the kernel path (``herding.jit``: numpy or numba, and
numba's version) and, added by ``policies`` where a network runs, torch's version and its CPU
capability. ``herding replay --check`` says which of these differ between the recording and
the machine checking it.
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
from functools import lru_cache
from typing import Any

import numpy as np

from herding import jit

__all__ = ["ARITHMETIC_KEYS", "describe", "differences"]

_FLAGS = ("sse4_2", "avx", "avx2", "fma", "f16c", "avx512f", "avx512dq", "avx512bw",
          "avx512vl", "avx512_fp16", "amx_tile", "asimd", "sve", "sve2")
"""The CPU flags that change which code paths numpy, numba and torch take."""


def _cpu() -> tuple[str, list[str]]:
    """(model name, the flags of ``_FLAGS`` the CPU has), from /proc/cpuinfo where there is
    one."""
    model, flags = platform.processor() or platform.machine(), set()
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip().lower()
                if key in ("model name", "cpu model") and model in ("", platform.machine()):
                    model = value.strip()
                elif key in ("flags", "features"):
                    flags.update(value.split())
                elif not line.strip() and flags:
                    break  # the first processor says it for all
    except OSError:
        pass
    return model, [f for f in _FLAGS if f in flags]


def _numpy_simd() -> dict[str, Any]:
    try:
        # numpy's stubs do not declare this private module (numpy >= 2).
        from numpy._core import _multiarray_umath as um  # type: ignore[attr-defined]
    except ImportError:  # numpy 1.x
        from numpy.core import _multiarray_umath as um
    found = [name for name in um.__cpu_dispatch__ if um.__cpu_features__.get(name)]
    return {"baseline": list(um.__cpu_baseline__), "found": found,
            "disabled": os.environ.get("NPY_DISABLE_CPU_FEATURES", "")}


def _blas() -> str:
    try:
        deps = np.show_config(mode="dicts")["Build Dependencies"]
        blas = deps.get("blas", {})
        return f"{blas.get('name', '?')} {blas.get('version', '')}".strip()
    except (KeyError, TypeError, AttributeError):
        return "unknown"


def _version(package: str) -> str | None:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return None


@lru_cache(maxsize=1)
def _base() -> tuple[tuple[str, Any], ...]:
    model, flags = _cpu()
    return (("machine", platform.machine()), ("system", platform.system()),
            ("cpu", model), ("cpu_flags", flags), ("python", platform.python_version()),
            ("numpy", np.__version__), ("numpy_simd", _numpy_simd()), ("blas", _blas()),
            ("numba", _version("numba")))


def describe(**extra: Any) -> dict[str, Any]:
    """This machine as a recording's header records it (JSON-native); ``extra`` adds what a
    layer above knows (``policies.netmath.torch_platform``)."""
    return {**dict(_base()), "kernel": jit.active(), **extra}


ARITHMETIC_KEYS = ("machine", "cpu", "cpu_flags", "numpy", "numpy_simd", "blas", "numba",
                   "torch", "torch_cpu", "aten_cpu_capability")
"""The parts of a description that can change a driver's last bits (the Python version, the
system and the kernel path cannot: ``tests/herding/test_kernels.py`` holds the kernels to the
numpy code's bits)."""


def differences(recorded: dict[str, Any], here: dict[str, Any]) -> list[str]:
    """The ``ARITHMETIC_KEYS`` whose values differ between two platform descriptions (a key
    one of them lacks counts as differing when the other has it)."""
    return [k for k in ARITHMETIC_KEYS if recorded.get(k) != here.get(k)]
