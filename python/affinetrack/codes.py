"""Codes and layouts shared by every part of affinetrack (the Rust core, the NumPy twin,
the tracker front, the CSV writers, the report, the state files).

- Per-corner states (`FrameResult.state`, the `state` column of tracks.csv) and the two
  modes, by code and by name; the Rust core's `TrackState` and `Mode` (rust/track/state.rs)
  have the same codes.
- `TRACK_COLUMNS`: the per-track fields of a core state (`CoreTracker.get_state()`), the
  Python side of the `columns!` table in rust/track/store.rs. A new per-track field is one
  line there and one line here; the twin's tracks and `affinetrack.state` follow from it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

# Per-corner states.
NEW, MATCHED, FORCED, REJECTED, PREDICTED = 0, 1, 2, 3, 4
STATE_NAMES = ("new", "matched", "forced", "rejected", "predicted")
STATE_CODES = {name: code for code, name in enumerate(STATE_NAMES)}
# Track modes.
KALMAN, AFFINE = 0, 1
MODE_NAMES = ("kalman", "affine")
MODE_CODES = {name: code for code, name in enumerate(MODE_NAMES)}
# Per-corner membership (FrameResult.member, tracks.csv "member"): admitted to the object
# set / moved with the background over its recent frames / neither yet.
MEMBER_UNKNOWN, MEMBER_OBJECT, MEMBER_BACKGROUND = 0, 1, 2
MEMBER_NAMES = ("unknown", "object", "background")
MEMBER_CODES = {name: code for code, name in enumerate(MEMBER_NAMES)}

#: Per-track columns: name -> (kind, cell shape). Kinds: "float64", "int64", "bool",
#: "uint8" (a state code) and "count" (int64 in [0, 2^32)). In a cell shape, "patch" is
#: patch_size², "history" is history_frames and "refine" (w + 2)² with w the template's side,
#: `template_window(cfg)` (0 when the refinement is off). Order = the Rust table's order.
TRACK_COLUMNS: dict[str, tuple[str, tuple[Any, ...]]] = {
    "id": ("int64", ()),  # unique, ascending
    "x": ("float64", (4,)),  # Kalman state (x, y, vx, vy)
    "p": ("float64", (4, 4)),  # Kalman covariance
    "has_filter": ("bool", ()),
    "pos": ("float64", (2,)),  # last observed position
    "tmpl": ("float64", ("patch",)),  # normalised template patch
    "tmpl0": ("float64", ("patch",)),  # the first detection's template (refresh test)
    "lk": ("float64", ("refine",)),  # sub-pixel refinement template (zeros = none)
    "hits": ("count", ()),  # consecutive frames observed
    "seen": ("count", ()),  # frames observed in all
    "missed": ("count", ()),  # consecutive frames unobserved
    "hist": ("float64", ("history", 2)),  # last positions, oldest first
    "s_known": ("bool", ()),
    "s": ("float64", (3,)),  # affine structure
    "s_cov": ("float64", (3, 3)),
    "info": ("float64", (3, 3)),  # structure normal equations
    "ivec": ("float64", (3,)),
    "s_count": ("count", ()),  # frames accumulated into the structure
    "zz": ("float64", ()),  # sum |z - t|^2 / r over those frames (the fit's residual)
    "admitted": ("bool", ()),  # in the object set (basis, forced matches, gaze)
    "bad_run": ("count", ()),  # consecutive frames as a structure outlier
    "bhist": ("float64", ("history", 2)),  # positions relative to the background
    "bsum": ("float64", (2,)),  # background displacement since last observed
    "ncc": ("float64", ()),  # correlation of the last match with the template (1 at birth)
    "member": ("uint8", ()),  # this frame's membership code
    "state": ("uint8", ()),  # this frame's state code
    "out": ("float64", (2,)),  # this frame's output position
}


def refine_windows(cfg: dict[str, Any]) -> tuple[int, int]:
    """(the refinement window of a track outside the object set, that of one in it) of a
    core config dict: refine_drop_window (the larger of it and refine_window) with
    refine_drop, else refine_window for both; 0 = no refinement (a key missing: a config
    from before it, 0 and one window; rust/config.rs `refine_windows`)."""
    w = int(cfg.get("refine_window", 0))
    if w == 0 or not cfg.get("refine_drop", False):
        return w, w
    return max(w, int(cfg.get("refine_drop_window", 0))), w


def template_window(cfg: dict[str, Any]) -> int:
    """The side of a track's stored refinement template (the larger window; 0 = none)."""
    return refine_windows(cfg)[0]


_DTYPES = {"float64": np.float64, "int64": np.int64, "bool": np.bool_, "uint8": np.uint8}


def column_shape(
    name: str, patch_size: int, history_frames: int, refine_window: int = 0
) -> tuple[int, ...]:
    """The shape of one track's cell of column `name` (refine_window: the template's side,
    `template_window`)."""
    refine = (refine_window + 2) ** 2 if refine_window else 0
    sizes = {"patch": patch_size * patch_size, "history": history_frames, "refine": refine}
    return tuple(sizes.get(d, d) for d in TRACK_COLUMNS[name][1])


def column_dtype(name: str) -> Any:
    """The NumPy dtype of column `name` (counts are int64)."""
    kind = TRACK_COLUMNS[name][0]
    return np.int64 if kind == "count" else _DTYPES[kind]


def column_zero(name: str, patch_size: int, history_frames: int, refine_window: int = 0) -> Any:
    """What a new track starts with in column `name` (the Rust `Cell::zero`)."""
    kind = TRACK_COLUMNS[name][0]
    shape = column_shape(name, patch_size, history_frames, refine_window)
    if kind == "float64":
        return np.zeros(shape)
    return False if kind == "bool" else 0


def column_value(name: str, cell: Any) -> Any:
    """A cell read from a state array, as a track holds it (a copy, or a Python scalar)."""
    kind = TRACK_COLUMNS[name][0]
    if kind == "float64":
        return np.array(cell, dtype=np.float64)
    return bool(cell) if kind == "bool" else int(cell)


__all__ = [
    "AFFINE",
    "FORCED",
    "KALMAN",
    "MATCHED",
    "MEMBER_BACKGROUND",
    "MEMBER_CODES",
    "MEMBER_NAMES",
    "MEMBER_OBJECT",
    "MEMBER_UNKNOWN",
    "MODE_CODES",
    "MODE_NAMES",
    "NEW",
    "PREDICTED",
    "REJECTED",
    "STATE_CODES",
    "STATE_NAMES",
    "TRACK_COLUMNS",
    "column_dtype",
    "column_shape",
    "column_value",
    "column_zero",
]
