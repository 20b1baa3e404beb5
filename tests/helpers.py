"""Helpers shared by the tests."""

from __future__ import annotations

import dataclasses
import importlib.util
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

from herding.config import TaskConfig
from herding.world import WorldState, reset

ROOT = Path(__file__).resolve().parents[1]
"""The project's checkout."""
DATA = ROOT / "tests" / "data"
"""The kept recordings and their maker (``tests/data/README.md``)."""


def place(config: TaskConfig, targets, herders=None, target_vel=None) -> WorldState:
    """A one-world state with targets (and herders) where a test wants them, at rest."""
    state = reset(config, [0])
    tp = np.asarray(targets, dtype=float)[None]
    changes = {"target_pos": tp, "target_vel": np.zeros_like(tp), "target_force": np.zeros_like(tp)}
    if target_vel is not None:
        changes["target_vel"] = np.asarray(target_vel, dtype=float)[None]
    if herders is not None:
        changes["herder_pos"] = np.asarray(herders, dtype=float)[None]
    return dataclasses.replace(state, **changes)


def assert_read_fails(read: Callable[[Path], Any], error: type[Exception], path: Path,
                      *words: str) -> str:
    """``read(path)`` raises ``error`` whose message names the file and every one of ``words``."""
    with pytest.raises(error) as err:
        read(path)
    message = str(err.value)
    assert str(path) in message
    for w in words:
        assert w in message, message
    return message


def load_benchmark(name: str) -> ModuleType:
    """The script ``benchmarks/NAME.py`` imported as a module (benchmarks/ is not a package)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
