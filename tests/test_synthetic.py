"""Tests of the built-in synthetic scene and of its ground truth (affinetrack.synthetic)."""

from __future__ import annotations

import hashlib

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from affinetrack import synthetic
from affinetrack.synthetic import Scene


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene()


def _on_object_points(scene: Scene, k: int, n: int, seed: int = 0):
    """n random image points inside the object ROI of frame k that see the object."""
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = scene.object_roi(k)
    xy = np.column_stack((rng.uniform(x0, x1 - 1, 4 * n), rng.uniform(y0, y1 - 1, 4 * n)))
    surf, on = scene.backproject(k, xy)
    return xy[on][:n], surf[on][:n]


# sha256 of frames 0, 37, 119 and of a digest of the truth (poses, backproject of a grid,
# project of the checker points, rounded to 1e-9), recorded with the code of commit 9830c5e
# (before clutter, background and motion_seed existed; cv2 4.14.0, numpy 2.4.6) by
#   PYTHONPATH=python:. python -c "import tests.test_synthetic as t; t.print_default_hashes()"
# The defaults must keep rendering exactly these frames (another cv2 build may differ in
# the last bit of a warp and so change the frame hashes, not the truth hash).
_RECORDED_HASHES = {
    "default": (
        "59e9f15ac10e75da0b73d04f8dc1a59181ed2fdb725fcd33863b091154445c5f",
        "b5d0e399ac51cbfaac09fa1fecc97aef47b77c4a98b65f3088f36918141efd94",
        "a7810e30a4e649b0fd91cec7a866b85fdd2fbb8762ca1c9bb902319e3e8f6ed1",
        "b85d623f3c8bfaccb892c178ab9dd95a065789db363beac8b6cb0de70473e4b9",
    ),
    "seed3_no_occluder": (
        "0a34d27e48ce6d4e9900c31bf5f1bce7dccdf642074c04b2fe59a728779df9bf",
        "e4a642ba2b374d9739a9f962a92623a98a51fd8625fc3ccc3327d04f6fc0748d",
        "3b3f630f5f8b5b765c3d8855866fd2ba7bc49960ab4a64a57feea24d844a8986",
        "b2038d88d087146f15b07d5c317f0631e41e7d81f7689ca62c6cb09896f4ee50",
    ),
}
_HASHED_SCENES = {"default": {}, "seed3_no_occluder": {"seed": 3, "occluder": False}}


def _truth_digest(sc: Scene) -> str:
    h = hashlib.sha256()
    grid = np.stack(np.meshgrid(np.arange(0, 640, 7.3), np.arange(0, 480, 6.1)), -1)
    grid = grid.reshape(-1, 2)
    for k in (0, 37, 119):
        rot, t = sc.pose(k)
        surf, on = sc.backproject(k, grid)
        xy, vis = sc.project(k, sc.checker_points)
        for a in (rot, t, surf, xy):
            h.update(np.round(np.nan_to_num(a, nan=-99.0), 9).tobytes())
        h.update(on.tobytes())
        h.update(vis.tobytes())
    return h.hexdigest()


def _hashes(kwargs: dict) -> tuple[str, ...]:
    sc = Scene(**kwargs)
    frames = tuple(hashlib.sha256(sc.frame(k).tobytes()).hexdigest() for k in (0, 37, 119))
    return (*frames, _truth_digest(sc))


def print_default_hashes() -> None:
    for name, kwargs in _HASHED_SCENES.items():
        print(name, _hashes(kwargs))


@pytest.mark.parametrize("name", sorted(_HASHED_SCENES))
def test_defaults_render_the_recorded_frames(name):
    """Scene() and Scene(seed=3, occluder=False) are byte-identical to the recorded ones."""
    assert _hashes(_HASHED_SCENES[name]) == _RECORDED_HASHES[name]


def test_frame_dtype_shape_and_frames():
    sc = Scene(n_frames=5, width=320, height=240)
    f = sc.frame(0)
    assert f.dtype == np.uint8
    assert f.shape == (240, 320)
    assert f.flags["C_CONTIGUOUS"]
    frames = list(sc.frames())
    assert len(frames) == 5
    np.testing.assert_array_equal(frames[3], sc.frame(3))
    assert (sc.n_frames, sc.width, sc.height) == (5, 320, 240)
    # The default image is really textured, not blank.
    assert Scene().frame(0).std() > 30


def test_determinism():
    a, b = Scene(seed=3), Scene(seed=3)
    for k in (0, 37, 60, 119):
        np.testing.assert_array_equal(a.frame(k), b.frame(k))
    # Random access: a frame does not depend on what was rendered before it.
    np.testing.assert_array_equal(a.frame(5), Scene(seed=3).frame(5))
    assert not np.array_equal(Scene(seed=4).frame(0), a.frame(0))
    # Noise is seeded per frame: consecutive frames of a static region differ only by noise.
    assert not np.array_equal(a.frame(1), a.frame(0))


@pytest.mark.parametrize("k", [0, 30, 61, 119])
def test_backproject_project_round_trip(scene, k):
    xy, surf = _on_object_points(scene, k, 500, seed=k)
    assert len(xy) >= 200
    xy2, vis = scene.project(k, surf)
    assert vis.all()
    np.testing.assert_allclose(xy2, xy, atol=1e-6, rtol=0)
    # Points that see background or the occluder give NaN rows.
    bg = np.array([[2.0, 2.0], [scene.width - 3.0, scene.height - 3.0]])
    s_bg, on_bg = scene.backproject(k, bg)
    assert not on_bg.any() and np.isnan(s_bg).all()


def _detect(img: np.ndarray, mask: np.ndarray) -> np.ndarray:
    c = cv2.goodFeaturesToTrack(
        img, 400, 0.02, 8, mask=mask.astype(np.uint8) * 255, blockSize=5
    ).astype(np.float32)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-3)
    cv2.cornerSubPix(img, c, (4, 4), (-1, -1), crit)
    return c.reshape(-1, 2).astype(np.float64)


