"""Trained networks evaluated in portable arithmetic: the same bits on every machine.

torch evaluates a network in float32 with matrix products whose summation order depends on
the CPU (its BLAS and oneDNN pick kernels by the instruction set) and with a ``tanh`` that
differs between its vectorised code paths. ``PortableMLP`` evaluates the same weights in
float64 with numpy's element-wise operations only: each product x·w is one correctly rounded
multiplication, the products of a dot product are summed in a fixed pairwise tree (the same
tree for every machine and batch size), and the activations are ``herding.portable.tanh``. So
an agent's decision is the same, bit for bit, on any x86-64 or arm64 machine; it differs from
torch's float32 result by about 1e-7 (float32's rounding), which changes decisions only where
torch's would have been a near tie.

Cost (``benchmarks/decision_cost.py``, CPU time, side by side in one run, load 0.43 at the
start; ``benchmarks/results/decision_cost.txt``): on the compiled kernels (``herding.jit``,
each layer one loop, the same bits) a whole decision for one world (a co-play session) costs
about a fifth of SB3's ``predict`` path (0.18–0.28 × for TS, AD and E2E), and for 64 worlds at
once 2–3 × more, where torch calls one matrix product. On the numpy path a decision for one
world costs about what ``predict`` costs.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import json
import os
import platform
import subprocess
import sys
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any, cast

import numpy as np

from herding import portable
from herding.errors import InputError
from herding.jit import active, ensure, jit, on_warm_up

__all__ = ["ARITHMETICS", "PortableMLP", "dense", "describe_platform", "softmax"]

ARITHMETICS = ("native", "portable")
"""How a trained agent computes its decisions: ``native`` (torch's float32 network and numpy's
own elementary functions, as the machine dispatches them; what every recording made before
issue 19 used) or ``portable`` (``PortableMLP`` and ``herding.portable``: the same bits on any
machine)."""


def _pairwise_sum(terms: np.ndarray) -> np.ndarray:
    """Sum (B, K, J) over K in a fixed pairwise tree: (t0 + t1) + (t2 + t3), ...; an odd last
    term joins at the level where it is left over. Depends only on K."""
    while terms.shape[1] > 1:
        k = terms.shape[1]
        pairs = terms[:, 0:k - 1:2] + terms[:, 1:k:2]
        terms = np.concatenate([pairs, terms[:, k - 1:]], 1) if k % 2 else pairs
    return terms[:, 0]


def dense(x: np.ndarray, weight: np.ndarray, bias: np.ndarray) -> np.ndarray:
    """x (B, K) @ weight.T (J, K) + bias (J,), float64, in a fixed order: the products, their
    pairwise sum over K, then the bias."""
    products = x[:, :, None] * weight.T[None]  # (B, K, J), each correctly rounded
    return cast(np.ndarray, _pairwise_sum(products) + bias)


@jit
def _dense_layer(x: np.ndarray, weight_t: np.ndarray, bias: np.ndarray, tanh: bool,
                 out: np.ndarray, scratch: np.ndarray) -> None:
    """``dense`` (then ``herding.portable.tanh`` if ``tanh``) of x (B, K) into out (B, J),
    with weight_t the weight transposed (K, J): row by row, the same products summed over K
    in the same pairwise tree as ``_pairwise_sum``, every unit at once; scratch: a (≥ K, J)
    float64 workspace."""
    units = weight_t.shape[1]
    for i in range(x.shape[0]):
        n = x.shape[1]
        for k in range(n):
            for j in range(units):
                scratch[k, j] = x[i, k] * weight_t[k, j]
        while n > 1:
            m = n // 2
            for p in range(m):
                for j in range(units):
                    scratch[p, j] = scratch[2 * p, j] + scratch[2 * p + 1, j]
            if n % 2:
                for j in range(units):
                    scratch[m, j] = scratch[n - 1, j]
                m += 1
            n = m
        for j in range(units):
            value = scratch[0, j] + bias[j]
            out[i, j] = portable.tanh_scalar(value) if tanh else value


@on_warm_up
def _warm_dense() -> None:
    PortableMLP([(np.ones((2, 3)), np.zeros(2), "tanh"), (np.ones((1, 2)), np.zeros(1),
                 "identity")])(np.zeros((1, 3)))


class PortableMLP:
    """A stack of dense layers with tanh (or identity) activations, in portable float64.

    layers: (weight (J, K), bias (J,), activation 'tanh' or 'identity') in order; the arrays
    are copied as float64 (float32 weights convert exactly).
    """

    def __init__(self, layers: Sequence[tuple[np.ndarray, np.ndarray, str]]) -> None:
        self.layers: list[tuple[np.ndarray, np.ndarray, str]] = []
        for weight, bias, activation in layers:
            if activation not in ("tanh", "identity"):
                raise InputError(f"unsupported activation {activation!r}")
            w = np.array(weight, dtype=np.float64)
            b = np.array(bias, dtype=np.float64)
            if w.ndim != 2 or b.shape != (w.shape[0],) or 0 in w.shape:
                raise InputError(f"a layer needs weight (J, K) and bias (J,), J, K >= 1, got "
                                 f"{w.shape}, {b.shape}")
            if self.layers and self.layers[-1][0].shape[0] != w.shape[1]:
                raise InputError("consecutive layers do not fit together")
            self.layers.append((w, b, activation))
        self._transposed = [np.ascontiguousarray(w.T) for w, _, _ in self.layers]
        """Each layer's weight, (K, J) contiguous: what the compiled layer reads."""

    @property
    def inputs(self) -> int:
        """Values per input row."""
        return cast(int, self.layers[0][0].shape[1])

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """(B, inputs) → (B, outputs), float64. On the compiled kernels (``herding.jit``)
        each layer is one loop (``_dense_layer``, the same bits: a shipped agent's network
        for one world in about 60 µs instead of 600 µs), else numpy's ``dense`` and
        ``tanh``. A nan may come out with the other sign bit (numpy's own sign of a nan
        depends on the batch size); every other value is the same bits."""
        h = np.asarray(x, dtype=np.float64)
        if h.ndim != 2 or h.shape[1] != self.inputs:
            raise InputError(f"expected inputs of shape (B, {self.inputs}), got {h.shape}")
        if active() == "numba":
            ensure()
            h = np.ascontiguousarray(h)
            for (_, b, activation), w_t in zip(self.layers, self._transposed, strict=True):
                out = np.empty((h.shape[0], w_t.shape[1]))
                _dense_layer(h, w_t, b, activation == "tanh", out, np.empty(w_t.shape))
                h = out
            return h
        for w, b, activation in self.layers:
            h = dense(h, w, b)
            if activation == "tanh":
                h = portable.tanh(h)
        return h

    @classmethod
    def from_torch(cls, modules: Sequence[Any]) -> PortableMLP:
        """From torch modules in order (``Linear``, each optionally followed by ``Tanh``);
        ``ValueError`` for anything else (a network this class cannot evaluate exactly)."""
        import torch

        layers: list[tuple[np.ndarray, np.ndarray, str]] = []
        for m in modules:
            if isinstance(m, torch.nn.Linear):
                bias = (m.bias.detach().numpy() if m.bias is not None
                        else np.zeros(m.out_features))
                layers.append((m.weight.detach().numpy(), bias, "identity"))
            elif isinstance(m, torch.nn.Tanh) and layers and layers[-1][2] == "identity":
                w, b, _ = layers[-1]
                layers[-1] = (w, b, "tanh")
            elif isinstance(m, (torch.nn.Flatten, torch.nn.Identity)):
                continue
            else:
                raise InputError(f"no portable evaluation for {type(m).__name__}")
        if not layers:
            raise InputError("a network needs at least one Linear layer")
        return cls(layers)


