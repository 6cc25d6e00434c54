"""Behaviour of the Tracker API on the built-in scene and on real data (Rust backend)."""

from __future__ import annotations

import numpy as np
import pytest

import affinetrack
from affinetrack import synthetic
from affinetrack.evaluate import RunRecord, SceneTruth, score
from affinetrack.frames import frames
from affinetrack.reference import STATE_NAMES
from affinetrack.tracker import Tracker

from .conftest import DATA, need_data


@pytest.fixture(scope="module")
def scene():
    return synthetic.Scene(n_frames=80)


@pytest.fixture(scope="module")
def scene_frames(scene):
    return list(scene.frames())


def _run(frame_list, **kw):
    tr = Tracker(**kw)
    return [tr.step(f) for f in frame_list]


def test_frame_result_fields_are_consistent(scene, scene_frames):
    res = _run(scene_frames[:30], roi=scene.object_roi(0))
    for r in res:
        n = r.ids.shape[0]
        assert r.xy.shape == (n, 2) and r.state.shape == (n,)
        assert r.ids.dtype == np.int64 and r.xy.dtype == np.float64
        assert len(set(r.ids.tolist())) == n, "ids must be unique within a frame"
        assert np.all(np.diff(r.ids) > 0), "rows are in creation order"
        assert np.isfinite(r.xy).all() and np.isfinite(r.gaze).all()
        assert r.n_tracks == n
        counts = np.bincount(r.state, minlength=5)
        assert counts[1] == r.n_matched and counts[4] == r.n_predicted
        assert counts[0] == r.n_new and counts[2] == r.n_forced
        assert r.n_total == r.n_matched + r.n_forced
        assert r.mode in ("kalman", "affine")
        assert set(r.state_names) <= set(STATE_NAMES)
    # a corner seen in one frame and matched in the next keeps its id
    assert res[5].n_matched > 50


def test_affine_mode_is_reached_and_gaze_follows_fovea(scene, scene_frames):
    res = _run(scene_frames[:40], roi=scene.object_roi(0))
    modes = [r.mode for r in res]
    assert "affine" in modes
    first = modes.index("affine")
    assert first <= 10, f"AFFINE mode only from frame {first}"
    # the fovea keeps its size and is centred on the previous frame's gaze
    w0 = res[0].fovea[2] - res[0].fovea[0]
    for prev, cur in zip(res, res[1:]):
        assert cur.fovea[2] - cur.fovea[0] == w0
        cx = (cur.fovea[0] + cur.fovea[2]) / 2
        assert abs(cx - prev.gaze[0]) <= 1.0 or cur.fovea[0] == 0 or cur.fovea[2] == 640


def test_reset_starts_a_new_stream(scene_frames):
    tr = Tracker()
    a = [tr.step(f) for f in scene_frames[:5]]
    tr.reset()
    b = [tr.step(f) for f in scene_frames[:5]]
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.ids, y.ids)
        np.testing.assert_array_equal(x.xy, y.xy)
    tr.reset()
    small = np.zeros((60, 80), np.uint8)
    r = tr.step(small)  # a different size is fine after reset: a new stream from frame 0
    assert r.frame_index == 0 and r.n_tracks == 0 and r.mode == "kalman"


