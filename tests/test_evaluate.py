"""Tests of the accuracy metrics (affinetrack.evaluate) and of the KLT baseline (affinetrack.klt)
on constructed runs whose right answers are known."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

from affinetrack.evaluate import (
    FlowTruth,
    ReferenceTracks,
    RunRecord,
    SceneTruth,
    fixity_affine,
    jitter,
    load_suspect_ids,
    reference_as_record,
    score,
    score_local_motion,
)
from affinetrack.klt import klt_config, run_klt
from affinetrack.synthetic import Scene

N_FRAMES = 8


@pytest.fixture(scope="module")
def scene() -> Scene:
    # Small and quick; the occluder enters the view during the first frames.
    return Scene(n_frames=N_FRAMES, width=320, height=240)


@pytest.fixture(scope="module")
def surface(scene: Scene) -> np.ndarray:
    """Object surface points seen in frame 0, on a grid over the object's box."""
    x0, y0, x1, y1 = scene.object_roi(0)
    gx, gy = np.meshgrid(np.linspace(x0 + 2, x1 - 3, 12), np.linspace(y0 + 2, y1 - 3, 12))
    surf, on = scene.backproject(0, np.column_stack((gx.ravel(), gy.ravel())))
    assert on.sum() > 40
    return surf[on]


def perfect_record(scene: Scene, surf: np.ndarray, shift=None) -> RunRecord:
    """Tracks at the true positions of `surf` in every frame (observed where visible), the
    gaze and com on the object origin. `shift(k, xy)` may alter frame k's rows."""
    ids, xys, obs, gaze = [], [], [], []
    for k in range(scene.n_frames):
        xy, vis = scene.project(k, surf)
        xy = xy.copy()
        if shift is not None:
            shift(k, xy)
        ids.append(np.arange(surf.shape[0]))
        xys.append(xy)
        obs.append(vis)
        gaze.append(scene.object_origin_xy(k))
    return RunRecord("perfect", ids, xys, obs, np.array(gaze), np.array(gaze), seconds=1.0)


def test_perfect_record_is_all_correct(scene, surface):
    rec = perfect_record(scene, surface)
    res = score(rec, SceneTruth(scene))
    visible = sum(int(o.sum()) for o in rec.frame_observed[1:])
    assert res["n_bound"] == surface.shape[0] and res["n_unbound"] == 0
    assert res["scored"] == visible > 0
    assert res["correct"] == res["scored"]
    assert res["false"] == 0 and res["false_rate"] == 0.0 and res["inaccurate"] == 0
    assert res["median_error"] < 1e-6
    assert res["correct_per_frame"] == pytest.approx(visible / (N_FRAMES - 1))
    assert res["survival_end"] > 0.5  # points hidden at the end (occluder) do not survive
    assert res["gaze_fixity"] < 0.05  # the object origin is a fixed object point
    assert res["fps"] == pytest.approx(N_FRAMES)


def test_planted_10px_errors_are_false(scene, surface):
    planted = {}

    def shift(k, xy):
        if k in (3, 5):
            rows = np.arange(0, xy.shape[0], 4)
            xy[rows, 0] += 10.0
            planted[k] = rows

    rec = perfect_record(scene, surface, shift)
    res = score(rec, SceneTruth(scene))
    n_planted = sum(int(rec.frame_observed[k][r].sum()) for k, r in planted.items())
    assert n_planted > 10
    assert res["false"] == n_planted
    assert res["correct"] == res["scored"] - n_planted
    assert res["false_rate"] == pytest.approx(n_planted / res["scored"])
    np.testing.assert_array_equal(res["per_frame_false"][[3, 5]] > 0, [True, True])
    # A track planted wrong in frame 3 survives at most frames 0-2.
    assert res["survival"] < N_FRAMES


def test_offsets_between_thresholds_and_at_birth(scene, surface):
    def off3(k, xy):  # 3 px after birth: neither correct nor false
        if k > 0:
            xy[0, 1] += 3.0

    res = score(perfect_record(scene, surface, off3), SceneTruth(scene))
    rec = perfect_record(scene, surface)
    assert res["false"] == 0
    assert res["inaccurate"] == sum(int(o[0]) for o in rec.frame_observed[1:]) > 0

    def birth_only(k, xy):  # an error at birth only binds another surface point
        if k == 0:
            xy[0, 1] += 3.0

    res = score(perfect_record(scene, surface, birth_only), SceneTruth(scene))
    assert res["inaccurate"] + res["false"] > 0


