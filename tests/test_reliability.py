"""Reliability: bad input gets clear errors, degenerate scenes and long runs never break the
tracker, no panic reaches Python, and trackers run side by side in threads.

Both backends ("rust", the `CoreTracker`, and "reference", the NumPy twin) are held to the
same boundary; the reference is slow, so its runs are kept short.
"""

from __future__ import annotations

import dataclasses
import gc
import math
import re
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from affinetrack import reference, synthetic
from affinetrack.config import TrackerConfig
from affinetrack.errors import (
    AffineTrackError,
    ConfigError,
    DegenerateError,
    FrameError,
    NumericalError,
)
from affinetrack.reference import FORCED, MATCHED, NEW, PREDICTED
from affinetrack.tracker import MAX_EGO_MOTION, Tracker, as_grey, min_frame_side

core = pytest.importorskip("affinetrack._core", reason="Rust extension not built")

BACKENDS = ("rust", "reference")
RUST = Path(__file__).resolve().parents[1] / "rust"


# --------------------------------------------------------------------------- helpers
def texture(h: int, w: int, seed: int = 0, blur: float = 1.5) -> np.ndarray:
    """Blurred uniform noise stretched to 0..255: corner-rich, uint8."""
    t = np.random.default_rng(seed).random((h, w)).astype(np.float32) * 255
    t = cv2.GaussianBlur(t, (0, 0), blur)
    t = (t - t.min()) / (t.max() - t.min()) * 255
    return np.rint(t).astype(np.uint8)


def window(tex: np.ndarray, x: int, y: int, w: int = 160, h: int = 120) -> np.ndarray:
    """A contiguous (h, w) window of `tex` with its top-left corner at (x, y)."""
    return np.ascontiguousarray(tex[y : y + h, x : x + w])


def lifetime(cfg: TrackerConfig) -> int:
    """Frames a track can survive unobserved, plus its last observed one."""
    return max(cfg.max_missed, cfg.max_missed_structured) + 1


def check_result(r, n_corners: int | None = None, bound: int | None = None) -> None:
    """The per-frame invariants every FrameResult must satisfy."""
    n = r.ids.shape[0]
    assert r.ids.dtype == np.int64 and r.xy.shape == (n, 2) and r.state.shape == (n,)
    assert len(set(r.ids.tolist())) == n, "ids must be unique"
    assert np.all(np.diff(r.ids) > 0), "rows must be in creation order"
    assert np.isfinite(r.xy).all(), "positions must be finite"
    assert np.isfinite(r.gaze).all() and np.isfinite(r.com).all(), "gaze/com must be finite"
    assert np.isfinite(r.h).all()
    counts = np.bincount(r.state, minlength=5)
    assert counts.size == 5, f"unknown state codes {set(r.state.tolist())}"
    assert counts[MATCHED] == r.n_matched and counts[PREDICTED] == r.n_predicted
    assert counts[NEW] == r.n_new and counts[FORCED] == r.n_forced
    assert r.n_tracks == n and r.n_detected == r.corners.shape[0]
    # searched matches (tracks the detector missed) come on top of the detections
    assert r.n_matched + r.n_forced + r.n_new <= r.n_detected + r.n_searched
    assert r.n_searched <= r.n_matched + r.n_rejected
    assert r.mode in ("kalman", "affine") and r.rank in (2, 3)
    assert math.isnan(r.rms_error) or r.rms_error >= 0
    assert r.gaze_speed >= 0
    if n_corners is not None:
        assert r.n_detected == n_corners
    if bound is not None:
        assert n <= bound, f"{n} tracks exceed the bound {bound}"


def same(a, b) -> None:
    """Two FrameResults are identical (ids, states, positions, mode, gaze, counts)."""
    np.testing.assert_array_equal(a.ids, b.ids)
    np.testing.assert_array_equal(a.state, b.state)
    np.testing.assert_array_equal(a.xy, b.xy)
    np.testing.assert_array_equal(a.gaze, b.gaze)
    assert (a.mode, a.n_matched, a.n_forced, a.n_rejected, a.n_tracks, a.fovea) == (
        b.mode,
        b.n_matched,
        b.n_forced,
        b.n_rejected,
        b.n_tracks,
        b.fovea,
    )


@pytest.fixture(scope="module")
def scene():
    return synthetic.Scene(n_frames=40, width=160, height=120, seed=1)


@pytest.fixture(scope="module")
def scene_frames(scene):
    return [scene.frame(k) for k in range(scene.n_frames)]


@pytest.fixture(scope="module")
def tex():
    return texture(600, 600, seed=5)


# =========================================================================== 1. boundary
GOOD = np.zeros((40, 50), np.uint8)
BAD_FRAMES = [
    # (id, frame, exception, words the message must contain: what was expected, what came)
    ("list", [[0] * 50] * 40, TypeError, ["numpy array", "list"]),
    ("none", None, TypeError, ["numpy array", "NoneType"]),
    ("str", "frame.png", TypeError, ["numpy array", "str"]),
    ("bytes", b"\x00" * 2000, TypeError, ["numpy array", "bytes"]),
    ("bool", np.zeros((40, 50), bool), TypeError, ["uint8", "bool"]),
    ("complex", np.zeros((40, 50), np.complex128), TypeError, ["uint8", "complex128"]),
    ("int32", np.zeros((40, 50), np.int32), TypeError, ["uint8", "int32"]),
    ("int64", np.zeros((40, 50), np.int64), TypeError, ["uint8", "int64"]),
    ("float16", np.zeros((40, 50), np.float16), TypeError, ["float32", "float16"]),
    ("object", np.zeros((40, 50), object), TypeError, ["uint8", "object"]),
    ("0-d", np.array(3, np.uint8), FrameError, ["2-D", "()"]),
    ("1-d", np.zeros(2000, np.uint8), FrameError, ["2-D", "(2000,)"]),
    ("2 channels", np.zeros((40, 50, 2), np.uint8), FrameError, ["(H, W, 3|4)", "(40, 50, 2)"]),
    ("5 channels", np.zeros((40, 50, 5), np.uint8), FrameError, ["(H, W, 3|4)", "(40, 50, 5)"]),
    ("4-d", np.zeros((1, 40, 50, 3), np.uint8), FrameError, ["2-D", "(1, 40, 50, 3)"]),
    ("empty rows", np.zeros((0, 50), np.uint8), FrameError, ["empty", "(0, 50)"]),
    ("empty colour", np.zeros((40, 0, 3), np.float32), FrameError, ["empty", "(40, 0)"]),
    ("tiny", np.zeros((5, 5), np.uint8), FrameError, ["too small", "5x5", "13x13"]),
    ("thin", np.zeros((12, 200), np.uint8), FrameError, ["too small", "200x12"]),
    ("one column", np.zeros((200, 1), np.float32), FrameError, ["too small", "1x200"]),
    ("nan", np.full((40, 50), np.nan, np.float32), FrameError, ["NaN"]),
    ("inf", np.full((40, 50), np.inf), FrameError, ["infinite"]),
    ("nan colour", np.full((40, 50, 3), np.nan), FrameError, ["NaN"]),
    ("beyond float32", np.full((40, 50), 1e300), FrameError, ["float32 range"]),
]


