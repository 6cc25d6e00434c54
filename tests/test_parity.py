"""Parity: the Rust core against the pure-NumPy reference (`affinetrack.reference`).

Both run the same per-frame algorithm (docs/algorithm.md) on the same frames through the
same `Tracker` front (same Harris corners, same fovea). Required: identical ids, states,
modes, ranks and counts in every frame; positions, gaze and centre of mass equal to 1e-9 px;
the basis h to 1e-7 px (it goes through an SVD/QR in one and LAPACK in the other).
"""

from __future__ import annotations

import numpy as np
import pytest

from affinetrack import _core, synthetic
from affinetrack.frames import frames
from affinetrack.reference import twin
from affinetrack.tracker import Tracker

from .conftest import DATA, need_data

COUNTS = ("n_detected", "n_matched", "n_rejected", "n_forced", "n_new", "n_predicted", "n_tracks")


def _compare_runs(frame_list, roi=None, ego=None, refined=None, ranks=None, **kwargs):
    rust = Tracker(roi=roi, backend="rust", **kwargs)
    ref = Tracker(roi=roi, backend="reference", **kwargs)
    modes = []
    for k, frame in enumerate(frame_list):
        u = None if ego is None else ego[k]
        a, b = rust.step(frame, u), ref.step(frame, u)
        where = f"frame {k}"
        assert a.mode == b.mode, where
        assert a.rank == b.rank, where
        assert a.fovea == b.fovea, where
        for c in COUNTS:
            assert getattr(a, c) == getattr(b, c), f"{where}: {c}"
        np.testing.assert_array_equal(a.ids, b.ids, err_msg=where)
        np.testing.assert_array_equal(a.state, b.state, err_msg=where)
        np.testing.assert_array_equal(a.member, b.member, err_msg=f"{where}: member")
        np.testing.assert_allclose(a.xy, b.xy, rtol=0, atol=1e-9, err_msg=where)
        np.testing.assert_allclose(a.gaze, b.gaze, rtol=0, atol=1e-9, err_msg=where)
        np.testing.assert_allclose(a.com, b.com, rtol=0, atol=1e-9, err_msg=where)
        assert a.h_valid == b.h_valid, where
        if a.h_valid:
            np.testing.assert_allclose(a.h, b.h, rtol=0, atol=1e-7, err_msg=where)
        np.testing.assert_allclose(a.ego_motion, b.ego_motion, rtol=0, atol=1e-9, err_msg=where)
        np.testing.assert_allclose(a.xy_sigma, b.xy_sigma, rtol=1e-9, atol=1e-12, err_msg=where)
        assert a.n_searched == b.n_searched, where
        assert a.n_refined == b.n_refined, where
        if refined is not None:
            refined.append(a.n_refined)
        if ranks is not None:
            ranks.append(a.rank)
        np.testing.assert_equal(a.ego_confidence, b.ego_confidence, err_msg=where)
        for c in ("rms_error", "structure_variance", "gaze_speed", "basis_inliers"):
            np.testing.assert_allclose(
                getattr(a, c), getattr(b, c), rtol=1e-7, atol=1e-9, err_msg=f"{where}: {c}"
            )
        # the median of values that agree to rounding: equal to it unless two tie
        np.testing.assert_allclose(
            a.basis_residual, b.basis_residual, rtol=1e-7, atol=1e-9, err_msg=f"{where}: health"
        )
        modes.append(a.mode)
    return modes


@pytest.mark.parametrize("method", ["affine", "kalman"])
def test_parity_synthetic_scene(method):
    scene = synthetic.Scene(n_frames=40)
    modes = _compare_runs(list(scene.frames()), roi=scene.object_roi(0), method=method)
    if method == "affine":
        assert "affine" in modes, "the run never reached AFFINE mode: parity of it untested"


