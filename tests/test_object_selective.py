"""Object-selective structure: the affine model holds the object when the fovea is full of
background (admission to the object set, the background's motion, init without
background corners, the gaze continuous at the switch and fixed on one object point)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from affinetrack.codes import MEMBER_NAMES, MEMBER_OBJECT, STATE_CODES
from affinetrack.evaluate import (
    ReferenceTracks,
    RunRecord,
    SceneTruth,
    load_suspect_ids,
    score,
    switch_jumps,
)
from affinetrack.frames import frames
from affinetrack.synthetic import SURFACE_BACKGROUND, SURFACE_OBJECT, Scene
from affinetrack.tracker import Tracker

from .conftest import DATA, need_data


def _track(scene: Scene):
    tr = Tracker(roi=scene.object_roi(0))
    return [tr.step(scene.frame(k)) for k in range(scene.n_frames)]


@pytest.fixture(scope="module", params=[1.0, 2.0], ids=["old-density", "twice-old"])
def cluttered(request):
    """The built-in scene with the background of before commit cd90001 (clutter 1.0: 14
    rectangles per unit², checker patches 0.6) and twice that, tracked from the object's
    box in frame 0."""
    scene = Scene(clutter=request.param)
    return request.param, scene, _track(scene)


def test_gaze_never_leaves_the_object(cluttered):
    """The gaze stays on the object in every frame (not only in the mean).

    "On the object": within 3 px of the object's pixels (the occluder is left out of the
    mask, so a gaze point hidden behind it still counts as on the object: the same scene
    with occluder=False has the same object and motion). Measured: the gaze is on the
    object's pixels in all 120 frames at both densities (largest distance 0 px), gaze
    fixity 0.50 px (old density) and 0.75 px (twice); before this issue the old density
    gave 353 px. Asserted: at most 3 frames more than 3 px off, none more than 10 px off,
    fixity <= 3 px."""
    clutter, scene, res = cluttered
    clear = Scene(clutter=clutter, occluder=False)
    dist = []
    for k, r in enumerate(res):
        outside = (~clear.object_mask(k)).astype(np.uint8)
        dt = cv2.distanceTransform(outside, cv2.DIST_L2, 5)
        x, y = int(round(r.gaze[0])), int(round(r.gaze[1]))
        inside = 0 <= x < scene.width and 0 <= y < scene.height
        dist.append(float(dt[y, x]) if inside else np.inf)
    dist = np.array(dist)
    assert int((dist > 3.0).sum()) <= 3, np.round(dist, 1)
    assert dist.max() <= 10.0, np.round(dist, 1)
    fixity = score(RunRecord.from_results("affine", res, 1.0), SceneTruth(scene))["gaze_fixity"]
    assert fixity <= 3.0, fixity


def test_object_set_is_mostly_the_object(cluttered):
    """Rows reported as members of the object set belong to tracks born on the object.

    Measured (120 frames): 10.5 % (old density) and 13.9 % (twice) of the member=object
    rows belong to tracks born elsewhere — corners on the object's silhouette, whose
    birth point lies just off it, and background corners next to the object that
    moved with it for a few frames. Asserted: <= 20 %."""
    _clutter, scene, res = cluttered
    truth = SceneTruth(scene)
    # birth surface per track id (-2: not born yet; SURFACE_NONE is -1), bound where the
    # track is first seen new, matched or forced: ids are unique within a frame, so one
    # bind per frame for that frame's births. Vectorised from a per-row loop (one bind
    # per track, 4.2 s of the test): the same birth surface for every id and the same
    # counts, measured 23773 rows / 2871 off (old density), 22093 / 3782 (twice).
    birth = np.full(max(int(r.ids.max(initial=-1)) for r in res) + 1, -2, dtype=np.int64)
    rows = off = 0
    for k, r in enumerate(res):
        first = (birth[r.ids] == -2) & (r.state <= 2)
        if first.any():
            birth[r.ids[first]] = truth.bind(k, r.xy[first])[0][:, 0].astype(np.int64)
        counted = (r.member == MEMBER_OBJECT) & (birth[r.ids] != -2)
        rows += int(counted.sum())
        off += int((birth[r.ids[counted]] != SURFACE_OBJECT).sum())
    assert rows > 1000, rows
    assert off <= 0.2 * rows, (off, rows)


def test_gaze_jump_at_the_switch_is_within_the_objects_motion():
    """At the KALMAN -> AFFINE switch the affine origin is put under the gaze, so the gaze
    moves by no more than the object did that frame. Measured on the demo scene: one
    switch (frame 6), jump 1.99 px against the object's 3.51 px (before: 13.3 px)."""
    scene = Scene()
    res = _track(scene)
    jumps = switch_jumps(RunRecord.from_results("affine", res, 1.0), SceneTruth(scene))
    assert jumps, "no KALMAN -> AFFINE switch"
    for j in jumps:
        assert j["jump"] <= j["object_motion"], j