def test_truth_matches_rendered_corners(scene):
    """Corners detected in frame k, carried to k+1 by the truth, land on the corners
    detected in frame k+1: the truth is the geometry the pixels were rendered with.

    Corners: cv2.goodFeaturesToTrack + cv2.cornerSubPix on the default scene (noise 2.0),
    keeping those whose 5-px ring lies on the object (not on the silhouette). A corner is
    re-detected when a frame k+1 corner lies within 2 px of its predicted position.
    Measured (seed 0) over the 5 frame pairs below: 499 corners, 88 % re-detected; of those,
    92.5 % lie within 0.5 px, median error 0.096 px (seeds 1, 2, 3, 7: 89-95 % within
    0.5 px, median 0.08-0.11 px). The few errors of 0.5-2 px are
    corners where cornerSubPix did not converge (left at an integer position). This test
    is blind to an error common to both frames; the checker test below is absolute.
    """
    ang = np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False)
    ring = 5.0 * np.column_stack((np.cos(ang), np.sin(ang)))
    errors, n_detected = [], 0
    for k in (0, 3, 70, 71, 100):
        ca = _detect(scene.frame(k), scene.object_mask(k))
        cb = _detect(scene.frame(k + 1), scene.object_mask(k + 1))
        surf, on = scene.backproject(k, ca)
        for i in np.flatnonzero(on):
            on[i] = scene.backproject(k, ca[i] + ring)[1].all()
        xy, vis = scene.project(k + 1, surf[on])
        xy = xy[vis]
        n_detected += len(xy)
        d = np.linalg.norm(xy[:, None, :] - cb[None, :, :], axis=2).min(axis=1)
        errors.append(d[d < 2.0])
    err = np.concatenate(errors)
    frac_redetected = len(err) / n_detected
    frac_half_px = float(np.mean(err < 0.5))
    median = float(np.median(err))
    print(
        f"\ntruth vs detected corners: {n_detected} corners, {frac_redetected:.1%} re-detected, "
        f"{frac_half_px:.1%} within 0.5 px, median {median:.3f} px"
    )
    assert n_detected >= 300
    assert frac_redetected >= 0.75
    assert frac_half_px >= 0.85
    assert median < 0.2


_SUBPIX_CRIT = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)


def _subpix_errors(frame: np.ndarray, pts: np.ndarray, half: int) -> np.ndarray:
    """px distance from each true corner `pts` (n, 2) to where cv2.cornerSubPix, started
    0.7 px away ((+0.5, -0.5)) with a (2 half + 1)^2 window, converges in `frame`."""
    start = (pts + np.array([0.5, -0.5])).astype(np.float32).reshape(-1, 1, 2)
    found = cv2.cornerSubPix(frame, start, (half, half), (-1, -1), _SUBPIX_CRIT)
    return np.linalg.norm(found.reshape(-1, 2) - pts, axis=1)


def _object_checker_errors(scene: Scene) -> np.ndarray:
    """cornerSubPix errors (px) of the object's checker corners in every 5th frame (see
    the test below)."""
    ang = np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False)
    ring = 6.0 * np.column_stack((np.cos(ang), np.sin(ang)))
    errors = []
    for k in range(0, scene.n_frames, 5):
        xy, vis = scene.project(k, scene.checker_points)
        pts = xy[vis]
        dist = np.linalg.norm(pts[:, None, :] - xy[None, :, :], axis=2)
        dist[dist == 0.0] = np.inf
        keep = np.nanmin(dist, axis=1) >= 7.0
        for i in np.flatnonzero(keep):
            keep[i] = scene.backproject(k, pts[i] + ring)[1].all()
        errors.append(_subpix_errors(scene.frame(k), pts[keep], 3))
    return np.concatenate(errors)


def test_checker_corners_are_where_the_truth_projects_them(scene):
    """Absolute check of the truth against the pixels, in every 5th frame.

    The inner corners of the checker patches (``scene.checker_points``, known surface
    points) are projected into the frame; cv2.cornerSubPix started 0.7 px away from the
    projection converges on the rendered X-junction. Kept: visible corners whose 6-px ring
    sees the object and whose nearest neighbouring checker corner is >= 7 px away (the
    7x7 window must hold one junction; grazing faces compress the cells to ~4 px).
    Measured (default scene, seed 0, noise 2.0): 237 corners, median error 0.050 px, 90 %
    within 0.081 px (seeds 1, 2, 3, 7: median 0.041-0.049 px, 90 % within 0.07-0.11 px).
    A 0.3-px offset, a 0.25-px shift, a half-texel texture offset or a 0.3 % scale error
    between renderer and truth each fail this test.
    """
    err = _object_checker_errors(scene)
    print(
        f"\nchecker corners vs truth: {len(err)} corners, median {np.median(err):.3f} px, "
        f"90 % within {np.percentile(err, 90):.3f} px"
    )
    assert len(err) >= 150
    assert np.median(err) < 0.1
    assert np.percentile(err, 90) < 0.2


def test_occluder_hides_then_reveals():
    sc = Scene(noise_sigma=0.0)
    free = Scene(noise_sigma=0.0, occluder=False)
    _, surf = _on_object_points(sc, 0, 600)
    frames = np.arange(sc.n_frames)
    vis = np.array([sc.project(k, surf)[1] for k in frames])  # (n_frames, n)
    vis_free = np.array([free.project(k, surf)[1] for k in frames])
    assert len(sc.occluder_frames) > 0 and len(free.occluder_frames) == 0
    by_occluder = vis_free & ~vis  # hidden only because of the bar
    assert not by_occluder[[k for k in frames if k not in sc.occluder_frames]].any()

    hidden_runs = []
    for j in range(surf.shape[0]):
        ks = np.flatnonzero(by_occluder[:, j])
        if ks.size == 0 or not np.all(np.diff(ks) == 1):
            continue
        first, last = ks[0], ks[-1]
        if vis[first - 1, j] and last + 1 < sc.n_frames and vis[last + 1, j]:
            hidden_runs.append((j, first, last))
    lengths = np.array([last - first + 1 for _, first, last in hidden_runs])
    assert len(hidden_runs) >= 50, "a group of object points is hidden, then revealed"
    assert np.median(lengths) >= 4 and lengths.max() >= 8

    # The bar is in the pixels: where a point is hidden the image shows something else than
    # the object, and the truth says the pixel does not see the object.
    j, first, last = max(hidden_runs, key=lambda r: r[2] - r[1])
    k = (first + last) // 2
    xy, _ = sc.project(k, surf[j : j + 1])
    assert not sc.backproject(k, xy)[1][0]
    c, r = np.rint(xy[0]).astype(int)
    patch = (slice(r - 2, r + 3), slice(c - 2, c + 3))
    assert np.abs(sc.frame(k)[patch].astype(int) - free.frame(k)[patch].astype(int)).max() > 20