def test_parity_with_the_sub_pixel_refinement():
    # refine_window 11 (rust/track/refine.rs and its twin): the built-in scene's first 25
    # frames (AFFINE from frame 6) and cmu_hotel's first 12
    scene = synthetic.Scene(n_frames=25)
    n = []
    modes = _compare_runs(
        list(scene.frames()), roi=scene.object_roi(0), refined=n, refine_window=11
    )
    assert "affine" in modes and sum(n) > 3000, sum(n)  # measured 6 033 refined matches
    if (DATA / "cmu_hotel").is_dir():
        hotel = list(frames(DATA / "cmu_hotel" / "images", max_frames=12))
        n = []
        assert "affine" in _compare_runs(hotel, refined=n, max_corners=200, refine_window=11)
        assert sum(n) > 1000, sum(n)  # measured 2 187


def _two_object_history(seed: int, depth: float, f: int = 6):
    """F frames of 14 corners of an object within 25 px of the gaze (depth +-depth px,
    turning 0.05 rad and moving (2, 1) px a frame) and 30 of a second object in a ring
    35-90 px out (turning -0.3 rad, moving (-4, 3) px a frame), +-0.2 px noise; the columns
    sorted by their last-frame distance to the gaze, and which are the object's."""
    rng = np.random.default_rng(seed)

    def trajectories(pts, spin, step):
        k = np.arange(f)[:, None]
        a, b = spin * k, 0.5 * spin * k
        xz = np.cos(b) * pts[:, 0] + np.sin(b) * pts[:, 2]
        w = np.empty((2 * f, len(pts)))
        w[0::2] = 200 + np.cos(a) * xz - np.sin(a) * pts[:, 1] + step[0] * k
        w[1::2] = 150 + np.sin(a) * xz + np.cos(a) * pts[:, 1] + step[1] * k
        return w + 0.2 * rng.uniform(-1, 1, w.shape)

    r, t = 25 * np.sqrt(rng.uniform(0, 1, 14)), rng.uniform(0, 2 * np.pi, 14)
    obj = np.c_[r * np.cos(t), r * np.sin(t), depth * rng.uniform(-1, 1, 14)]
    r, t = rng.uniform(35, 90, 30), rng.uniform(0, 2 * np.pi, 30)
    dis = np.c_[r * np.cos(t), r * np.sin(t), 30 * rng.uniform(-1, 1, 30)]
    w = np.c_[trajectories(obj, 0.05, (2, 1)), trajectories(dis, -0.3, (-4, 3))]
    truth = np.r_[np.ones(14, bool), np.zeros(30, bool)]
    order = np.argsort((w[-2] - 200) ** 2 + (w[-1] - 150) ** 2, kind="stable")
    return w[:, order], truth[order]


@pytest.mark.parametrize("depth", [60.0, 20.0])
def test_parity_of_the_initialisation_consensus(depth):
    """The consensus search (rust/track/init.rs consensus) gives the twin's mask on 20
    histories where a second object outnumbers the object under the gaze. And it finds the
    object there: measured (both depths), the factorisation of all 44 (the rule before it,
    hypothesis 0) keeps every object corner in none of the 20 and at most one of them in
    any; the consensus keeps all 14 in 19 of 20 at either depth, and 0-4 of the 30
    second-object corners (mean 1.8) at depth 60 and 1-14 (mean 2.6: in one history it
    keeps 4 object corners and 14 of the other's) at depth 20; a corner whose 6 frames the
    object's motion explains is not told apart. Margins: >= 17 of 20, mean + 1.0."""
    cfg = dict(min_affine_corners=8, max_affine_residual=1.5)
    whole, extra = 0, []
    for seed in range(20):
        w, truth = _two_object_history(seed, depth)
        fac = twin.factorize(w, 2.0)
        fit = fac["motion"] @ fac["structure"].T + fac["centroid"][:, None]
        h0 = np.sqrt(np.mean((w - fit) ** 2, axis=0)) <= 1.5
        want = twin.consensus(w, h0, cfg, 2.0)
        got = _core.init_consensus(w, 2.0, 8, 1.5)
        np.testing.assert_array_equal(got, want, err_msg=f"seed {seed}")
        assert np.count_nonzero(h0 & truth) <= 1, f"seed {seed}: hypothesis 0 finds it"
        whole += bool(np.all(got[truth]))
        extra.append(np.count_nonzero(got & ~truth))
    assert whole >= 17
    assert np.mean(extra) <= {60.0: 1.8, 20.0: 2.6}[depth] + 1.0


