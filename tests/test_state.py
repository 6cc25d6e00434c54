"""Results are never lost: a tracker's state can be saved and restored (pickle, or
`save_state` / `load_state`), for both backends, and a restored run continues exactly.

The core state has one layout for both backends (`CoreTracker.get_state()`, and
`affinetrack.state` for the NumPy reference), so it is also a parity check of everything the
two carry between frames, not only of their outputs.
"""

from __future__ import annotations

import copy
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import affinetrack
from affinetrack import synthetic
from affinetrack.config import TrackerConfig
from affinetrack.errors import ConfigError
from affinetrack.reference import ReferenceCore
from affinetrack.state import check_state, reference_get_state, reference_set_state
from affinetrack.tracker import Tracker

core = pytest.importorskip("affinetrack._core", reason="Rust extension not built")

BACKENDS = ("rust", "reference")


@pytest.fixture(scope="module")
def scene():
    return synthetic.Scene(n_frames=30, width=160, height=120, seed=3)


@pytest.fixture(scope="module")
def frames(scene):
    return [scene.frame(k) for k in range(scene.n_frames)]


def assert_same(a, b, exact=True):
    np.testing.assert_array_equal(a.ids, b.ids)
    np.testing.assert_array_equal(a.state, b.state)
    if exact:
        np.testing.assert_array_equal(a.xy, b.xy)
        np.testing.assert_array_equal(a.gaze, b.gaze)
        np.testing.assert_array_equal(a.h, b.h)
    else:
        np.testing.assert_allclose(a.xy, b.xy, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.gaze, b.gaze, rtol=0, atol=1e-9)
    assert (a.mode, a.rank, a.frame_index, a.fovea, a.n_tracks) == (
        b.mode,
        b.rank,
        b.frame_index,
        b.fovea,
        b.n_tracks,
    )


@pytest.mark.parametrize("backend", BACKENDS)
def test_pickle_mid_run_resumes_identically(backend, scene, frames):
    n = 30 if backend == "rust" else 12
    cut = n // 2
    roi = scene.object_roi(0)
    whole = Tracker(backend=backend, roi=roi)
    want = [whole.step(f) for f in frames[:n]]
    first = Tracker(backend=backend, roi=roi)
    for f in frames[:cut]:
        first.step(f)
    blob = pickle.dumps(first)
    del first
    resumed = pickle.loads(blob)
    assert resumed.backend == backend and resumed.frame_index == cut - 1
    got = [resumed.step(f) for f in frames[cut:n]]
    for a, b in zip(want[cut:], got):
        assert_same(a, b)
    if backend == "rust":
        assert {r.mode for r in want[:cut]} >= {"affine"}, "the cut must fall in AFFINE mode"


def test_pickle_restores_in_a_fresh_process(scene, frames, tmp_path):
    roi = scene.object_roi(0)
    tr = Tracker(roi=roi)
    for f in frames[:15]:
        tr.step(f)
    (tmp_path / "tracker.pkl").write_bytes(pickle.dumps(tr))
    np.save(tmp_path / "frames.npy", np.stack(frames[15:]))
    want = [tr.step(f) for f in frames[15:]]
    script = (
        "import pickle, sys, numpy as np\n"
        "d = sys.argv[1]\n"
        "tr = pickle.load(open(d + '/tracker.pkl', 'rb'))\n"
        "out = [tr.step(f) for f in np.load(d + '/frames.npy')]\n"
        "np.savez(d + '/out.npz', *[np.c_[r.ids, r.state, r.xy] for r in out])\n"
    )
    # the child imports the very package under test (installed or in place)
    env = dict(os.environ, PYTHONPATH=str(Path(affinetrack.__file__).resolve().parents[1]))
    subprocess.run([sys.executable, "-c", script, str(tmp_path)], check=True, env=env)
    got = np.load(tmp_path / "out.npz")
    for k, r in enumerate(want):
        np.testing.assert_array_equal(got[f"arr_{k}"], np.c_[r.ids, r.state, r.xy])