def test_hidden_points_background_and_off_image_births(scene, surface):
    """Claiming hidden points were seen is false; a track born on the (static) background is
    scored against the background's truth; only a track born off the image is unbound."""
    from affinetrack.synthetic import SURFACE_BACKGROUND

    ids, xys, obs = [], [], []
    bg = np.array([[2.0, 2.0]])  # the top-left corner shows the background
    off = np.array([[-40.0, 10.0]])  # off the image
    assert scene.surface_at(0, bg)[0][0] == SURFACE_BACKGROUND
    n = surface.shape[0]
    for k in range(scene.n_frames):
        xy, _ = scene.project(k, surface)
        ids.append(np.arange(n + 2))
        xys.append(np.vstack((xy, bg, off)))
        obs.append(np.ones(n + 2, dtype=bool))  # everything "seen"
    g = np.array([scene.object_origin_xy(k) for k in range(scene.n_frames)])
    res = score(RunRecord("claims", ids, xys, obs, g, g, 1.0), SceneTruth(scene))
    hidden = sum(int((~scene.project(k, surface)[1]).sum()) for k in range(1, N_FRAMES))
    assert hidden > 0  # the occluder hides some of them
    obj = res["groups"]["object"]
    assert obj["n_bound"] == n and obj["false_absent"] == hidden == obj["false"]
    # the background point stays where it is; it is false exactly where something hides it
    _, coords_bg = scene.surface_at(0, bg)
    bg_vis = [
        bool(scene.locate(k, SURFACE_BACKGROUND, coords_bg)[1][0]) for k in range(1, N_FRAMES)
    ]
    back = res["groups"]["background"]
    assert back["n_bound"] == 1 and back["scored"] == N_FRAMES - 1
    assert back["correct"] == sum(bg_vis) and back["false"] == N_FRAMES - 1 - sum(bg_vis)
    assert res["false"] == obj["false"] + back["false"]
    assert res["n_unbound"] == 1 and res["unbound_rows"] == N_FRAMES - 1


def test_gaze_fixity_fixed_point_vs_jitter(scene):
    truth = SceneTruth(scene)
    point = np.array([[0.2, -0.1, 0.3]])  # any fixed object point, not only the origin
    g = np.array([scene.project(k, point)[0][0] for k in range(scene.n_frames)])
    fix, why, found = truth.fixity(g)
    assert fix < 0.05 and why == ""
    np.testing.assert_allclose(found, point[0], atol=1e-3)
    rng = np.random.default_rng(1)
    noisy = g + rng.normal(0.0, 3.0, g.shape)
    assert truth.fixity(noisy)[0] > 1.0
    assert jitter(noisy) > 3.0 > jitter(g)
    # The centre of mass of a changing subset of points is not a fixed point.
    drift = g + np.linspace(0, 20, g.shape[0])[:, None]
    assert truth.fixity(drift)[0] > 1.0


def _affine_points(rng, n_f: int, n_p: int):
    """n_p random points under n_f random affine cameras: (pts (n_f, n_p, 2), mats, trans)."""
    struct = rng.normal(size=(3, n_p))
    mats = rng.normal(size=(n_f, 2, 3)) * 20
    trans = rng.normal(size=(n_f, 2)) * 50 + 200
    return np.einsum("fij,jp->fpi", mats, struct) + trans[:, None, :], mats, trans


def test_fixity_affine_recovers_a_fixed_affine_point():
    rng = np.random.default_rng(2)
    pts, mats, trans = _affine_points(rng, 10, 30)
    x = np.array([0.3, -0.5, 0.2])
    gaze = mats @ x + trans
    fix, why, _ = fixity_affine(gaze, pts)
    assert fix < 1e-6 and why == ""
    assert fixity_affine(gaze + rng.normal(0, 2, gaze.shape), pts)[0] > 0.5
    assert math.isnan(fixity_affine(gaze[:2], pts[:2])[0])