def test_visibility_outside_image_behind_camera_and_nan(scene):
    far = np.array([[6.0, 0.0, 0.0], [-6.0, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, -5.0, 0.0]])
    for k in (0, 60):
        xy, vis = scene.project(k, far)
        outside = (
            (xy[:, 0] < -0.5)
            | (xy[:, 0] >= scene.width - 0.5)
            | (xy[:, 1] < -0.5)
            | (xy[:, 1] >= scene.height - 0.5)
        )
        assert outside.all() and not vis.any()
        s, on = scene.backproject(k, xy)
        assert not on.any() and np.isnan(s).all()
    rot, t = scene.pose(0)
    behind = (rot.T @ (np.array([0.0, 0.0, -1.0]) - t))[None, :]  # camera-frame z = -1
    xy, vis = scene.project(0, behind)
    assert not vis[0] and np.isnan(xy).all()
    xy, vis = scene.project(0, np.array([[np.nan, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    assert np.isnan(xy[0]).all() and not vis[0]
    assert np.isfinite(xy[1]).all() and not vis[1]  # the origin is inside the box


def test_self_occlusion():
    sc = Scene(occluder=False)
    # Centre of the top of the large box: under the small box, never visible.
    under = np.array([[0.0, -0.45, 0.0]])
    # Centres of the six faces of the large box.
    centres = np.array([[s * 0.6 * (a == 0), s * 0.45 * (a == 1), s * 0.45 * (a == 2)]
                        for a in range(3) for s in (-1, 1)], dtype=float)  # fmt: skip
    normals = np.sign(centres)
    for k in range(0, sc.n_frames, 7):
        assert not sc.project(k, under)[1][0]
        rot, t = sc.pose(k)
        facing = np.einsum("ij,nj,ni->n", rot, normals, centres @ rot.T + t) < 0
        vis = sc.project(k, centres)[1]
        assert not vis[~facing].any()  # back faces are hidden
        assert vis[facing].sum() >= 2  # several faces seen: the object is 3-D
        # The visible face centres are exactly what backprojection sees there.
        xy, _ = sc.project(k, centres[vis])
        np.testing.assert_allclose(sc.backproject(k, xy)[0], centres[vis], atol=1e-9)


def test_abrupt_change_makes_velocity_jump():
    def accelerations(sc):
        o = np.array([sc.object_origin_xy(k) for k in range(sc.n_frames)])
        v = np.diff(o, axis=0)  # v[k] = o[k+1] - o[k]
        return np.linalg.norm(np.diff(v, axis=0), axis=1)  # acc[k-1] = |v[k] - v[k-1]|

    sc = Scene()
    (kc,) = sc.change_frames
    acc = accelerations(sc)
    jump = acc[kc - 1]
    others = np.delete(acc, [kc - 2, kc - 1, kc])
    assert jump > 4.0  # px/frame: the translation reverses
    assert jump > 10 * others.max()
    smooth = Scene(abrupt_change=False)
    assert smooth.change_frames == ()
    assert accelerations(smooth).max() < 0.5
    # Origin truth agrees with project().
    for k in (0, kc, kc + 1):
        xy, _ = sc.project(k, np.zeros((1, 3)))
        np.testing.assert_allclose(sc.object_origin_xy(k), xy[0], atol=1e-9)


def test_motion_is_modest_and_object_in_view(scene):
    _, surf = _on_object_points(scene, 0, 400)
    xy = np.array([scene.project(k, surf)[0] for k in range(scene.n_frames)])
    step = np.linalg.norm(np.diff(xy, axis=0), axis=2)
    assert 1.0 <= np.median(step) <= 4.0
    assert np.percentile(step, 99) <= 8.0
    for k in range(0, scene.n_frames, 10):
        x0, y0, x1, y1 = scene.object_roi(k)
        assert 0 < x0 < x1 < scene.width and 0 < y0 < y1 < scene.height
        assert scene.width / 4 < x1 - x0 < scene.width * 0.6
        assert scene.height / 3 < y1 - y0 < scene.height * 0.7
    rot, _ = scene.pose(10)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)


def test_depth_order_occluder_object_background(scene):
    """The renderer paints background, object, occluder in that order: check the depths."""
    for k in range(scene.n_frames):
        rot, t = scene.pose(k)
        z = (scene._verts @ rot.T + t)[:, 2]
        assert z.min() > synthetic._Z_OCCLUDER and z.max() < synthetic._Z_BACKGROUND


def test_object_roi_covers_visible_pixels(scene):
    for k in (0, 30, 90):
        x0, y0, x1, y1 = scene.object_roi(k)
        mask = scene.object_mask(k)
        assert mask.any()
        assert not mask[:, :x0].any() and not mask[:, x1:].any()
        assert not mask[:y0].any() and not mask[y1:].any()
        assert mask[:, x0 + 3].any() and mask[y1 - 4].any()
    assert Scene().object_roi() == scene.object_roi(0)


def test_no_distractors_gives_flat_background():
    sc = Scene(distractors=False, occluder=False, noise_sigma=0.0)
    f = sc.frame(10)
    grown = cv2.dilate(sc.object_mask(10).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    assert np.all(f[~grown] == 128)
    assert Scene(noise_sigma=0.0, occluder=False).frame(10)[~grown].std() > 30


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"n_frames": 1}, "n_frames"),
        ({"n_frames": 10.5}, "n_frames"),
        ({"n_frames": True}, "n_frames"),
        ({"width": 10}, "width"),
        ({"height": "480"}, "height"),
        ({"seed": -1}, "seed"),
        ({"occluder": 1}, "occluder"),
        ({"distractors": None}, "distractors"),
        ({"noise_sigma": -0.1}, "noise_sigma"),
        ({"noise_sigma": float("nan")}, "noise_sigma"),
        ({"abrupt_change": "yes"}, "abrupt_change"),
    ],
)
def test_parameter_validation(kwargs, name):
    with pytest.raises(ValueError, match=name):
        Scene(**kwargs)