def test_init_consensus_bad_inputs():
    w, _ = _two_object_history(0, 60.0)
    with pytest.raises(ValueError, match="min_affine_corners"):
        _core.init_consensus(w, 2.0, 3, 1.5)
    with pytest.raises(ValueError, match="max_affine_residual"):
        _core.init_consensus(w, 2.0, 8, float("nan"))
    with pytest.raises(ValueError, match="P"):
        _core.init_consensus(w[:, :3])


def test_parity_when_the_model_regains_consensus():
    """The sparse static scene of seed 4, frames 0-45: the occluder's matches drag the
    first basis fit (its median normalised residual exceeds robust_fit_residual, checked
    with the regain off), and both backends replace it by the same local fit."""
    scene = synthetic.Scene(seed=4, motion_seed=4)
    frame_list = [scene.frame(k) for k in range(46)]
    off = Tracker(roi=scene.object_roi(0), robust_fit_residual=0.0)
    worst = np.nanmax([off.step(f).basis_residual for f in frame_list[:40]])
    assert worst > 3.0, worst  # the default limit: the regain runs
    _compare_runs(frame_list, roi=scene.object_roi(0))


@pytest.mark.parametrize("method", ["affine", "kalman"])
def test_parity_through_an_abrupt_reversal(method):
    """The sparse static scene of seed 4 reverses its motion between frames 60 and 61
    (-4.2 -> +4.2 px/frame): fewer than half of the object set's tracks match at their
    constant-velocity prediction and both backends match them again at their last
    position (rust/track/match_.rs STILL_FRACTION), frames 0-63; the Kalman-only method
    does not, in either."""
    scene = synthetic.Scene(seed=4, motion_seed=4)
    _compare_runs([scene.frame(k) for k in range(64)], roi=scene.object_roi(0), method=method)


@need_data("cmu_hotel")
def test_parity_when_the_rank_is_decided_again():
    # cmu_hotel at JPEG quality 30 starts a planar (rank-2) model that misfits as the house
    # turns; the rank is decided again (rust/track/init.rs recheck_rank): measured rank 2
    # in frames 5-12, rank 3 from frame 13
    from affinetrack.eval import perturb

    hotel = perturb.jpeg(list(frames(DATA / "cmu_hotel" / "images", max_frames=16)), quality=30)
    ranks = []
    modes = _compare_runs(hotel, ranks=ranks, method="affine")
    assert modes[-1] == "affine"
    assert 2 in ranks[6:] and ranks[-1] == 3, ranks


def _scene_and_jpeg_hotel(scene_frames, hotel_frames, **config):
    """Parity on the built-in scene's first `scene_frames` frames (its roi) and, when the
    data is there, on cmu_hotel's first `hotel_frames` at JPEG q30; both reach AFFINE."""
    scene = synthetic.Scene(n_frames=scene_frames)
    assert "affine" in _compare_runs(list(scene.frames()), roi=scene.object_roi(0), **config)
    if (DATA / "cmu_hotel").is_dir():
        from affinetrack.eval import perturb

        hotel = list(frames(DATA / "cmu_hotel" / "images", max_frames=hotel_frames))
        assert "affine" in _compare_runs(perturb.jpeg(hotel, quality=30), **config)


