"""Shared fixtures: where ../shared/data is, and a skip marker for tests that need it."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

DATA = Path(
    os.environ.get("AFFINETRACK_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
)


def need_data(*subdirs: str):
    """Skip (with the path in the message) when a ../shared/data folder is absent."""
    missing = [s for s in subdirs if not (DATA / s).exists()]
    return pytest.mark.skipif(
        bool(missing),
        reason=f"shared data {missing} not found under {DATA} (set AFFINETRACK_DATA)",
    )


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