def test_affine_beats_kalman_on_the_built_in_scene(scene, scene_frames):
    """The SPEC's promise on the scene with occluder, distractors and an abrupt change,
    every reported track scored against the surface it was born on.

    Measured (Scene(n_frames=80), seed 0): false rate, all tracks, affine 7.5 % vs kalman
    18.2 % (0.41x); tracks born on the object 3.45 % vs 17.4 % (0.20x); correct/frame, all
    198.6 vs 189.4, object 148.7 vs 122.2; gaze fixity 4.25 px vs the Kalman run's centre
    of mass 27.8 px (0.15x). Asserted with margin: false <= 0.6x (all) and <= 0.3x
    (object), correct >= 0.95x (all) and >= 1.05x (object), fixity <= 0.3x. Measured
    2026-12-25 at the defaults of then (the new tracks' search and the wider window outside
    the object set on): false 0.30x (all) and 0.15x (object), object correct 161.1 vs 146.9
    (1.096x; 1.175x with both off, 166.5 vs 141.7: this scene's object set loses tracks at
    frame 17, where the gaze moves 8.2 px against 1.7 with both off), gaze fixity 0.07x
    (1.42 px; 0.40 px with both off); the object-correct margin was 1.1x from 1.21x.
    """
    truth = SceneTruth(scene)
    roi = scene.object_roi(0)
    out = {}
    for method in ("affine", "kalman"):
        res = _run(scene_frames, roi=roi, method=method)
        out[method] = score(RunRecord.from_results(method, res, 1.0), truth)
    a, k = out["affine"], out["kalman"]
    ao, ko = a["groups"]["object"], k["groups"]["object"]
    assert a["false_rate"] <= 0.6 * k["false_rate"], (a["false_rate"], k["false_rate"])
    assert ao["false_rate"] <= 0.3 * ko["false_rate"], (ao["false_rate"], ko["false_rate"])
    assert a["correct_per_frame"] >= 0.95 * k["correct_per_frame"]
    assert ao["correct_per_frame"] >= 1.05 * ko["correct_per_frame"]
    assert a["gaze_fixity"] <= 0.3 * k["com_fixity"]


def test_occluded_corners_come_back_with_their_ids(scene, scene_frames):
    """Corners hidden by the occluder for several frames are forced back with their id, at
    their true position: recoveries checked against the scene's truth.

    Measured (Scene(n_frames=80), first 60 frames, match_distance_weight 0.1): of the
    tracks born on the object, 27 forced matches after >= 3 unseen frames, 20 within 2 px of
    the truth, 7 not. (With match_distance_weight 0 it was 42: 32 correct, 10 false; the
    distance term makes more of the returning corners Kalman matches instead — returns
    after >= 3 unseen frames, matched or forced, 244 of which 210 correct before, 248 of
    which 211 correct now.) Asserted, object tracks: >= 15 correct (measured - 25 %) and
    correct >= 2x false (measured 2.9x)."""
    res = _run(scene_frames[:60], roi=scene.object_roi(0))
    s = score(RunRecord.from_results("affine", res, 1.0), SceneTruth(scene))["groups"]["object"]
    assert s["recoveries"] == s["recoveries_correct"] + s["recoveries_false"]
    assert s["recoveries_correct"] >= 15, s["recoveries_correct"]
    assert s["recoveries_correct"] >= 2 * s["recoveries_false"], s["recoveries_false"]


def test_top_level_exports():
    assert callable(affinetrack.frames)
    assert affinetrack.Tracker is Tracker
    assert issubclass(affinetrack.ConfigError, ValueError)


@need_data("cmu_hotel")
def test_cmu_hotel_agrees_with_reference_tracks():
    """Kalman tracker on cmu_hotel vs the course's reference tracks (not exact truth).

    A track is bound to the nearest reference point within 1.5 px where it is born; its
    later observed positions are compared. Measured: see the closing note / README.
    """
    from affinetrack.evaluate import ReferenceTracks

    ref_dir = DATA / "cmu_hotel" / "reference_tracks"
    q = np.loadtxt(ref_dir / "reference_tracks_quality.csv", delimiter=",", skiprows=1)
    truth = ReferenceTracks(ref_dir / "reference_tracks.csv", ignore=q[q[:, 2] == 1, 0])
    frame_list = list(frames(DATA / "cmu_hotel" / "images"))
    # Measured (displacement since association, 51 frames, whole frame): affine 221.7
    # correct/frame, 0.3 % false, median 0.43 px; kalman 216.5, 2.7 %, 0.44 px. Asserted:
    # correct >= measured - 10 %, false <= 1 % (affine) / 4 % (kalman), median <= 0.55 px.
    limits = {"affine": (199.0, 0.01), "kalman": (194.0, 0.04)}
    for method in ("kalman", "affine"):
        res = _run(frame_list, method=method)
        s = score(RunRecord.from_results(method, res, 1.0), truth)
        lo_correct, hi_false = limits[method]
        assert s["false_rate"] <= hi_false, (method, s["false_rate"])
        assert s["median_error"] <= 0.55, (method, s["median_error"])
        assert s["correct_per_frame"] >= lo_correct, (method, s["correct_per_frame"])


