"""Real video with perturbations (`affinetrack.eval.perturb`): an occluder with a real
texture must not take the scene's tracks, and the perturbations do what they say."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from affinetrack import Tracker
from affinetrack.eval.perturb import brightness, drop_frames, jpeg, sweep_bar
from affinetrack.frames import frames as frames_of

from .conftest import DATA, need_data


def _grey(folder):
    return list(frames_of(DATA / folder / "images"))  # grey uint8, natural order


def _bar_over_hotel():
    frames = _grey("cmu_hotel")
    tex = _grey("hamburg_taxi")[0]  # a texture from another sequence
    h = frames[0].shape[0]
    tex = cv2.resize(tex, (int(tex.shape[1] * h / tex.shape[0]) + 1, h))
    return sweep_bar(frames, tex, width=60)


def _leaks(frames, masks, **config):
    """Rows (new/matched/forced) of tracks not born on the bar reported at a bar pixel."""
    tr = Tracker("affine", max_corners=300, **config)
    born_on_bar: dict[int, bool] = {}
    leaks, on_bar_rows = 0, 0
    for k, f in enumerate(frames):
        r = tr.step(f)
        m = masks[k]
        xi = np.clip(np.rint(r.xy).astype(int), 0, [m.shape[1] - 1, m.shape[0] - 1])
        on = m[xi[:, 1], xi[:, 0]]
        for tid, seen, o in zip(r.ids.tolist(), r.observed.tolist(), on.tolist()):
            born_on_bar.setdefault(tid, o)
            on_bar_rows += seen and o
            leaks += seen and o and not born_on_bar[tid]
    return leaks, on_bar_rows


@need_data("cmu_hotel", "hamburg_taxi")
def test_no_scene_track_is_seen_on_a_real_textured_bar():
    frames, masks = _bar_over_hotel()
    assert sum(m.any() for m in masks) > 30  # the bar is in view for most of the run
    leaks, on_bar = _leaks(frames, masks)
    # measured 2026-12-15: 0 rows (of ~15 500 observed) with the defaults and with
    # search_radius=0 (1 with search_correlation 0.9); margin +3 rows. The bar's own
    # corners are tracked (tracks born on it): not leaks. Measured 2026-12-24: 2 rows at
    # 402bafe, before predicted tracks were searched, 3 since (1 with
    # search_radius=0): two searched peaks on the bar's edge column as it passes, and one
    # inside the bar at frame 29, where a smooth patch of the bar's texture (std 6 grey
    # levels) correlates >= 0.95 with a predicted track's template (the correlation is
    # blind to contrast). The bound is not raised: that match is a fault of the search.
    assert on_bar > 50, "the bar's own corners should be tracked"
    assert leaks <= 3, leaks


def test_sweep_bar_moves_across_and_masks_its_pixels():
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (48, 64), dtype=np.uint8) for _ in range(21)]
    tex = np.full((48, 10), 7, np.uint8)
    out, masks = sweep_bar(frames, tex, width=10, start=0.1, end=0.9)
    assert not masks[0].any() and not masks[-1].any()
    xs = [np.flatnonzero(m.any(axis=0)).mean() for m in masks if m.any()]
    assert np.all(np.diff(xs) > 0), "the bar moves left to right"
    for f, g, m in zip(frames, out, masks):
        assert (g[m] == 7).all() and (g[~m] == f[~m]).all()
    with pytest.raises(ValueError, match="texture"):
        sweep_bar(frames, np.zeros((10, 10), np.uint8))


def test_drop_brightness_jpeg():
    rng = np.random.default_rng(1)
    frames = [cv2.GaussianBlur(rng.integers(0, 256, (40, 40), dtype=np.uint8), (5, 5), 1.5)
              for _ in range(40)]  # fmt: skip
    kept, idx = drop_frames(frames, p=0.4, seed=3)
    assert idx[0] == 0 and np.all(np.diff(idx) >= 1) and np.diff(idx).max() <= 3
    assert len(kept) < len(frames) and all(a is frames[i] for a, i in zip(kept, idx))
    b = brightness(frames, gain=(1.0, 0.5), offset=10.0)
    np.testing.assert_array_equal(b[0], frames[0])
    assert b[-1].mean() < frames[-1].mean()
    j = jpeg(frames, quality=20)
    assert all(x.shape == f.shape for x, f in zip(j, frames))
    assert np.mean([np.abs(x.astype(int) - f).mean() for x, f in zip(j, frames)]) > 0.5
    with pytest.raises(ValueError, match="quality"):
        jpeg(frames, quality=0)


def test_position_uncertainty_is_reported_and_grows_when_unobserved():
    from affinetrack.codes import MATCHED, PREDICTED
    from affinetrack.eval.synthetic import Scene

    sc = Scene(n_frames=30)
    tr = Tracker("affine", roi=sc.object_roi(0))
    seen_sig, pred_sig = [], []
    for k in range(sc.n_frames):
        r = tr.step(sc.frame(k))
        assert r.xy_sigma.shape == (r.ids.size,) and (r.xy_sigma > 0).all()
        seen_sig += r.xy_sigma[r.state == MATCHED].tolist()
        pred_sig += r.xy_sigma[r.state == PREDICTED].tolist()
    # a matched track's filter is tighter than the measurement noise; a predicted one's wider
    assert np.median(seen_sig) < tr.config.measurement_sigma < np.median(pred_sig)


@need_data("cmu_hotel")
def test_a_planar_model_that_misfits_has_its_rank_decided_again():
    # cmu_hotel at JPEG quality 30: the first factorisation calls the turning house planar
    # (rank 2); as it turns, that model misfits and, before rust/track/init.rs
    # recheck_rank, its gate rejected 46.2 matches per frame (measured 2026-12-15; kalman-only
    # 0). Measured with the recheck: rank 3 from frame 15 (13 before 2026-12-22), 1.7
    # rejected per frame at the time;
    # margin: at most 5 per frame.
    frames = jpeg(_grey("cmu_hotel"), quality=30)
    tr = Tracker("affine", max_corners=300)
    ranks, rejected = [], []
    for f in frames:
        r = tr.step(f)
        ranks.append(r.rank)
        rejected.append(r.n_rejected)
    assert 2 in ranks and ranks[-1] == 3, ranks
    assert np.mean(rejected) <= 5.0, np.mean(rejected)


@need_data("cmu_hotel", "hamburg_taxi")
@pytest.mark.parametrize(
    ("name", "config"), [("cmu_hotel", {}), ("hamburg_taxi", {"refine_drop": False})]
)
def test_the_gaze_is_continuous_when_the_rank_is_decided_again(name, config):
    # At JPEG quality 30 both start a rank-2 model that is rechecked to rank 3 (cmu_hotel
    # at frame 15, hamburg_taxi at frame 8). The re-initialisation keeps the object (its
    # own admitted corners) and puts the origin under the gaze: measured 2026-12-15 gaze
    # steps of 0.0 and 0.7 px in the frame after (the object moves about 0.5 px/frame);
    # re-selecting against the background instead moved hamburg_taxi's gaze 43 px onto a
    # car. Margin: 2 px. Since refine_drop (2026-12-25) hamburg_taxi starts at rank 3 at
    # the defaults (no recheck there), so its recheck is exercised with the drop off.
    frames = jpeg(_grey(name), quality=30)
    tr = Tracker("affine", max_corners=300, **config)
    ranks, gaze = [], []
    for f in frames:
        r = tr.step(f)
        ranks.append(r.rank)
        gaze.append(r.gaze.copy())
    switch = [k for k in range(1, len(ranks)) if ranks[k - 1] == 2 and ranks[k] == 3]
    assert switch, ranks
    for k in switch:
        assert np.hypot(*(gaze[k + 1] - gaze[k])) <= 2.0, (k, gaze[k], gaze[k + 1])


@need_data("cmu_hotel")
def test_motion_coherence_drops_the_jumps_the_gate_lets_through():
    # cmu_hotel at JPEG quality 30, scored against the reference tracks (the comparison's
    # "false rate (truth)"). Without the coherence test five tracks jump ~8 px onto a
    # neighbouring point after a missed frame or as new tracks and stay there: measured
    # 2026-12-15 1.70 % false; with coherence_px=2 0.80 %. Margin: 0.25 percentage points
    # above the latter, and it must stay below the run without.
    from affinetrack.eval.metrics import ReferenceTracks, RunRecord, load_suspect_ids, score

    ref = DATA / "cmu_hotel" / "reference_tracks"
    truth = ReferenceTracks(
        ref / "reference_tracks.csv", ignore=load_suspect_ids(ref / "reference_tracks_quality.csv")
    )
    frames = jpeg(_grey("cmu_hotel"), quality=30)
    false = {}
    for tau in (0.0, 2.0):
        tr = Tracker("affine", max_corners=300, coherence_px=tau)
        rec = RunRecord.from_results("affine", [tr.step(f) for f in frames], 1.0)
        false[tau] = score(rec, truth)["false_rate"]
    assert false[2.0] <= 0.0080 + 0.0025, false
    assert false[2.0] < false[0.0], false


def _hotel_local_motion(frames, **config):
    """affinetrack affine (whole frame, 300 corners) over `frames`, scored against
    cmu_hotel's reference tracks by the local-motion metric of docs/compare.md."""
    from affinetrack.eval.metrics import (
        ReferenceTracks,
        RunRecord,
        load_suspect_ids,
        score_local_motion,
    )

    ref = DATA / "cmu_hotel" / "reference_tracks"
    truth = ReferenceTracks(
        ref / "reference_tracks.csv",
        ignore=load_suspect_ids(ref / "reference_tracks_quality.csv"),
    )
    tr = Tracker("affine", max_corners=300, **config)
    rec = RunRecord.from_results("affine", [tr.step(f) for f in frames], 1.0)
    return score_local_motion(rec, truth, horizon=5)


