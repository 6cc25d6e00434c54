"""Sub-pixel positions (issue "Real video", item 2; rust/track/refine.rs): every match the
structure keeps is reported aligned to its track's own template by translation
Lucas-Kanade and blended with the detection (`refine_window`, `refine_weight`); only the
reported positions change."""

from __future__ import annotations

import numpy as np
import pytest

from affinetrack import Tracker
from affinetrack import _core as core
from affinetrack.config import TrackerConfig
from affinetrack.eval import perturb
from affinetrack.eval.metrics import (
    ReferenceTracks,
    RunRecord,
    SceneTruth,
    load_suspect_ids,
    score,
    score_local_motion,
)
from affinetrack.eval.synthetic import Scene
from affinetrack.frames import frames as read_frames
from affinetrack.reference import ReferenceCore
from affinetrack.reference.twin import REFINE_GATE_PX
from affinetrack.state import reference_set_state

from .conftest import DATA, need_data

HOTEL = DATA / "cmu_hotel"
W = 11  # the default window (docs/refine.md); 0 = off


def _record(frames, **kw) -> RunRecord:
    tr = Tracker(**kw)
    return RunRecord.from_results("affine", [tr.step(f) for f in frames], 1.0)


@pytest.fixture(scope="module")
def hotel():
    ref = HOTEL / "reference_tracks"
    truth = ReferenceTracks(
        ref / "reference_tracks.csv", ignore=load_suspect_ids(ref / "reference_tracks_quality.csv")
    )
    return list(read_frames(HOTEL / "images")), truth


@need_data("cmu_hotel")
def test_refinement_brings_cmu_hotel_to_sub_pixel(hotel):
    """On cmu_hotel's first 25 frames (local-motion metric, 5 frames, every track): the
    median error with the refinement (refine_window 11, weight 0.9) against without it
    (refine_window 0). Measured (2026-12-22, the refinement reporting only): plain 0.252 ->
    0.199 px, JPEG q30 0.550 -> 0.293 px; correct/frame 281.5 -> 282.8 and 259.6 -> 263.6.
    Required: plain <= 0.215 px (0.016 margin) and
    >= 0.03 px better; JPEG >= 0.15 px better; correct/frame not lower by more than 2."""
    frames, truth = hotel
    frames = frames[:25]
    out = {}
    for name, frs in (("plain", frames), ("jpeg", perturb.jpeg(frames, quality=30))):
        for w in (0, W):
            lm = score_local_motion(_record(frs, refine_window=w), truth, horizon=5)
            out[name, w] = (lm["median_error"], lm["correct_per_frame"])
    assert out["plain", W][0] <= 0.215, out
    assert out["plain", 0][0] - out["plain", W][0] >= 0.03, out
    assert out["jpeg", 0][0] - out["jpeg", W][0] >= 0.15, out
    for name in ("plain", "jpeg"):
        assert out[name, W][1] >= out[name, 0][1] - 2.0, out


def test_refinement_on_the_built_in_scene():
    """Scene(n_frames=120) with its object roi, against the exact truth, without and with
    the refinement (refine_window 11). Measured (2026-12-22, the refinement reporting only):
    median error 0.345 -> 0.340 px (object tracks 0.504 -> 0.463), correct/frame 239.7 ->
    239.6, false rate 4.16 -> 4.14 %. Required: object median >= 0.025 px lower (measured
    0.041), all-track median lower, false rate at most 0.2 points higher."""
    sc = Scene(n_frames=120)
    frames = [sc.frame(k) for k in range(sc.n_frames)]
    truth = SceneTruth(sc)
    res = {w: score(_record(frames, roi=sc.object_roi(0), refine_window=w), truth) for w in (0, W)}
    obj = {w: res[w]["groups"]["object"]["median_error"] for w in res}
    assert obj[0] - obj[W] >= 0.025, obj
    assert res[W]["median_error"] < res[0]["median_error"]
    assert res[W]["false_rate"] <= res[0]["false_rate"] + 0.002