def test_keyword_only_and_call_validation(scene):
    with pytest.raises(TypeError):
        Scene(120)  # type: ignore[misc]
    with pytest.raises(ValueError, match="k"):
        scene.frame(scene.n_frames)
    with pytest.raises(ValueError, match="k"):
        scene.pose(-1)
    with pytest.raises(ValueError, match="xy"):
        scene.backproject(0, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="surf"):
        scene.project(0, np.zeros((3, 2)))
    pts = np.array([[300.0, 200.0]])
    before = pts.copy()
    scene.backproject(0, pts)
    np.testing.assert_array_equal(pts, before)


def test_frames_change_only_where_something_moves():
    """Replaces test_render_time (it only printed a timing). Without noise: rendering the
    same frame twice gives the same bytes; between frames 10 and 11 a static backdrop is
    unchanged away from the object (the bar is off) while the object's pixels change; a
    panning backdrop changes wherever it is textured. Measured (fraction of pixels whose
    value changes): object 34 %, background 0 % (static) and 21 % (pan; flat ground keeps
    its value). Thresholds 20 %, exactly 0, 10 %."""
    results = {}
    for bg in ("static", "pan"):
        sc = Scene(noise_sigma=0.0, occluder=False, background=bg)
        a, b = sc.frame(10), sc.frame(11)
        np.testing.assert_array_equal(a, sc.frame(10))
        moving = sc.object_mask(10) | sc.object_mask(11)
        grown = cv2.dilate(moving.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        changed = a != b
        results[bg] = (float(changed[moving].mean()), float(changed[~grown].mean()))
    print(f"\nchanged pixels (object, background): {results}")
    assert results["static"][0] > 0.2 and results["static"][1] == 0.0
    assert results["pan"][1] > 0.1


@settings(max_examples=40, deadline=None)
@given(
    k=st.integers(0, 119),
    x=st.floats(-0.5, 639.49),
    y=st.floats(-0.5, 479.49),
)
def test_round_trip_property(scene, k, x, y):
    """Any image point: backproject then project returns it; a visible surface point
    projected then backprojected returns the same surface point."""
    surf, on = scene.backproject(k, np.array([[x, y]]))
    if not on[0]:
        assert np.isnan(surf).all()
        return
    xy, vis = scene.project(k, surf)
    assert vis[0]
    np.testing.assert_allclose(xy[0], [x, y], atol=1e-6, rtol=0)
    surf2, on2 = scene.backproject(k, xy)
    assert on2[0]
    np.testing.assert_allclose(surf2, surf, atol=1e-9)


# ------------------------------------------------------------- scene family (issue 8)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"clutter": -0.1}, "clutter"),
        ({"clutter": 4.5}, "clutter"),
        ({"clutter": float("nan")}, "clutter"),
        ({"clutter": True}, "clutter"),
        ({"clutter": "medium"}, "clutter"),
        ({"background": "moving"}, "background"),
        ({"background": None}, "background"),
        ({"motion_seed": -1}, "motion_seed"),
        ({"motion_seed": 1.5}, "motion_seed"),
        ({"motion_seed": True}, "motion_seed"),
    ],
)
def test_family_parameter_validation(kwargs, name):
    with pytest.raises(ValueError, match=name):
        Scene(**kwargs)


def _background_corners(sc: Scene, k: int) -> int:
    """goodFeaturesToTrack corners in frame k outside the (grown) object mask."""
    mask = cv2.dilate(sc.object_mask(k).astype(np.uint8), np.ones((9, 9), np.uint8)) == 0
    pts = cv2.goodFeaturesToTrack(
        sc.frame(k), 5000, 0.01, 3, mask=mask.astype(np.uint8) * 255, blockSize=5
    )
    return len(pts)


def test_clutter_levels():
    """Named levels are their values; clutter=None is the built-in density; the corner count
    on the background grows with the clutter.

    Measured (frame 60 of 61, occluder off, noise 0, goodFeaturesToTrack 0.01 / 3 px /
    block 5, seed 0): sparse 651, old 1602, dense 2507 corners (old/sparse 2.46, dense/old
    1.56; at 120 frames, seeds 0-3: 2.30-2.45 and 1.53-1.61). Thresholds: old/sparse >= 2.0,
    dense/old >= 1.35.
    """
    base = {"occluder": False, "noise_sigma": 0.0, "n_frames": 61}
    np.testing.assert_array_equal(
        Scene(clutter="sparse", **base).frame(60), Scene(**base).frame(60)
    )
    np.testing.assert_array_equal(
        Scene(clutter="old", **base).frame(60), Scene(clutter=1.0, **base).frame(60)
    )
    assert Scene(clutter="dense").clutter == 2.0 and Scene().clutter is None
    assert Scene.CLUTTER_LEVELS == {"sparse": None, "old": 1.0, "dense": 2.0}
    blank = Scene(clutter=0.0, **base)
    assert np.ptp(blank._bg_tex) < 1e-3  # flat grey 110 (up to the blur's rounding)
    n = {c: _background_corners(Scene(clutter=c, **base), 60) for c in (None, 1.0, 2.0)}
    print(f"\nbackground corners: {n}")
    assert n[1.0] >= 2.0 * n[None]
    assert n[2.0] >= 1.35 * n[1.0]


def _vertex_extent(sc: Scene):
    """Per frame: (min z, max z) of the object vertices and their image bounding box."""
    out = []
    for k in range(sc.n_frames):
        rot, t = sc.pose(k)
        p = sc._verts @ rot.T + t
        x = sc.focal * p[:, 0] / p[:, 2] + sc.cx
        y = sc.focal * p[:, 1] / p[:, 2] + sc.cy
        out.append((p[:, 2].min(), p[:, 2].max(), x.min(), x.max(), y.min(), y.max()))
    return np.array(out)