def _raises(exc, words):
    pattern = "".join(f"(?=.*{re.escape(w)})" for w in words)
    return pytest.raises(exc, match=re.compile(pattern, re.S))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(
    "frame, exc, words", [b[1:] for b in BAD_FRAMES], ids=[b[0] for b in BAD_FRAMES]
)
def test_bad_frames_raise_clear_errors(backend, frame, exc, words):
    tr = Tracker(backend=backend)
    with _raises(exc, words):
        tr.step(frame)
    assert tr.frame_index == -1
    tr.step(GOOD)  # the tracker is still usable


def test_error_classes_mean_what_they_say():
    assert issubclass(FrameError, ValueError) and issubclass(FrameError, AffineTrackError)
    assert issubclass(ConfigError, ValueError) and issubclass(ConfigError, AffineTrackError)
    for exc in (DegenerateError, NumericalError):
        assert issubclass(exc, AffineTrackError) and not issubclass(exc, ValueError)


def test_as_grey_accepts_every_documented_layout(rng):
    base = rng.integers(0, 256, (30, 40, 3)).astype(np.uint8)
    grey = as_grey(base)
    assert grey.dtype == np.uint8 and grey.shape == (30, 40)
    np.testing.assert_array_equal(as_grey(np.asfortranarray(base)), grey)
    np.testing.assert_array_equal(as_grey(np.dstack([base, base[..., :1]])), grey)
    g8 = base[..., 0]
    assert as_grey(g8) is g8, "uint8 grey is passed through without a copy"
    g16 = g8.astype(np.uint16) * 257
    np.testing.assert_array_equal(as_grey(g16.astype(">u2")), as_grey(g16))
    np.testing.assert_array_equal(as_grey(g8.astype(">f4")), g8.astype(np.float32))
    ro = g8.copy()
    ro.flags.writeable = False
    assert as_grey(ro) is ro
    assert as_grey(np.zeros((3, 3))).dtype == np.float32  # size is checked by step
    assert as_grey(np.full((3, 3), -1e30)).dtype == np.float32


@pytest.mark.parametrize("backend", BACKENDS)
def test_memory_layouts_give_identical_results(backend, scene, scene_frames):
    n = 12 if backend == "rust" else 4
    frames = scene_frames[:n]
    roi = scene.object_roi(0)

    def run(convert):
        tr = Tracker(backend=backend, roi=roi)
        return [tr.step(convert(f)) for f in frames]

    def strided(f):
        big = np.zeros((2 * f.shape[0], 3 * f.shape[1]), f.dtype)
        big[::2, ::3] = f
        view = big[::2, ::3]
        assert not view.flags.c_contiguous
        return view

    def negative(f):
        view = np.ascontiguousarray(f[::-1, ::-1])[::-1, ::-1]
        assert view.strides[0] < 0
        return view

    def readonly(f):
        g = f.copy()
        g.flags.writeable = False
        return g

    ref = run(lambda f: f)
    for convert in (np.asfortranarray, strided, negative, readonly):
        for a, b in zip(ref, run(convert)):
            same(a, b)
    # the same picture in other dtypes and as colour: identical to each other
    as_f32 = run(lambda f: f.astype(np.float32))
    for convert in (
        lambda f: f.astype(np.float64),
        lambda f: np.asfortranarray(f.astype(np.float32)),
        lambda f: f.astype(">f8"),
        lambda f: np.repeat(f[..., None].astype(np.float64), 3, axis=2) / 1.0,
    ):
        for a, b in zip(as_f32, run(convert)):
            np.testing.assert_array_equal(a.ids, b.ids)
            np.testing.assert_allclose(a.xy, b.xy, atol=1e-9)
    colour = np.repeat(frames[0][..., None], 3, axis=2)
    np.testing.assert_array_equal(as_grey(colour), frames[0])
    np.testing.assert_array_equal(as_grey(np.asfortranarray(colour)), frames[0])


@pytest.mark.parametrize(
    "corners, exc, words",
    [
        ([[1, 2], [3, "x"]], TypeError, ["numeric", "<U"]),
        (np.zeros((3, 2), bool), TypeError, ["numeric", "bool"]),
        (np.zeros((3, 2), complex), TypeError, ["numeric", "complex"]),
        (np.zeros((3, 3)), ValueError, ["(n, 2)", "(3, 3)"]),
        (np.zeros(4), ValueError, ["(n, 2)", "(4,)"]),
        (np.zeros((2, 2, 2)), ValueError, ["(n, 2)", "(2, 2, 2)"]),
        (np.array([[np.nan, 3.0]]), ValueError, ["NaN"]),
        (np.array([[3.0, np.inf]]), ValueError, ["infinite"]),
        (np.array([[50.0, 3.0], [3.0, 3.0]]), ValueError, ["1 corner(s)", "outside", "50x40"]),
        (np.array([[-0.6, 3.0]]), ValueError, ["outside"]),
    ],
)
@pytest.mark.parametrize("backend", BACKENDS)
def test_bad_corners_raise(backend, corners, exc, words):
    tr = Tracker(backend=backend)
    with _raises(exc, words):
        tr.step(GOOD, corners=corners)
    assert tr.frame_index == -1


@pytest.mark.parametrize(
    "ego, exc, words",
    [
        ("ab", TypeError, ["ego_motion", "str"]),
        ((1.0, 2.0, 3.0), ValueError, ["(dx, dy)"]),
        ((1.0,), ValueError, ["(dx, dy)"]),
        (5.0, ValueError, ["(dx, dy)"]),
        ((np.nan, 0.0), ValueError, ["finite"]),
        ((0.0, -np.inf), ValueError, ["finite"]),
        ((2 * MAX_EGO_MOTION, 0.0), ValueError, ["at most"]),
    ],
)
def test_bad_ego_motion_raises(ego, exc, words):
    tr = Tracker()
    with _raises(exc, words):
        tr.step(GOOD, ego_motion=ego)
    tr.step(GOOD, ego_motion=np.array([MAX_EGO_MOTION, -MAX_EGO_MOTION]))  # the limit is fine


@pytest.mark.parametrize("backend", BACKENDS)
def test_frame_size_is_fixed_per_stream(backend):
    tr = Tracker(backend=backend)
    tr.step(np.zeros((40, 50), np.uint8))
    for other in (np.zeros((41, 50), np.uint8), np.zeros((40, 50, 3), np.uint8)[:, :49]):
        with _raises(FrameError, ["size changed", "50x40", "reset()"]):
            tr.step(other)
    tr.step(np.zeros((40, 50, 3), np.float32))  # same size as colour: fine
    tr.reset()
    tr.step(np.zeros((30, 70), np.uint8))  # a new stream may have another size


CORE_CFG = TrackerConfig().core_dict()


def _core_step(ct, frame, corners=None, ego=(0.0, 0.0)):
    pts = np.zeros((0, 2)) if corners is None else corners
    return ct.step(frame, pts, ego)


