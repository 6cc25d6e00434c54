"""The direct search for tracks the detector missed (rust/track/search.rs) and the births
beside it (rust/track/update.rs spawn)."""

from __future__ import annotations

import numpy as np
import pytest

from affinetrack import Tracker
from affinetrack.config import TrackerConfig
from affinetrack.reference import twin

from .conftest import DATA, need_data


def _blobs(c, size=96, turn=0.0):
    """A sharp, asymmetric pattern of four Gaussian blobs (sigma 0.6-0.9 px) around c,
    turned by `turn` radians about it."""
    y, x = np.mgrid[0:size, 0:size].astype(float)
    img = np.full((size, size), 40.0)
    ct, st = np.cos(turn), np.sin(turn)
    for dx, dy, a, s in [
        (0, 0, 180, 0.8),
        (2.5, -1.5, 120, 0.7),
        (-2, 2.5, 90, 0.9),
        (1.5, 2, -60, 0.6),
    ]:
        bx, by = c[0] + ct * dx - st * dy, c[1] + st * dx + ct * dy
        img += a * np.exp(-((x - bx) ** 2 + (y - by) ** 2) / (2 * s * s))
    return np.clip(img, 0, 255).astype(np.uint8)


def _half_pixel_run(backend):
    """The pattern at 44 and 46 px (both axes, given as the corners), then at 47.5 px with no
    corner: the track (template taken on the pixel grid at 46) must be searched for, its
    corner half a pixel between two grid positions on each axis."""
    tr = Tracker(method="kalman", backend=backend)
    for c in (44.0, 46.0):
        tr.step(_blobs((c, c)), corners=np.array([[c, c]]))
    return tr, tr.step(_blobs((47.5, 47.5)), corners=np.empty((0, 2)))


@pytest.mark.parametrize("backend", ["rust", "reference"])
def test_a_searched_peak_between_pixels_is_judged_at_its_sub_pixel_position(backend, monkeypatch):
    """On the pixel grid the template correlates 0.826 at best with the shifted pattern
    (measured: the twin's best grid value with the sub-pixel judgement disabled), under the
    0.95 of search_correlation, and the track was lost; judged again at the parabola's peak
    (the bilinear patch centred there) it correlates above it and the track continues,
    matched there. Measured: reported at (47.512, 47.487) px. Asserted: found and within
    0.1 px of 47.5 on each axis; with the judgement disabled (the twin's bilinear patch
    never available) predicted, its grid peak below 0.95."""
    _, r = _half_pixel_run(backend)
    assert r.state_names == ["matched"] and r.n_searched == 1, (r.state_names, r.n_searched)
    np.testing.assert_allclose(r.xy[0], [47.5, 47.5], atol=0.1)
    monkeypatch.setattr(twin, "normalised", lambda p: None)
    tr, off = _half_pixel_run("reference")
    assert off.state_names == ["predicted"] and off.n_searched == 0
    (best,) = tr._core._best.values()
    print(f"\ngrid peak with the judgement disabled: {best:.3f}")
    assert best < TrackerConfig().search_correlation, best


@need_data("cmu_hotel")
def test_no_second_track_starts_on_a_searched_corner():
    """A detection within 1 px of a searched corner a track was observed at starts no new
    track: it is that track's corner (the matching missed it: its patch, on the other side
    of a pixel boundary, correlated below min_correlation). On cmu_hotel (51 frames, whole
    frame, defaults) pairs of tracks whose last observed positions lie within 1 px of each
    other, at least one of them observed or new that frame: 1.04 a frame before
    (2026-12-22, main at 5485321: one track found by the search, a new one born on its
    detection, the two then taking the corner in turns), 0.27 now. Asserted: at most 0.6 a
    frame (measured + ~0.3), and no new track within 1 px of a matched track's position."""
    from scipy.spatial import cKDTree

    from affinetrack.codes import FORCED, MATCHED, NEW
    from affinetrack.frames import frames

    tr = Tracker(roi=None)
    pairs, n = 0, 0
    for frame in frames(DATA / "cmu_hotel" / "images"):
        tr.step(frame)
        st = tr._core.get_state()
        pos, state = st["pos"], st["state"]
        for i, j in cKDTree(pos).query_pairs(1.0):
            if state[i] <= FORCED or state[j] <= FORCED:
                pairs += 1
            assert not {int(state[i]), int(state[j])} == {NEW, MATCHED}, (i, j, pos[i], pos[j])
        n += 1
    print(f"\npairs of tracks within 1 px: {pairs / n:.2f} a frame")
    assert pairs / n <= 0.6, pairs / n