@pytest.mark.parametrize("motion_seed", range(1, 11))
def test_motion_seed_keeps_object_in_view_and_depth_order(motion_seed):
    """Every frame of motion_seed 1..10: occluder < object < background in depth and the
    object's vertices (hidden ones too) at least 30 px inside the image. Measured over
    motion_seed 0..20: depth 6.32..9.71, vertex margin >= 54 px (x >= 112 px); image speed
    of the object origin: median 1.4-3.8 px/frame, 99th percentile <= 4.81 px/frame
    (seed 4; default scene 2.1 and 2.9). Thresholds: 30 px margin, 99th percentile < 6.5."""
    sc = Scene(seed=motion_seed, motion_seed=motion_seed)
    e = _vertex_extent(sc)
    assert e[:, 0].min() > synthetic._Z_OCCLUDER + 1.0
    assert e[:, 1].max() < synthetic._Z_BACKGROUND - 4.0
    m = 30.0
    assert e[:, 2].min() > m and e[:, 3].max() < sc.width - 1 - m
    assert e[:, 4].min() > m and e[:, 5].max() < sc.height - 1 - m
    o = np.array([sc.object_origin_xy(k) for k in range(sc.n_frames)])
    step = np.linalg.norm(np.diff(o, axis=0), axis=1)
    assert np.percentile(step, 99) < 6.5  # px/frame: still a trackable motion


def test_motion_seed_varies_motion_not_textures():
    a, b = Scene(motion_seed=1), Scene(motion_seed=2)
    ref = Scene()
    np.testing.assert_array_equal(a._bg_tex, ref._bg_tex)  # textures come from seed
    np.testing.assert_array_equal(a._faces[0].texture, ref._faces[0].texture)
    np.testing.assert_array_equal(Scene(motion_seed=1).pose(50)[0], a.pose(50)[0])
    # Amplitudes and periods are drawn, not only phases: the origin tracks differ in extent.
    tracks = [np.array([s.object_origin_xy(k) for k in range(s.n_frames)]) for s in (ref, a, b)]
    spans = [np.ptp(t, axis=0) for t in tracks]
    assert not np.allclose(spans[0], spans[1], rtol=0.05)
    assert not np.allclose(spans[1], spans[2], rtol=0.05)
    periods = np.array([m[1] for m in a._motion]) / np.array([m[1] for m in ref._motion])
    amps = np.array([m[0] for m in a._motion]) / np.array([m[0] for m in ref._motion])
    assert np.all((periods >= 0.7) & (periods <= 1.3)) and np.ptp(periods) > 0
    assert np.all((amps >= 0.6) & (amps <= 1.4)) and np.ptp(amps) > 0


# ------------------------------------------------------------- truth for every surface

_FAMILY_CASES = {
    "default": {},
    "dense_pan": {"clutter": 2.0, "background": "pan", "seed": 3, "motion_seed": 3},
    "second_object": {"clutter": 1.0, "second_object": True, "seed": 2, "motion_seed": 2},
    "shake_roll": {"clutter": 1.0, "camera": "shake-roll", "seed": 1, "motion_seed": 1},
}


@pytest.fixture(scope="module", params=sorted(_FAMILY_CASES))
def fscene(request) -> Scene:
    return Scene(**_FAMILY_CASES[request.param])


