"""Shared fixtures: where ../shared/data is, and a skip marker for tests that need it."""

from __future__ import annotations

import os
import sys
import warnings
from pathlib import Path

import pytest

# One BLAS/OpenMP thread per test process, set before NumPy loads OpenBLAS (unless the
# caller's environment says otherwise), as affinetrack.batch does for its pool workers:
# xdist's workers (one per core) are the parallelism. OpenBLAS's threads spin while they
# wait, so on a busy 2-core machine each extra thread stalls the other worker: measured on
# test_evaluate.py::test_cmu_hotel_reference_tracks (its SVDs), 0.16-0.21 s with one
# thread against 24.6-28.8 s with the default two, while another process used one core.
# The subprocesses the tests start (pools, Ray, `python -m affinetrack`) inherit it.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
if "numpy" in sys.modules:  # a plugin loaded it first: the variables come too late
    warnings.warn(
        "NumPy was imported before tests/conftest.py set one BLAS thread per "
        "process; set OPENBLAS_NUM_THREADS=1 for a faster suite",
        stacklevel=1,
    )

import numpy as np  # noqa: E402
from hypothesis import settings  # noqa: E402

# The property tests draw the same examples on every run (derandomize), so the suite, and
# CI, pass or fail on the code alone; `make test-explore` (HYPOTHESIS_PROFILE=explore)
# draws fresh ones each run to search further. A failure found exploring becomes a
# directed test (e.g. test_tracker.py's off-the-frame search).
settings.register_profile("repeatable", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))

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