@pytest.mark.parametrize(("clutter", "seed"), [(1.0, 5), (2.0, 2), (2.0, 4), (2.0, 5)])
def test_gaze_jump_at_the_switch_in_clutter(clutter, seed):
    """In clutter the 5 factorised corners nearest the gaze can be more than gaze_hull_px
    away while the gaze is on the object, between its corners: the origin then stays under
    the gaze because the gaze lies inside the object set's hull. Measured (switch at frame
    6; jump / the object's motion, px): old/static seed 5 2.0 / 1.8, dense/static seed 2
    0.8 / 1.2, seed 4 5.7 / 6.1, seed 5 1.9 / 1.8; before (origin moved to the 5 nearest
    corners' mean) 8.9, 15.1, 24.9 and 11.3 px. Asserted: jump <= the object's motion + 0.5 px
    (the largest excess measured on the family is 0.3 px)."""
    scene = Scene(seed=seed, motion_seed=seed, clutter=clutter, n_frames=10)
    res = _track(scene)
    jumps = switch_jumps(RunRecord.from_results("affine", res, 1.0), SceneTruth(scene))
    assert jumps, "no KALMAN -> AFFINE switch"
    for j in jumps:
        assert j["jump"] <= j["object_motion"] + 0.5, j


@need_data("cmu_hotel")
def test_gaze_jump_at_the_switch_on_cmu_hotel():
    """The same on real video: measured one switch (frame 6), jump 0.25 px against the
    reference points' 1.88 px (95th percentile; before: 9.97 px); gaze fixity 0.20 px
    (before 3.66). Asserted: jump <= the reference points' motion; fixity <= 1 px."""
    ref_dir = DATA / "cmu_hotel" / "reference_tracks"
    truth = ReferenceTracks(
        ref_dir / "reference_tracks.csv",
        ignore=load_suspect_ids(ref_dir / "reference_tracks_quality.csv"),
    )
    tr = Tracker()
    res = [tr.step(f) for f in frames(DATA / "cmu_hotel" / "images")]
    rec = RunRecord.from_results("affine", res, 1.0)
    jumps = switch_jumps(rec, truth)
    assert jumps, "no KALMAN -> AFFINE switch"
    for j in jumps:
        assert j["jump"] <= j["object_motion"], j
    assert score(rec, truth)["gaze_fixity"] <= 1.0


def test_membership_is_reported_per_corner():
    """FrameResult.member holds a code per row; admitted corners appear once AFFINE mode is
    reached (at initialisation the factorised corners are admitted: >= min_affine_corners)."""
    scene = Scene(n_frames=20)
    res = _track(scene)
    for r in res:
        assert r.member.shape == r.ids.shape and r.member.dtype == np.uint8
        assert set(r.member_names) <= set(MEMBER_NAMES)
    assert any(r.mode == "affine" for r in res)
    assert (res[-1].member == MEMBER_OBJECT).sum() >= 8