def _random_xy(sc: Scene, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack(
        (rng.uniform(-0.5, sc.width - 0.51, n), rng.uniform(-0.5, sc.height - 0.51, n))
    )


@pytest.mark.parametrize("k", [0, 20, 31, 77])
def test_surface_at_locate_round_trip(fscene, k):
    """Points picked on each surface of frame k are located back at the same point, visible;
    object coords are those of backproject."""
    xy = _random_xy(fscene, 4000, k)
    surface, coords = fscene.surface_at(k, xy)
    assert set(np.unique(surface)) <= ({0, 1, 2, 3} if fscene.second_object else {0, 1, 2})
    if fscene.second_object:
        assert (surface == synthetic.SURFACE_SECOND).sum() >= 50
    # seed 2 (second_object) has its object half behind the bar at k = 31: 268 of 4000;
    # seed 1 with the rolling camera 290
    few = fscene.second_object or fscene.camera != "still"
    assert (surface == synthetic.SURFACE_OBJECT).sum() >= (200 if few else 300)
    assert (surface == synthetic.SURFACE_BACKGROUND).sum() >= 1000
    if k in (20, 31):  # mid-sweep: the bar is in view
        assert (surface == synthetic.SURFACE_OCCLUDER).sum() >= 100
    xy2, vis = fscene.locate(k, surface, coords)
    assert vis.all()
    assert np.abs(xy2 - xy).max() < 1e-9
    surf, on = fscene.backproject(k, xy)
    assert np.array_equal(on, surface == synthetic.SURFACE_OBJECT)
    np.testing.assert_array_equal(coords[on], surf[on])
    assert np.all(coords[~on, 2] == 0.0)


@pytest.mark.parametrize("k0", [0, 25])
def test_locate_visibility_is_what_surface_at_sees(fscene, k0):
    """Points of every surface picked in frame k0 and located in frames k: visible exactly
    when surface_at(k) sees the same surface point there (within 1e-9). This covers a
    background point passing behind the object or the bar and the bar leaving the image."""
    surface, coords = fscene.surface_at(k0, _random_xy(fscene, 3000, 100 + k0))
    n_hidden = dict.fromkeys((0, 1, 2, 3), 0)
    for k in range(0, fscene.n_frames, 3):
        xy, vis = fscene.locate(k, surface, coords)
        s2, c2 = fscene.surface_at(k, xy)
        same = (s2 == surface) & (np.abs(np.nan_to_num(c2 - coords, nan=1.0)).max(axis=1) < 1e-9)
        assert np.array_equal(vis, same), k
        for code in n_hidden:
            n_hidden[code] += int(np.sum((surface == code) & ~vis))
        obj = surface == synthetic.SURFACE_OBJECT
        np.testing.assert_array_equal(xy[obj], fscene.project(k, coords[obj])[0])
    assert n_hidden[synthetic.SURFACE_BACKGROUND] > 0  # behind the object or the bar
    if fscene.second_object:
        assert n_hidden[synthetic.SURFACE_SECOND] > 0  # behind the object or the bar


def test_background_behind_object_is_not_visible(fscene):
    """The background plane point on the ray of an object pixel is hidden by the object."""
    k = 40
    xy, _ = _on_object_points(fscene, k, 200)
    dx = (fscene.to_still(k, xy) - [fscene.cx, fscene.cy]) / fscene.focal * synthetic._Z_BACKGROUND
    plane = np.column_stack((dx - fscene.background_offset(k) * 14.0 / fscene.focal, 0 * dx[:, 0]))
    xy2, vis = fscene.locate(k, synthetic.SURFACE_BACKGROUND, plane)
    np.testing.assert_allclose(xy2, xy, atol=1e-9, rtol=0)
    assert not vis.any()


def test_background_moves_by_the_pan():
    """A background point moves exactly by the change of background_offset; static: not at
    all. Pan amplitude: |ox| <= 50 px, |oy| <= 20 px, and over 120 frames of seeds 1-5 the
    measured x range is 80-100 px."""
    pan = Scene(background="pan", seed=1, motion_seed=1)
    static = Scene(seed=1, motion_seed=1)
    xy = np.array([[40.0, 30.0], [600.0, 450.0], [320.0, 10.0]])
    for sc in (pan, static):
        surface, coords = sc.surface_at(0, xy)
        assert np.all(surface == synthetic.SURFACE_BACKGROUND)
        for k in (1, 17, 60, 119):
            moved, _ = sc.locate(k, surface, coords)
            expect = xy + sc.background_offset(k) - sc.background_offset(0)
            np.testing.assert_allclose(moved, expect, atol=1e-9, rtol=0)
    assert np.all(static.background_offset(33) == 0.0)
    off = np.array([pan.background_offset(k) for k in range(pan.n_frames)])
    assert np.abs(off[:, 0]).max() <= 50.0 and np.abs(off[:, 1]).max() <= 20.0
    for s in range(1, 6):
        sc = Scene(background="pan", motion_seed=s, n_frames=120)
        off = np.array([sc.background_offset(k) for k in range(sc.n_frames)])
        assert np.ptp(off[:, 0]) > 70.0
    # Pan phases: from motion_seed when given, else from seed.
    assert not np.allclose(Scene(background="pan", motion_seed=2).background_offset(0), off[0])
    assert np.allclose(
        Scene(background="pan", seed=4).background_offset(9),
        Scene(background="pan", seed=4, clutter=2.0).background_offset(9),
    )


def test_pan_never_shows_the_texture_border():
    """Every supersample of every frame of a panning scene reads inside the texture (the
    bilinear lookup needs texel indices in [0, size - 1]): no replicated border in view."""
    for kw in ({"seed": 1, "motion_seed": 1}, {"seed": 2}, {"width": 320, "height": 240}):
        sc = Scene(background="pan", **kw)
        h, w = sc._bg_tex.shape
        s = synthetic._SUPERSAMPLE
        for k in range(sc.n_frames):
            bx, by = sc._pan(k)
            edges = []
            for n, c, o, b in ((sc.width, sc.cx, sc._bg_x0, bx), (sc.height, sc.cy, sc._bg_y0, by)):
                j = np.array([0, n * s - 1])
                cam = ((j + 0.5) / s - 0.5 - c) / sc.focal * synthetic._Z_BACKGROUND
                edges.append((cam - b - o) * sc._bg_rho - 0.5)
            assert edges[0].min() >= 0.0 and edges[0].max() <= w - 1
            assert edges[1].min() >= 0.0 and edges[1].max() <= h - 1


def test_occluder_point_moves_with_the_bar():
    sc = Scene()
    k = 24  # mid-sweep
    span = sc._occluder_span(k)
    xb = 0.5 * (span[0] + span[1]) * sc.focal / synthetic._Z_OCCLUDER + sc.cx  # bar centre
    surface, coords = sc.surface_at(k, np.array([[xb, 100.0], [xb, 400.0]]))
    assert np.all(surface == synthetic.SURFACE_OCCLUDER)
    assert np.all(np.abs(coords[:, 0]) <= 0.15)
    for d in (1, 2, 5):
        xy, vis = sc.locate(k + d, surface, coords)
        a, b = sc._occluder_span(k), sc._occluder_span(k + d)
        shift = (b[0] - a[0]) * sc.focal / synthetic._Z_OCCLUDER
        assert shift > 1.0  # the bar moves right
        np.testing.assert_allclose(xy[:, 0], xb + shift, atol=1e-9, rtol=0)
        np.testing.assert_allclose(xy[:, 1], [100.0, 400.0], atol=1e-9, rtol=0)
        assert vis.all()
    # Parked off the image outside the sweep: located off the image, not visible.
    for kk in (0, sc.n_frames - 1):
        xy, vis = sc.locate(kk, surface, coords)
        assert not vis.any()
        assert np.all((xy[:, 0] < -0.5) | (xy[:, 0] >= sc.width - 0.5))
    # No bar at all: occluder points are NaN, and no pixel is occluder.
    free = Scene(occluder=False)
    xy, vis = free.locate(k, surface, coords)
    assert np.isnan(xy).all() and not vis.any()
    assert not np.any(free.surface_at(k, _random_xy(free, 2000, 0))[0] == 2)


def test_background_checker_corners_are_where_locate_puts_them(fscene):
    """Absolute check of the background truth against the pixels, in every 10th frame.

    The inner corners of the background's checker patches (``background_checker_points``)
    are located; cv2.cornerSubPix (5x5 window) started 0.7 px away converges on the rendered
    X-junction. Kept: visible corners whose 5-px ring sees the background and whose nearest
    neighbouring checker corner is >= 5 px away (cells are 4.3-8.6 px). Measured (noise
    2.0): default scene 321 corners, median 0.060 px, 90 % within 0.094 px; dense panning
    seed 3: 1108, median 0.054, 90 % 0.094 (sparse panning seed 1: 373, 0.055, 0.093).
    Thresholds: >= 200 corners, median < 0.12 px, 90 % < 0.2 px. A constant 0.36-px
    (half-texel) shift of the rendered background, invisible to the frame-to-frame patch
    test, fails here.
    """
    sc = fscene
    ang = np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False)
    ring = 5.0 * np.column_stack((np.cos(ang), np.sin(ang)))
    points = sc.background_checker_points
    assert points.shape[1] == 3 and np.all(points[:, 2] == 0.0)
    errors = []
    for k in range(0, sc.n_frames, 10):
        xy, vis = sc.locate(k, synthetic.SURFACE_BACKGROUND, points)
        pts = xy[vis]
        dist = np.linalg.norm(pts[:, None, :] - xy[None, :, :], axis=2)
        dist[dist == 0.0] = np.inf
        keep = np.nanmin(dist, axis=1) >= 5.0
        for i in np.flatnonzero(keep):
            keep[i] = (sc.surface_at(k, pts[i] + ring)[0] == synthetic.SURFACE_BACKGROUND).all()
        errors.append(_subpix_errors(sc.frame(k), pts[keep], 2))
    err = np.concatenate(errors)
    print(
        f"\nbackground checker corners vs truth: {len(err)} corners, median "
        f"{np.median(err):.3f} px, 90 % within {np.percentile(err, 90):.3f} px"
    )
    assert len(err) >= 200
    assert np.median(err) < 0.12
    assert np.percentile(err, 90) < 0.2


