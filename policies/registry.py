"""Herder models by name. A new partner is one new class plus one line in ``REGISTRY``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from herding.drivers import Controller, StillController
from policies.dpmp import DPMP, DPMPCOC

__all__ = ["REGISTRY", "make", "names"]

REGISTRY: dict[str, Callable[..., Controller]] = {
    "dpmp": DPMP,
    "dpmp-coc": DPMPCOC,
    "still": StillController,
}


def names() -> list[str]:
    """The registered controller names."""
    return sorted(REGISTRY)


def make(name: str, **params: Any) -> Controller:
    """A new controller by registry name; unknown names raise ValueError listing the known."""
    try:
        factory = REGISTRY[name]
    except KeyError:
        known = ", ".join(names())
        raise ValueError(f"unknown controller {name!r}; choose one of {known}") from None
    return factory(**params)