def _moving_run(backend, n, detected, turn=0.0, **config):
    """The pattern moving 1 px a frame along the diagonal from (30, 30) and turning `turn`
    radians a frame, given as the corner in the first `detected` frames only; each frame's
    (state names, n_searched, the track's template). `config`: TrackerConfig overrides."""
    tr = Tracker(method="kalman", backend=backend, **config)
    out = []
    for k in range(n):
        c = 30.0 + k
        corners = np.array([[c, c]]) if k < detected else np.empty((0, 2))
        r = tr.step(_blobs((c, c), turn=k * turn), corners=corners)
        tmpl = tr.save_state()["core"]["tmpl"]
        out.append((r.state_names, r.n_searched, tmpl[0].copy() if len(tmpl) else None))
    return out


@pytest.mark.parametrize("backend", ["rust", "reference"])
def test_a_new_track_the_detector_misses_in_its_second_frame_is_searched_for(backend):
    """A track born in frame 0 has no filter yet; the detector gives no corner in frames
    1-3 while the pattern moves on 1 px a frame (1.4 px, within search_radius 2 per axis).
    With search_new_tracks the new track is searched for around its position (no gate: it
    has none) and continues, matched, and from then on with its filter (the default).
    Without it a new track is never searched: it ends in frame 1 (a track without a filter
    that missed a frame), no row reported. Asserted: with the option matched and searched
    in each of frames 1-3; without it no row and no search in frame 1."""
    run = _moving_run(backend, 4, detected=1, search_new_tracks=True)
    assert run[0][:2] == (["new"], 0), run[0][:2]
    for k in (1, 2, 3):
        assert run[k][:2] == (["matched"], 1), (k, run[k][:2])
    off = _moving_run(backend, 2, detected=1, search_new_tracks=False)
    assert off[1][:2] == ([], 0), off[1][:2]


def _three(c, size=96):
    """Three copies of the blob pattern, at c, c + (20, 0) and c + (0, 20)."""
    img = _blobs(c, size).astype(np.int32) - 40
    img += _blobs((c[0] + 20, c[1]), size).astype(np.int32) - 40
    img += _blobs((c[0], c[1] + 20), size).astype(np.int32) - 40
    return np.clip(img + 40, 0, 255).astype(np.uint8)


def _third_run(backend, neighbours, region=None):
    """Frame 0: the three patterns at (20, 20), (40, 20), (20, 40), each given as a corner
    (three new tracks). Frame 1: all three moved by (4, 3) px (5 px: beyond search_radius 2
    of the track's position); the corners of the two neighbours given when `neighbours`,
    none for the third (at (24, 23)). Method kalman, search_new_tracks on, the core called
    with `region` in frame 1. Returns (frame 1's output, the third track's row or None)."""
    tr = Tracker(method="kalman", backend=backend, search_new_tracks=True)
    core = tr._core
    c0 = np.array([[20.0, 20.0], [40.0, 20.0], [20.0, 40.0]])
    core.step(_three((20.0, 20.0)), c0)
    pts = (c0[1:] + [4.0, 3.0]) if neighbours else np.empty((0, 2))
    out = core.step(
        _three((24.0, 23.0)), np.ascontiguousarray(pts), (0.0, 0.0), None, None, False, region
    )
    rows = [k for k, xy in enumerate(out["xy"]) if np.hypot(*(xy - [24.0, 23.0])) < 1.0]
    return out, (rows[0] if rows else None)


