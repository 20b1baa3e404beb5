"""A human proxy: behaviour cloning of expert herders (as the Overcooked-AI work built its
human models).

**Data.** Every frame k of every expert trial (``herding.humans.read_human_dir``; pairs whose
drivers are both ``human_expert``), both herders. The input is TS's observation of the herder
(``herding.envs.observation.observe``: itself, its partner, the targets, own frame), scaled by
the bounds of the task the proxy will play (``TASK``, the lab-2020 preset, 1 m/s per axis) as
the hybrids scale theirs. Velocities are not recorded: each is the backward difference of the
positions over one frame, clipped to the task's limit per axis. The output is the herder's
velocity over the next ``LOOKAHEAD_FRAMES`` frames (0.1 s; [inferred]: frame-to-frame pen
motion is noisy), in its own frame, clipped to the limit per axis and divided by it: [−1, 1]².
``demonstrations`` also takes other windows for the input velocities and the cloned one, and
``fit_network`` input noise: ``benchmarks/proxy_variants.py`` measures those and other variants
(none herds; README, "The human proxy").

**Model.** An MLP (``HIDDEN`` × ``LAYERS``, tanh hidden units, tanh output), trained with Adam on
the mean squared error for ``epochs`` passes in shuffled minibatches, from ``seed``. The last
``VALIDATION_TRIALS`` expert trials (in file-name order) are held out: their loss is in the card.

**Play.** ``HumanProxy`` is an ordinary controller: every frame it reads the observation and
sets the velocity (own frame × the limit, rotated to the world), no start delay.
Saved as ``NAME.pt`` (weights and shape, read with ``weights_only``) and its card
``NAME.card.json`` (the trials used, the losses, the settings, the file's SHA-256).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np

from herding.config import TaskConfig, preset
from herding.envs.observation import observation_bounds, observe
from herding.errors import InputError
from herding.files import atomic_write, atomic_write_json
from herding.frames import SIGN, own_frame
from herding.humans import human_group
from herding.record import Trial
from herding.world import WorldState

__all__ = ["HIDDEN", "LAYERS", "LOOKAHEAD_FRAMES", "TASK", "HumanProxy", "demonstrations",
           "fit_network", "human_proxy", "train_proxy"]

TASK = "lab-2020"
"""The preset the proxy plays and whose bounds scale its observations."""
LOOKAHEAD_FRAMES = 5
"""The cloned velocity is the mean over this many frames ahead (0.1 s at 50 Hz). [inferred]"""
HIDDEN = 128
LAYERS = 2
VALIDATION_TRIALS = 2
"""Expert trials held out (the last in file-name order) for the validation loss."""


def _backward(pos: np.ndarray, frames: int, dt: float) -> np.ndarray:
    """Velocity (m/s) of every frame over the ``frames`` frames before it (fewer at the start,
    the first frame at rest), from positions (n, ..., 2) in m sampled every ``dt`` s."""
    past = np.concatenate([np.repeat(pos[:1], frames, 0), pos[:-frames]])
    span = np.minimum(np.arange(len(pos)), frames).reshape((-1,) + (1,) * (pos.ndim - 1))
    return cast(np.ndarray, (pos - past) / (np.maximum(span, 1) * dt))


def _state(trial: Trial, config: TaskConfig, velocity_window: int = 1) -> WorldState:
    """Every frame of a human trial as one world of a batch, velocities from positions: the
    backward difference over ``velocity_window`` frames, herders' clipped to the limit."""
    dt = float(np.median(np.diff(trial.time_s))) if trial.frames > 1 else config.dt
    hp, tp = trial.herder_pos, trial.target_pos
    hv = np.clip(_backward(hp, velocity_window, dt), -config.herder_max_speed,
                 config.herder_max_speed)
    tv = _backward(tp, velocity_window, dt)
    n = trial.frames
    return WorldState(target_pos=tp, target_vel=tv, target_force=np.zeros_like(tp),
                      herder_pos=hp, herder_vel=hv, frame=np.arange(n),
                      hold=np.zeros(n, np.int64), success_frame=np.full(n, -1),
                      done=np.zeros(n, bool), seed=np.zeros(n, np.uint64))


