"""The actor of a Stable-Baselines3 PPO model zip, read without torch or SB3.

Importing torch and SB3 and building the PPO object takes about 5 s of a quiet core (over
20 s on a loaded one) for each process that loads an agent: every server worker, its
restart, every command-line run. Deciding in portable arithmetic needs none of it, only the
actor's weights, so ``read_actor`` reads them from the zip itself: ``data`` (JSON: the
policy's keyword arguments and spaces) and ``policy.pth`` (torch's zip format: a pickle of
the state dict whose tensors point at raw little-endian float32 storages).

The pickle is read by an unpickler that builds nothing but an ``OrderedDict`` of numpy
arrays: it resolves only ``collections.OrderedDict``, ``torch._utils._rebuild_tensor_v2`` and
``torch.FloatStorage`` and refuses every other global, so a model file cannot run code here.

Only the network SB3's ``MlpPolicy`` builds by default is read: ``net_arch`` and
``log_std_init`` as the only keyword arguments (tanh activations, no shared layers, no state-
dependent exploration). Anything else raises ``Unsupported``; the caller then loads the model
with SB3 as before. The weights are the stored float32 values, exactly.
"""

from __future__ import annotations

import io
import json
import pickle
import zipfile
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from policies.netmath import PortableMLP

KWARGS = frozenset({"net_arch", "log_std_init"})
"""The policy keyword arguments whose network ``read_actor`` knows (SB3's defaults else)."""


class Unsupported(ValueError):
    """A model zip this reader does not read (another layout or network): load it with SB3."""


@dataclass(frozen=True)
class Actor:
    """A trained policy's actor: ``net`` maps (B, observations) to the action logits (TS) or
    means (AD, E2E); ``log_std``: (n,) the Gaussian's log standard deviations, or None for a
    discrete action."""

    net: PortableMLP
    log_std: np.ndarray | None
    observations: int


def _rebuild(storage: np.ndarray, offset: int, size: tuple[int, ...],
             stride: tuple[int, ...], *_: Any) -> np.ndarray:
    """torch's ``_rebuild_tensor_v2``, as a numpy array copied out of its storage."""
    count = int(np.prod(size)) if size else 1
    if count == 0:
        return np.zeros(size, dtype=storage.dtype)
    last = offset + sum((n - 1) * s for n, s in zip(size, stride, strict=True))
    if offset < 0 or last >= storage.size:
        raise Unsupported("a tensor reaches past its storage")
    view = np.lib.stride_tricks.as_strided(storage[offset:], size,
                                           [s * storage.itemsize for s in stride])
    return np.array(view)


class _FloatStorage:
    """Stands for ``torch.FloatStorage`` in the pickle (a name, never instantiated)."""


class _StateDict(pickle.Unpickler):
    """Unpickles a torch state dict from the files of its zip archive, into numpy arrays."""

    def __init__(self, archive: zipfile.ZipFile, prefix: str) -> None:
        super().__init__(io.BytesIO(archive.read(f"{prefix}data.pkl")))
        self.archive = archive
        self.prefix = prefix

    def find_class(self, module: str, name: str) -> Any:
        allowed = {("collections", "OrderedDict"): OrderedDict,
                   ("torch._utils", "_rebuild_tensor_v2"): _rebuild,
                   ("torch", "FloatStorage"): _FloatStorage}
        if (module, name) not in allowed:
            raise Unsupported(f"the state dict holds {module}.{name}")
        return allowed[(module, name)]

    def persistent_load(self, pid: Any) -> np.ndarray:
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage"
                and pid[1] is _FloatStorage):
            raise Unsupported(f"a storage of another kind: {pid!r:.80}")
        raw = self.archive.read(f"{self.prefix}data/{pid[2]}")
        values = np.frombuffer(raw, dtype="<f4")
        if values.size != int(pid[4]):
            raise Unsupported("a storage of another size than it says")
        return values


def state_dict(pth: bytes) -> dict[str, np.ndarray]:
    """The arrays of a state dict that ``torch.save`` wrote (its zip format, little-endian
    float32 tensors only)."""
    with zipfile.ZipFile(io.BytesIO(pth)) as archive:
        names = archive.namelist()
        pickles = [n for n in names if n.endswith("/data.pkl")]
        if len(pickles) != 1:
            raise Unsupported("not torch's zip format")
        prefix = pickles[0].removesuffix("data.pkl")
        if f"{prefix}byteorder" in names and archive.read(f"{prefix}byteorder") != b"little":
            raise Unsupported("big-endian tensors")
        out = _StateDict(archive, prefix).load()
    if not isinstance(out, dict) or not all(isinstance(v, np.ndarray) for v in out.values()):
        raise Unsupported("not a state dict of tensors")
    return dict(out)


def read_actor(path: Path) -> Actor:
    """The actor of the SB3 PPO zip at ``path``. ``Unsupported`` for a layout or a network
    this module does not read; ``OSError``, ``zipfile.BadZipFile`` or ``KeyError`` for a
    file that is not a readable model zip."""
    with zipfile.ZipFile(path) as z:
        data = json.loads(z.read("data"))
        weights = state_dict(z.read("policy.pth"))
    kwargs = data.get("policy_kwargs") or {}
    if not isinstance(kwargs, dict) or set(kwargs) - KWARGS or data.get("use_sde"):
        raise Unsupported(f"policy arguments {sorted(kwargs)} beyond {sorted(KWARGS)}")
    hidden = sorted(int(k.split(".")[2]) for k in weights
                    if k.startswith("mlp_extractor.policy_net.") and k.endswith(".weight"))
    if hidden != list(range(0, 2 * len(hidden), 2)):  # Linear, Tanh, Linear, Tanh, ...
        raise Unsupported("not the default MLP's layers")
    layers = [(weights[f"mlp_extractor.policy_net.{i}.weight"],
               weights[f"mlp_extractor.policy_net.{i}.bias"], "tanh") for i in hidden]
    layers.append((weights["action_net.weight"], weights["action_net.bias"], "identity"))
    try:
        net = PortableMLP(layers)
    except ValueError as err:
        raise Unsupported(str(err)) from None
    shape = (data.get("observation_space") or {}).get("_shape")
    if shape != [net.inputs]:
        raise Unsupported(f"observations {shape} but a network reading {net.inputs}")
    log_std = weights.get("log_std")
    return Actor(net, None if log_std is None else log_std.astype(np.float64), net.inputs)
