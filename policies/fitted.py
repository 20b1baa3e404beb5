"""Herder models fitted to human trials (``herding fit``): the model file and its loading.

A fitted model is a JSON file naming the model it parameterises and every parameter::

    {"format": "herding-fitted-herder", "version": 1, "model": "dpmp-coc",
     "cube": "product", "params": {"b_r": ..., ...}}

with a card beside it (``NAME.card.json``: the trials it was fitted on, the loss, the seeds,
the wall time, the held-out score, the file's sha256). ``trained/human-fit.json`` is the
shipped one, registered as ``human-fit``; ``ts-fit`` is the shipped TS network deciding and
the fitted DPMP moving. A controller loaded from a file describes itself by the registry
name and the file's sha256, so a recording names it and a re-run can check it is the same.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import fields
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from herding.config import TaskConfig
from herding.errors import InputError
from herding.world import WorldState
from policies.dpmp import DPMP, DPMPCOC, DPMPParams

if TYPE_CHECKING:
    from policies.hybrid import HybridController, TargetSelection

__all__ = ["FORMAT", "SHIPPED", "FittedError", "load_fitted", "read_model", "ts_fit",
           "write_model"]

FORMAT = "herding-fitted-herder"
VERSION = 1
SHIPPED = Path(str(resources.files("trained"))) / "human-fit.json"
"""The shipped fit (package data of ``trained``, as ``policies.hybrid.trained_dir()``)."""
MODELS: dict[str, type[DPMP]] = {"dpmp": DPMP, "dpmp-coc": DPMPCOC}


class FittedError(InputError):
    """A fitted model file is missing, unreadable or not a fitted herder."""


def model_document(model: str, params: dict[str, Any], cube: str = "product") -> dict[str, Any]:
    """The JSON document of a fitted model (checked like a file read back)."""
    doc = {"format": FORMAT, "version": VERSION, "model": model, "cube": cube,
           "params": dict(params)}
    _check(doc, "the model")
    return doc


def write_model(path: Path, doc: dict[str, Any]) -> str:
    """Write a model document; returns the file's sha256."""
    text = json.dumps(doc, indent=2, sort_keys=True) + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(text)
    tmp.replace(path)
    return hashlib.sha256(text.encode()).hexdigest()


def _check(doc: Any, where: str) -> None:
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise FittedError(f"{where}: not a fitted herder (format {FORMAT!r})")
    if doc.get("version") != VERSION:
        raise FittedError(f"{where}: version {doc.get('version')!r}, this code reads {VERSION}")
    if doc.get("model") not in MODELS:
        raise FittedError(f"{where}: unknown model {doc.get('model')!r}; one of {list(MODELS)}")
    params = doc.get("params")
    known = {f.name for f in fields(DPMPParams)}
    if not isinstance(params, dict) or set(params) - known:
        raise FittedError(f"{where}: params must be DPMP parameters, got "
                          f"{sorted(set(params or {}) - known)}")
    if doc["model"] == "dpmp-coc" and doc.get("cube") not in DPMPCOC.CUBES:
        raise FittedError(f"{where}: cube must be one of {DPMPCOC.CUBES}")


def read_model(path: str | Path) -> tuple[dict[str, Any], str]:
    """(document, sha256) of a fitted model file; FittedError names what is wrong."""
    p = Path(path)
    try:
        raw = p.read_bytes()
        doc = json.loads(raw)
    except (OSError, json.JSONDecodeError) as err:
        raise FittedError(f"{p}: cannot read a fitted model ({err})") from None
    _check(doc, str(p))
    return doc, hashlib.sha256(raw).hexdigest()


def _build(doc: dict[str, Any], overrides: dict[str, Any], select: Any = None) -> DPMP:
    params = {**doc["params"], **overrides}
    if doc["model"] == "dpmp-coc":
        return DPMPCOC(select=select, cube=doc["cube"], **params)
    return DPMP(select=select, **params)


def load_fitted(path: str | Path = SHIPPED, name: str = "human-fit",
                **overrides: Any) -> DPMP:
    """The fitted herder of a model file, named ``name`` (its recordings say so), with any
    parameter ``overrides`` on top."""
    doc, sha = read_model(path)
    ctrl = _build(doc, overrides)
    ctrl.name = name
    base = ctrl.describe

    def describe() -> dict[str, Any]:
        return {**base(), "name": name, "path": None if Path(path) == SHIPPED else str(path),
                "sha256": sha, "model": doc["model"]}

    ctrl.describe = describe  # type: ignore[method-assign]
    return ctrl


def ts_fit(path: str | Path = SHIPPED, **overrides: Any) -> HybridController:
    """The shipped TS network choosing the target every 0.3 s, the fitted DPMP moving.
    ``overrides``: the network's options (``policies.hybrid.OPTIONS``: its decision rule,
    start delay, arithmetic) and DPMP parameters on top of the fitted ones."""
    from policies.hybrid import OPTIONS, HybridController

    doc, sha = read_model(path)
    options = {k: overrides.pop(k) for k in OPTIONS if k in overrides}
    hybrid = HybridController.load("ts", **options)
    hybrid.name = "ts-fit"
    reset = hybrid.reset

    def fitted_reset(state: WorldState, config: TaskConfig, herder: int,
                     mask: np.ndarray | None = None) -> None:
        fresh = hybrid.model is None or mask is None or hybrid._next.shape[0] != state.batch
        reset(state, config, herder, mask)
        model = cast("TargetSelection | None", hybrid.model)  # a TS network's
        if fresh and model is not None:
            mover = _build(doc, {"arithmetic": hybrid.arithmetic, **overrides},
                           select=lambda s, c, h, look: model.choice)
            mover.reset(state, config, herder)
            model.mover = mover

    base = hybrid.describe

    def describe() -> dict[str, Any]:
        return {**base(), "name": "ts-fit", "mover": {"model": doc["model"], "sha256": sha}}

    hybrid.reset = fitted_reset  # type: ignore[method-assign]
    hybrid.describe = describe  # type: ignore[method-assign]
    return hybrid