def test_fixity_floor_is_each_reference_points_own_fixity(tmp_path):
    # 40 points of one exact affine motion, one of them (point 5) with 1 px noise: the floor
    # of the exact points is ~0 (they are fixed affine points of the others' motion, which
    # the one noisy point barely perturbs), the noisy point's is of the order of its noise;
    # fewer than 5 complete points: empty.
    rng = np.random.default_rng(3)
    n_f, n_p = 8, 40
    pts = _affine_points(rng, n_f, n_p)[0]
    pts[:, 5] += rng.normal(0.0, 1.0, (n_f, 2))
    rows = [(f, p, *pts[f, p]) for f in range(n_f) for p in range(n_p)]
    _write_csv(tmp_path / "ref.csv", rows)
    floor = ReferenceTracks(tmp_path / "ref.csv").fixity_floor()
    assert floor.shape == (n_p,)
    assert np.delete(floor, 5).max() < 0.3 < 0.5 < floor[5] < 2.0, floor
    few = ReferenceTracks(tmp_path / "ref.csv", ignore=range(36)).fixity_floor()
    assert few.size == 0


def _write_csv(path, rows):
    path.write_text("frame,point_id,x,y\n" + "".join(f"{f},{p},{x},{y}\n" for f, p, x, y in rows))


def test_reference_tracks_binding(tmp_path):
    # Points 0, 1, 2 move by +1 px in x per frame; point 2 is absent from frame 2; point 3
    # is ignored (suspect).
    rows = []
    for f in range(3):
        for p, (x, y) in enumerate([(10, 10), (30, 10), (50, 10), (70, 10)]):
            if not (p == 2 and f == 2):
                rows.append((f, p, x + f, y))
    csv_path = tmp_path / "ref.csv"
    _write_csv(csv_path, rows)
    truth = ReferenceTracks(csv_path, ignore={3})
    handles, bound = truth.bind(0, np.array([[10.5, 10.5], [30.0, 12.0], [51, 10], [70, 10]]))
    # 0.7 px: bound; 2 px: too far; 1 px: bound; ignored point: unbound.
    np.testing.assert_array_equal(bound, [True, False, True, False])
    assert handles[0, 0] == 0 and handles[2, 0] == 2

    # Track a follows point 0; b is 10 px off in frame 2; c follows point 2, absent in
    # frame 2; d is born next to ignored point 3; e is born far from every point.
    def frame(f):
        return np.array(
            [[10 + f, 10], [30 + f + (10 if f == 2 else 0), 10], [50 + f, 10], [70 + f, 10],
             [90, 90]], dtype=float,
        )  # fmt: skip

    ids = [np.arange(5)] * 3
    xys = [frame(f) for f in range(3)]
    obs = [np.ones(5, bool)] * 3
    g = np.zeros((3, 2))
    res = score(RunRecord("ref", ids, xys, obs, g, g, 1.0), truth)
    assert res["n_bound"] == 3 and res["n_unbound"] == 2
    assert res["scored"] == 6 and res["correct"] == 4
    assert res["false"] == 2 and res["false_absent"] == 1
    assert res["unbound_rows"] == 4
    assert res["per_frame_correct"].tolist() == [0, 3, 1]
    assert res["survival"] == pytest.approx((3 + 2 + 2) / 3)  # a: 0-2; b: 0-1; c: 0-1
    # Only two points are present in every frame (the ignored one does not count).
    assert math.isnan(res["gaze_fixity"]) and "reference points" in res["reasons"]["gaze_fixity"]


def test_flow_truth_and_no_truth():
    u = np.full((20, 30), 2.0)
    v = np.full((20, 30), -1.0)
    u[5, :] = np.nan
    truth = FlowTruth(u, v)
    xy0 = np.array([[3.0, 3.0], [10.0, 5.0]])
    ids = [np.arange(2), np.arange(2)]
    xys = [xy0, xy0 + [2.0, -1.0]]
    obs = [np.ones(2, bool)] * 2
    g = np.zeros((2, 2))
    rec = RunRecord("flow", ids, xys, obs, g, g, 0.5)
    res = score(rec, truth)
    assert res["n_bound"] == 1 and res["correct"] == 1 and res["false"] == 0
    assert math.isnan(res["gaze_fixity"])
    none = score(rec, None)
    for key in ("correct_per_frame", "false_rate", "median_error", "survival", "gaze_fixity"):
        assert math.isnan(none[key]) and none["reasons"][key] == "no ground truth"
    assert none["fps"] == pytest.approx(4.0)