@pytest.mark.parametrize(
    "frame, corners, ego, exc, words",
    [
        ([[0] * 50] * 40, None, (0.0, 0.0), TypeError, ["numpy array", "list"]),
        (GOOD.astype(np.float64), None, (0.0, 0.0), TypeError, ["uint8 or float32", "float64"]),
        (GOOD.astype(np.uint16), None, (0.0, 0.0), TypeError, ["uint8 or float32", "uint16"]),
        (GOOD.astype(">f4"), None, (0.0, 0.0), TypeError, ["uint8 or float32", ">f4"]),
        (np.zeros((40, 50, 3), np.uint8), None, (0.0, 0.0), FrameError, ["2-D", "(40, 50, 3)"]),
        (np.zeros(40, np.float32), None, (0.0, 0.0), FrameError, ["2-D", "(40,)"]),
        (np.zeros((5, 40), np.uint8), None, (0.0, 0.0), FrameError, ["too small", "40x5"]),
        (np.zeros((0, 0), np.uint8), None, (0.0, 0.0), FrameError, ["too small"]),
        (np.full((40, 50), np.nan, np.float32), None, (0.0, 0.0), FrameError, ["non-finite"]),
        (GOOD, [[1.0, 2.0]], (0.0, 0.0), TypeError, ["float64", "list"]),
        (GOOD, np.zeros((3, 2), np.float32), (0.0, 0.0), TypeError, ["float64", "float32"]),
        (GOOD, np.zeros((3, 3)), (0.0, 0.0), ValueError, ["(n, 2)", "(3, 3)"]),
        (GOOD, np.zeros(6), (0.0, 0.0), ValueError, ["(n, 2)", "(6,)"]),
        (GOOD, np.array([[np.nan, 1.0]]), (0.0, 0.0), ValueError, ["NaN"]),
        (GOOD, np.array([[60.0, 1.0]]), (0.0, 0.0), ValueError, ["outside", "50x40"]),
        (GOOD, None, (np.nan, 0.0), ValueError, ["ego_motion", "finite"]),
        (GOOD, None, (1e7, 0.0), ValueError, ["ego_motion", "1e6"]),
        (GOOD, None, "ab", TypeError, ["ego_motion"]),
    ],
)
def test_core_binding_validates_its_inputs(frame, corners, ego, exc, words):
    ct = core.CoreTracker(CORE_CFG)
    with _raises(exc, words):
        _core_step(ct, frame, corners, ego)
    _core_step(ct, GOOD)  # still usable, and nothing was half-done
    assert len(ct) == 0


def test_core_binding_enforces_the_frame_size_and_accepts_any_strides(rng):
    ct = core.CoreTracker(CORE_CFG)
    img = texture(40, 50, 3)
    pts = np.array([[10.0, 10.0], [30.0, 20.0], [40.0, 30.0]])
    a = _core_step(ct, img, pts)
    with _raises(FrameError, ["size changed", "50x40", "51x40", "reset()"]):
        _core_step(ct, np.zeros((40, 51), np.uint8), pts)
    with _raises(FrameError, ["size changed"]):
        _core_step(ct, np.zeros((41, 50), np.float32))
    b = _core_step(ct, np.asfortranarray(img), np.asfortranarray(pts))
    ct2 = core.CoreTracker(CORE_CFG)
    _core_step(ct2, img, pts)
    c = _core_step(ct2, img, pts[:, ::1].copy())
    np.testing.assert_array_equal(b["xy"], c["xy"])
    assert a["n_new"] == 3 and b["n_matched"] == 3
    strided = np.zeros((3, 4))
    strided[:, ::2] = pts
    _core_step(ct, img, strided[:, ::2])  # non-contiguous corners are fine
    ct.reset()
    _core_step(ct, np.zeros((30, 30), np.float32))