def _patch(img: np.ndarray, xy, r: int = 5) -> np.ndarray:
    p = cv2.getRectSubPix(img.astype(np.float32), (2 * r + 1, 2 * r + 1), tuple(map(float, xy)))
    return p.ravel().astype(np.float64)


def _ncc(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    return float(a @ b / np.sqrt((a @ a) * (b @ b)))


@pytest.mark.parametrize("surface_code", [synthetic.SURFACE_BACKGROUND, synthetic.SURFACE_OCCLUDER])
def test_rendered_patches_follow_located_points(surface_code):
    """Image check of the new truth: the 11x11 patch around a background or occluder point
    in frame k matches the patch around where locate() puts it in frame k + d.

    Points: random pixels of the surface in frame k whose whole 11x11 patch sees the same
    surface in both frames, with patch std >= 15 (textured, not flat ground). Measured
    (dense panning scene, seed 3, noise 2.0, k = 18, 30, 60, d = 1, 2, 4): background 108
    patches, NCC min 0.987, median 0.999; occluder 72 patches, min 0.980, median 0.999.
    Threshold 0.95 for every point. The patch 1 px off (x and y) has a lower NCC for 100 %
    of the points (median 0.87 background, 0.94 occluder: the textures are smooth, so NCC
    alone is a blunt test); threshold 90 %.
    """
    sc = Scene(clutter=2.0, background="pan", seed=3, motion_seed=3)
    g = np.arange(-5, 6, dtype=np.float64)
    ring = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    nccs, nccs_wrong = [], []
    for k in (18, 30, 60):
        xy = _random_xy(sc, 600, k)
        surface, coords = sc.surface_at(k, xy)
        fk = sc.frame(k)
        for d in (1, 2, 4):
            fd = sc.frame(k + d)
            xyd, vis = sc.locate(k + d, surface, coords)
            n = 0
            for i in np.flatnonzero((surface == surface_code) & vis):
                if n >= 12:
                    break
                whole = [(sc.surface_at(kk, p + ring)[0] == surface_code).all()
                         for kk, p in ((k, xy[i]), (k + d, xyd[i]))]  # fmt: skip
                pa = _patch(fk, xy[i])
                if not all(whole) or pa.std() < 15.0:
                    continue
                nccs.append(_ncc(pa, _patch(fd, xyd[i])))
                nccs_wrong.append(_ncc(pa, _patch(fd, xyd[i] + [1.0, 1.0])))
                n += 1
    nccs = np.array(nccs)
    print(
        f"\n{synthetic.SURFACE_NAMES[surface_code]} patches: {len(nccs)}, NCC min "
        f"{nccs.min():.3f} median {np.median(nccs):.3f}; 1 px off: median "
        f"{np.median(nccs_wrong):.3f}"
    )
    assert len(nccs) >= 30
    assert nccs.min() > 0.95
    better = np.mean(nccs > np.array(nccs_wrong))
    print(f"true position beats 1 px off for {better:.1%}")
    assert better >= 0.9


def test_surface_at_none_and_flat_background():
    sc = Scene(distractors=False)
    pts = np.array([[np.nan, 3.0], [-1.0, 10.0], [10.0, sc.height + 1.0], [3.0, 3.0]])
    surface, coords = sc.surface_at(0, pts)
    assert list(surface) == [-1, -1, -1, synthetic.SURFACE_BACKGROUND]
    assert np.isnan(coords[:3]).all() and np.isfinite(coords[3]).all()
    xy, vis = sc.locate(0, surface, coords)
    assert np.isnan(xy[:3]).all() and not vis[:3].any() and vis[3]
    assert synthetic.SURFACE_NAMES[-1] == "none"
    # A plane point off its plane (z != 0) and an occluder point off the bar: NaN.
    xy, vis = sc.locate(30, np.array([1, 2]), np.array([[0.0, 0.0, 0.5], [0.4, 0.0, 0.0]]))
    assert np.isnan(xy).all() and not vis.any()


def test_locate_validation(scene):
    c = np.zeros((2, 3))
    for bad in (5, -2, np.array([0, 1, 2]), np.array([0.0, 1.0]), True, "object"):
        with pytest.raises(ValueError, match="surface"):
            scene.locate(0, bad, c)
    with pytest.raises(ValueError, match="coords"):
        scene.locate(0, 0, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="xy"):
        scene.surface_at(0, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="k"):
        scene.locate(scene.n_frames, 0, c)
    # Object rows are project(); scalar or array surface give the same answer.
    surf = scene.checker_points
    xy, vis = scene.locate(7, synthetic.SURFACE_OBJECT, surf)
    xy2, vis2 = scene.project(7, surf)
    np.testing.assert_array_equal(xy, xy2)
    np.testing.assert_array_equal(vis, vis2)
    xy3, _ = scene.locate(7, np.zeros(len(surf), dtype=np.int32), surf)
    np.testing.assert_array_equal(xy3, xy)


def test_scene_family():
    fam = synthetic.scene_family(n_frames=4, width=160, height=120)
    labels = [label for label, _ in fam]
    assert len(fam) == 30 and len(set(labels)) == 30
    assert labels[:6] == [f"sparse/{b}/seed{s}" for b in ("static",) for s in range(1, 6)] + [
        "sparse/pan/seed1"
    ]
    assert labels[-1] == "dense/pan/seed5"
    label, sc = fam[labels.index("old/pan/seed3")]
    assert (sc.seed, sc.motion_seed, sc.clutter, sc.background) == (3, 3, 1.0, "pan")
    assert (sc.n_frames, sc.width) == (4, 160)
    assert synthetic.scene_family(seeds=[2], clutter=[0.5], background="pan", n_frames=3)[0][0] == (
        "clutter0.5/pan/seed2"
    )
    with pytest.raises(ValueError, match="seed"):
        synthetic.scene_family(seed=1)
    with pytest.raises(ValueError, match="clutter"):
        synthetic.scene_family(clutter=["lots"])


_PAN_SCENE = Scene(clutter=2.0, background="pan", seed=5, motion_seed=5)


@settings(max_examples=60, deadline=None)
@given(
    k=st.integers(0, 119),
    x=st.floats(-0.4999, 639.4999),
    y=st.floats(-0.4999, 479.4999),
)
def test_surface_round_trip_property(k, x, y):
    """Any image point of a panning scene: surface_at then locate returns it, visible, and
    surface_at there gives the same surface point. (Not on the image border itself: a
    point at exactly y = -0.5 comes back 1e-14 px outside and is then not visible.)"""
    sc = _PAN_SCENE
    surface, coords = sc.surface_at(k, np.array([[x, y]]))
    assert surface[0] in (0, 1, 2)
    xy, vis = sc.locate(k, surface, coords)
    assert vis[0]
    np.testing.assert_allclose(xy[0], [x, y], atol=1e-9, rtol=0)
    s2, c2 = sc.surface_at(k, xy)
    assert s2[0] == surface[0]
    np.testing.assert_allclose(c2, coords, atol=1e-9, rtol=0)


def test_second_object_truth_against_the_pixels():
    """Absolute check of the second object's truth: the inner corners of its checker patch
    (``second_checker_points``, card coordinates) are located in every 10th frame of the
    old-clutter panning scene, seeds 1-4; cv2.cornerSubPix (5x5 window) started 0.7 px away
    converges on the rendered X-junction. Kept: visible corners whose 6-px ring sees the
    card. Measured (noise 2.0): 144 corners, median 0.060 px, max 0.176 px (every 5th
    frame: 293, 0.060, 0.182). Thresholds:
    >= 60 corners, median < 0.12 px, max < 0.4 px. The card rendered 0.5 px off fails.
    Also: the card is hidden by the object where they overlap (never visible inside the
    object's mask), and second_object=False renders exactly the frames it did before."""
    ang = np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False)
    ring = 6.0 * np.column_stack((np.cos(ang), np.sin(ang)))
    errors, n_hidden = [], 0
    for seed in (1, 2, 3, 4):
        sc = Scene(seed=seed, motion_seed=seed, clutter=1.0, background="pan", second_object=True)
        pts = sc.second_checker_points
        for k in range(0, sc.n_frames, 10):
            xy, vis = sc.locate(k, synthetic.SURFACE_SECOND, pts)
            mask = sc.object_mask(k)
            inside = np.isfinite(xy).all(axis=1) & sc._in_image(xy[:, 0], xy[:, 1])
            r = np.rint(xy[inside]).astype(int)
            on_obj = mask[r[:, 1], r[:, 0]]
            assert not (vis[inside] & on_obj).any()
            n_hidden += int(on_obj.sum())
            card = synthetic.SURFACE_SECOND
            keep = [
                i for i in np.flatnonzero(vis) if (sc.surface_at(k, xy[i] + ring)[0] == card).all()
            ]
            if not keep:
                continue
            errors.append(_subpix_errors(sc.frame(k), xy[keep], 2))
    err = np.concatenate(errors)
    print(
        f"\nsecond object checker corners vs truth: {len(err)} corners, median "
        f"{np.median(err):.3f} px, max {err.max():.3f} px; hidden by the object: {n_hidden}"
    )
    assert len(err) >= 60
    assert np.median(err) < 0.12
    assert err.max() < 0.4
    plain = Scene(seed=2, motion_seed=2, clutter=1.0)
    with_flag = Scene(seed=2, motion_seed=2, clutter=1.0, second_object=False)
    assert np.array_equal(plain.frame(33), with_flag.frame(33))
    with pytest.raises(ValueError, match="second_object"):
        Scene(second_object=1)
    with pytest.raises(ValueError, match="no second object"):
        plain.second_pose(0)


