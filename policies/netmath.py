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

Cost (``benchmarks/decision_cost.py``, CPU time, taken on a loaded machine): for one world
(a co-play session) a whole decision costs about what SB3's ``predict`` path costs (0.7–1.0 ×);
for 64 worlds at once about 5 × more (the products are a (64, 128, 128) array, where torch
calls one matrix product).
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Sequence
from functools import lru_cache
from typing import Any, cast

import numpy as np

from herding import portable
from herding.errors import InputError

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
            if w.ndim != 2 or b.shape != (w.shape[0],):
                raise InputError(f"a layer needs weight (J, K) and bias (J,), got {w.shape}, "
                                 f"{b.shape}")
            if self.layers and self.layers[-1][0].shape[0] != w.shape[1]:
                raise InputError("consecutive layers do not fit together")
            self.layers.append((w, b, activation))

    @property
    def inputs(self) -> int:
        """Values per input row."""
        return cast(int, self.layers[0][0].shape[1])

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """(B, inputs) → (B, outputs), float64."""
        h = np.asarray(x, dtype=np.float64)
        if h.ndim != 2 or h.shape[1] != self.inputs:
            raise InputError(f"expected inputs of shape (B, {self.inputs}), got {h.shape}")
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


@lru_cache(maxsize=1)
def _torch_platform() -> dict[str, str]:
    if importlib.util.find_spec("torch") is None:
        return {}
    import torch

    return {"torch": torch.__version__, "torch_cpu": torch.backends.cpu.get_cpu_capability(),
            "aten_cpu_capability": os.environ.get("ATEN_CPU_CAPABILITY", "")}