@pytest.mark.parametrize("backend", BACKENDS)
def test_save_and_load_state(backend, scene, frames):
    roi = scene.object_roi(0)
    tr = Tracker(backend=backend, roi=roi, max_corners=150)
    for f in frames[:6]:
        tr.step(f)
    state = tr.save_state()
    assert state["backend"] == backend and state["frame_index"] == 5
    assert state["config"]["max_corners"] == 150
    nxt = tr.step(frames[6])
    other = Tracker(backend=backend)  # a default config: load_state takes the saved one
    other.load_state(state)
    assert other.config == tr.config and other.roi == tr.roi
    assert_same(nxt, other.step(frames[6]))
    # the saved state is a copy: changing it or the tracker afterwards changes nothing
    state["core"]["xy" if "xy" in state["core"] else "out"][:] = 0.0
    again = Tracker(backend=backend)
    again.load_state(tr.save_state())
    assert_same(tr.step(frames[7]), again.step(frames[7]))


def test_core_tracker_pickles_copies_and_round_trips(frames):
    cfg = TrackerConfig().core_dict()
    ct = core.CoreTracker(cfg)
    pts = np.array([[40.0, 40.0], [80.0, 60.0], [100.0, 30.0]])
    for f in frames[:3]:
        ct.step(f, pts)
    clone = pickle.loads(pickle.dumps(ct))
    deep = copy.deepcopy(ct)
    for other in (clone, deep):
        assert len(other) == len(ct) and other.config == ct.config
        a, b = ct.get_state(), other.get_state()
        assert a.keys() == b.keys()
        for k in a:
            if isinstance(a[k], np.ndarray):
                np.testing.assert_array_equal(a[k], b[k], err_msg=k)
            else:
                assert a[k] == b[k], k
    x, y = ct.step(frames[3], pts), clone.step(frames[3], pts)
    np.testing.assert_array_equal(x["xy"], y["xy"])
    fresh = core.CoreTracker(cfg)
    fresh.set_state(ct.get_state())
    np.testing.assert_array_equal(fresh.step(frames[4], pts)["xy"], ct.step(frames[4], pts)["xy"])
    with pytest.raises(ValueError, match="size changed"):  # the frame size is state too
        fresh.step(frames[0][:100], pts)


def test_rust_and_reference_carry_the_same_state(scene, frames):
    """After the same frames, everything the two cores keep is equal (positions to 1e-9)."""
    roi = scene.object_roi(0)
    rust, ref = Tracker(backend="rust", roi=roi), Tracker(backend="reference", roi=roi)
    for k, f in enumerate(frames[:10]):
        rust.step(f)
        ref.step(f)
        a, b = rust.save_state()["core"], ref.save_state()["core"]
        assert a.keys() == b.keys()
        for key in a:
            if isinstance(a[key], np.ndarray):
                assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, key
                if a[key].dtype.kind == "f":
                    np.testing.assert_allclose(
                        a[key], b[key], rtol=1e-6, atol=1e-7, err_msg=f"{k} {key}"
                    )
                else:
                    np.testing.assert_array_equal(a[key], b[key], err_msg=f"{k} {key}")
            elif key != "config":
                assert a[key] == b[key], (k, key)
    assert rust.save_state()["core"]["mode"] == 1, "compare the AFFINE-mode state as well"


@pytest.mark.parametrize("src, dst", [("rust", "reference"), ("reference", "rust")])
def test_a_state_moves_between_backends(src, dst, scene, frames):
    roi = scene.object_roi(0)
    a = Tracker(backend=src, roi=roi)
    for f in frames[:8]:
        a.step(f)
    b = Tracker(backend=dst)
    b.load_state(a.save_state())
    assert b.backend == dst
    for f in frames[8:11]:
        assert_same(a.step(f), b.step(f), exact=False)