@pytest.mark.parametrize("backend", ["rust", "reference"])
def test_panning_background_is_not_admitted_after_the_switch(backend):
    """On a panning background (dense clutter, seed 1) the background corners must not join
    the object set just after initialisation. Before initialisation the background is
    assumed static, so a panning one shows up in every track's background history; the
    admission test uses only the frames with structure (estimated background motion).
    Measured (the first 16 frames, initialisation at frame 5): born off the object, of the
    object set in frames 8-15, 11-23 % (frame 8: 11 of 98); with the test over all of a
    track's frames (before commit cfa4bf2) 61-65 % (frame 8: 179 of 279). Asserted:
    <= 35 % in each of frames 8-15."""
    scene = Scene(seed=1, motion_seed=1, clutter=2.0, background="pan")
    tr = Tracker(roi=scene.object_roi(0), backend=backend)
    birth: dict[int, int] = {}
    shares = []
    for k in range(16):
        r = tr.step(scene.frame(k))
        new = [j for j, i in enumerate(r.ids.tolist()) if i not in birth]
        if new:  # one surface lookup per frame for the tracks first seen in it
            for j, code in zip(new, scene.surface_at(k, r.xy[new])[0].tolist()):
                birth[int(r.ids[j])] = code
        members = [i for i, m in zip(r.ids.tolist(), r.member_names) if m == "object"]
        if k >= 8:
            assert members, k
            shares.append(np.mean([birth[i] != SURFACE_OBJECT for i in members]))
    print(f"\nshare of the object set born off the object, frames 8-15: {np.round(shares, 2)}")
    assert max(shares) <= 0.35, shares


def test_gaze_stays_on_one_point_while_the_structure_settles():
    """The gaze is re-anchored every frame on the 12 admitted corners nearest it (structure
    from >= 20 frames): the affine origin follows their structure as the estimates settle,
    so the gaze stays on the same object point. Without it, on the dense panning scene of
    seed 1 the origin's structure coordinates drifted with the estimates and the gaze slid
    across the object. Measured (120 frames): gaze fixity 3.86 px (6.9 px with 5 anchors and
    the origin moved at initialisation to the 5 nearest corners' mean; without the
    re-anchoring, commit cfa4bf2, 18.8 px). Asserted: <= 10 px (the issue's bar)."""
    scene = Scene(seed=1, motion_seed=1, clutter=2.0, background="pan")
    res = _track(scene)
    fixity = score(RunRecord.from_results("affine", res, 1.0), SceneTruth(scene))["gaze_fixity"]
    print(f"\ngaze fixity, dense/pan seed 1: {fixity:.2f} px")
    assert fixity <= 10.0, fixity


def test_a_track_that_moved_otherwise_is_no_corner_of_the_surround():
    """A structure outlier outside the object set whose match moves with the background is
    kept as the surround's (background_keep_px), unless its own recent frames show it
    moving otherwise (not with the background over admit_frames frames): a silhouette
    corner born on the background at the object's edge moves with the object, then stops
    on a static background corner and was kept there as the surround's for the rest of the
    run. Measured on sparse/static seed 3 (120 frames): the background-born tracks' false
    rate 7.24 % (correct/frame 89.1); before the history condition (main at 8008026)
    8.48 % (88.5). Asserted: <= 7.85 % (measured + 0.6 point, under the 8.48 without)."""
    scene = Scene(seed=3, motion_seed=3, clutter=None, background="static")
    res = _track(scene)
    bg = score(RunRecord.from_results("affine", res, 1.0), SceneTruth(scene))["groups"][
        "background"
    ]
    print(f"\nbackground-born false rate, sparse/static seed 3: {100 * bg['false_rate']:.2f} %")
    assert bg["false_rate"] <= 0.0785, bg["false_rate"]