@need_data("cmu_hotel")
def test_the_object_sets_corners_outlive_the_detector_under_compression():
    # A corner of the object set that Harris no longer reports (compression noise, or not
    # among the 300 strongest) is searched for with its template at its own last
    # correlation less 0.03, down to search_correlation_object, the structure testing the
    # match. Measured 2026-12-24, cmu_hotel at JPEG q30, predicted tracks searched too (at
    # the full threshold: the lowered one is for a track seen the frame before):
    # local-motion correct/frame 282.6 at 0.85, 280.2 at the default 0.95 (off); false
    # 0.15 % both (2026-12-22, seen tracks only: 270.8 against 264.4). Asserted: >= 279.3
    # (margin 3.3), >= 1 more than off (measured 2.4), false <= 0.5 %. Both runs without
    # the new tracks' search (search_new_tracks, on by default since 2026-12-25): it finds
    # most of the same corners (with it, 285.3 against 285.3 a frame: the option adds
    # nothing there), so the lowered threshold's own effect is measured without it.
    # Since the corner budget caps the observed tracks at max_corners (update.rs evict,
    # 2026-12-25) the gain is gone here: 277.7 against 278.0 off (the default 278.4): the
    # 2.4 measured before came with up to 319 observed tracks a frame at a budget of 300.
    # Asserted now: >= 274.4 (margin 3.3), and no loss beyond 1.0 against off (measured
    # -0.3).
    frames = jpeg(_grey("cmu_hotel"), quality=30)
    low = _hotel_local_motion(frames, search_correlation_object=0.85, search_new_tracks=False)
    off = _hotel_local_motion(frames, search_new_tracks=False)
    assert low["correct_per_frame"] >= 274.4, low["correct_per_frame"]
    assert low["correct_per_frame"] - off["correct_per_frame"] >= -1.0
    assert low["false_rate"] <= 0.005, low["false_rate"]


@need_data("cmu_hotel", "hamburg_taxi")
def test_the_lower_threshold_does_not_follow_a_corner_under_the_bar():
    # The lower threshold follows each track's own correlation: a corner whose patch the
    # bar's edge changes abruptly is not found. Measured 2026-12-22 at
    # search_correlation_object 0.85: 0 scene-track rows on the bar (103 rows of the bar's
    # own tracks); with a fixed 0.85 for the object set (no correlation history, a build
    # of the same day) 7. Asserted: <= 3 (the margin of the test above).
    frames, masks = _bar_over_hotel()
    leaks, on_bar = _leaks(frames, masks, search_correlation_object=0.85)
    assert on_bar > 50, "the bar's own corners should be tracked"
    assert leaks <= 3, leaks