# ---------------------------------------------------------------- a rejected frame is a no-op
BAD_CALLS = [
    ("nan frame", dict(frame=np.full((120, 160), np.nan, np.float32))),
    ("other size", dict(frame=np.zeros((100, 160), np.uint8))),
    ("list", dict(frame=[[0]])),
    ("colour 2", dict(frame=np.zeros((120, 160, 2), np.uint8))),
    ("bad corners", dict(corners=np.array([[np.nan, 1.0]]))),
    ("outside corners", dict(corners=np.array([[500.0, 1.0]]))),
    ("bad ego", dict(ego_motion=(np.inf, 0.0))),
    ("huge ego", dict(ego_motion=(1e9, 0.0))),
]


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_rejected_frame_leaves_the_tracker_as_it_was(backend, scene, scene_frames):
    n = 14 if backend == "rust" else 5
    frames = scene_frames[:n]
    roi = scene.object_roi(0)
    clean = Tracker(backend=backend, roi=roi)
    want = [clean.step(f) for f in frames]
    tr = Tracker(backend=backend, roi=roi)
    got = []
    for k, f in enumerate(frames):
        if k in (0, n // 2):  # before the first frame and mid-run (AFFINE mode for rust)
            before = tr.save_state()
            for name, call in BAD_CALLS:
                if name == "other size" and k == 0:
                    continue  # any size is fine before the first frame
                kwargs = dict(call)
                frame = kwargs.pop("frame", f)
                with pytest.raises((TypeError, ValueError)):
                    tr.step(frame, **kwargs)
            _assert_states_equal(tr.save_state(), before)
        got.append(tr.step(f))
    for a, b in zip(want, got):
        same(a, b)
    assert tr.frame_index == clean.frame_index == n - 1


def _assert_states_equal(a, b) -> None:
    assert a.keys() == b.keys()
    for key in a:
        if key == "core":
            _assert_states_equal(a[key], b[key])
        elif isinstance(a[key], np.ndarray):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        else:
            assert a[key] == b[key], key


# ------------------------------------------------------------------------------- config
# Every TrackerConfig field with values that must be refused (type, range, NaN).
BAD_CONFIG = {
    "method": ["klt", 1, None],
    "max_corners": [0, -5, 100_001, 2.5, "300", True],
    "patch_size": [1, 2, 8, 33, 9.0, None],
    "min_correlation": [0.0, -0.1, 1.0, 1.01, math.nan, "0.8", False],
    "measurement_sigma": [0.0, -1.0, 51.0, math.inf],
    "process_noise": [0.0, 101.0, math.nan],
    "fovea_margin": [-1, 10_001, 1.5],
    "object_fovea": [1, 0, "true", None],
    "gate_chi2": [0.0, -1.0, 2e6, math.inf],
    "init_search_radius": [0.0, 2e4, math.nan],
    "max_search_radius": [0.0, -3.0, 2e4],
    "max_missed": [-1, 10_001, 2.0],
    "max_missed_structured": [-1, 10_001, None],
    "history_frames": [1, 0, 101, 5.0],
    "min_affine_corners": [3, 100_001, "8"],
    "basis_corners": [3, 100_001, 4],  # 4 < min_affine_corners
    "min_basis_corners": [3, 100_001, 6.0],
    "degenerate_ratio": [0.5, 2e6, math.nan],
    "rank_recheck_residual": [-0.1, 2e6, math.nan, math.inf],
    "coherence_px": [-0.1, 2e4, math.nan, math.inf],
    "background_keep_px": [-0.1, 2e4, math.nan, math.inf],
    "robust_fit_residual": [-0.1, 2e6, math.nan, math.inf],
    "max_affine_residual": [0.0, 2e4, -1.0],
    "structure_gate_chi2": [0.0, 2e6, math.inf],
    "max_force_radius": [0.0, 2e4, math.nan],
    "admit_frames": [1, 101, 3.0],
    "admit_chi2": [0.0, -1.0, 2e6, math.nan],
    "revoke_chi2": [0.0, 2e6, math.inf],
    "revoke_after": [0, 10_001, 2.5],
    "background_px": [-0.5, 2e4, math.nan],
    "gaze_sigma": [0.0, 2e4, math.nan],
    "gaze_hull_px": [-1.0, 2e4, math.inf],
    "search_radius": [-1, 17, 2.0],
    "search_correlation": [0.0, 1.0, math.nan],
    "search_correlation_object": [0.0, 1.0, math.inf],
    "search_new_tracks": [1, 0, "true", None],
    "search_running_mean": [1, 0, "true", None],
    "refine_drop": [1, 0, "true", None],
    "refine_drop_window": [-1, 14, 33, 15.0, True],
    "refine_blend": [0.0, -0.1, 1.5, math.nan],
    "match_distance_weight": [-0.1, 1.5, math.nan],
    "refine_window": [-1, 1, 2, 10, 33, 9.0],
    "refine_weight": [-0.1, 1.5, math.nan],
    "harris_sigma_d": [0.0, 21.0, math.nan],
    "harris_sigma_i": [0.0, 21.0, -1.0],
    "harris_kappa": [0.0, 0.25, 0.3, math.nan],
    "harris_rel_threshold": [-0.01, 1.01, math.nan],
    "harris_min_distance": [0, 101, 3.0],
}


@pytest.mark.parametrize("window, patch", [(0, 9), (7, 9), (9, 11)])
def test_the_running_mean_search_needs_a_refinement_window_as_large_as_the_patch(window, patch):
    with pytest.raises(ConfigError, match="search_running_mean needs refine_window >= patch_size"):
        TrackerConfig(search_running_mean=True, refine_window=window, patch_size=patch)
    TrackerConfig(search_running_mean=True, refine_window=patch, patch_size=patch)
    bad = {**CORE_CFG, "search_running_mean": True, "refine_window": window, "patch_size": patch}
    with pytest.raises(ConfigError, match="search_running_mean needs refine_window"):
        core.CoreTracker(bad)  # the Rust core checks it too


def test_every_config_field_has_bad_values_listed():
    fields = {f.name for f in dataclasses.fields(TrackerConfig)}
    assert set(BAD_CONFIG) == fields, "add the new TrackerConfig field to BAD_CONFIG"


@pytest.mark.parametrize(
    "name, value", [(k, v) for k, vals in BAD_CONFIG.items() for v in vals], ids=repr
)
def test_bad_config_value_raises_config_error_naming_it(name, value):
    with pytest.raises(ConfigError, match=name):
        TrackerConfig(**{name: value})
    with pytest.raises(ConfigError, match=name):
        Tracker(**{name: value})


def test_config_edges_unknown_keys_and_the_core_config():
    TrackerConfig(patch_size=3, history_frames=2, min_affine_corners=4, basis_corners=4)
    TrackerConfig(min_correlation=0.999, harris_rel_threshold=0.0, degenerate_ratio=1.0)
    with pytest.raises(ConfigError, match="unknown tracker parameter"):
        Tracker(max_corner=10)
    with pytest.raises(ConfigError, match="backend"):
        Tracker(backend="gpu")
    with pytest.raises(ConfigError, match="roi"):
        Tracker(roi=(5, 5, 2, 2))
    for key in CORE_CFG:  # the Rust core names the key too
        missing = {k: v for k, v in CORE_CFG.items() if k != key}
        with pytest.raises(ConfigError, match=key):
            core.CoreTracker(missing)
        with pytest.raises(ConfigError, match=key):
            core.CoreTracker({**CORE_CFG, key: "x"})
    with pytest.raises(ConfigError, match="patch_size"):
        core.CoreTracker({**CORE_CFG, "patch_size": 4})
    with pytest.raises(ConfigError, match="history_frames"):
        core.CoreTracker({**CORE_CFG, "history_frames": 1})


# ============================================================== 2. no panic reaches Python
def test_panic_inside_core_step_becomes_affinetrack_error(scene_frames):
    ct = core.CoreTracker(CORE_CFG)
    frame = scene_frames[0]
    pts = np.array([[40.0, 40.0], [80.0, 60.0]])
    first = ct.step(frame, pts)
    ct._test_panic_next_step()
    with pytest.raises(AffineTrackError, match="internal error: deliberate panic inside"):
        ct.step(frame, pts)
    # the panic came before the core ran: the tracker continues as if it never happened
    again = ct.step(frame, pts)
    fresh = core.CoreTracker(CORE_CFG)
    fresh.step(frame, pts)
    want = fresh.step(frame, pts)
    np.testing.assert_array_equal(again["ids"], want["ids"])
    np.testing.assert_array_equal(again["state"], want["state"])
    assert first["n_new"] == 2 and again["n_matched"] == 2
    with pytest.raises(AffineTrackError, match="deliberate panic"):
        core._test_panic()


def _non_test_code(text: str) -> str:
    """The source before the `#[cfg(test)]` module (tests may unwrap)."""
    return text.split("#[cfg(test)]")[0]


def test_no_unwrap_or_expect_in_the_rust_core():
    offenders = []
    paths = sorted(RUST.rglob("*.rs"))  # rust/ and its core/, track/, py/ modules
    assert any(p.parent.name == "track" for p in paths), f"no Rust sources under {RUST}"
    for path in paths:
        for no, line in enumerate(_non_test_code(path.read_text()).splitlines(), 1):
            code = line.split("//")[0]
            if re.search(r"\.(unwrap|expect|unwrap_unchecked)\(\)|\.expect\(", code):
                offenders.append(f"{path.relative_to(RUST)}:{no}: {line.strip()}")
    assert not offenders, "panicking calls reachable from input:\n" + "\n".join(offenders)


# =========================================================== 3. degenerate scenes
def run(frames, backend="rust", corners=None, ego=None, **kwargs):
    """Step a Tracker over frames (with optional per-frame corners / ego-motion), checking
    the invariants of every result and the store bound."""
    tr = Tracker(backend=backend, **kwargs)
    cfg = tr.config
    out, seen = [], []
    for k, f in enumerate(frames):
        r = tr.step(
            f,
            corners=None if corners is None else corners[k],
            ego_motion=None if ego is None else ego[k],
        )
        # every live track was observed (new, matched incl. searched, forced) within its
        # lifetime: the store is bounded by the observations of the last lifetime frames
        seen.append(r.n_matched + r.n_forced + r.n_new)
        check_result(r, bound=sum(seen[-lifetime(cfg) :]))
        out.append(r)
    return out


def modes(res) -> str:
    return "".join("A" if r.mode == "affine" else "k" for r in res)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(
    "frame",
    [
        np.zeros((120, 160), np.uint8),
        np.full((120, 160), 255, np.uint8),
        np.full((120, 160), 0.5, np.float32),
        np.full((120, 160), 40000, np.uint16),
        np.full((120, 160, 3), 77.0),
    ],
    ids=["black", "white", "float", "uint16", "colour"],
)
def test_blank_frames(backend, frame):
    res = run([frame] * 6, backend)
    for r in res:
        assert r.n_detected == 0 and r.n_tracks == 0 and r.mode == "kalman"
        np.testing.assert_array_equal(r.gaze, [79.5, 59.5])  # the image centre
        assert math.isnan(r.rms_error) and math.isnan(r.structure_variance)


@pytest.mark.parametrize("backend", BACKENDS)
def test_identical_frames(backend, tex):
    frame = window(tex, 100, 100)
    res = run([frame] * (12 if backend == "rust" else 11), backend)
    n = res[0].n_new
    assert n > 20
    for r in res[1:]:
        assert r.n_matched == n and r.n_new == 0 and r.n_rejected == 0
        np.testing.assert_array_equal(r.xy, res[0].xy)  # nothing moves
    assert res[-1].mode == "affine" and res[-1].h_valid
    assert res[-1].rms_error < 1e-6 and res[-1].gaze_speed < 1e-9


def test_all_corners_lost_mid_run_then_recovered(scene, scene_frames):
    blank = np.zeros_like(scene_frames[0])
    frames = [f if not 15 <= k < 25 else blank for k, f in enumerate(scene_frames)]
    res = run(frames, roi=scene.object_roi(0))
    cfg = TrackerConfig()
    assert "A" in modes(res[:15])
    for r in res[15:25]:
        assert r.n_detected == 0 and r.n_matched == 0 and r.n_forced == 0
        assert (r.state == PREDICTED).all()
    assert res[15].mode == "kalman", "no corners: the basis fails, back to KALMAN"
    # falling back forgets the structure, so every track goes after max_missed + 1 misses
    assert res[15 + cfg.max_missed - 1].n_tracks > 0 and res[15 + cfg.max_missed].n_tracks == 0
    assert "A" in modes(res[25:]), "tracking resumes after the blank"
    assert res[-1].n_matched > 10


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("n", [1, 2])
def test_one_or_two_corners(backend, tex, n):
    pts = np.array([[40.0, 40.0], [100.0, 70.0]])[:n]
    frames = [window(tex, 100 - 2 * k, 100) for k in range(12)]
    corners = [pts + [2.0 * k, 0.0] for k in range(12)]
    res = run(frames, backend, corners=corners)
    for k, r in enumerate(res):
        assert r.mode == "kalman" and r.n_tracks == n
        assert r.n_matched == (n if k else 0)
        np.testing.assert_allclose(r.gaze, corners[k].mean(axis=0), atol=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("direction", [(1.0, 0.0), (0.6, 0.8)], ids=["row", "diagonal"])
def test_collinear_corners(backend, tex, direction):
    t = np.linspace(0.0, 70.0, 12)[:, None]
    pts = np.array([25.0, 25.0]) + t * np.array(direction)
    frames = [window(tex, 100 - k, 100) for k in range(14)]
    corners = [pts + [float(k), 0.0] for k in range(14)]
    res = run(frames, backend, corners=corners)
    assert all(r.n_matched == 12 for r in res[1:])
    # every corner matched for history_frames, yet Tomasi-Kanade cannot start: rank < 2
    assert modes(res) == "k" * 14 and not any(r.h_valid for r in res)


@pytest.mark.parametrize("backend", BACKENDS)
def test_coincident_corners(backend, tex):
    frames = [window(tex, 100, 100)] * 8
    corners = [np.full((10, 2), 50.0)] * 8
    res = run(frames, backend, corners=corners)
    assert all(r.n_matched == 10 for r in res[1:])  # each duplicate keeps its own track
    assert modes(res) == "k" * 8  # all in one point: degenerate, no structure


def test_planar_object_gives_rank_two(tex):
    def warp(k):
        m = cv2.getRotationMatrix2D((80.0, 60.0), 1.5 * k, 1.0 + 0.01 * k)
        m[0, 2] += k
        return cv2.warpAffine(tex[200:320, 200:360], m, (160, 120), borderMode=cv2.BORDER_REFLECT)

    res = run([warp(k) for k in range(25)])
    assert "A" in modes(res)
    assert all(r.rank == 2 for r in res if r.h_valid), "a plane has rank-2 affine structure"
    assert np.mean([r.n_matched for r in res[1:]]) > 50


def test_pure_translation(tex):
    res = run([window(tex, 100 + 3 * k, 100 + 2 * k) for k in range(25)])
    assert "A" in modes(res)
    for prev, cur in zip(res[10:], res[11:]):  # the gaze moves with the image: (-3, -2) px
        if prev.mode == cur.mode == "affine":
            np.testing.assert_allclose(cur.gaze - prev.gaze, [-3.0, -2.0], atol=0.5)


def test_scene_cut(scene, scene_frames):
    other = synthetic.Scene(n_frames=40, width=160, height=120, seed=7)
    frames = [f if k < 15 else other.frame(k) for k, f in enumerate(scene_frames)]
    res = run(frames, roi=scene.object_roi(0))
    last_old_id = res[14].ids.max()
    assert res[15].n_new > res[15].n_matched, "a cut: mostly new corners"
    assert res[-1].n_matched > 10, "the new scene is tracked"
    seen = res[-1].observed
    assert (res[-1].ids[seen] > last_old_id).mean() > 0.8, "by the end, mostly post-cut tracks"


def test_object_jumps_100_px(tex):
    cfg = TrackerConfig()
    n = 12 + lifetime(cfg) + 2
    xs = [100 + k + (100 if k >= 12 else 0) for k in range(n)]
    res = run([window(tex, x, 100) for x in xs])
    old = set(res[11].ids.tolist())
    jump = res[12]
    assert jump.n_new > 0.8 * jump.n_detected, "nothing near the predictions"
    assert res[14].n_matched > 0.8 * res[14].n_detected, "tracking resumes at once"
    # the lost tracks are predicted for at most max_missed_structured frames, then dropped
    survivors = old & set(res[-1].ids.tolist())
    assert len(survivors) < 0.2 * len(old)


def test_object_leaves_the_image(tex):
    def frame(k):
        f = np.full((120, 160), 100, np.uint8)
        x0 = 40 + 8 * k
        x1 = min(x0 + 50, 160)
        if x0 < 160:
            f[35:85, x0:x1] = tex[:50, : x1 - x0]
        return f

    res = run([frame(k) for k in range(30)], roi=(30, 25, 100, 95))
    assert res[5].n_matched > 10
    assert res[-1].n_tracks == 0 and res[-1].n_detected == 0
    for r in res:
        x0, y0, x1, y1 = r.fovea
        assert 0 <= x0 < x1 <= 160 and 0 <= y0 < y1 <= 120, "the fovea stays in the image"


@pytest.mark.parametrize("backend", BACKENDS)
def test_ego_motion_larger_than_the_image(backend, tex):
    frames = [window(tex, 20 + 200 * (k % 2), 100) for k in range(8)]
    ego = [(0.0, 0.0)] + [(200.0 * (-1) ** (k + 1), 0.0) for k in range(1, 8)]
    res = run(frames, backend, ego=ego)
    for r in res[1:]:
        assert r.n_matched == 0 and r.n_new == r.n_detected  # nothing overlaps
        assert np.isfinite(r.xy).all()
    huge = run([frames[0]] * 6, backend, ego=[(-MAX_EGO_MOTION, MAX_EGO_MOTION)] * 6)
    assert all(r.n_matched == 0 for r in huge)
    assert np.abs(huge[-1].xy).max() < 1e8


# ====================================================== 4. property tests (hypothesis)
PROPERTY = settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


@st.composite
def frame_sequences(draw):
    """1-6 frames of one size: random dtype, grey or colour, content from blank and noise to
    texture, extreme values and big or tiny floats."""
    h = draw(st.integers(13, 48))
    w = draw(st.integers(13, 48))
    dtype = draw(st.sampled_from([np.uint8, np.uint16, np.float32, np.float64]))
    colour = draw(st.sampled_from([None, 3, 4]))
    n = draw(st.integers(1, 6))
    kind = draw(st.sampled_from(["texture", "noise", "constant", "extreme", "steps"]))
    seed = draw(st.integers(0, 2**16))
    rng = np.random.default_rng(seed)
    if np.dtype(dtype).kind == "f":
        scale = draw(st.sampled_from([1.0, 1 / 255, -1.0, 1e-20, 1e6, 1e9]))
    else:
        scale = 1.0 if dtype == np.uint8 else 257.0
    frames = []
    base = texture(h + 20, w + 20, seed)
    for _ in range(n):
        if kind == "texture":
            dx, dy = rng.integers(0, 6, 2)
            g = base[dy : dy + h, dx : dx + w].astype(np.float64)
        elif kind == "noise":
            g = rng.random((h, w)) * 255
        elif kind == "constant":
            g = np.full((h, w), float(rng.integers(0, 256)))
        elif kind == "extreme":
            g = rng.choice([0.0, 255.0], (h, w))
        else:
            g = np.zeros((h, w))
            g[rng.integers(0, h) :, rng.integers(0, w) :] = 255.0
        g = g * scale
        f = np.repeat(g[..., None], colour, axis=2) if colour else g
        frames.append(f.astype(dtype))
    return frames


def _allowed(exc: Exception) -> bool:
    """Documented errors of valid frames: Harris overflow in float32 (huge intensities)."""
    return isinstance(exc, FrameError) and "overflow" in str(exc)


@PROPERTY
@given(frames=frame_sequences(), backend=st.sampled_from(BACKENDS))
def test_property_any_valid_frames(frames, backend):
    tr = Tracker(backend=backend, max_corners=60)
    seen = []
    for f in frames:
        try:
            r = tr.step(f)
        except Exception as exc:  # noqa: BLE001 - only the documented ones are allowed
            assert _allowed(exc), f"{type(exc).__name__}: {exc}"
            return
        seen.append(r.n_matched + r.n_forced + r.n_new)  # as in `run`
        check_result(r, bound=sum(seen[-lifetime(tr.config) :]))


@st.composite
def configs(draw):
    """A valid TrackerConfig from the interesting part of each range."""
    min_affine = draw(st.integers(4, 12))
    kw = dict(
        method=draw(st.sampled_from(["affine", "kalman"])),
        max_corners=draw(st.integers(1, 80)),
        patch_size=draw(st.sampled_from([3, 5, 7, 9, 11])),
        min_correlation=draw(st.floats(0.3, 1.0, exclude_max=True)),
        measurement_sigma=draw(st.floats(0.2, 5.0)),
        process_noise=draw(st.floats(0.05, 5.0)),
        gate_chi2=draw(st.floats(0.5, 40.0)),
        init_search_radius=draw(st.floats(0.5, 40.0)),
        max_search_radius=draw(st.floats(0.5, 40.0)),
        max_missed=draw(st.integers(0, 8)),
        max_missed_structured=draw(st.integers(0, 30)),
        history_frames=draw(st.integers(2, 8)),
        min_affine_corners=min_affine,
        basis_corners=draw(st.integers(min_affine, 60)),
        min_basis_corners=draw(st.integers(4, 12)),
        degenerate_ratio=draw(st.floats(1.0, 20.0)),
        max_affine_residual=draw(st.floats(0.05, 5.0)),
        structure_gate_chi2=draw(st.floats(0.5, 40.0)),
        max_force_radius=draw(st.floats(0.5, 40.0)),
        admit_frames=draw(st.integers(2, 8)),
        admit_chi2=draw(st.floats(0.05, 10.0)),
        revoke_chi2=draw(st.floats(0.5, 20.0)),
        revoke_after=draw(st.integers(1, 6)),
        background_px=draw(st.floats(0.0, 5.0)),
        gaze_sigma=draw(st.floats(1.0, 100.0)),
        gaze_hull_px=draw(st.floats(0.0, 50.0)),
        search_radius=draw(st.integers(0, 4)),
        search_correlation=draw(st.floats(0.5, 0.99)),
        search_correlation_object=draw(st.floats(0.5, 0.99)),
        search_new_tracks=draw(st.booleans()),
        match_distance_weight=draw(st.floats(0.0, 1.0)),
        refine_window=draw(st.sampled_from([0, 3, 5, 9, 15])),
        refine_weight=draw(st.floats(0.0, 1.0)),
        refine_blend=draw(st.sampled_from([0.2, 0.5, 1.0])),
        refine_drop=draw(st.booleans()),
        refine_drop_window=draw(st.sampled_from([0, 9, 15])),
        rank_recheck_residual=draw(st.floats(0.0, 5.0)),
        coherence_px=draw(st.sampled_from([0.0, 1.0, 2.0, 5.0])),
        background_keep_px=draw(st.sampled_from([0.0, 1.0, 3.0])),
        robust_fit_residual=draw(st.sampled_from([0.0, 1.0, 3.0, 10.0])),
    )
    # the running-mean search template lives in the refinement template
    kw["search_running_mean"] = kw["refine_window"] >= kw["patch_size"] and draw(st.booleans())
    return TrackerConfig(**kw)


@st.composite
def streams(draw):
    """A config, a drifting texture and per-frame corner sets (texture points that move with
    it, plus random, duplicate and collinear ones) and ego-motion."""
    cfg = draw(configs())
    h, w = draw(st.integers(min_frame_side(cfg), 60)), draw(st.integers(min_frame_side(cfg), 70))
    n_frames = draw(st.integers(1, 14))
    seed = draw(st.integers(0, 2**16))
    tex = texture(h + 60, w + 60, seed)
    rng = np.random.default_rng(seed)
    world = rng.random((draw(st.integers(0, 40)), 2)) * [w - 1, h - 1]
    pos = np.zeros(2)
    frames, corners, egos = [], [], []
    for _ in range(n_frames):
        step = draw(st.sampled_from([(0, 0), (1, 0), (2, 1), (-1, 2), (30, -20)]))
        pos = np.clip(pos + step, 0, 59)
        x, y = int(pos[0]), int(pos[1])
        frames.append(np.ascontiguousarray(tex[59 - y : 59 - y + h, 59 - x : 59 - x + w]))
        kind = draw(st.sampled_from(["world", "world", "world", "random", "dup", "line", "none"]))
        if kind == "world":
            pts = world + [x, y]
            pts = pts[(pts[:, 0] <= w - 1) & (pts[:, 1] <= h - 1)]
            pts = pts + rng.normal(0.0, draw(st.sampled_from([0.0, 0.3])), pts.shape)
        elif kind == "random":
            pts = rng.random((draw(st.integers(1, 30)), 2)) * [w - 1, h - 1]
        elif kind == "dup":
            pts = np.repeat(rng.random((1, 2)) * [w - 1, h - 1], draw(st.integers(2, 9)), 0)
        elif kind == "line":
            t = np.linspace(0, 1, draw(st.integers(2, 15)))[:, None]
            pts = t * [w - 1, h - 1]
        else:
            pts = np.zeros((0, 2))
        corners.append(np.clip(pts, 0, [w - 1, h - 1]))
        egos.append(
            draw(
                st.one_of(
                    st.just((0.0, 0.0)),
                    st.just((-float(step[0]), -float(step[1]))),
                    st.tuples(st.floats(-500, 500), st.floats(-500, 500)),
                )
            )
        )
    return cfg, frames, corners, egos


@PROPERTY
@given(stream=streams(), backend=st.sampled_from(BACKENDS))
def test_property_random_configs_corners_and_ego_motion(stream, backend):
    cfg, frames, corners, egos = stream
    res = run(frames, backend, corners=corners, ego=egos, **dataclasses.asdict(cfg))
    for r, c in zip(res, corners):
        assert r.n_detected == c.shape[0]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(stream=streams())
def test_property_both_backends_agree(stream):
    """Same ids, states and modes. Thresholds within rounding of a score are knife-edges
    (identical patches correlate to 1 - a few ulps, differently summed in NumPy and Rust),
    so min_correlation stays clear of 1 here."""
    cfg, frames, corners, egos = stream
    assume(cfg.min_correlation <= 0.999)
    kw = dataclasses.asdict(cfg)
    a = run(frames, "rust", corners=corners, ego=egos, **kw)
    b = run(frames, "reference", corners=corners, ego=egos, **kw)
    for ra, rb in zip(a, b):
        np.testing.assert_array_equal(ra.ids, rb.ids)
        np.testing.assert_array_equal(ra.state, rb.state)
        np.testing.assert_allclose(ra.xy, rb.xy, atol=1e-6)
        assert ra.mode == rb.mode


# ------------------------------------------------------------------ the core pieces
finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False, allow_subnormal=False)
PIECE_ERRORS = (ValueError, DegenerateError, NumericalError)


def spd(draw, n: int, scale: float = 1.0) -> np.ndarray:
    a = draw(hnp.arrays(np.float64, (n, n), elements=st.floats(-3, 3)))
    return scale * (a @ a.T) + draw(st.floats(1e-3, 10.0)) * np.eye(n)


def assert_spd(m: np.ndarray, what: str) -> None:
    assert np.isfinite(m).all(), what
    np.testing.assert_allclose(m, m.T, rtol=1e-12, atol=1e-12 * np.abs(m).max(), err_msg=what)
    np.linalg.cholesky(0.5 * (m + m.T))  # raises unless positive definite


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_property_kalman_covariance_stays_spd(data):
    x = data.draw(hnp.arrays(np.float64, 4, elements=finite))
    p = spd(data.draw, 4)
    q = data.draw(st.floats(0.0, 10.0))
    u = data.draw(hnp.arrays(np.float64, 2, elements=finite))
    r = data.draw(st.floats(1e-3, 100.0))
    for _ in range(data.draw(st.integers(1, 20))):
        x, p = core.kalman_predict(x, p, q, u)
        assert_spd(p, "P after predict")
        if data.draw(st.booleans()):
            z = x[:2] + data.draw(hnp.arrays(np.float64, 2, elements=st.floats(-50, 50)))
            x, p = core.kalman_update(x, p, z, r)
            assert_spd(p, "P after update")
            d2 = core.kalman_mahalanobis2(x, p, z, r)
            assert d2 is not None and d2 >= 0
    x0, p0 = core.kalman_init_from_two(x[:2], x[:2] + 1.0, r)
    assert_spd(p0, "P from two observations")


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_property_factorize_and_basis(data):
    frames = data.draw(st.integers(2, 8))
    npts = data.draw(st.integers(4, 40))
    kind = data.draw(st.sampled_from(["affine", "planar", "random", "collinear", "constant"]))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**16)))
    s = rng.normal(size=(npts, 3))
    if kind == "planar":
        s[:, 2] = 0
    if kind == "collinear":
        s[:, 1:] = 0
    w = np.zeros((2 * frames, npts))
    for f in range(frames):
        m = rng.normal(size=(2, 3)) * 30
        w[2 * f : 2 * f + 2] = m @ s.T + rng.uniform(0, 300, (2, 1))
    if kind == "random":
        w = rng.uniform(-1e3, 1e3, w.shape)
    if kind == "constant":
        w[:] = 7.0
    ratio = data.draw(st.floats(1.0, 100.0))
    try:
        fz = core.factorize(w, ratio)
    except PIECE_ERRORS as exc:
        assert kind in ("collinear", "constant") or not isinstance(exc, NumericalError)
        return
    sv = fz["singular_values"]
    assert (np.diff(sv) <= 1e-9 * sv[0]).all() and (sv >= 0).all()
    approx = fz["motion"] @ fz["structure"].T + fz["centroid"][:, None]
    if kind in ("affine", "planar"):
        np.testing.assert_allclose(approx, w, atol=1e-6 * max(1.0, np.abs(w).max()))
    if kind == "planar":
        assert fz["rank"] == 2
    rank = fz["rank"]
    xy = w[-2:].T.copy()
    try:
        fit = core.fit_basis(fz["structure"], xy, rank)
    except DegenerateError:
        return
    cov = fit["cov"]
    act = [0, 1, 3] if rank == 2 else [0, 1, 2, 3]
    assert_spd(cov[np.ix_(act, act)], "basis cov")
    assert fit["sigma2"] >= 0 and np.isfinite(fit["h"]).all()
    s_cov = spd(data.draw, 3, 1e-3)
    c = core.prediction_cov(fit["h"], cov, fit["sigma2"], fz["structure"][0], s_cov, 2.25, rank)
    assert_spd(c, "prediction cov")


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_property_solve_structure(data):
    rank = data.draw(st.sampled_from([2, 3]))
    vec = data.draw(hnp.arrays(np.float64, 3, elements=finite))
    kind = data.draw(st.sampled_from(["spd", "symmetric", "singular", "tiny"]))
    if kind == "spd":
        info = spd(data.draw, 3)
    elif kind == "symmetric":
        a = data.draw(hnp.arrays(np.float64, (3, 3), elements=st.floats(-10, 10)))
        info = 0.5 * (a + a.T)
    else:  # rank-1 or rank-2 B^T B sums, as two equal bases give; or denormal-sized
        b = data.draw(hnp.arrays(np.float64, (2, 3), elements=st.floats(-10, 10)))
        info = b.T @ b * data.draw(st.sampled_from([1.0, 2.0, 1e-280]))
    out = core.solve_structure(info, vec, rank)
    ref = reference.solve_structure(info, vec, rank)
    assert (out is None) == (ref is None), "the Rust core and the reference must agree"
    if out is None:
        return
    s, cov = out
    block = info[:rank, :rank]
    assert_spd(cov[:rank, :rank], "structure cov")
    resid = np.abs(block @ s[:rank] - vec[:rank]).max()
    assert resid <= 1e-9 * (np.abs(block).max() * np.abs(s).max() + np.abs(vec).max()), resid
    # forward error ~ cond * eps: both solve the same equations, up to that
    rtol = 1e-9 + 1e-13 * np.linalg.cond(block)
    np.testing.assert_allclose(s, ref[0], rtol=rtol, atol=rtol * np.abs(ref[0]).max())
    if rank == 2:
        assert s[2] == 0 and not cov[2].any()


