"""Fixtures of the driving example's tests: a tiny preset and its splits, rendered once per session."""

from __future__ import annotations

import pytest

from examples.driving.data.samples import generate_split
from examples.driving.training.config import get_preset

from ..conftest import import_extra


@pytest.fixture(autouse=True)
def _examples_extra():
    """The example's commands need the ``examples`` extra (tqdm, scikit-learn, matplotlib)."""
    for module in ("tqdm", "sklearn", "matplotlib"):
        import_extra(module, "examples")


@pytest.fixture(scope="session")
def preset():
    """The tiny preset with two 2-minute drives per split and a short run (every cause occurs)."""
    return get_preset("tiny").replace(train_drives=2, val_drives=1, test_drives=2, steps=4, batch_size=4)


@pytest.fixture(scope="session")
def train_data(preset):
    return generate_split(preset.world.config(), "train", preset.training.train_drives, preset.world.context)


@pytest.fixture(scope="session")
def test_data(preset):
    return generate_split(preset.world.config(), "test", preset.evaluation.test_drives, preset.world.context)
