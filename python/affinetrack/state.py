"""A tracker core's state as a dict of NumPy arrays, to save a run and resume it exactly.

The Rust core has `CoreTracker.get_state()` / `set_state()`; this module gives the NumPy
twin (`ReferenceCore`) the same layout, so a state saved by either backend can be loaded
into either. Layout (n tracks), version 1:

    version int; config dict (the core config, `TrackerConfig.core_dict()`);
    next_id, mode, rank, frame_index int; h_valid, gaze_valid bool;
    gaze (2,), com (2,), h (2, 4) float64; frame_shape (rows, cols) or None;
    one (n, *cell) array per per-track column of `affinetrack.codes.TRACK_COLUMNS`, in the
    dtype the table gives (counts as int64); the columns of `ADDED_LATER`, which a state
    saved by an earlier release lacks, are then read as zeros, and a missing `tmpl0` (the
    birth template) as a copy of `tmpl`.

`check_state` validates a state from outside (ValueError naming the key) the way the Rust
`TrackerState::validate` does, so a restored reference core cannot fail later on it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from affinetrack.codes import (
    AFFINE,
    KALMAN,
    PREDICTED,
    TRACK_COLUMNS,
    column_dtype,
    column_shape,
    column_value,
    template_window,
)
from affinetrack.config import TrackerConfig
from affinetrack.reference import ReferenceCore, Track

STATE_VERSION = 1
#: Per-track columns added after the first release: absent from an older state, read as
#: zeros (no refinement template yet; no background motion summed since last seen; no
#: correlation history).
ADDED_LATER = ("lk", "bsum", "ncc")


def _bad(msg: str) -> ValueError:
    return ValueError(f"tracker state: {msg}")


def _array(state: dict, key: str, dtype: Any, shape: tuple[int, ...]) -> np.ndarray:
    if key not in state:
        raise _bad(f"missing key {key!r}")
    try:
        arr = np.asarray(state[key]).astype(dtype, casting="safe")
    except (TypeError, ValueError) as exc:
        raise _bad(f"{key} must be a {np.dtype(dtype).name} array: {exc}") from None
    if arr.shape != shape:
        raise _bad(f"{key} must have shape {list(shape)}; got {list(arr.shape)}")
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise _bad(f"{key} must contain only finite values")
    return arr


def _int(state: dict, key: str) -> int:
    if key not in state:
        raise _bad(f"missing key {key!r}")
    v = state[key]
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
        raise _bad(f"{key} must be an int; got {v!r}")
    return int(v)


def _bool(state: dict, key: str) -> bool:
    if key not in state:
        raise _bad(f"missing key {key!r}")
    v = state[key]
    if not isinstance(v, (bool, np.bool_)):
        raise _bad(f"{key} must be a bool; got {v!r}")
    return bool(v)


def check_state(state: Any, config: dict[str, Any] | None = None) -> dict[str, Any]:
    """Validate a core state and return it normalised (exact dtypes, copies).

    `config`, if given, is the core config the state must have been saved with. Raises
    TypeError if `state` is not a dict, ValueError naming the key for anything a tracker
    could not continue from (missing key, wrong shape or dtype, non-finite value, ids not
    strictly increasing or not below next_id, mode/rank/state out of range, a filtered
    track's covariance not symmetric positive definite).
    """
    if not isinstance(state, dict):
        raise TypeError(f"state must be a dict from get_state(); got {type(state).__name__}")
    version = _int(state, "version")
    if version != STATE_VERSION:
        raise _bad(f"version {version} is not supported (this build reads {STATE_VERSION})")
    cfg = state.get("config")
    if not isinstance(cfg, dict):
        raise _bad("config must be a dict")
    if "refine_window" not in cfg:  # saved before the sub-pixel refinement: it ran without
        # (refine_weight is unused there; TrackerConfig's default, as the Rust loader)
        cfg = {**cfg, "refine_window": 0, "refine_weight": TrackerConfig.refine_weight}
    for key in (
        "rank_recheck_residual",
        "coherence_px",
        "background_keep_px",
        "robust_fit_residual",
        "search_correlation_object",
        "refine_blend",
        "search_new_tracks",
        "search_running_mean",
        "refine_drop",
    ):
        if key not in cfg:  # saved before the rank recheck / the coherence test / the
            # surround's matches kept / the running-mean template / the new tracks' search /
            # the running-mean search template / the refused alignment's drop: it continues
            # with the default (a tracker at the defaults can load it; as the Rust loader)
            cfg = {**cfg, key: getattr(TrackerConfig, key)}
    if "refine_drop_window" not in cfg:  # saved before the wider window outside the
        # object set: it continues with one window (its templates have that side; as Rust);
        # without refinement the window is unused, so the default's (a tracker at the
        # defaults but refine_window 0 takes it)
        rdw = 0 if cfg["refine_window"] else TrackerConfig.refine_drop_window
        cfg = {**cfg, "refine_drop_window": rdw}
    if config is not None and dict(cfg) != dict(config):
        diff = sorted(k for k in set(cfg) | set(config) if cfg.get(k) != config.get(k))
        raise _bad(f"saved with a different config (differs in {diff})")
    side = cfg.get("patch_size")
    frames = cfg.get("history_frames")
    if not (isinstance(side, int) and side >= 1 and isinstance(frames, int) and frames >= 2):
        raise _bad("config must have int patch_size >= 1 and history_frames >= 2")

    out: dict[str, Any] = {"version": version, "config": dict(cfg)}
    if "id" not in state:
        raise _bad("missing key 'id'")
    ids = np.asarray(state["id"])
    if ids.ndim != 1:
        raise _bad(f"id must have shape [n]; got {list(ids.shape)}")
    n = ids.shape[0]
    refine = template_window(cfg)
    for key, (kind, _) in TRACK_COLUMNS.items():
        cell = column_shape(key, side, frames, refine)
        if key in ADDED_LATER and key not in state:  # saved before the column existed
            out[key] = np.zeros((n, *cell))
            continue
        if key == "tmpl0" and key not in state:  # before the birth template: the template
            out[key] = _array(state, "tmpl", column_dtype(key), (n, *cell)).copy()
            continue
        out[key] = _array(state, key, column_dtype(key), (n, *cell))
        if kind == "count" and ((out[key] < 0) | (out[key] >= 2**32)).any():
            raise _bad(f"{key} must be in [0, 2^32)")
    if (out["state"] > PREDICTED).any():
        raise _bad(f"track states must be in 0..={PREDICTED}")
    for key in ("gaze", "com"):
        out[key] = _array(state, key, np.float64, (2,))
    out["h"] = _array(state, "h", np.float64, (2, 4))
    for key in ("next_id", "mode", "rank", "frame_index"):
        out[key] = _int(state, key)
    for key in ("h_valid", "gaze_valid"):
        out[key] = _bool(state, key)
    shape = state.get("frame_shape")
    if shape is not None:
        try:
            rows, cols = (int(v) for v in shape)
        except (TypeError, ValueError):
            raise _bad(f"frame_shape must be None or (rows, cols); got {shape!r}") from None
        if rows < 1 or cols < 1:
            raise _bad(f"frame size must be at least 1x1; got {cols}x{rows}")
        shape = (rows, cols)
    out["frame_shape"] = shape

    if out["next_id"] < 0:
        raise _bad(f"next_id must be >= 0; got {out['next_id']}")
    ids = out["id"]
    if n and (ids[0] < 0 or ids[-1] >= out["next_id"]):
        raise _bad(f"track ids must lie in [0, next_id = {out['next_id']})")
    if n > 1 and not (np.diff(ids) > 0).all():
        raise _bad("track ids must be strictly increasing")
    if out["mode"] not in (KALMAN, AFFINE):
        raise _bad(f"mode must be {KALMAN} (kalman) or {AFFINE} (affine); got {out['mode']}")
    if out["rank"] not in (2, 3):
        raise _bad(f"rank must be 2 or 3; got {out['rank']}")
    if out["frame_index"] < -1:
        raise _bad(f"frame_index must be >= -1; got {out['frame_index']}")
    for k in np.nonzero(out["has_filter"])[0]:
        p = out["p"][k]
        scale = max(float(np.abs(p).max()), 1e-300)
        sym = float(np.abs(p - p.T).max()) <= 1e-9 * scale
        try:
            np.linalg.cholesky(0.5 * (p + p.T))
        except np.linalg.LinAlgError:
            sym = False
        if not sym:
            raise _bad(f"covariance p of track {ids[k]} is not symmetric positive definite")
    return out


def reference_get_state(core: ReferenceCore) -> dict[str, Any]:
    """The state of a NumPy reference core, in the layout of `CoreTracker.get_state()`."""
    cfg = core.cfg
    tracks = core.tracks
    n = len(tracks)

    def col(name):
        cell = column_shape(name, cfg["patch_size"], cfg["history_frames"], template_window(cfg))
        arr = np.zeros((n, *cell), dtype=column_dtype(name))
        for k, t in enumerate(tracks):
            arr[k] = getattr(t, name)
        return arr

    gaze_valid = core.gaze is not None
    state = {
        "version": STATE_VERSION,
        "config": dict(cfg),
        "next_id": int(core.next_id),
        "mode": int(core.mode),
        "rank": int(core.rank),
        "frame_index": int(core.frame_index),
        "h_valid": bool(core.h_valid),
        "gaze_valid": gaze_valid,
        "gaze": np.array(core.gaze if gaze_valid else (0.0, 0.0), dtype=np.float64),
        "com": np.array(core.com if core.com is not None else (0.0, 0.0), dtype=np.float64),
        "h": np.array(core.h, dtype=np.float64),
        "frame_shape": None,
    }
    state.update({name: col(name) for name in TRACK_COLUMNS})
    return state


def reference_set_state(core: ReferenceCore, state: Any) -> None:
    """Load a state (from either backend) into a NumPy reference core with the same config.

    The state is validated first (`check_state`); on error the core is unchanged.
    """
    s = check_state(state, core.cfg)
    cfg = core.cfg
    tracks = []
    for k in range(s["id"].shape[0]):
        t = Track(cfg["patch_size"], cfg["history_frames"], template_window(cfg))
        for name in TRACK_COLUMNS:
            setattr(t, name, column_value(name, s[name][k]))
        tracks.append(t)
    core.tracks = tracks
    core.next_id = s["next_id"]
    core.mode = s["mode"]
    core.rank = s["rank"]
    core.frame_index = s["frame_index"]
    core.h = s["h"].copy()
    core.h_valid = s["h_valid"]
    if s["gaze_valid"]:
        core.gaze = s["gaze"].copy()
        core.com = s["com"].copy()
    else:
        core.gaze = None
        core.com = None
