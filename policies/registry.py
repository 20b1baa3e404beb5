"""Herder models by name. A new partner is one new class plus one line in ``REGISTRY``.

``ts``, ``ad`` and ``e2e`` are the shipped trained agents (trained/NAME.zip), deciding by
argmax; ``ts-sampled``, ``ad-sampled`` and ``e2e-sampled`` are the same networks sampling their
actions (``policies.hybrid``). A path to any trained model zip (with its card beside it) works as
a name too. Trained agents take the parameters ``decision``, ``delay_min_s`` and ``delay_max_s``.
``human-fit`` is the DPMP fitted to the experts' trials (trained/human-fit.json, ``herding
fit``); ``ts-fit`` the TS network deciding with the fitted DPMP moving. ``human-proxy`` is the
expert herders cloned (trained/human-proxy.pt, ``herding train human-proxy``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from herding.drivers import Controller, StillController
from herding.errors import InputError
from policies.dpmp import DPMP, DPMPCOC
from policies.proxy import human_proxy

__all__ = ["REGISTRY", "make", "make_described", "names"]


def _hybrid(method: str, decision: str = "argmax") -> Callable[..., Controller]:
    def load(**params: Any) -> Controller:
        from policies.hybrid import HybridController

        return HybridController.load(method, **{"decision": decision, **params})

    return load


def _fitted(name: str) -> Callable[..., Controller]:
    """The shipped fit to the experts (trained/human-fit.json; ``herding fit``)."""

    def load(**params: Any) -> Controller:
        from policies import fitted

        if name == "ts-fit":
            return fitted.ts_fit(**params)
        return fitted.load_fitted(**params)

    return load


REGISTRY: dict[str, Callable[..., Controller]] = {
    "dpmp": DPMP,
    "dpmp-coc": DPMPCOC,
    "still": StillController,
    "ts": _hybrid("ts"),
    "ad": _hybrid("ad"),
    "e2e": _hybrid("e2e"),
    "ts-sampled": _hybrid("ts", "sampled"),
    "ad-sampled": _hybrid("ad", "sampled"),
    "e2e-sampled": _hybrid("e2e", "sampled"),
    "human-proxy": human_proxy,
    "human-fit": _fitted("human-fit"),
    "ts-fit": _fitted("ts-fit"),
}


def names() -> list[str]:
    """The registered controller names."""
    return sorted(REGISTRY)


def is_model_path(name: str) -> bool:
    """Whether ``name`` names a model zip rather than a registered controller."""
    return name.endswith(".zip") or Path(name).suffix == ".zip"


def make(name: str, **params: Any) -> Controller:
    """A new controller by registry name or model-zip path; unknown names raise ValueError."""
    if is_model_path(name):
        from policies.hybrid import HybridController

        return HybridController.load(name, **params)
    try:
        factory = REGISTRY[name]
    except KeyError:
        known = ", ".join(names())
        raise InputError(
            f"unknown controller {name!r}; choose one of {known}, or a path to a model .zip"
        ) from None
    return factory(**params)


def make_described(described: dict[str, Any]) -> Controller:
    """The controller a recording's driver description names: by its registry name where it
    has one (``ts-fit`` carries the path of the network it wraps), else by its model's path,
    with the description's choices that change its arithmetic (a DPMP's ``arithmetic``, absent
    before issue 19: native; ``dpmp-coc``'s ``cube``, absent: 'power') and a trained network's
    decision rule, start delay and arithmetic (``policies.hybrid.recorded_params``). What a
    re-run of a recording needs if a model's default arithmetic ever changes."""
    name = described["name"]
    path = described.get("path")
    if name not in REGISTRY or (path and Path(path).stem == name):
        name = path or name  # a network loaded from its file (a shipped one, or any zip)
    if "method" in described:  # a trained network: its decision rule, delay, arithmetic
        from policies.hybrid import recorded_params

        return make(name, **recorded_params(described))
    if name in ("dpmp", "dpmp-coc", "human-fit"):  # a DPMP: where its angles come from
        arithmetic = {"arithmetic": described.get("arithmetic", "native")}
        if name == "dpmp-coc":
            return make(name, cube=described.get("cube", "power"), **arithmetic)
        return make(name, **arithmetic)
    return make(name)