def demonstrations(trials: Sequence[Trial], config: TaskConfig,
                   lookahead: int = LOOKAHEAD_FRAMES,
                   velocity_window: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(inputs (N, 4 · (2 + T)) scaled to ±1, targets (N, 2) in [−1, 1]) from every frame
    with ``lookahead`` frames after it (the cloned velocity's mean), both herders of every
    trial; the inputs' velocities over ``velocity_window`` frames back (1: frame to frame, what
    the shipped proxy uses)."""
    high = observation_bounds(config)[1]
    xs, ys = [], []
    for trial in trials:
        if trial.frames <= lookahead:
            continue
        state = _state(trial, config, velocity_window)
        dt = float(np.median(np.diff(trial.time_s)))
        ahead = trial.herder_pos[lookahead:] - trial.herder_pos[:-lookahead]
        vel = ahead / (lookahead * dt)  # (n − L, 2, 2), world frame
        keep = trial.frames - lookahead
        for h in (0, 1):
            xs.append((observe(state, config, h) / high)[:keep])
            v = own_frame(vel[:, h], h) / config.herder_max_speed
            ys.append(np.clip(v, -1.0, 1.0))
    if not xs:
        raise InputError("no trial long enough to learn from")
    return np.concatenate(xs).astype(np.float32), np.concatenate(ys).astype(np.float32)


def _network(inputs: int, hidden: int = HIDDEN, layers: int = LAYERS) -> Any:
    import torch

    mods: list[Any] = []
    width = inputs
    for _ in range(layers):
        mods += [torch.nn.Linear(width, hidden), torch.nn.Tanh()]
        width = hidden
    mods += [torch.nn.Linear(width, 2), torch.nn.Tanh()]
    return torch.nn.Sequential(*mods)


def _sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def fit_network(x: np.ndarray, y: np.ndarray, xv: np.ndarray, yv: np.ndarray, epochs: int,
                seed: int, log: Callable[[str], None] = print,
                input_noise: float = 0.0) -> tuple[Any, list[dict[str, Any]]]:
    """An MLP fitted to (x, y), validated on (xv, yv) after every epoch: the network and the
    history (epoch, train and validation MSE). ``input_noise``:
    the standard deviation of Gaussian noise added to every scaled training input (0 for the
    shipped proxy)."""
    import torch

    torch.manual_seed(seed)
    net = _network(x.shape[1])
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    xt, yt = torch.as_tensor(x), torch.as_tensor(y)
    xvt, yvt = torch.as_tensor(xv), torch.as_tensor(yv)
    gen = torch.Generator().manual_seed(seed)
    history = []
    for epoch in range(epochs):
        perm = torch.randperm(len(xt), generator=gen)
        total = 0.0
        for i in range(0, len(xt), 512):
            idx = perm[i:i + 512]
            xb = xt[idx]
            if input_noise:
                xb = xb + input_noise * torch.randn(xb.shape, generator=gen)
            loss = ((net(xb) - yt[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        with torch.no_grad():
            val = float(((net(xvt) - yvt) ** 2).mean())
        history.append({"epoch": epoch + 1, "train_mse": total / len(xt), "validation_mse": val})
        log(f"human proxy: epoch {epoch + 1}/{epochs}, train mse {total / len(xt):.4f}, "
            f"validation mse {val:.4f}")
    return net, history


def train_proxy(humans: Sequence[Trial], out: Path, name: str = "human-proxy", epochs: int = 30,
                seed: int = 0, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Clone the expert trials among ``humans``; writes ``out/NAME.pt`` and its card, returns
    the card."""
    import torch

    experts = sorted((t for t in humans if human_group(t) == "expert"),
                     key=lambda t: str(t.meta.get("file")))
    if len(experts) <= VALIDATION_TRIALS:
        raise InputError(f"{len(experts)} expert trials: need more than {VALIDATION_TRIALS} "
                         "(some are held out for validation)")
    config = preset(TASK, n_targets=experts[0].target_pos.shape[1])
    fit, held = experts[:-VALIDATION_TRIALS], experts[-VALIDATION_TRIALS:]
    x, y = demonstrations(fit, config)
    xv, yv = demonstrations(held, config)
    t0 = time.perf_counter()
    net, history = fit_network(x, y, xv, yv, epochs, seed, log)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.pt"
    blob = {"state_dict": net.state_dict(), "inputs": int(x.shape[1]), "hidden": HIDDEN,
            "layers": LAYERS}
    atomic_write(path, lambda tmp: torch.save(blob, tmp))
    card = {
        "method": "human-proxy", "task": TASK, "n_targets": config.n_targets,
        "trials_fitted": [str(t.meta.get("file")) for t in fit],
        "trials_validation": [str(t.meta.get("file")) for t in held],
        "samples": {"fitted": len(x), "validation": len(xv)},
        "lookahead_frames": LOOKAHEAD_FRAMES, "hidden": HIDDEN, "layers": LAYERS,
        "epochs": epochs, "seed": seed, "learning_rate": 1e-3, "batch_size": 512,
        "history": history, "wall_time_s": round(time.perf_counter() - t0, 1),
        "versions": {"torch": torch.__version__, "numpy": np.__version__},
        "sha256": _sha256(path),
    }
    atomic_write_json(path.with_suffix(".card.json"), card)
    return card


class HumanProxy:
    """The cloned expert as a controller: every frame, the network's velocity."""

    def __init__(self, net: Any, card: dict[str, Any], path: Path, name: str) -> None:
        self.net, self.card, self.path, self.name = net, card, path, name

    @classmethod
    def load(cls, path: Path, name: str | None = None) -> HumanProxy:
        """Read ``path`` (.pt) and check it against its card (``NAME.card.json``)."""
        import torch

        card_file = path.with_suffix(".card.json")
        if not path.exists() or not card_file.exists():
            raise InputError(f"{path}: the model or its card {card_file.name} is missing")
        card = json.loads(card_file.read_text())
        if card.get("sha256") != _sha256(path):
            raise InputError(f"{card_file}: the card does not match {path.name} (sha256)")
        blob = torch.load(path, weights_only=True)
        net = _network(blob["inputs"], blob["hidden"], blob["layers"])
        net.load_state_dict(blob["state_dict"])
        net.eval()
        return cls(net, card, path, name or path.stem)

    def describe(self) -> dict[str, Any]:
        """Name, file and SHA-256, for recordings and summaries (a re-run rebuilds it by
        name: ``path`` names model zips only)."""
        return {"name": self.name, "file": str(self.path), "sha256": self.card["sha256"]}

    def reset(self, state: WorldState, config: TaskConfig, herder: int,
              mask: np.ndarray | None = None) -> None:
        """Nothing to remember; the task must have the proxy's target count."""
        if config.n_targets != self.card["n_targets"]:
            raise InputError(f"{self.name} was cloned with {self.card['n_targets']} targets, "
                             f"the task has {config.n_targets}")

    def act(self, state: WorldState, config: TaskConfig, herder: int) -> np.ndarray:
        """(B, 2) velocity, m/s, world frame."""
        import torch

        obs = observe(state, config, herder) / observation_bounds(config)[1]
        with torch.no_grad():
            a = self.net(torch.as_tensor(obs)).numpy().astype(np.float64)
        return cast(np.ndarray, a * config.herder_max_speed * SIGN[herder])


def human_proxy(**params: Any) -> HumanProxy:
    """The shipped proxy, ``trained/human-proxy.pt`` (takes no parameters)."""
    from policies.hybrid import trained_dir

    if params:
        raise TypeError("human-proxy takes no parameters")
    return HumanProxy.load(trained_dir() / "human-proxy.pt", "human-proxy")