def _surround_rejections(scene: Scene, ego: bool = False, **kw) -> tuple[float, dict]:
    """Per frame, the rejected matches of tracks born on the background that were correct
    (within 2 px of their truth point), and the run's score; `ego`: each step given the
    scene's true ego-motion."""
    tr = Tracker(roi=scene.object_roi(0), **kw)
    truth = SceneTruth(scene)
    res, handles, n = [], {}, 0
    for k in range(scene.n_frames):
        r = tr.step(scene.frame(k), ego_motion=scene.ego_motion(k) if ego else None)
        res.append(r)
        for j in np.flatnonzero(r.state != STATE_CODES["predicted"]):
            i = int(r.ids[j])
            if i not in handles and r.state[j] != STATE_CODES["rejected"]:
                handles[i] = truth.bind(k, r.xy[j : j + 1])[0]
        for j in np.flatnonzero(r.state == STATE_CODES["rejected"]):
            h = handles.get(int(r.ids[j]))
            if h is None or int(h[0, 0]) != SURFACE_BACKGROUND:
                continue
            xy, vis = truth.locate(k, h)
            n += bool(vis[0]) and float(np.hypot(*(r.xy[j] - xy[0]))) <= 2.0
    rec = RunRecord.from_results("affine", res, 1.0)
    return n / (scene.n_frames - 1), score(rec, truth)


def test_the_surrounds_correct_matches_are_kept():
    """A structure outlier outside the object set whose displacement is the background's
    keeps its match (background_keep_px, default 1 px): the object's structure cannot test
    a corner of the surround, and rejecting it threw a correct correspondence away every
    frame. Measured on the built-in scene (120 frames, 2026-12-24, a deferred searched match
    the budget has no room for reported predicted, not rejected; predicted tracks searched):
    correct background matches rejected per frame 50.6 with background_keep_px=0 (every
    outlier rejected) and 5.9 at the default; correct/frame (all tracks) 213.3 -> 241.5;
    false rate 4.28 % -> 4.21 %. Of the 5.9, 3.9 are 22 background tracks lost at frames
    12-15 and found by the search every frame after, each 1.6-1.8 px from its last position
    plus the background's motion summed since (on a static surround that sum is -1.64 px:
    the background motion of those early frames is the median over a surround the object's
    not yet admitted corners outnumber), so they fail the 1 px test; before predicted
    tracks were searched they were predicted (1.8 a frame rejected), the same tracks lost.
    Asserted: at most 8.9 rejected per frame (the default's measured value + 3) and at
    least 15 fewer than with 0 (measured 44.7); correct/frame at least 20 higher (measured
    28.2); false rate at most 0.5 percentage points above (measured -0.07)."""
    scene = Scene()
    off, s_off = _surround_rejections(scene, background_keep_px=0.0)
    on, s_on = _surround_rejections(scene)
    print(
        f"\ncorrect background matches rejected per frame: {off:.1f} (0) -> {on:.1f} (default);"
        f" correct/frame {s_off['correct_per_frame']:.1f} -> {s_on['correct_per_frame']:.1f};"
        f" false {100 * s_off['false_rate']:.2f} % -> {100 * s_on['false_rate']:.2f} %"
    )
    assert on <= 8.9, on
    assert off - on >= 15.0, (off, on)
    assert s_on["correct_per_frame"] >= s_off["correct_per_frame"] + 20.0
    assert s_on["false_rate"] <= s_off["false_rate"] + 0.005


