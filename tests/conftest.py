"""Shared test fixtures."""

from __future__ import annotations

import pytest

from herding.config import TaskConfig, preset


@pytest.fixture
def paper() -> TaskConfig:
    """The paper's preset."""
    return preset("paper")