def softmax(logits: np.ndarray) -> np.ndarray:
    """(B, n) probabilities from logits, portable: exp of the shifted logits, summed left to
    right."""
    z = portable.exp(logits - logits.max(1, keepdims=True))
    total = np.cumsum(z, 1)[:, -1:]  # an accumulation: strictly left to right
    return cast(np.ndarray, z / total)


def describe_platform() -> dict[str, Any]:
    """This machine as a recording's header records it: ``herding.machine.describe`` with
    torch's version and the CPU capability its kernels dispatch to (where torch is
    installed)."""
    from herding import machine

    return machine.describe(**_torch_platform())


TORCH_PLATFORM_CACHE_ENV = "HERDING_CACHE"
"""Where torch's platform description is kept between processes: this folder, else
``$XDG_CACHE_HOME/herding``, else ``~/.cache/herding``."""
_TORCH_PLATFORM_CODE = (
    "import json, os, torch; print(json.dumps({'torch': torch.__version__, "
    "'torch_cpu': torch.backends.cpu.get_cpu_capability(), "
    "'aten_cpu_capability': os.environ.get('ATEN_CPU_CAPABILITY', '')}))")
"""What a fresh interpreter runs to describe torch (the same as with torch imported)."""


@lru_cache(maxsize=1)
def _torch_platform() -> dict[str, str]:
    """torch's version, the CPU capability its kernels dispatch to and ``ATEN_CPU_CAPABILITY``.

    Importing torch takes seconds and holds the interpreter lock all the while; a server
    worker that did it for its first recording held up every trial it ran. So unless torch
    is imported already, the answer is read from a file kept for this torch, this setting of
    ``ATEN_CPU_CAPABILITY`` and this processor (``TORCH_PLATFORM_CACHE_ENV``), or else asked
    of a fresh interpreter (which waits without the lock) and kept there."""
    if importlib.util.find_spec("torch") is None:
        return {}
    if "torch" in sys.modules:
        return _torch_platform_here()
    from importlib.metadata import version

    key = hashlib.sha256(json.dumps([
        version("torch"), os.environ.get("ATEN_CPU_CAPABILITY", ""), sys.executable,
        _cpu_flags()]).encode()).hexdigest()[:16]
    folder = Path(os.environ.get(TORCH_PLATFORM_CACHE_ENV)
                  or Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "herding")
    kept = folder / f"torch-platform-{key}.json"
    with contextlib.suppress(OSError, ValueError):
        found = json.loads(kept.read_text())
        if isinstance(found, dict) and set(found) == {"torch", "torch_cpu",
                                                      "aten_cpu_capability"}:
            return {k: str(v) for k, v in found.items()}
    try:
        done = subprocess.run([sys.executable, "-c", _TORCH_PLATFORM_CODE], capture_output=True,
                              text=True, timeout=300, check=True)
        out = {k: str(v) for k, v in json.loads(done.stdout.strip().splitlines()[-1]).items()}
    except (OSError, ValueError, IndexError, subprocess.SubprocessError):
        return _torch_platform_here()
    with contextlib.suppress(OSError):
        folder.mkdir(parents=True, exist_ok=True)
        partial = kept.with_name(f"{kept.name}.{os.getpid()}.partial")
        partial.write_text(json.dumps(out))
        partial.replace(kept)
    return out


def _torch_platform_here() -> dict[str, str]:
    import torch

    return {"torch": torch.__version__, "torch_cpu": torch.backends.cpu.get_cpu_capability(),
            "aten_cpu_capability": os.environ.get("ATEN_CPU_CAPABILITY", "")}


def _cpu_flags() -> str:
    """The processor's model and feature flags (Linux), else what ``platform`` says of it."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                return line
    return platform.processor() or platform.machine()