def test_the_surround_is_kept_through_a_shaking_camera():
    """The background test of a corner re-found after frames unseen compares its
    displacement with the background's summed over those frames (each frame's own), not
    with this frame's times their number: under a shaking camera the background jumps by a
    different vector every frame. Measured on Scene(seed=1, motion_seed=1, clutter=1.0,
    camera="shake"), 120 frames, the true ego-motion given (2026-12-22): correct background
    matches rejected per frame 43.5 with (missed + 1) x this frame's, 15.8 with the sum, most
    of them matches of the direct search deferred behind the births that the budget had no
    room for (0.3 with search_radius=0); correct/frame (all tracks) 213.5 -> 247.8 (the same
    scene with camera="still": 254.4); false rate 4.95 % -> 4.78 %. Since those are reported
    predicted, not rejected, and predicted tracks are searched too (2026-12-24): 1.1
    rejected per frame, correct/frame 250.8, false rate 4.53 %. Asserted: at most 4.1
    rejected per frame (measured + 3), correct/frame at least 243 (measured - ~8) and false
    rate at most 5.5 % (+ 1 point)."""
    scene = Scene(seed=1, motion_seed=1, clutter=1.0, camera="shake")
    rej, s = _surround_rejections(scene, ego=True)
    print(
        f"\ncorrect background matches rejected per frame {rej:.1f}; correct/frame "
        f"{s['correct_per_frame']:.1f}; false {100 * s['false_rate']:.2f} %"
    )
    assert rej <= 4.1, rej
    assert s["correct_per_frame"] >= 243.0, s["correct_per_frame"]
    assert s["false_rate"] <= 0.055, s["false_rate"]


def test_an_occluders_matches_do_not_drag_the_basis_fit():
    """Model health acted on (robust_fit_residual, default 3): on the sparse static scene of
    seed 4 the occluder crosses the object in frames 39-44 and its corners are matched in
    place of the object corners it covers; the least-squares basis fit over the basis set,
    dragged by them, had a median normalised residual of 6-51 and the gaze left the object
    by up to 11.6 px. The least-median fit of a local group of the basis set replaces it,
    and the basis set's outliers under that local fit are judged without the fit's own
    variance (as it was chosen): with it, the local group's extrapolated covariance put
    all 50 inside the gate at frame 39 and the re-fit took the intruders back. Measured
    (frames 0-45, the gaze's fixity over frames 20-45 and its largest distance from that
    object point in frames 36-45; 2026-12-24): 0.52 px and 1.55 px at the default, 4.92 px
    and 14.20 px with 0 (off), 1.20 px and 2.96 px with the local fit's own variance in the
    outlier gate (main at 284fe7d); with predicted tracks searched too (2026-12-24, later):
    0.51 / 1.48 px, off 4.55 / 17.08 px; with refine_drop and the regain's least truncated
    cost (2026-12-25): 0.62 / 2.06 px, off 4.10 / 19.52 px; with coherence_px 3 the default
    (2026-12-25, later): 0.62 / 2.01 px, off 2.39 / 11.07 px. Asserted: fixity <= 0.9 px and
    distance <= 2.3 px (set at measured + ~0.4 and + ~0.75; now + 0.28 and + 0.29; the
    variance in the gate fails both), and off at least twice as far (the test can fail
    both ways). Since the new tracks' search and the wider refinement window outside the
    object set are on by default (2026-12-25) the default gives 0.61 / 1.87 px and off
    0.80 / 2.69 px: the robust fit's own effect is compared with both of them off (0.62 /
    2.01 px against 2.39 / 11.07), the limits hold at the defaults too. Since the corner
    budget caps the observed tracks (2026-12-25, update.rs evict) the default gives 0.59 /
    1.83 px, the two off 0.58 / 1.78 px and the robust fit off too 0.79 / 2.78 px: the
    occluder's corners, tracks that come back over the budget, drag the fit less without
    it, and the off run's largest distance is 1.56x the robust fit's, not 2x. Asserted
    for it now: >= 1.3x (measured 1.56x)."""
    scene = Scene(seed=4, motion_seed=4)
    truth = SceneTruth(scene)

    def run(**kw):
        tr = Tracker(roi=scene.object_roi(0), **kw)
        g = np.array([tr.step(scene.frame(k)).gaze for k in range(46)], float)
        g[:20] = np.nan
        fix, _, x = truth.fixity(g)
        p = np.array([scene.project(k, x[None])[0][0] for k in range(46)])
        return fix, float(np.nanmax(np.hypot(*(g - p).T)[36:]))

    before = {"search_new_tracks": False, "refine_drop_window": 0}
    on, off = run(**before), run(robust_fit_residual=0.0, **before)
    now = run()
    print(f"\nfixity, largest distance: default {now[0]:.2f} / {now[1]:.2f} px;", end=" ")
    print(f"without the two: {on[0]:.2f} / {on[1]:.2f} px, off {off[0]:.2f} / {off[1]:.2f}")
    for got in (on, now):
        assert got[0] <= 0.9, got
        assert got[1] <= 2.3, got
    assert off[1] >= 1.3 * on[1], (on, off)