# ----------------------------------------------------------------------- validation
def _good_state(frames):
    tr = Tracker()
    for f in frames[:4]:
        tr.step(f)
    state = tr.save_state()["core"]
    assert state["has_filter"].sum() > 10 and state["gaze_valid"]
    return state


def _corrupt(state, key, value):
    s = dict(state)
    if value is KeyError:
        del s[key]
    else:
        s[key] = value(s[key]) if callable(value) else value
    return s


CORRUPTIONS = [
    ("version", 99, "version"),
    ("id", KeyError, "id"),
    ("x", KeyError, "x"),
    ("x", lambda a: a[:, :3], "x"),
    ("p", lambda a: a[:-1], "p"),
    ("tmpl", lambda a: a[:, :-1], "tmpl"),
    ("hist", lambda a: a[:, 1:], "hist"),
    ("out", lambda a: np.where(a > 50, np.nan, a), "out"),
    ("gaze", np.array([np.inf, 0.0]), "gaze"),
    ("hits", lambda a: a.astype(np.float64) + 0.5, "hits"),
    ("hits", lambda a: a - 100, "hits"),
    ("state", lambda a: a + 7, "state"),
    ("id", lambda a: a[::-1].copy(), "increasing"),
    ("next_id", 0, "next_id"),
    ("mode", 5, "mode"),
    ("rank", 4, "rank"),
    ("frame_index", -7, "frame_index"),
    ("frame_shape", (0, 10), "frame"),
    ("p", lambda a: -a, "positive definite"),
    ("config", lambda c: {**c, "patch_size": 4}, "patch_size"),
    ("config", lambda c: {k: v for k, v in c.items() if k != "gate_chi2"}, "gate_chi2"),
    ("config", "not a dict", "config"),
    ("h", np.zeros((3, 4)), "h"),
    ("has_filter", lambda a: a.astype(np.float64), "has_filter"),
]


@pytest.mark.parametrize(
    "key, value, words", CORRUPTIONS, ids=[f"{c[0]}-{i}" for i, c in enumerate(CORRUPTIONS)]
)
def test_bad_states_are_refused_by_both_backends(frames, key, value, words):
    good = _good_state(frames)
    bad = _corrupt(good, key, value)
    ct = core.CoreTracker(TrackerConfig().core_dict())
    before = ct.get_state()
    with pytest.raises((ValueError, TypeError), match=words):
        ct.set_state(bad)
    assert len(ct) == 0 and ct.get_state()["next_id"] == before["next_id"]
    ref = ReferenceCore(TrackerConfig().core_dict())
    with pytest.raises((ValueError, TypeError), match=words):
        reference_set_state(ref, bad)
    assert ref.tracks == [] and ref.next_id == 0
    ct.set_state(good)  # the good state still loads afterwards
    reference_set_state(ref, good)
    assert len(ct) == len(ref.tracks) == good["id"].shape[0] > 0


def test_load_state_checks_the_front_state_and_changes_nothing_on_error(frames):
    tr = Tracker()
    for f in frames[:2]:
        tr.step(f)
    good = tr.save_state()
    before = tr.save_state()
    cases = [
        ("list", TypeError),
        ({**good, "version": 2}, ValueError),
        ({k: v for k, v in good.items() if k != "fovea"}, ValueError),
        ({**good, "config": {**good["config"], "max_corners": 0}}, ConfigError),
        ({**good, "config": {**good["config"], "max_missed": 2}}, ValueError),  # core differs
        ({**good, "shape": (5, 5)}, ValueError),
        ({**good, "shape": None}, ValueError),
        ({**good, "frame_index": "3"}, ValueError),
        ({**good, "roi": (9, 9, 1, 1)}, ConfigError),
        ({**good, "object_seen": -1}, ValueError),
        ({**good, "object_seen": "7"}, ValueError),
        ({**good, "core": {**good["core"], "rank": 1}}, ValueError),
    ]
    for bad, exc in cases:
        with pytest.raises(exc):
            tr.load_state(bad)
        after = tr.save_state()
        for key in ("frame_index", "shape", "fovea", "config"):
            assert after[key] == before[key]
        np.testing.assert_array_equal(after["core"]["out"], before["core"]["out"])
    with pytest.raises(ValueError, match="backend"):
        pickle.loads(pickle.dumps(tr)).__setstate__({**good, "backend": "gpu"})