def test_singular_structure_equations_are_refused_by_both_implementations():
    """Two equal bases give info = 2 B^T B of rank 2: whether Cholesky 'succeeds' is up to
    rounding (nalgebra did, LAPACK did not); both now refuse it as numerically singular."""
    for info in (np.full((3, 3), 2.0), np.full((3, 3), 5e-284), np.diag([1.0, 1.0, 0.0])):
        for rank in (2, 3):
            if rank == 2 and np.linalg.matrix_rank(info[:2, :2]) == 2:
                continue
            assert core.solve_structure(info, np.array([0.0, 1.0, 1.0]), rank) is None
            assert reference.solve_structure(info, np.array([0.0, 1.0, 1.0]), rank) is None


@settings(max_examples=200, deadline=None)
@given(
    frame=hnp.arrays(
        st.sampled_from([np.uint8, np.float32]),
        hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=20),
        elements=st.integers(0, 255),
    ),
    x=st.floats(-1e6, 1e6),
    y=st.floats(-1e6, 1e6),
    half=st.integers(0, 6),
)
def test_property_patches_are_normalised(frame, x, y, half):
    p = core.extract_patch(frame, x, y, half)
    if p is None:
        return
    assert p.shape == ((2 * half + 1) ** 2,)
    assert abs(p.sum()) < 1e-9 and abs(p @ p - 1.0) < 1e-9
    assert -1 - 1e-12 <= core.ncc(p, p[::-1].copy()) <= 1 + 1e-12