@need_data("cmu_hotel")
def test_a_running_mean_template_lowers_the_error_under_jpeg(hotel):
    """refine_blend 0.3 (the refinement template a running mean of the aligned windows)
    against 1 (the last window alone), cmu_hotel's first 25 frames, local-motion
    metric. Measured (2026-12-24): JPEG q30 median 0.2988 -> 0.2699 px, correct/frame
    274.8 -> 275.35; plain 0.1988 -> 0.1988 px, 285.25 -> 285.4. Required: JPEG <= 0.28 px
    (0.01 margin) and >= 0.015 px better (measured 0.029); plain not worse by more than
    0.005 px; correct/frame not lower by more than 1 on either."""
    frames, truth = hotel
    frames = frames[:25]
    out = {}
    for name, frs in (("plain", frames), ("jpeg", perturb.jpeg(frames, quality=30))):
        for b in (1.0, 0.3):
            lm = score_local_motion(_record(frs, refine_blend=b), truth, horizon=5)
            out[name, b] = (lm["median_error"], lm["correct_per_frame"])
    assert out["jpeg", 0.3][0] <= 0.28, out
    assert out["jpeg", 1.0][0] - out["jpeg", 0.3][0] >= 0.015, out
    assert out["plain", 0.3][0] <= out["plain", 1.0][0] + 0.005, out
    for name in ("plain", "jpeg"):
        assert out[name, 0.3][1] >= out[name, 1.0][1] - 1.0, out


@need_data("cmu_hotel")
def test_the_running_mean_search_template_keeps_more_tracks_under_jpeg(hotel):
    """search_running_mean (the direct search correlates the centre of the refinement
    template, a running mean of the aligned windows, not the last detection's patch),
    cmu_hotel's first 25 frames, local-motion metric. Measured (2026-12-25), off -> on:
    JPEG q30 correct/frame 275.8 -> 280.25, predicted rows a frame (frames 5-24) 12.55 ->
    6.25, false 0.29 % -> 0.16 %; plain 285.45 -> 286.7, 5.95 -> 3.85. Required: JPEG at
    least 2.5 correct a frame more (measured 4.45) and at most 9.5 predicted rows a frame
    (measured 6.25, off 12.55); plain not lower by more than 0.5; the false rate not up by
    more than 0.1 point on either."""
    frames, truth = hotel
    frames = frames[:25]
    out = {}
    for name, frs in (("plain", frames), ("jpeg", perturb.jpeg(frames, quality=30))):
        for on in (False, True):
            tr = Tracker(search_running_mean=on)
            res = [tr.step(f) for f in frs]
            rec = RunRecord.from_results("affine", res, 1.0)
            lm = score_local_motion(rec, truth, horizon=5)
            pred = float(np.mean([(r.state == 4).sum() for r in res[5:]]))
            out[name, on] = (lm["correct_per_frame"], pred, lm["false_rate"])
    assert out["jpeg", True][0] >= out["jpeg", False][0] + 2.5, out
    assert out["jpeg", True][1] <= 9.5, out
    assert out["plain", True][0] >= out["plain", False][0] - 0.5, out
    for name in ("plain", "jpeg"):
        assert out[name, True][2] <= out[name, False][2] + 0.001, out


def _scene_or_hotel(where: str):
    """(frames, roi): the built-in scene's first 40 frames with its roi, or cmu_hotel's
    first 20 whole (at JPEG quality 30 for "cmu_hotel_jpeg"); skips without the data."""
    if where == "scene":
        sc = Scene(n_frames=40)
        return [sc.frame(k) for k in range(40)], sc.object_roi(0)
    if not HOTEL.is_dir():
        pytest.skip(f"cmu_hotel not found under {DATA}")
    frames = list(read_frames(HOTEL / "images", max_frames=20))
    return (perturb.jpeg(frames, quality=30) if where.endswith("jpeg") else frames), None


@pytest.mark.parametrize("blend", [1.0, 0.3])
@pytest.mark.parametrize("where", ["scene", "cmu_hotel"])
def test_the_refinement_changes_only_the_reported_positions(where, blend):
    """Without refine_drop, with and without the refinement every frame has the same ids,
    states, memberships, mode, gaze and counts; the positions differ only on matched rows,
    by at most refine_weight x REFINE_GATE_PX, and many of them differ (the built-in
    scene's first 40 frames with its roi; cmu_hotel's first 20, whole frame); with the
    default template and with a running mean (refine_blend 0.3). (With refine_drop, the
    default, a refused alignment also drops a match: the next tests.)"""
    frames, roi = _scene_or_hotel(where)
    on = Tracker(roi=roi, refine_window=W, refine_blend=blend, refine_drop=False)
    off = Tracker(roi=roi, refine_window=0)
    moved = 0
    for k, f in enumerate(frames):
        a, b = on.step(f), off.step(f)
        where_k = f"frame {k}"
        np.testing.assert_array_equal(a.ids, b.ids, err_msg=where_k)
        np.testing.assert_array_equal(a.state, b.state, err_msg=where_k)
        np.testing.assert_array_equal(a.member, b.member, err_msg=where_k)
        assert a.mode == b.mode and a.fovea == b.fovea, where_k
        np.testing.assert_array_equal(a.gaze, b.gaze, err_msg=where_k)
        for c in ("n_matched", "n_rejected", "n_forced", "n_new", "n_searched"):
            assert getattr(a, c) == getattr(b, c), (where_k, c)
        d = np.hypot(*(a.xy - b.xy).T)
        assert (d[a.state != 1] == 0).all(), where_k
        assert d.max(initial=0.0) <= 0.9 * REFINE_GATE_PX + 1e-9, where_k
        moved += int((d > 1e-6).sum())
    assert moved > 10 * len(frames), moved


