"""Parity: the Rust core against the pure-NumPy reference (`affinetrack.reference`).

Both run the same per-frame algorithm (docs/algorithm.md) on the same frames through the
same `Tracker` front (same Harris corners, same fovea). Required: identical ids, states,
modes, ranks and counts in every frame; positions, gaze and centre of mass equal to 1e-9 px;
the basis h to 1e-7 px (it goes through an SVD/QR in one and LAPACK in the other).
"""

from __future__ import annotations

import numpy as np
import pytest

from affinetrack import synthetic
from affinetrack.frames import frames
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


def test_parity_with_the_motion_coherence_test():
    # coherence_px 2 (rust/track/coherence.rs and its twin): the built-in scene's first 25
    # frames (KALMAN, then AFFINE from frame 6) and cmu_hotel at JPEG q30 (12 frames)
    scene = synthetic.Scene(n_frames=25)
    assert "affine" in _compare_runs(
        list(scene.frames()), roi=scene.object_roi(0), coherence_px=2.0
    )
    if (DATA / "cmu_hotel").is_dir():
        from affinetrack.eval import perturb

        hotel = perturb.jpeg(list(frames(DATA / "cmu_hotel" / "images", max_frames=12)), quality=30)
        assert "affine" in _compare_runs(hotel, coherence_px=2.0)


@pytest.mark.parametrize(
    "mode, camera, given",
    [("auto", "shake", False), ("auto", "shake", True), ("background", "still", False)],
)
def test_parity_with_estimated_ego_motion(mode, camera, given):
    # the estimator's twin too (affinetrack.reference.egomotion), and its estimate feeding
    # the prediction ("auto") and the background model (both modes); with `given` a user
    # ego-motion wins over it for the prediction in both backends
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