# ================================================================== 5. long runs
def soak(n_frames: int, size: int = 96, max_corners: int = 100, every: int = 500):
    """Track a moving texture for n_frames (corners re-detected every frame); returns the
    track counts, RSS samples (bytes) and the config (the scene of benches/soak.py)."""
    psutil = pytest.importorskip("psutil")
    proc = psutil.Process()
    tex = texture(size + 64, size + 64, seed=11)
    tr = Tracker(max_corners=max_corners)
    counts, rss = [], []
    for k in range(n_frames):
        x = int(32 + 24 * math.sin(k / 37.0))
        y = int(32 + 24 * math.cos(k / 53.0))
        r = tr.step(np.ascontiguousarray(tex[y : y + size, x : x + size]))
        counts.append(r.n_tracks)
        if k % every == 0:
            gc.collect()
            rss.append(proc.memory_info().rss)
    return counts, rss, tr.config


@pytest.mark.timeout(300)
def test_soak_short_store_and_memory_stay_bounded():
    counts, rss, cfg = soak(3000)
    bound = cfg.max_corners * lifetime(cfg)
    assert max(counts) <= bound, (max(counts), bound)
    # steady state: the second half holds no more tracks than the first half's peak + 20 %
    assert max(counts[1500:]) <= 1.2 * max(counts[:1500])
    growth = rss[-1] - rss[1]  # after warm-up (first sample is before any frame)
    assert growth < 8 * 2**20, f"RSS grew {growth / 2**20:.1f} MiB over 3000 frames"


