"""`object_fovea=True`: without an roi, detection only around the object set once the object
is tracked (issue 14), back to the whole frame in KALMAN mode, when the model is unhealthy
or when the object set loses corners."""

from __future__ import annotations

import numpy as np
import pytest

from affinetrack import Tracker
from affinetrack.codes import FORCED, MATCHED, MEMBER_OBJECT, NEW
from affinetrack.config import OBJECT_FOVEA_MIN_INLIERS, OBJECT_FOVEA_MIN_SEEN, TrackerConfig
from affinetrack.eval.metrics import RunRecord, SceneTruth, score
from affinetrack.eval.synthetic import Scene

W, H = 640, 480
FULL = (0, 0, W, H)


@pytest.fixture(scope="module")
def scene_runs():
    """The built-in scene (120 frames), roi=None, the default and object_fovea=True."""
    sc = Scene()
    frames = [sc.frame(k) for k in range(sc.n_frames)]
    runs = {}
    for of in (False, True):
        tr = Tracker(object_fovea=of)
        runs[of] = [tr.step(f) for f in frames]
    return sc, frames, runs


def _seen_object(r):
    return (r.member == MEMBER_OBJECT) & np.isin(r.state, (NEW, MATCHED, FORCED))


def test_detection_stays_inside_the_object_fovea(scene_runs):
    _, _, runs = scene_runs
    res = runs[True]
    # detection covers the fovea plus fovea_margin; a corner's integer peak lies inside,
    # its sub-pixel position within 1 px of it
    mg = TrackerConfig().fovea_margin + 1
    reach = max(TrackerConfig().max_search_radius, TrackerConfig().max_force_radius)
    narrow = 0
    for k, r in enumerate(res):
        x0, y0, x1, y1 = r.fovea
        c = r.corners
        inside = (c[:, 0] >= x0 - mg) & (c[:, 0] < x1 + mg) & (c[:, 1] >= y0 - mg)
        assert (inside & (c[:, 1] < y1 + mg)).all(), f"frame {k}: a corner outside the fovea"
        if r.fovea != FULL:
            narrow += 1
            prev = res[k - 1]
            # the previous frame was a sound AFFINE frame and its object set is in the box
            assert prev.mode == "affine" and prev.basis_inliers >= OBJECT_FOVEA_MIN_INLIERS
            xy = prev.xy[_seen_object(prev)]
            assert (xy[:, 0] >= x0 + reach - 1).all() and (xy[:, 0] <= x1 - reach).all()
            assert (xy[:, 1] >= y0 + reach - 1).all() and (xy[:, 1] <= y1 - reach).all()
        if k > 0 and (res[k - 1].mode != "affine" or res[k - 1].basis_inliers < 0.9):
            assert r.fovea == FULL, f"frame {k}: a fovea after a KALMAN or unhealthy frame"
    # measured: 111 of 120 frames (0.925) narrow; margin 0.075
    assert narrow / len(res) >= 0.85
    # without object_fovea the fovea is the whole frame every frame
    assert all(r.fovea == FULL for r in runs[False])


def test_object_fovea_finds_more_of_the_object(scene_runs):
    sc, _, runs = scene_runs
    truth = SceneTruth(sc)
    figs = {}
    for of, res in runs.items():
        rec = RunRecord.from_results("affine", res, 1.0)
        figs[of] = score(rec, truth)
    off, on = figs[False], figs[True]
    obj_off = off["groups"]["object"]["correct_per_frame"]
    obj_on = on["groups"]["object"]["correct_per_frame"]
    # measured (2026-12-24, predicted tracks searched): object correct/frame 103.0 -> 158.1
    # (1.53x); margin 0.23
    assert obj_on >= 1.3 * obj_off
    # measured: object false rate 1.32 % -> 1.88 %; all tracks 2.78 % -> 4.00 % (the box's
    # background corners next to the object); gaze fixity 0.33 -> 0.27 px. With only the
    # tracks seen the frame before searched, 1.39 % object false with the fovea: the 0.5
    # point is mostly one track forced at frame 63 onto an object corner 11 px from its own
    # and followed there to the end (55 of the 263 false rows), which the object's
    # structure cannot tell apart. Margins 0.5 points, 0.5 points, 0.2 px.
    assert on["groups"]["object"]["false_rate"] <= 0.024
    assert on["false_rate"] <= 0.045
    assert on["gaze_fixity"] <= 0.27 + 0.2