def test_rolling_camera_truth_against_the_pixels():
    """camera="shake-roll": the offsets of "shake" and a slight roll, exact truth.

    The offsets are those of camera="shake" with the same seeds; the roll stays within
    [-2, 2] degrees and changes; the object's checker corners are where the truth puts
    them in the pixels (as in the still-camera test above). Measured (seed 1, motion seed
    1, clutter 1.0, 2026-12-22): roll within 1.93 degrees, 314 corners, median 0.048 px,
    90 % within 0.086 px (camera="shake": 312, 0.050, 0.082). Thresholds as for the still
    camera: >= 150 corners, median < 0.1 px, 90 % < 0.2 px; a roll of the wrong sign or
    about another centre moves the corners by pixels and fails. A fixed object point's
    image has fixity < 0.05 px under SceneTruth (which maps back through to_still).
    """
    kw = {"clutter": 1.0, "seed": 1, "motion_seed": 1}
    shake, roll = Scene(camera="shake", **kw), Scene(camera="shake-roll", **kw)
    ks = range(roll.n_frames)
    for k in ks:
        np.testing.assert_array_equal(roll.camera_offset(k), shake.camera_offset(k))
        assert shake.camera_roll(k) == 0.0
    r = np.degrees([roll.camera_roll(k) for k in ks])
    assert np.abs(r).max() <= 2.0 and np.ptp(r) > 1.0
    assert not np.array_equal(roll.frame(40), shake.frame(40))
    err = _object_checker_errors(roll)
    print(f"\nrolled camera: {len(err)} corners, median {np.median(err):.3f} px, "
          f"90 % within {np.percentile(err, 90):.3f} px")  # fmt: skip
    assert len(err) >= 150
    assert np.median(err) < 0.1
    assert np.percentile(err, 90) < 0.2
    # to_still inverts the camera's map: the still image of a projected point is the same
    # with and without the roll (the pose is the same).
    point = np.array([[0.2, -0.1, 0.3]])
    g = np.array([roll.project(k, point)[0][0] for k in ks])
    still = np.array([roll.to_still(k, g[k][None])[0] for k in ks])
    g0 = np.array([Scene(**kw).project(k, point)[0][0] for k in ks])
    np.testing.assert_allclose(still, g0, atol=1e-9)
    from affinetrack.eval.metrics import SceneTruth

    assert SceneTruth(roll).fixity(g)[0] < 0.05