def test_a_local_fit_that_splits_the_basis_set_does_not_replace_the_first():
    """The old/pan family scene with a second object, seed 1: at frame 38 (main at
    027f1c4) the first fit over the basis set (50 corners, 5 of them the occluder's) had a
    median of 3.63 with 92 % of the basis set inside the gate; the least-median local fit
    (median 0.45) left only 54 % inside, and taking it made the gaze jump 18.6 px that frame
    (the run's gaze fixity 15.1 px). A local fit now replaces the first only if no fewer of
    the basis set lie inside the gate under it. Measured then: fixity over the 120 frames
    1.00 px, basis_inliers >= 0.88 over frames 30-49, and the twin with the least-median
    rule 0.54 inliers at frame 38. Since the template refresh of the direct search
    (2026-12-24) the track sets of this run differ and the least-median rule no longer
    splits the basis set here (the twin with it: fixity 1.10 px, least inliers 0.88, largest
    gaze step 5.2 px), so that counterfactual is no longer asserted. Measured now (predicted
    tracks searched too, 2026-12-24): fixity 1.18 px, least basis_inliers 0.86 (1.10 / 0.88
    before); with refine_drop and the regain's least truncated cost (2026-12-25): 1.27 px,
    0.86. Asserted: fixity <= 1.5 px (set at + 0.32, now + 0.23), inliers >= 0.78
    (-0.08)."""
    from affinetrack.eval.synthetic import scene_family

    ((_, scene),) = [
        (label, sc)
        for label, sc in scene_family(seeds=[1], n_frames=120, clutter=(1.0,), second_object=True)
        if label.startswith("old/pan")
    ]
    tr = Tracker(roi=scene.object_roi(0))
    res = [tr.step(scene.frame(k)) for k in range(scene.n_frames)]
    fix = SceneTruth(scene).fixity(np.array([r.gaze for r in res]))[0]
    inl = min(r.basis_inliers for r in res[30:50])
    print(f"\nfixity {fix:.2f} px, least basis_inliers {inl:.2f}")
    assert fix <= 1.5, fix
    assert inl >= 0.78, inl


def test_a_local_fit_extrapolated_off_the_object_does_not_replace_the_first():
    """The old/pan family scene of seed 4 (120 frames, the object's box as roi), where the
    occluder's crossing takes the model's consensus in frames 38-41. A local fit replaces
    the first by its truncated cost over the basis set (mean of min(q, robust_fit_residual)):
    at fdd95c9, where the least median replaced it with that cost as its only bar, a group
    of 8 that fitted its neighbours tightly was taken at frame 41 although it put the gaze
    about 130 px off the object (fixity 12.84 px over the run). Measured (2026-12-25):
    fixity 0.42 px, largest distance of the gaze from that object point 1.47 px. Asserted:
    fixity <= 0.8 px (+ ~0.4), largest distance <= 3 px (+ ~1.5)."""
    from affinetrack.eval.synthetic import scene_family

    ((_, scene),) = [
        (label, sc)
        for label, sc in scene_family(seeds=[4], n_frames=120)
        if label.startswith("old/pan/")
    ]
    tr = Tracker(roi=scene.object_roi(0))
    g = np.array([tr.step(scene.frame(k)).gaze for k in range(scene.n_frames)], float)
    fix, _, x = SceneTruth(scene).fixity(g)
    p = np.array([scene.project(k, x[None])[0][0] for k in range(scene.n_frames)])
    far = float(np.hypot(*(g - p).T).max())
    print(f"\nfixity {fix:.2f} px, largest distance {far:.2f} px")
    assert fix <= 0.8, fix
    assert far <= 3.0, far