def test_record_validation():
    g = np.zeros((1, 2))
    with pytest.raises(ValueError, match="repeat"):
        RunRecord("x", [np.array([1, 1])], [np.zeros((2, 2))], [np.ones(2, bool)], g, g, 1.0)
    with pytest.raises(ValueError, match="positions"):
        RunRecord("x", [np.array([1, 2])], [np.zeros((3, 2))], [np.ones(2, bool)], g, g, 1.0)
    with pytest.raises(ValueError, match="gaze"):
        RunRecord("x", [np.array([1])], [np.zeros((1, 2))], [np.ones(1, bool)], g[:0], g, 1.0)


def test_klt_baseline_on_synthetic_frames(scene):
    frames = [scene.frame(k) for k in range(6)]
    roi = scene.object_roi(0)
    rec = run_klt(frames, roi=roi, max_corners=100, redetect_every=3)
    assert rec.n_frames == 6 and rec.seconds > 0
    assert rec.gaze.shape == rec.com.shape == (6, 2)
    assert np.isfinite(rec.gaze).all()
    for k, (ids, xy, obs) in enumerate(zip(rec.frame_ids, rec.frame_xy, rec.frame_observed)):
        assert ids.dtype == np.int64 and np.unique(ids).size == ids.size
        assert xy.shape == (ids.size, 2) and obs.shape == (ids.size,) and obs.all()
        np.testing.assert_allclose(rec.gaze[k], xy.mean(axis=0))  # the centre of mass
    # Frame 0 detects only inside the roi (plus the 16 px margin) and at most max_corners.
    x0, y0, x1, y1 = roi
    xy0 = rec.frame_xy[0]
    assert 10 < xy0.shape[0] <= 100
    assert (xy0[:, 0] >= x0 - 16).all() and (xy0[:, 0] < x1 + 16).all()
    assert (xy0[:, 1] >= y0 - 16).all() and (xy0[:, 1] < y1 + 16).all()
    # Ids persist: most frame-1 points continue frame-0 tracks; new ones only at 0 and 3.
    assert np.isin(rec.frame_ids[1], rec.frame_ids[0]).mean() > 0.8
    assert set(rec.frame_ids[2]) <= set(rec.frame_ids[1])
    res = score(rec, SceneTruth(scene))
    assert res["correct_per_frame"] > 10 and res["false_rate"] < 0.2
    assert res["median_error"] < 1.0