@need_data("klt_example_sequence", "hamburg_taxi", "pepsi_can")
@pytest.mark.parametrize("sub", ["klt_example_sequence", "hamburg_taxi", "pepsi_can"])
def test_runs_on_real_sequences(sub):
    res = _run(list(frames(DATA / sub / "images")))
    assert len(res) >= 10
    assert max(r.n_matched for r in res) > 10
    assert all(np.isfinite(r.gaze).all() for r in res)


@pytest.mark.parametrize("backend", ["rust", "reference"])
def test_repeated_texture_takes_the_nearer_of_equal_correlations(backend):
    """A checkerboard (8 px cells) moves by (2, 1) px; the corners given are its
    X-junctions. Each junction's diagonal neighbour looks exactly like it (correlation
    equal to the last bit) and lies (-6, -7) px = 9.2 px from a track's position, inside
    init_search_radius (10 px), while the true match is 2.2 px away. With the default
    match_distance_weight every track takes its true junction in its second frame (measured:
    all of them); with weight 0 the score ties and the lower corner index, the neighbour
    above-left, wins for every track that has one (measured: all of them), so the test can
    fail."""
    cell, n = 8, 20
    yy, xx = np.mgrid[0 : cell * n, 0 : cell * n]

    def board(dx: int, dy: int) -> np.ndarray:
        return np.where(((xx - dx) // cell + (yy - dy) // cell) % 2 == 0, 200, 50).astype(np.uint8)

    g = np.arange(2, n - 2) * cell - 0.5  # junctions away from the border
    junctions = np.array([(x, y) for y in g for x in g], dtype=np.float64)
    # frame 1 also shows the row and column of junctions above and left of them, so every
    # track has its diagonal neighbour among the corners
    g1 = np.arange(1, n - 2) * cell - 0.5
    junctions1 = np.array([(x, y) for y in g1 for x in g1], dtype=np.float64) + [2.0, 1.0]
    results = {}
    for w in (0.1, 0.0):
        tr = Tracker(method="kalman", backend=backend, match_distance_weight=w)
        r0 = tr.step(board(0, 0), corners=junctions)
        r1 = tr.step(board(2, 1), corners=junctions1)
        pos0 = dict(zip(r0.ids.tolist(), r0.xy))
        moved = np.array(
            [
                r1.xy[k] - pos0[i]
                for k, i in enumerate(r1.ids.tolist())
                if r1.state_names[k] == "matched"
            ]
        )
        results[w] = moved
    true = np.all(np.abs(results[0.1] - [2.0, 1.0]) < 1e-6, axis=1)
    assert len(results[0.1]) == len(junctions) and true.all(), true.mean()
    wrong = np.all(np.abs(results[0.0] - [-6.0, -7.0]) < 1e-6, axis=1)
    print(f"\nweight 0: {wrong.mean():.0%} took the neighbour")
    assert wrong.mean() > 0.5, wrong.mean()


@pytest.mark.parametrize("backend", ["rust", "reference"])
def test_a_track_that_runs_off_the_frame_is_not_searched_off_it(backend):
    """Vertical stripes (every row alike) and one corner walking down 2 px/frame off the
    bottom of a 40-row frame; the detector stops reporting it at the last row. Its
    prediction then lies off the frame, where the border-replicated patch correlates as
    well as any on it: the search must not make it a matched corner there (it did, at
    y = 41, 43, 45, before the search was limited to centres on the frame)."""
    rng = np.random.default_rng(3)
    h, w = 40, 60
    img = np.ascontiguousarray(np.repeat(rng.integers(0, 256, (1, w), dtype=np.uint8), h, 0))
    tr = Tracker(backend=backend, method="kalman")
    for k in range(8):
        y = h - 9 + 2 * k
        r = tr.step(img, corners=np.array([[30.0, y]]) if y <= h - 1 else np.zeros((0, 2)))
        on = r.state == STATE_NAMES.index("matched")
        assert np.all(r.xy[on, 1] <= h - 1), f"frame {k}: matched off the frame at {r.xy[on]}"
        if y > h - 1:
            assert r.n_searched == 0 and r.state.tolist() == [STATE_NAMES.index("predicted")]
