"""The corner budget: no frame reports more than `max_corners` observed tracks.

Births stop at the budget, but tracks unseen for a frame (whose places births took) used to
come back over it: the scene family's dense/static seed 1 at `max_corners` 60 reported up to
93 observed tracks a frame (first over at frame 3; a scratch count of matched + forced +
new per frame), at 300 up to 328, and cmu_hotel under the textured bar up to 370 at 300
(`python benches/budget_check.py` at 693109f, before rust/track/update.rs `evict`). A
budget-filling KLT never tracks more than its budget, so the comparison at the same budget
needs this.
"""

from __future__ import annotations

import numpy as np
import pytest

from affinetrack.eval.synthetic import scene_family
from affinetrack.tracker import Tracker

from .test_parity import _compare_runs

OBSERVED = (0, 1, 2)  # new, matched, forced


def _dense_static_seed1(n_frames: int):
    for label, scene in scene_family(seeds=[1], n_frames=n_frames):
        if label.startswith("dense/static"):
            return scene
    raise AssertionError("the scene family has no dense/static scene")


@pytest.mark.parametrize("backend", ["rust", "reference"])
def test_observed_tracks_never_exceed_the_budget(backend):
    scene = _dense_static_seed1(30)
    budget = 60
    tr = Tracker(roi=scene.object_roi(0), max_corners=budget, backend=backend)
    observed, ended = [], 0
    # per track: frames unseen in a row, and whether it was ever matched or forced (it has
    # a Kalman filter then, so a miss keeps it for max_missed frames at least)
    unseen: dict[int, int] = {}
    filtered: set[int] = set()
    for k in range(scene.n_frames):
        r = tr.step(scene.frame(k))
        obs = np.isin(r.state, OBSERVED)
        observed.append(int(obs.sum()))
        ids = set(r.ids.tolist())
        # a filtered track gone before max_missed frames unseen was ended by the budget
        ended += sum(1 for i in filtered - ids if unseen[i] < tr.config.max_missed)
        filtered &= ids
        for i, s, o in zip(r.ids.tolist(), r.state.tolist(), obs):
            unseen[i] = 0 if o else unseen.get(i, 0) + 1
            if s in (1, 2):
                filtered.add(i)
    assert max(observed) <= budget, observed
    # the budget is filled, and the cap acted (before it: up to 93 a frame from frame 3;
    # measured with it: 89 filtered tracks ended before max_missed frames unseen, both
    # backends, 0 possible without it)
    assert max(observed) == budget and ended > 0, (observed, ended)


def test_parity_when_the_budget_ends_tracks():
    # the twin ends the same tracks (twin.py's corner budget, update.rs evict): the 30
    # frames above at max_corners 60, frame by frame
    scene = _dense_static_seed1(30)
    modes = _compare_runs(
        [scene.frame(k) for k in range(scene.n_frames)],
        roi=scene.object_roi(0),
        max_corners=60,
    )
    assert "affine" in modes