@pytest.mark.parametrize("backend", ["rust", "reference"])
def test_a_new_track_is_searched_around_where_its_neighbours_moved(backend):
    """A new track has no velocity: with search_new_tracks it is searched for around its
    position moved by the median displacement of its nearest tracks that took a corner
    this frame (at least two of them within 40 px: search.rs `new_track_centres`). Three
    patterns move 5 px; two are detected, the third is not. Asserted: the third found by
    the search (matched, within 0.5 px of its position, one searched corner); with no
    neighbour detected it is searched around its own position, 5 px off, and not found (no
    row: a new track that missed its second frame ends)."""
    out, k = _third_run(backend, neighbours=True)
    assert k is not None and out["n_searched"] == 1, (out["xy"], out["n_searched"])
    assert out["state"][k] == 1, out["state"]
    alone, k = _third_run(backend, neighbours=False)
    assert k is None and alone["n_searched"] == 0, (alone["xy"], alone["n_searched"])


@pytest.mark.parametrize("backend", ["rust", "reference"])
def test_a_new_track_outside_the_detection_region_is_not_searched(backend):
    """The detector looked only in `region` (the fovea plus its margin): a new track
    outside it was not missed by the detector, and is not searched for (with an roi, such
    tracks lived on by search alone at the fovea's edge and, on the scene family's panning
    levels, some joined the object set: issue 11's closing note of 2026-12-25). Asserted,
    the neighbour run above: found with a region holding the third track's position
    (20, 20), not searched (no row, no searched corner) with one whose exclusive right
    edge is x = 20 (the neighbours outside it too: a detection needs no region)."""
    inside, k = _third_run(backend, neighbours=True, region=(0.0, 0.0, 96.0, 96.0))
    assert k is not None and inside["n_searched"] == 1, (inside["xy"], inside["n_searched"])
    out, k = _third_run(backend, neighbours=True, region=(0.0, 0.0, 20.0, 96.0))
    assert k is None and out["n_searched"] == 0, (out["xy"], out["n_searched"])


@pytest.mark.parametrize("backend", ["rust", "reference"])
def test_a_bad_detection_region_is_a_clear_error(backend):
    """The core (and its twin) rejects a region that is not finite or has x1 < x0 (or
    y1 < y0), and the frame changes nothing."""
    tr = Tracker(method="kalman", backend=backend)
    core = tr._core
    img = _three((20.0, 20.0))
    for bad in ((0.0, 0.0, float("nan"), 10.0), (10.0, 0.0, 5.0, 10.0), (0.0, 9.0, 5.0, 1.0)):
        with pytest.raises(ValueError, match="region"):
            core.step(img, np.empty((0, 2)), (0.0, 0.0), None, None, False, bad)
    assert core.step(img, np.empty((0, 2)))["n_tracks"] == 0