def test_reference_state_round_trip_is_exact(frames):
    ref = ReferenceCore(TrackerConfig().core_dict())
    pts = np.array([[40.0, 40.0], [80.0, 60.0], [100.0, 30.0]])
    for f in frames[:3]:
        ref.step(f.astype(np.uint8), pts)
    s = reference_get_state(ref)
    check_state(s)
    other = ReferenceCore(TrackerConfig().core_dict())
    reference_set_state(other, s)
    a = ref.step(frames[3], pts)
    b = other.step(frames[3], pts)
    np.testing.assert_array_equal(a["xy"], b["xy"])
    np.testing.assert_array_equal(a["state"], b["state"])
    with pytest.raises(ValueError, match="different config"):
        reference_set_state(ReferenceCore({**TrackerConfig().core_dict(), "gate_chi2": 1.0}), s)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_state_saved_before_the_rank_recheck_loads_at_its_default(backend, frames):
    """A config without `rank_recheck_residual`, `coherence_px`, `background_keep_px`,
    `robust_fit_residual`, `search_running_mean` and `refine_drop` (saved before the rank
    was decided again, the coherence test existed, the surround's matches were kept, a
    model that lost consensus got a local fit, the search could use the running mean and a
    refused alignment dropped a match) loads at their defaults, so a default
    tracker takes it and continues exactly; checked against another value it is refused,
    naming the key."""
    cfg = TrackerConfig().core_dict()
    full = core.CoreTracker(cfg) if backend == "rust" else ReferenceCore(cfg)
    half = core.CoreTracker(cfg) if backend == "rust" else ReferenceCore(cfg)
    outs = [full.step(f, np.zeros((0, 2))) for f in frames[:4]]
    for f in frames[:2]:
        half.step(f, np.zeros((0, 2)))
    old = half.get_state() if backend == "rust" else reference_get_state(half)
    del old["config"]["rank_recheck_residual"]
    del old["config"]["coherence_px"]
    del old["config"]["background_keep_px"]
    del old["config"]["robust_fit_residual"]
    del old["config"]["search_running_mean"]
    del old["config"]["refine_drop"]
    if backend == "rust":
        resumed = core.CoreTracker(cfg)
        resumed.set_state(old)
        assert resumed.get_state()["config"]["rank_recheck_residual"] == 0.5
        assert resumed.get_state()["config"]["search_running_mean"] is False
        assert resumed.get_state()["config"]["refine_drop"] is True
        assert resumed.get_state()["config"]["coherence_px"] == 3.0
    else:
        resumed = ReferenceCore(cfg)
        reference_set_state(resumed, old)
    assert check_state(old)["config"]["rank_recheck_residual"] == 0.5
    assert check_state(old)["config"]["coherence_px"] == 3.0  # the default (0 = off)
    assert check_state(old)["config"]["background_keep_px"] == 1.0
    assert check_state(old)["config"]["robust_fit_residual"] == 3.0
    assert check_state(old)["config"]["search_running_mean"] is False
    assert check_state(old)["config"]["refine_drop"] is True
    for k in (2, 3):
        o = resumed.step(frames[k], np.zeros((0, 2)))
        np.testing.assert_array_equal(o["ids"], outs[k]["ids"])
    other = TrackerConfig(rank_recheck_residual=0.0).core_dict()
    with pytest.raises(ValueError, match="rank_recheck_residual"):
        check_state(old, other)