# ==================================================================== 7. threads
@pytest.mark.timeout(120)
def test_two_trackers_in_two_threads_match_serial_runs(scene, scene_frames):
    roi = scene.object_roi(0)
    other = [np.ascontiguousarray(f[:, ::-1]) for f in scene_frames]  # a second stream

    def run_all(frames):
        tr = Tracker(roi=roi)
        return [tr.step(f) for f in frames]

    serial = [run_all(scene_frames), run_all(other)]
    results: list = [None, None]
    errors: list = []
    barrier = threading.Barrier(2)

    def worker(i, frames):
        try:
            barrier.wait()
            for _ in range(3):  # repeat to overlap the GIL-free sections many times
                results[i] = run_all(frames)
        except Exception as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [
        threading.Thread(target=worker, args=(0, scene_frames), daemon=True),
        threading.Thread(target=worker, args=(1, other), daemon=True),
    ]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=100)
    assert not any(t.is_alive() for t in threads), "a thread hangs: deadlock?"
    assert not errors, errors
    for want, got in zip(serial, results):
        for a, b in zip(want, got):
            same(a, b)
    assert time.perf_counter() - t0 < 100


@pytest.mark.timeout(120)
def test_core_step_releases_the_gil(scene_frames):
    """While one thread is inside CoreTracker.step, another runs Python code. The switch
    interval is raised to 1 s, so the other thread can only run inside a step if the step
    itself lets go of the GIL."""
    frame = np.ascontiguousarray(np.tile(scene_frames[0], (8, 8)))  # 1280 x 960
    rng = np.random.default_rng(0)
    pts = rng.random((3000, 2)) * [frame.shape[1] - 1, frame.shape[0] - 1]
    hi = [frame.shape[1] - 1, frame.shape[0] - 1]
    moved = [np.clip(pts + rng.normal(0, 0.5, pts.shape), 0, hi) for _ in range(5)]
    ct = core.CoreTracker({**CORE_CFG, "max_search_radius": 40.0})
    ct.step(frame, pts)
    ticks: list[float] = []
    spans: list[tuple[float, float]] = []
    done = threading.Event()

    def ticker():
        while not done.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0)

    old = sys.getswitchinterval()
    sys.setswitchinterval(1.0)
    try:
        th = threading.Thread(target=ticker, daemon=True)
        th.start()
        time.sleep(0.05)
        for p in moved:
            t0 = time.perf_counter()
            ct.step(frame, p)
            spans.append((t0, time.perf_counter()))
    finally:
        done.set()
        sys.setswitchinterval(old)
    th.join(timeout=10)
    inside = sum(1 for t in ticks for a, b in spans if a < t < b)
    assert inside > 20, f"only {inside} ticks inside CoreTracker.step: is the GIL held?"


@pytest.mark.timeout(120)
def test_one_tracker_shared_by_two_threads_refuses_overlapping_steps():
    """A tracker is sequential: a step that overlaps another on the same CoreTracker is
    refused with RuntimeError (never a data race), and the tracker stays usable."""
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (960, 1280)).astype(np.uint8)
    pts = rng.random((3000, 2)) * [1279, 959]
    ct = core.CoreTracker(dict(CORE_CFG, max_tracks=3000))  # room for every corner
    ct.step(frame, pts)
    errors: list[Exception] = []
    done: list[int] = []

    def worker():
        for _ in range(10):
            try:
                ct.step(frame, pts)
                done.append(1)
            except Exception as exc:  # noqa: BLE001 - checked below
                errors.append(exc)

    threads = [threading.Thread(target=worker, daemon=True) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=100)
    assert not any(t.is_alive() for t in threads)
    assert all(isinstance(e, RuntimeError) and "borrowed" in str(e) for e in errors), errors
    assert len(done) + len(errors) == 20 and done
    r = ct.step(frame, pts)
    assert r["n_matched"] == 3000 and len(ct) == 3000
