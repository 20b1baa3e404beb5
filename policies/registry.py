"""Herder models by name. A new partner is one new class plus one line in ``REGISTRY``.

``ts`` and ``ad`` are the shipped hybrid agents (trained/ts.zip, trained/ad.zip); a path to any
trained model zip (with its card beside it) works as a name too. ``human-fit`` is the DPMP
fitted to the experts' trials (trained/human-fit.json, ``herding fit``); ``ts-fit`` the TS
network deciding with the fitted DPMP moving.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from herding.drivers import Controller, StillController
from policies.dpmp import DPMP, DPMPCOC

__all__ = ["REGISTRY", "make", "make_described", "names"]


def _hybrid(method: str) -> Callable[..., Controller]:
    def load(**params: Any) -> Controller:
        from policies.hybrid import HybridController

        if params:
            raise TypeError(f"{method} takes no parameters")
        return HybridController.load(method)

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

        if params:
            raise TypeError(f"{name} takes no parameters")
        return HybridController.load(name)
    try:
        factory = REGISTRY[name]
    except KeyError:
        known = ", ".join(names())
        raise ValueError(
            f"unknown controller {name!r}; choose one of {known}, or a path to a model .zip"
        ) from None
    return factory(**params)


def make_described(described: dict[str, Any]) -> Controller:
    """The controller a recording's driver description names: by its path or registry name,
    with the description's choices that change its arithmetic (``dpmp-coc``'s ``cube``; a
    description without one was made with 'power'). What a re-run of a recording needs if a
    model's default arithmetic ever changes."""
    name = described.get("path") or described["name"]
    if name == "dpmp-coc":
        return make(name, cube=described.get("cube", "power"))
    return make(name)