def _backend(backend, cfg):
    """make() a core of `backend` at `cfg`, get(t) its state dict, put(t, s) a state in."""

    def make():
        return core.CoreTracker(cfg) if backend == "rust" else ReferenceCore(cfg)

    def get(t):
        return t.get_state() if backend == "rust" else reference_get_state(t)

    def put(t, s):
        return t.set_state(s) if backend == "rust" else reference_set_state(t, s)

    return make, get, put


def _saved_after(tracker, get, frames, n):
    """The state of `tracker` after its first `n` frames (80 Harris corners each)."""
    from affinetrack.harris import detect_corners

    for f in frames[:n]:
        tracker.step(f, detect_corners(f, max_corners=80))
    return get(tracker)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_state_saved_before_the_background_sum_loads_with_zeros(backend, scene, frames):
    """A state without the `bsum` column (the background's displacement since each track
    was last seen, added after the first release) loads into either backend with zeros
    there (what the tracks seen in the saved frame carry anyway); a wrong shape is refused,
    naming the key."""
    cfg = TrackerConfig().core_dict()

    make, get, put = _backend(backend, cfg)
    saved = _saved_after(make(), get, frames, 12)
    seen = saved["missed"] == 0
    assert seen.any() and not seen.all()  # both kinds of track are in the state
    old = copy.deepcopy(saved)
    del old["bsum"]
    resumed = make()
    put(resumed, old)
    np.testing.assert_array_equal(get(resumed)["bsum"], np.zeros_like(saved["bsum"]))
    np.testing.assert_array_equal(saved["bsum"][seen], 0.0)
    bad = copy.deepcopy(saved)
    bad["bsum"] = np.zeros((saved["bsum"].shape[0], 3))
    with pytest.raises(ValueError, match="bsum"):
        put(make(), bad)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_state_saved_before_the_correlation_history_loads_with_zeros(backend, scene, frames):
    """A state without the `ncc` column (each track's last match correlation, added with
    search_correlation_object) loads into either backend with zeros (no history: the
    search needs search_correlation, as the build that saved it did); the saved values are
    correlations in [-1, 1], 1 for a track born in the saved frame; a wrong shape is
    refused, naming the key."""
    cfg = TrackerConfig(search_correlation_object=0.85).core_dict()

    make, get, put = _backend(backend, cfg)
    saved = _saved_after(make(), get, frames, 12)
    ncc = saved["ncc"]
    assert ncc.shape == saved["id"].shape
    assert (np.abs(ncc) <= 1.0 + 1e-9).all() and (ncc < 1.0).any()
    new = saved["state"] == 0
    np.testing.assert_array_equal(ncc[new], 1.0)
    old = copy.deepcopy(saved)
    del old["ncc"]
    resumed = make()
    put(resumed, old)
    np.testing.assert_array_equal(get(resumed)["ncc"], np.zeros_like(ncc))
    bad = copy.deepcopy(saved)
    bad["ncc"] = np.zeros((ncc.shape[0], 2))
    with pytest.raises(ValueError, match="ncc"):
        put(make(), bad)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_state_saved_before_the_birth_template_loads_with_the_template(backend, scene, frames):
    """A state without the `tmpl0` column (each track's first detection's patch, added
    with the search's template refresh) loads into either backend with a copy of `tmpl`
    there (the template then stands for the birth's); the saved birth templates are the
    templates of the tracks born in the saved frame; a wrong shape is refused, naming the
    key."""
    cfg = TrackerConfig().core_dict()

    make, get, put = _backend(backend, cfg)
    saved = _saved_after(make(), get, frames, 12)
    new = saved["state"] == 0
    assert new.any()
    np.testing.assert_array_equal(saved["tmpl0"][new], saved["tmpl"][new])
    old = copy.deepcopy(saved)
    del old["tmpl0"]
    resumed = make()
    put(resumed, old)
    np.testing.assert_array_equal(get(resumed)["tmpl0"], saved["tmpl"])
    bad = copy.deepcopy(saved)
    bad["tmpl0"] = bad["tmpl0"][:, :-1]
    with pytest.raises(ValueError, match="tmpl0"):
        put(make(), bad)