@pytest.mark.parametrize("where", ["scene", "cmu_hotel_jpeg"])
def test_a_refused_alignment_drops_only_matches_outside_the_object_set(where):
    """refine_drop on against off, the same frames: up to the first frame where the runs
    differ they are identical, and there every row that differs is a track matched
    without the drop and predicted with it, none of them in the object set; a freed corner
    may start a new track there; some frame differs (the built-in scene's first 40 frames
    with its roi; cmu_hotel's first 20 at JPEG quality 30, whole frame). One window for
    every track (refine_drop_window 0: the wider window outside the object set moves
    positions too; the next test)."""
    from affinetrack.codes import MATCHED, MEMBER_OBJECT, PREDICTED

    frames, roi = _scene_or_hotel(where)
    on = Tracker(roi=roi, refine_drop_window=0)
    off = Tracker(roi=roi, refine_drop=False)
    before = np.zeros(0, dtype=np.int64)  # the tracks alive before the frame
    for k, f in enumerate(frames):
        a, b = on.step(f), off.step(f)
        ra, rb = np.isin(a.ids, before), np.isin(b.ids, before)
        np.testing.assert_array_equal(a.ids[ra], b.ids[rb], err_msg=f"frame {k}")
        differ = a.state[ra] != b.state[rb]
        if differ.any():
            assert (a.state[ra][differ] == PREDICTED).all(), (k, a.state[ra][differ])
            assert (b.state[rb][differ] == MATCHED).all(), (k, b.state[rb][differ])
            assert (b.member[rb][differ] != MEMBER_OBJECT).all(), k
            assert a.n_matched == b.n_matched - int(differ.sum()), k
            # a freed corner may start a track: births only gain
            assert a.n_new >= b.n_new, k
            return
        np.testing.assert_array_equal(a.ids, b.ids, err_msg=f"frame {k}")
        np.testing.assert_array_equal(a.xy, b.xy, err_msg=f"frame {k}")
        assert a.n_matched == b.n_matched and a.mode == b.mode, k
        before = a.ids
    pytest.fail("refine_drop changed nothing in these frames")


@pytest.mark.parametrize("where", ["scene", "cmu_hotel_jpeg"])
def test_the_wider_window_changes_only_tracks_outside_the_object_set(where):
    """refine_drop_window (the default 15) against 0 (refine_window for every track), the
    same frames: identical through every KALMAN frame (before the structure exists every
    track is aligned in refine_window); up to the first frame where the runs differ they
    are identical, and there every row that differs (its state or its position) is a
    track outside the object set; some frame differs."""
    from affinetrack.codes import MEMBER_OBJECT

    frames, roi = _scene_or_hotel(where)
    wide, one = Tracker(roi=roi), Tracker(roi=roi, refine_drop_window=0)
    assert TrackerConfig().refine_drop_window > W
    before = np.zeros(0, dtype=np.int64)
    for k, f in enumerate(frames):
        a, b = wide.step(f), one.step(f)
        ra, rb = np.isin(a.ids, before), np.isin(b.ids, before)
        np.testing.assert_array_equal(a.ids[ra], b.ids[rb], err_msg=f"frame {k}")
        differ = (a.state[ra] != b.state[rb]) | (a.xy[ra] != b.xy[rb]).any(axis=1)
        if differ.any():
            assert a.mode == "affine", k
            assert (b.member[rb][differ] != MEMBER_OBJECT).all(), k
            return
        np.testing.assert_array_equal(a.ids, b.ids, err_msg=f"frame {k}")
        np.testing.assert_array_equal(a.xy, b.xy, err_msg=f"frame {k}")
        before = a.ids
    pytest.fail("refine_drop_window changed nothing in these frames")