DATA = Path(
    os.environ.get("AFFINETRACK_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
)
HOTEL = DATA / "cmu_hotel" / "reference_tracks"


@pytest.mark.skipif(not HOTEL.is_dir(), reason=f"cmu_hotel reference tracks not found under {DATA}")
def test_cmu_hotel_reference_tracks():
    ignore = load_suspect_ids(HOTEL / "reference_tracks_quality.csv")
    assert len(ignore) == 18  # as documented in its SOURCE.md
    truth = ReferenceTracks(HOTEL / "reference_tracks.csv", ignore=ignore)
    assert truth.table.shape == (51, 491, 2) and truth.n_frames == 51
    assert np.isfinite(truth.table).all()
    keep = ~truth.ignored
    ref0 = truth.table[0, keep]
    handles, bound = truth.bind(0, ref0 + 0.5)
    assert bound.all()
    xy50, present = truth.locate(50, handles)
    np.testing.assert_allclose(xy50, truth.table[50, keep])
    assert present.all()
    # A real reference point is (nearly) a fixed affine point of the motion; a 20 px drift
    # is not. Measured: median 0.37 px over every 25th reference point, 4.15 px with the
    # drift; asserted: median <= 0.8 px, drift >= 3 px.
    tracks = truth.table[:, keep]
    vals = [truth.fixity(tracks[:, i])[0] for i in range(0, tracks.shape[1], 25)]
    assert np.median(vals) <= 0.8, vals
    drift = tracks[:, 0] + np.column_stack((np.linspace(0.0, 20.0, 51), np.zeros(51)))
    assert truth.fixity(drift)[0] >= 3.0
    # The same, every complete point left out in turn (fixity_floor). Measured: 473 points,
    # median 0.41 px, 10th percentile 0.18 px; asserted: median within 0.3-0.55 px.
    floor = truth.fixity_floor()
    assert floor.size == 473
    assert 0.3 <= np.median(floor) <= 0.55, np.median(floor)


@pytest.fixture(scope="module")
def klt_frames():
    """40 frames of the built-in scene at 640x480 (the comparison's own setting)."""
    sc = Scene(n_frames=40)
    return sc, [sc.frame(k) for k in range(sc.n_frames)]


def test_fair_klt_never_holds_more_than_max_corners(klt_frames):
    """The "fair" KLT is capped at its budget and, with qualityLevel 0.001, fills it.

    Measured (Scene() 120 frames, budget 300): 287 live points per frame on average, 300 at
    most; the uncapped lk_track.py configuration holds up to 179 there (qualityLevel 0.3)
    and on cmu_hotel up to 372 with its 500-point detections, so only the cap keeps it
    within a budget. Asserted here: never above the budget, and at least 80 % of it on
    average (measured 95.7 % over 120 frames, margin for the shorter run)."""
    sc, frames = klt_frames
    for budget in (50, 300):
        rec = run_klt(frames, roi=sc.object_roi(0), **{**klt_config("fair"), "max_corners": budget})
        live = np.array([ids.size for ids in rec.frame_ids])
        assert live.max() <= budget, (budget, live.max())
        assert live.mean() >= 0.8 * budget, (budget, live.mean())


def test_uncapped_klt_exceeds_the_budget(klt_frames):
    """Without the cap every detection adds up to max_corners points: the failure the cap
    fixes (measured: 1 224 live points a frame on cmu_hotel with the old baseline)."""
    sc, frames = klt_frames
    rec = run_klt(frames, roi=sc.object_roi(0), max_corners=50, cap=False, crop=False)
    assert max(ids.size for ids in rec.frame_ids) > 50


def test_fair_klt_crop_matches_the_whole_frame_run(klt_frames):
    """LK and detection on the fovea crop give nearly the tracks of the whole-frame run (the
    crop holds the LK search window; the pyramid's borders differ, and a point that differs
    changes later detections). Measured on these 40 frames: 90.3 % of the rows have a row of
    the whole-frame run within 0.01 px; asserted >= 85 %."""
    sc, frames = klt_frames
    kw = {**klt_config("fair"), "roi": sc.object_roi(0)}
    a = run_klt(frames, **kw)
    b = run_klt(frames, **{**kw, "crop": False})
    same = total = 0
    for xa, xb in zip(a.frame_xy, b.frame_xy):  # ids differ once one detection differs
        d = np.abs(xa[:, None, :] - xb[None, :, :]).max(axis=2)
        total += max(xa.shape[0], xb.shape[0])
        same += int((d.min(axis=1) < 0.01).sum()) if d.size else 0
    assert same >= 0.85 * total, (same, total)


def test_klt_configs():
    from affinetrack.config import TrackerConfig

    cfg = TrackerConfig(max_corners=123, harris_min_distance=3, fovea_margin=9)
    fair = klt_config("fair", cfg)
    assert (fair["max_corners"], fair["min_distance"], fair["margin"]) == (123, 3, 9)
    assert fair["cap"] and fair["crop"]
    lk = klt_config("lk_track", cfg)
    assert (lk["max_corners"], lk["quality_level"], lk["min_distance"]) == (500, 0.3, 7)
    assert not lk["cap"]
    with pytest.raises(ValueError, match="kind"):
        klt_config("other")
    with pytest.raises(ValueError, match="min_distance"):
        run_klt([np.zeros((50, 50), np.uint8)], min_distance=0)


def _affine_reference(tmp_path, n_frames=12, n_points=400, seed=7):
    """Reference points under a known, slowly changing affine motion, written as a CSV."""
    rng = np.random.default_rng(seed)
    p0 = rng.uniform(20, 300, (n_points, 2))
    rows, maps = [], []
    for k in range(n_frames):
        a = np.array([[1 + 0.01 * k, 0.02 * k], [-0.015 * k, 1 - 0.005 * k]])
        t = np.array([1.5 * k, -0.7 * k])
        maps.append((a, t))
        xy = p0 @ a.T + t
        rows += [(k, i, x, y) for i, (x, y) in enumerate(xy)]
    path = tmp_path / "ref.csv"
    np.savetxt(path, rows, delimiter=",", header="frame,point_id,x,y", comments="", fmt="%.10g")
    return ReferenceTracks(path), maps


def test_local_motion_scores_a_tracker_by_its_own_displacement(tmp_path):
    """Tracks at points that are not reference points, moving with the same affine motion,
    are all correct with ~0 error; 10 px planted errors are false; a track far from every
    reference point is unscorable."""
    ref, maps = _affine_reference(tmp_path)
    rng = np.random.default_rng(3)
    q0 = np.vstack((rng.uniform(40, 280, (50, 2)), [[2000.0, 2000.0]]))  # last: far away
    ids, xys, obs = [], [], []
    for k, (a, t) in enumerate(maps):
        xy = q0 @ a.T + t
        if k == 8:
            xy[:10, 0] += 10.0
        ids.append(np.arange(q0.shape[0]))
        xys.append(xy)
        obs.append(np.ones(q0.shape[0], bool))
    g = np.zeros((len(maps), 2))
    res = score_local_motion(RunRecord("t", ids, xys, obs, g, g, 1.0), ref, horizon=5)
    n_pairs = len(maps) - 5
    assert res["eligible"] == n_pairs * q0.shape[0]
    assert res["unscorable"] == n_pairs  # the far track, every frame
    # frame 8 is predicted from 3 and used as the anchor of nothing later than 13 (> 11)
    assert res["false"] == 10
    assert res["correct"] == res["scored"] - 10
    assert res["median_error"] < 1e-6
    assert res["correct_per_frame"] == pytest.approx(res["correct"] / n_pairs)


def test_local_motion_validation(tmp_path):
    ref, _ = _affine_reference(tmp_path, n_frames=3)
    g = np.zeros((3, 2))
    rec = RunRecord(
        "t", [np.arange(1)] * 3, [np.zeros((1, 2))] * 3, [np.ones(1, bool)] * 3, g, g, 1
    )
    with pytest.raises(ValueError, match="horizon"):
        score_local_motion(rec, ref, horizon=0)
    with pytest.raises(ValueError, match="min_points"):
        score_local_motion(rec, ref, min_points=2)
    res = score_local_motion(rec, ref, horizon=5)
    assert math.isnan(res["correct_per_frame"]) and "frame" in res["reasons"]["correct_per_frame"]


@pytest.mark.skipif(not HOTEL.is_dir(), reason=f"cmu_hotel reference tracks not found under {DATA}")
def test_local_motion_self_test_on_cmu_hotel():
    """The reference tracks scored as if they were a tracker: about 0 % false.

    Measured (51 frames, horizon 5, radius 30 px): false 0.13 % of 21 160 scored rows,
    median 0.26 px, 598 unscorable. Asserted: false <= 0.5 %, median <= 0.4 px, at least
    90 % of the eligible rows scorable."""
    ignore = load_suspect_ids(HOTEL / "reference_tracks_quality.csv")
    ref = ReferenceTracks(HOTEL / "reference_tracks.csv", ignore=ignore)
    res = score_local_motion(reference_as_record(ref), ref)
    assert res["false_rate"] <= 0.005, res["false_rate"]
    assert res["median_error"] <= 0.4, res["median_error"]
    assert res["scored"] >= 0.9 * res["eligible"], (res["scored"], res["eligible"])


def test_old_import_paths_are_the_eval_modules():
    """affinetrack.evaluate / .synthetic / .klt are kept for one release as the very modules
    of the shipped affinetrack.eval subpackage (private names included)."""
    import affinetrack
    import affinetrack.eval.klt
    import affinetrack.eval.metrics
    import affinetrack.eval.synthetic
    import affinetrack.evaluate
    import affinetrack.klt
    import affinetrack.synthetic

    assert affinetrack.evaluate is affinetrack.eval.metrics
    assert affinetrack.synthetic is affinetrack.eval.synthetic
    assert affinetrack.klt is affinetrack.eval.klt
    assert affinetrack.synthetic.Scene is Scene
    assert hasattr(affinetrack.evaluate, "_aggregate")


def test_track_smoothness_is_zero_on_constant_velocity_and_sees_jitter():
    from affinetrack.eval.metrics import RunRecord, track_smoothness

    n = 12
    ids = [np.array([1, 2]) for _ in range(n)]
    steady = [np.array([[10.0 + 2 * k, 5.0], [30.0, 7.0 - 0.5 * k]]) for k in range(n)]
    obs = [np.array([True, True]) for _ in range(n)]
    g = np.zeros((n, 2))
    rec = RunRecord("steady", ids, steady, obs, g, g, 1.0)
    assert track_smoothness(rec) < 1e-12
    rng = np.random.default_rng(0)
    noisy = [p + rng.normal(0, 0.5, p.shape) for p in steady]
    assert track_smoothness(RunRecord("noisy", ids, noisy, obs, g, g, 1.0)) > 0.5
    # an unobserved frame breaks the run: a jump across it is not a second difference
    gap = [p.copy() for p in steady]
    obs_gap = [o.copy() for o in obs]
    obs_gap[6][:] = False
    for k in range(7, n):
        gap[k] += 100.0
    assert track_smoothness(RunRecord("gap", ids, gap, obs_gap, g, g, 1.0)) < 1e-12
    none = [np.array([False, False]) for _ in range(n)]
    assert np.isnan(track_smoothness(RunRecord("none", ids, steady, none, g, g, 1.0)))


def test_track_continuity_counts_what_a_horizon_metric_can_score(tmp_path):
    """A worked example (10 frames, horizon 5): track 1 observed throughout, track 2 missing
    in frame 6 (a predicted row), track 3 born in frame 7. Over frames 5..9: observed rows
    2+1+3+3+3 = 12, eligible (observed 5 frames before too) 2+1+2+2+2 = 9, one unobserved
    row; one birth over frames 1..9; track 3 is short (3 rows). The eligible count is the one
    `score_local_motion` starts from (same record, a reference moving with it)."""
    from affinetrack.eval.metrics import track_continuity

    n = 10
    ids, xys, obs = [], [], []
    for k in range(n):
        live = [1, 2] + ([3] if k >= 7 else [])
        ids.append(np.array(live))
        xys.append(np.array([[50.0 + 3 * t + k, 60.0 + 2 * t] for t in live]))
        obs.append(np.array([not (t == 2 and k == 6) for t in live]))
    g = np.zeros((n, 2))
    rec = RunRecord("worked", ids, xys, obs, g, g, 1.0)
    c = track_continuity(rec, horizon=5)
    assert c["observed"] == pytest.approx(12 / 5)
    assert c["eligible"] == pytest.approx(9 / 5)
    assert c["unobserved"] == pytest.approx(1 / 5)
    assert c["young"] == pytest.approx(3 / 5)  # track 3 in frames 7, 8, 9
    assert c["resumed"] == 0.0
    assert c["births"] == pytest.approx(1 / 9)
    assert (c["tracks"], c["short"], c["short_rows"]) == (3, 1, 3)
    ref, _ = _affine_reference(tmp_path, n_frames=n)
    assert score_local_motion(rec, ref, horizon=5)["eligible"] == 9
    with pytest.raises(ValueError, match="horizon"):
        track_continuity(rec, horizon=0)
    # track 2 unobserved in frame 1 instead: its row in frame 6 is resumed (it existed in
    # frame 1), not young, and the eligible rows are one fewer
    obs2 = [np.array([not (t == 2 and k == 1) for t in live]) for live, k in zip(ids, range(n))]
    c2 = track_continuity(RunRecord("resumed", ids, xys, obs2, g, g, 1.0), horizon=5)
    assert c2["resumed"] == pytest.approx(1 / 5)
    assert c2["young"] == pytest.approx(3 / 5)
    assert c2["eligible"] == pytest.approx(9 / 5)  # 2+1+2+2+2: frame 6 has t1 only
    assert c2["observed"] == pytest.approx(c2["eligible"] + c2["young"] + c2["resumed"])
    # no frame beyond the horizon: nothing to average
    short = RunRecord("short", ids[:5], xys[:5], obs[:5], g[:5], g[:5], 1.0)
    assert math.isnan(track_continuity(short, horizon=5)["eligible"])


class _HalfPlaneTruth:
    """A truth whose surface is the object left of x = 100 and the background right of it."""

    group_names = {0: "object", 1: "background", 2: "occluder", 3: "second object"}

    def bind(self, k, xy):
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        surf = np.where(xy[:, 0] < 100, 0.0, 1.0)
        return np.column_stack((surf, xy, np.zeros(len(xy)))), np.ones(len(xy), bool)

    def group(self, handles):
        return np.asarray(handles)[:, 0].astype(np.int64)


def test_membership_scores_the_object_set_against_the_birth_surface():
    """A worked example (3 frames): tracks 1 and 4 born on the object, 2 and 3 on the
    background. Over frames 1..2 the object set holds t1 twice and t2 once (3 rows: purity
    2/3, 1.0 object-born and 0.5 background-born rows a frame); the object's rows are t1 x 2
    and t4 x 1 (recall 2/3); one row is classed background, t2's in frame 2 (precision 1);
    the background's rows are t2 x 2 and t3 x 2 (recall 1/4). Without membership codes the
    metric refuses."""
    from affinetrack.eval.metrics import membership

    ids = [np.array([1, 2, 3, 4])] * 3
    xy = [np.array([[50.0, 10.0], [150.0, 10.0], [160.0, 20.0], [60.0, 30.0]])] * 3
    obs = [np.ones(4, bool), np.ones(4, bool), np.array([True, True, True, False])]
    member = [np.array([1, 1, 0, 0]), np.array([1, 1, 0, 0]), np.array([1, 2, 0, 0])]
    g = np.zeros((3, 2))
    rec = RunRecord("m", ids, xy, obs, g, g, 1.0, frame_member=member)
    m = membership(rec, _HalfPlaneTruth())
    assert m["object_set_rows"] == pytest.approx(1.5)
    assert m["purity"] == pytest.approx(2 / 3)
    assert m["object_set_by_birth"]["object"] == pytest.approx(1.0)
    assert m["object_set_by_birth"]["background"] == pytest.approx(0.5)
    assert m["object_recall"] == pytest.approx(2 / 3)
    assert m["background_precision"] == pytest.approx(1.0)
    assert m["background_recall"] == pytest.approx(0.25)
    with pytest.raises(ValueError, match="membership"):
        membership(RunRecord("none", ids, xy, obs, g, g, 1.0), _HalfPlaneTruth())
    with pytest.raises(ValueError, match="member codes"):
        RunRecord("bad", ids, xy, obs, g, g, 1.0, frame_member=[np.zeros(3)] * 3)


def test_membership_on_the_built_in_scene_keeps_the_object_set_on_the_object():
    """affinetrack affine on the built-in scene (`Scene()`, 120 frames): measured
    (python benches/membership.py --docs, docs/membership.md) purity 94.6 %, 9.3
    background-born rows a frame in the object set, object recall 88.5 %. Asserted with a
    margin: purity >= 92 %, at most 14 background-born rows a frame, recall >= 80 %."""
    from affinetrack import Tracker
    from affinetrack.eval.metrics import SceneTruth, membership

    scene = Scene()
    tr = Tracker(method="affine", roi=scene.object_roi(0), max_corners=300)
    res = [tr.step(scene.frame(k)) for k in range(scene.n_frames)]
    m = membership(RunRecord.from_results("affine", res, 1.0), SceneTruth(scene))
    assert m["purity"] >= 0.92, m
    assert m["object_set_by_birth"]["background"] <= 14.0, m
    assert m["object_recall"] >= 0.80, m