def test_object_fovea_widens_when_the_object_set_loses_corners():
    # with refine_drop (the default) this scene's re-initialisation at frame 10 takes a
    # planar model of one face (about 50 corners in the object set by frame 19 against 150
    # without): the drop is turned off here so that the fovea has an object set to lose
    sc = Scene(n_frames=30)
    tr = Tracker(object_fovea=True, refine_drop=False)
    res = [tr.step(sc.frame(k)) for k in range(20)]
    assert res[-1].mode == "affine" and tr.save_state()["fovea"] is not None
    # frame 20: everything right of the gaze painted over (an occluder; neither Harris nor
    # the template search finds those corners): the object set loses about half its corners,
    # so frame 21 searches the whole frame, frame 22 the object again
    f20 = sc.frame(20).copy()
    f20[:, int(res[-1].gaze[0]) :] = 128
    r20 = tr.step(f20)
    assert _seen_object(r20).sum() < OBJECT_FOVEA_MIN_SEEN * _seen_object(res[-1]).sum()
    r21 = tr.step(sc.frame(21))
    assert r21.fovea == FULL
    r22 = tr.step(sc.frame(22))
    assert r22.mode == "affine" and r22.fovea != FULL


def test_object_fovea_resumes_exactly_and_matches_the_reference():
    sc = Scene(n_frames=16)
    frames = [sc.frame(k) for k in range(sc.n_frames)]
    rust = Tracker(object_fovea=True)
    a = [rust.step(f) for f in frames]
    assert any(r.fovea != FULL for r in a)
    # the reference twin, the same frames: the same foveae and tracks
    ref = Tracker(object_fovea=True, backend="reference")
    b = [ref.step(f) for f in frames]
    for ra, rb in zip(a, b):
        assert ra.fovea == rb.fovea
        np.testing.assert_array_equal(ra.ids, rb.ids)
        np.testing.assert_allclose(ra.xy, rb.xy, atol=1e-9)
    # saved mid-run (frame 10, narrow) and resumed: identical to the uninterrupted run
    again = Tracker(object_fovea=True)
    for f in frames[:10]:
        again.step(f)
    state = again.save_state()
    assert state["object_seen"] is not None
    resumed = Tracker()
    resumed.load_state(state)
    for k in range(10, len(frames)):
        r = resumed.step(frames[k])
        assert r.fovea == a[k].fovea
        np.testing.assert_array_equal(r.xy, a[k].xy)


def test_cli_passes_object_fovea(tmp_path, capsys):
    import cv2

    from affinetrack.cli import main
    from affinetrack.io_csv import read_gaze

    sc = Scene(n_frames=14)
    frames = [sc.frame(k) for k in range(sc.n_frames)]
    d = tmp_path / "frames"
    d.mkdir()
    for k, f in enumerate(frames):
        assert cv2.imwrite(str(d / f"f{k:02d}.png"), f)
    gaze = tmp_path / "gaze.csv"
    argv = ["track", str(d), "--tracks", str(tmp_path / "t.csv"), "--gaze", str(gaze), "-q",
            "--config", "object_fovea=true"]  # fmt: skip
    assert main(argv) == 0, capsys.readouterr().err
    tr = Tracker(object_fovea=True)
    res = [tr.step(f) for f in frames]
    assert any(r.fovea != FULL for r in res)  # the fovea did narrow
    got = read_gaze(gaze)
    assert got["n_detected"].tolist() == [r.n_detected for r in res]
    np.testing.assert_allclose(got["x"], [r.gaze[0] for r in res], atol=1e-3)