@pytest.mark.parametrize("backend", ["rust", "reference"])
def test_a_searched_template_is_refreshed_when_its_appearance_has_changed(backend, monkeypatch):
    """A track found only by the search while its pattern turns 1 degree a frame: its
    template (the frame-1 detection's patch) correlates less each frame; once a searched
    peak lies in [search_correlation, search_correlation + REFRESH_MARGIN) the template
    becomes the frame's patch at the grid peak, while that patch still correlates
    REFRESH_BIRTH with the birth template. Measured (2026-12-24, both backends): refreshed
    at frame 10, matched in frames 1-19, predicted from frame 20 (about 20 degrees from
    birth); the twin without the refresh (REFRESH_MARGIN = 0, as before) predicted from
    frame 11; without the birth test (REFRESH_BIRTH = -1) matched in all 30 frames.
    Asserted: matched in frames 1-19, the template unchanged in frames 2-8 and changed by
    frame 19; not matched at frame 29 (the birth test); the twin without the refresh not
    matched at frame 13, without the birth test matched at frame 29."""
    turn = np.radians(1.0)
    run = _moving_run(backend, 30, detected=2, turn=turn)
    for k, (names, _, _) in enumerate(run[1:20], start=1):
        assert names == ["matched"], (k, names)
    for k in range(2, 9):
        np.testing.assert_array_equal(run[k][2], run[1][2], err_msg=f"frame {k}")
    assert not np.array_equal(run[19][2], run[1][2])
    assert run[29][0] != ["matched"]
    with monkeypatch.context() as m:
        m.setattr(twin, "REFRESH_MARGIN", 0.0)
        kept = _moving_run("reference", 14, detected=2, turn=turn)
    assert kept[13][0] != ["matched"], [names for names, _, _ in kept]
    monkeypatch.setattr(twin, "REFRESH_BIRTH", -1.0)
    free = _moving_run("reference", 30, detected=2, turn=turn)
    assert free[29][0] == ["matched"], [names for names, _, _ in free]


@need_data("cmu_hotel")
@pytest.mark.parametrize("threads", ["1", "3"])
def test_the_per_track_stages_give_the_same_frames_on_any_number_of_threads(threads, tmp_path):
    """The direct search's climbs and the refinement's alignments run on rayon's pool
    (rust/track/search.rs, refine.rs); what they find is taken in track order, so the
    output does not depend on the thread count. The built-in scene's first 40 frames (its
    occluder and clutter: searches found and refused, refinements dropped) and cmu_hotel's
    first 20 under JPEG, in a child process with RAYON_NUM_THREADS=threads (the pool is
    per process), against this process's (as many threads as cores): every id, state and
    position bit for bit, and the gaze."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    import affinetrack
    from affinetrack.eval import perturb
    from affinetrack.eval.synthetic import Scene
    from affinetrack.frames import frames as read_frames

    scene = Scene()
    hotel = DATA / "cmu_hotel" / "images"
    runs = {
        "scene": ([scene.frame(k) for k in range(40)], scene.object_roi(0)),
        "hotel": (perturb.jpeg(list(read_frames(hotel))[:20], quality=30), None),
    }
    script = (
        "import sys, numpy as np\n"
        "from affinetrack import Tracker\n"
        "d = np.load(sys.argv[1] + '/in.npz')\n"
        "roi = tuple(int(v) for v in d['roi']) if d['roi'].size else None\n"
        "tr = Tracker(roi=roi)\n"
        "out = [tr.step(f) for f in d['frames']]\n"
        "np.savez(sys.argv[1] + '/out.npz', *[np.c_[r.ids, r.state, r.xy] for r in out],"
        " gaze=np.array([r.gaze for r in out]))\n"
    )
    env = dict(
        os.environ,
        RAYON_NUM_THREADS=threads,
        PYTHONPATH=str(Path(affinetrack.__file__).resolve().parents[1]),
    )
    for name, (frames, roi) in runs.items():
        np.savez(
            tmp_path / "in.npz", frames=np.stack(frames), roi=np.array(roi or (), dtype=np.int64)
        )
        subprocess.run([sys.executable, "-c", script, str(tmp_path)], check=True, env=env)
        got = np.load(tmp_path / "out.npz")
        tr = Tracker(roi=roi)
        want = [tr.step(f) for f in frames]
        assert sum(r.n_searched for r in want) > 0 and sum(r.n_refined for r in want) > 0
        for k, r in enumerate(want):
            np.testing.assert_array_equal(
                got[f"arr_{k}"], np.c_[r.ids, r.state, r.xy], err_msg=f"{name} frame {k}"
            )
        np.testing.assert_array_equal(got["gaze"], np.array([r.gaze for r in want]))