def test_parity_with_the_motion_coherence_test():
    # coherence_px 2 (rust/track/coherence.rs and its twin): the built-in scene's first 25
    # frames (KALMAN, then AFFINE from frame 6) and cmu_hotel at JPEG q30 (12 frames)
    _scene_and_jpeg_hotel(25, 12, coherence_px=2.0)


def test_parity_with_the_object_sets_lower_search_threshold():
    # search_correlation_object 0.85 (rust/track/search.rs least_correlation and its twin,
    # each track's last correlation kept in the ncc column): cmu_hotel at JPEG q30, 20
    # frames, where the lower threshold finds more of the object set's corners (the
    # searched counts of both backends compared frame by frame), and the built-in scene's
    # first 40 frames (the occluder crossing the object)
    _scene_and_jpeg_hotel(40, 20, search_correlation_object=0.85)


def test_parity_with_a_running_mean_refinement_template():
    # refine_blend 0.3 (rust/track/refine.rs capture and its twin): the built-in scene's
    # first 40 frames and cmu_hotel at JPEG q30, 20 frames (the reported, refined positions
    # compared frame by frame)
    _scene_and_jpeg_hotel(40, 20, refine_blend=0.3)


def test_parity_without_the_search_of_new_tracks():
    # search_new_tracks off (on by default since 2026-12-25; rust/track/search.rs and its
    # twin: without it a track without a filter is never searched), and one refinement
    # window for every track (refine_drop_window 0): the branches the defaults no longer
    # take. cmu_hotel at JPEG q30, 20 frames, where most births are missed by the detector
    # in their second frame (the searched counts of both backends compared frame by frame),
    # and the built-in scene's first 40 frames; the search changes both runs (Rust,
    # 2026-12-24: 948 -> 1183 searched matches on the hotel, 1733 -> 2107 on the scene)
    _scene_and_jpeg_hotel(40, 20, search_new_tracks=False, refine_drop_window=0)


def test_parity_with_the_running_mean_search_template():
    # search_running_mean (rust/track/search.rs centre_of and its twin's _search_template:
    # the search correlates the centre of the refinement template): cmu_hotel at JPEG q30,
    # 20 frames, and the built-in scene's first 40 frames; the option changes both runs
    # (Rust, 2026-12-25: 948 -> 965 searched matches on the hotel, 1733 -> 1844 on the
    # scene)
    _scene_and_jpeg_hotel(40, 20, search_running_mean=True)


@pytest.mark.parametrize(
    "mode, camera, given",
    [
        ("auto", "shake", False),
        ("auto", "shake", True),
        ("background", "still", False),
        ("auto", "shake-roll", False),
        ("background", "shake-roll", True),
    ],
)
def test_parity_with_estimated_ego_motion(mode, camera, given):
    # the estimator's twin too (affinetrack.reference.egomotion), and its estimate feeding
    # the prediction ("auto") and the background model (both modes); with `given` a user
    # ego-motion wins over it for the prediction in both backends; with a rolling camera
    # the estimate's motion field gives every track its own background motion (and with
    # "auto" its own ego-motion)
    scene = synthetic.Scene(n_frames=30, camera=camera, background="pan", seed=2, motion_seed=2)
    ego = [scene.ego_motion(k) for k in range(30)] if given else None
    modes = _compare_runs(
        list(scene.frames()), roi=scene.object_roi(0), ego=ego, method="affine", ego_motion=mode
    )
    assert "affine" in modes


@need_data("cmu_hotel")
@pytest.mark.parametrize("method", ["affine", "kalman"])
def test_parity_cmu_hotel(method):
    frame_list = list(frames(DATA / "cmu_hotel" / "images", max_frames=25))
    modes = _compare_runs(frame_list, method=method, max_corners=200)
    if method == "affine":
        assert "affine" in modes


@need_data("pepsi_can")
def test_parity_pepsi_can():
    modes = _compare_runs(list(frames(DATA / "pepsi_can" / "images")), method="affine")
    assert "affine" in modes, "the run never reached AFFINE mode: parity of it untested"