def test_weak_searched_matches_fit_no_basis():
    """With the object set's lower search threshold (search_correlation_object 0.85) the
    corners found below search_correlation are *weak*: tested by the structure, but in no
    basis fit (the first fit, the local fits of the regained consensus, the re-fit) and
    adding nothing to their structure. Checked on the twin over the occluder crossing
    above (frames 0-45), frame by frame: no weak track among any fit's corners, and no
    weak track still matched whose structure count grew; some frames have weak matches.

    What this crossing does to the opt-in's gaze is not asserted: with those matches kept
    out of the fits it measured fixity 0.81 px (largest distance 2.50 px; 1.71 / 5.56 with
    them in), but since the sub-pixel judgement of searched peaks and the births kept off
    searched corners (2026-12-22) the opt-in lost the model here, 5.76 / 21.6 px, against
    0.62 / 1.68 at the default; since a replacing local fit judges the basis set's outliers
    without its own variance (2026-12-24) it measures 1.14 / 4.92 px against 0.52 / 1.55,
    and with predicted tracks searched too 0.87 / 3.08 px against 0.51 / 1.48 (fixity over
    frames 20-45 / largest distance in 36-45, as the test above):
    `python benches/sensitivity.py --docs` has the opt-in's row over the scene family; it
    stays off by default."""
    scene = Scene(seed=4, motion_seed=4)
    tr = Tracker(roi=scene.object_roi(0), search_correlation_object=0.85, backend="reference")
    core = tr._core
    fitted: list[int] = []
    weak_ids: set[int] = set()
    fit = core._fit

    def logged(idx, match, z_all):
        fitted.extend(idx)
        weak_ids.update(core.tracks[i].id for i in core._weak)  # indices of this frame
        return fit(idx, match, z_all)

    core._fit = logged
    n_weak = 0
    for k in range(46):
        fitted.clear()
        weak_ids.clear()
        counts = {t.id: t.s_count for t in core.tracks}
        tr.step(scene.frame(k))
        assert not core._weak & set(fitted), f"frame {k}: a weak match in a basis fit"
        for t in core.tracks:
            if t.id in weak_ids and t.state == STATE_CODES["matched"]:
                assert t.s_count == counts[t.id], f"frame {k}: track {t.id} accumulated"
        n_weak += len(weak_ids)
    assert n_weak > 0


def test_the_object_set_is_matched_through_an_abrupt_reversal():
    """The sparse static scene of seed 4 reverses its motion between frames 60 and 61
    (-4.2 -> +4.2 px/frame, so every constant-velocity prediction is 8.4 px off). Measured
    at frame 61 (rust/track/match_.rs, the object set matched again at its last position):
    258 matched, 15 new tracks, the model still AFFINE with its basis fit's median
    normalised residual 1.03; without the second matching 157 matched, 77 new (new tracks
    on the object's own corners), residual 2.22. Asserted: >= 230 matched, <= 40 new, still
    AFFINE at frames 61-63."""
    scene = Scene(seed=4, motion_seed=4)
    tr = Tracker(method="affine", roi=scene.object_roi(0))
    res = [tr.step(scene.frame(k)) for k in range(64)]
    assert res[60].mode == "affine"
    assert res[61].n_matched >= 230, res[61].n_matched
    assert res[61].n_new <= 40, res[61].n_new
    assert [r.mode for r in res[61:]] == ["affine"] * 3