def test_refined_rows_stay_within_the_gate_and_off_turns_it_off():
    """Every observed row lies on a detected corner or within refine_weight x
    REFINE_GATE_PX of one (or was searched); with refine_window 0 nothing is refined and
    the rows sit on corners exactly (but for searched ones)."""
    sc = Scene(n_frames=20)
    frames = [sc.frame(k) for k in range(sc.n_frames)]
    for w in (0, W):
        tr = Tracker(roi=sc.object_roi(0), refine_window=w)
        total = 0
        for f in frames:
            r = tr.step(f)
            total += r.n_refined
            seen = r.xy[r.state <= 2]
            d = np.hypot(*(seen[:, None, :] - r.corners[None, :, :]).transpose(2, 0, 1))
            dmin = d.min(axis=1)
            limit = 1e-12 if w == 0 else 0.9 * REFINE_GATE_PX + 1e-9
            assert (dmin > limit).sum() <= r.n_searched
        assert (total > 500) if w else (total == 0), total


def test_a_state_saved_before_the_refinement_loads_and_continues_without_it():
    """A state without the `lk` column and without refine_* in its config (as saved before
    the refinement existed) loads into both backends as refine_window 0 and continues
    exactly as the uninterrupted refine_window=0 run."""
    sc = Scene(n_frames=16)
    frames = [sc.frame(k) for k in range(sc.n_frames)]
    from affinetrack.harris import detect_corners

    corners = [detect_corners(f, max_corners=200) for f in frames]
    cfg = TrackerConfig(refine_window=0).core_dict()
    full = core.CoreTracker(cfg)
    outs = [full.step(f, c) for f, c in zip(frames, corners)]
    half = core.CoreTracker(cfg)
    for f, c in zip(frames[:8], corners[:8]):
        half.step(f, c)
    old = half.get_state()
    del old["lk"]
    old["config"] = {k: v for k, v in old["config"].items() if not k.startswith("refine_")}
    for backend in ("rust", "reference"):
        if backend == "rust":
            resumed = core.CoreTracker(cfg)
            resumed.set_state(old)
        else:
            resumed = ReferenceCore(cfg)
            reference_set_state(resumed, old)
        for k in range(8, 16):
            o = resumed.step(frames[k], corners[k])
            np.testing.assert_allclose(o["xy"], outs[k]["xy"], atol=1e-9)
            np.testing.assert_array_equal(o["ids"], outs[k]["ids"])
    # into a tracker that refines, the same state is refused, naming the difference
    with pytest.raises(ValueError, match="refine_window"):
        reference_set_state(ReferenceCore(TrackerConfig(refine_window=W).core_dict()), old)


@need_data("klt_example_sequence", "pepsi_can")
def test_dropping_refused_matches_smooths_the_tracks_under_jpeg():
    """Track smoothness (RMS second difference, the comparison's truth-free measure) at
    JPEG quality 30, whole frame, refine_drop on against off. Measured (2026-12-25) with
    the motion coherence off (`coherence_px=0`, the drop alone): klt_example_sequence 0.667
    against 0.858 px/frame² (0.78x), pepsi_can 0.550 against 0.784 (0.70x); most of the
    difference is a few tracks that jump between neighbouring corners. Required: at most
    0.88x off on each (measured + ~0.1). At the defaults (`coherence_px` 3, which drops
    many of the same jumps): 0.210 against 0.375 (0.56x) and 0.550 against 0.579 (0.95x);
    required: at most 0.88x on klt_example_sequence, no worse than off on pepsi_can."""
    from affinetrack.eval.metrics import track_smoothness

    out = {}
    for name in ("klt_example_sequence", "pepsi_can"):
        frs = perturb.jpeg(list(read_frames(DATA / name / "images")), quality=30)
        for coh in (0.0, 3.0):
            for drop in (True, False):
                rec = _record(frs, refine_drop=drop, coherence_px=coh)
                out[name, coh, drop] = track_smoothness(rec)
    print(f"\nsmoothness, (coherence_px, on / off): {out}")
    for name in ("klt_example_sequence", "pepsi_can"):
        assert out[name, 0.0, True] <= 0.88 * out[name, 0.0, False], out
    assert out["klt_example_sequence", 3.0, True] <= 0.88 * out["klt_example_sequence", 3.0, False]
    assert out["pepsi_can", 3.0, True] <= out["pepsi_can", 3.0, False], out
