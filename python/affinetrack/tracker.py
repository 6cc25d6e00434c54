"""The user-facing tracker: frames in, corner correspondences and a gaze point out.

`Tracker.step(frame)` validates the frame, detects Harris corners in the fovea (plus a
margin), runs the per-frame core (Rust by default, or the NumPy reference) and returns a
`FrameResult`. `track(source)` does the same over a video, image folder or camera.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from affinetrack.codes import (
    FORCED,
    MATCHED,
    MEMBER_NAMES,
    MEMBER_OBJECT,
    MODE_NAMES,
    NEW,
    STATE_NAMES,
)
from affinetrack.config import OBJECT_FOVEA_MIN_INLIERS, OBJECT_FOVEA_MIN_SEEN, TrackerConfig
from affinetrack.errors import ConfigError, FrameError
from affinetrack.grey import to_grey

BACKENDS = ("rust", "reference")
#: The values of `Tracker(ego_motion=...)`: None (given per frame, else zero); "auto" (the
#: camera moves: the surround's image motion is estimated every frame, subtracted in the
#: prediction and used as the background's motion); "background" (the camera is still or
#: its motion is given: the estimate is used only as the background's motion, for the
#: object/background decision).
EGO_MODES = (None, "auto", "background")
#: Harris keeps corners this far (px) from the edges (`detect_corners(border=6)`), so a
#: frame needs more than twice that in each direction.
_HARRIS_BORDER = 6
#: Largest ego-motion accepted per axis, px per frame (the Rust core's MAX_EGO_MOTION).
MAX_EGO_MOTION = 1e6
#: state code -> the row claims the corner was seen (new, matched, forced)
_SEEN_STATE = np.isin(np.arange(len(STATE_NAMES)), (NEW, MATCHED, FORCED))
#: Layout version of `Tracker.save_state()`.
STATE_VERSION = 1


@dataclass
class FrameResult:
    """Everything the tracker knows after one frame.

    Per corner (n rows, the tracks alive after this frame, oldest first):
        ids (n,) int64; xy (n, 2) float64 px; state (n,) uint8 codes, names in
        `STATE_NAMES` = ("new", "matched", "forced", "rejected", "predicted").
        Only new/matched/forced rows claim the corner was seen at xy; a rejected row is
        where the false match was; a predicted row is the filter's prediction.
        member (n,) uint8 codes, names in `MEMBER_NAMES` = ("unknown", "object",
        "background"): in the object set (its structure admitted), moving with the
        background over its recent frames, or neither yet.
    Per frame:
        mode "kalman" | "affine"; gaze (2,) the fixation point; com (2,) the centre of mass
        of the Kalman-matched corners; h (2, 4) the affine basis of this frame (columns
        alpha, beta, gamma, translation; valid when h_valid); rank 2 or 3; counts;
        rms_error: RMS px error of the structure prediction over the matched corners of
        the object set (NaN without a basis); structure_variance: mean variance of the
        affine coordinates (NaN when no structure is known); gaze_speed px/frame; fovea
        (x0, y0, x1, y1).
        ego_motion (dx, dy): the camera displacement the prediction used this frame (px;
        the image moves by minus it): the one given to `step`, else the estimate of
        `Tracker(ego_motion="auto")`, else (0, 0). ego_confidence: the estimate's inlier
        fraction in [0, 1] (0 when the blocks did not agree: the prediction then used the
        coarse global vector, 4 px resolution at 640x480); NaN when nothing was estimated
        (ego_motion None, or the first frame of a stream).
        xy_sigma (n,) px: each position's uncertainty, the square root of the mean of its
        Kalman filter's x and y variances after this frame (measurement_sigma for a track
        without a filter yet).
        n_searched: tracks the detector missed this frame that were found by correlating
        their template around the prediction (config search_radius); they are among
        n_matched (state "matched") unless the structure rejected them.
        n_refined: matches (detections and searched corners) moved to sub-pixel against
            their track's own template this frame (config refine_window); a match the
            structure rejects is reported at its detection.
        The model's health (AFFINE frames; NaN otherwise), from the first least-squares
        fit of h to the basis set (the object set's core): basis_inliers, the share of the
        basis set inside the structure gate (the corners the re-fit keeps);
        basis_residual, the basis set's median d^T C^-1 d (C from the corner's structure
        and measurement_sigma, without the fit's own residual variance; the median of
        chi^2(2) is 1.39; with the conservative default measurement_sigma a sound model
        stays far below it, a model that fits the basis set badly rises above it; above
        robust_fit_residual the first fit is replaced by the best local one, and this is
        that fit's median).
    """

    frame_index: int
    ids: np.ndarray
    xy: np.ndarray
    state: np.ndarray
    member: np.ndarray
    mode: str
    gaze: np.ndarray
    com: np.ndarray
    h: np.ndarray
    h_valid: bool
    rank: int
    n_detected: int
    n_matched: int
    n_rejected: int
    n_forced: int
    n_new: int
    n_predicted: int
    n_tracks: int
    rms_error: float
    structure_variance: float
    gaze_speed: float
    fovea: tuple[int, int, int, int]
    corners: np.ndarray = field(repr=False)
    ego_motion: tuple[float, float] = (0.0, 0.0)
    ego_confidence: float = math.nan
    n_searched: int = 0
    n_refined: int = 0
    xy_sigma: np.ndarray | None = field(default=None, repr=False)
    basis_inliers: float = math.nan
    basis_residual: float = math.nan

    def __repr__(self) -> str:
        """One line: frame, mode, counts, gaze and error; the per-corner arrays are left
        out (look at `ids`, `xy`, `state`)."""
        g = np.asarray(self.gaze, dtype=float).reshape(-1)
        gaze = f"({g[0]:.1f}, {g[1]:.1f})" if g.size == 2 else "?"
        return (
            f"FrameResult(frame={self.frame_index}, mode={self.mode!r}, "
            f"tracks={self.n_tracks}, matched={self.n_matched}, forced={self.n_forced}, "
            f"rejected={self.n_rejected}, new={self.n_new}, predicted={self.n_predicted}, "
            f"gaze={gaze}, rms_error={float(self.rms_error):.3g})"
        )

    @property
    def n_total(self) -> int:
        """Matches this frame: Kalman-matched (kept) plus forced."""
        return self.n_matched + self.n_forced

    @property
    def observed(self) -> np.ndarray:
        """Mask of rows that claim the corner was seen at xy (new, matched, forced)."""
        return self.state <= 2

    @property
    def state_names(self) -> list[str]:
        return [STATE_NAMES[s] for s in self.state]

    @property
    def member_names(self) -> list[str]:
        return [MEMBER_NAMES[m] for m in self.member]


def as_grey(frame: Any) -> np.ndarray:
    """Validate a frame and return it as a 2-D uint8 or float32 grey image: `to_grey`
    (affinetrack.grey, where the accepted layouts and the meaning of float values are
    documented). uint8 grey is passed through without a copy."""
    return to_grey(frame)


def min_frame_side(config: TrackerConfig) -> int:
    """Smallest frame side (px) a Tracker accepts: the correlation patch plus a pixel each
    side, and more than twice the Harris border."""
    return max(config.patch_size + 2, 2 * _HARRIS_BORDER + 1)


class Tracker:
    """Track an object's corners through a stream of frames.

    Tracker(method="affine", roi=None, backend="rust", ego_motion=None, **config):
    `roi=(x0, y0, x1, y1)` sets the initial fovea (px, x1/y1 exclusive); the fovea then
    follows the gaze. Without roi the whole frame is searched, or with `object_fovea=True`
    only the object set's box once the object is tracked (see `TrackerConfig`). `ego_motion="auto"`
    estimates the camera's image motion every frame from the surround of the fovea
    (`affinetrack._core.EgoMotion`, block matching; a similarity of the surround, so each
    track gets the motion at its own position), subtracts it in the prediction and
    takes it as the background's motion for the object/background decision; an ego-motion
    given to `step` still wins for the prediction. `ego_motion="background"` estimates it
    for the background model only (a still camera before a moving background, or a camera
    whose motion is given per frame). Config keywords are `TrackerConfig` fields
    (`max_corners`, `patch_size`, `min_correlation`, ...). Bad values raise ConfigError.
    """

    def __init__(
        self,
        method: str = "affine",
        roi: tuple[int, int, int, int] | None = None,
        *,
        backend: str = "rust",
        ego_motion: str | None = None,
        **config: Any,
    ):
        self.config = TrackerConfig.from_kwargs(method=method, **config)
        if backend not in BACKENDS:
            raise ConfigError(f"backend must be one of {BACKENDS}; got {backend!r}")
        if ego_motion not in EGO_MODES:
            raise ConfigError(f"ego_motion must be one of {EGO_MODES}; got {ego_motion!r}")
        self.backend = backend
        self.ego_motion = ego_motion
        self.roi = _check_roi(roi)
        self._core = self._make_core()
        self._ego = self._make_ego(ego_motion)
        self.reset()

    def _make_ego(self, mode: str | None):
        if mode is None:
            return None
        if self.backend == "reference":
            from affinetrack.reference.egomotion import ReferenceEgoMotion

            return ReferenceEgoMotion()
        from affinetrack._core import EgoMotion

        return EgoMotion()

    def _make_core(self, config: TrackerConfig | None = None):
        cfg = (config or self.config).core_dict()
        if self.backend == "reference":
            from affinetrack.reference import ReferenceCore

            return ReferenceCore(cfg)
        from affinetrack._core import CoreTracker

        return CoreTracker(cfg)

    def reset(self) -> None:
        """Forget every track and the frame size: the next frame starts a new stream."""
        self._core.reset()
        if self._ego is not None:
            self._ego.reset()
        self._shape: tuple[int, int] | None = None
        self._fovea: tuple[int, int, int, int] | None = None
        self._object_seen: int | None = None  # object_fovea: the object set's seen corners
        self.frame_index = -1

    def _detection_roi(self, shape: tuple[int, int]) -> tuple[int, int, int, int] | None:
        if self._fovea is None:
            return None
        x0, y0, x1, y1 = self._fovea
        mg = self.config.fovea_margin
        return (max(0, x0 - mg), max(0, y0 - mg), min(shape[1], x1 + mg), min(shape[0], y1 + mg))

    def step(
        self,
        frame: np.ndarray,
        ego_motion: tuple[float, float] | None = None,
        *,
        corners: np.ndarray | None = None,
    ) -> FrameResult:
        """Process one frame; returns its FrameResult.

        ego_motion: the camera's displacement (dx, dy) in px since the last frame (the
        image moves by minus that); default zero, or the estimate with
        `Tracker(ego_motion="auto")`. corners: optional (n, 2) float64 corner
        positions to use instead of the built-in Harris detector. A frame that is rejected
        (TypeError/ValueError) leaves the tracker exactly as it was.
        """
        # every check comes before the first change of state
        grey = as_grey(frame)
        shape = grey.shape
        if self._shape is not None and shape != self._shape:
            raise FrameError(
                f"frame size changed from {self._shape[1]}x{self._shape[0]} to "
                f"{shape[1]}x{shape[0]} (W x H); call reset() to start a new stream"
            )
        side = min_frame_side(self.config)
        if shape[0] < side or shape[1] < side:
            raise FrameError(
                f"frame {shape[1]}x{shape[0]} (W x H) is too small: at least {side}x{side} px "
                f"needed (patch_size={self.config.patch_size}, Harris border {_HARRIS_BORDER})"
            )
        u = _check_ego(ego_motion)
        fovea_before = self._fovea
        if self._fovea is None and self.roi is not None:
            self._fovea = _clip_box(self.roi, shape)
        estimated = False
        try:
            pts, region = self._corners(grey, corners)
            conf = math.nan
            background = motion_field = None
            field_ego = False
            if self._ego is not None:
                est = self._ego.estimate(grey, self._fovea)
                estimated = True
                if self._shape is not None:  # not the stream's first frame
                    conf = float(est["confidence"])
                if est["valid"]:
                    background = (float(est["motion"][0]), float(est["motion"][1]))
                    # the similarity about the fovea's centre: each track's own motion
                    c = est["centre"]
                    motion_field = (
                        float(est["scale"]),
                        float(est["rotation"]),
                        float(c[0]),
                        float(c[1]),
                    )
                # the blocks' consensus, else the coarse global vector (0 on a first frame)
                m = est["motion"] if est["valid"] else est["global_motion"]
                if ego_motion is None and self.ego_motion == "auto":
                    # 0.0 - m, not -m: no "-0.000" in gaze.csv for a zero estimate
                    u = (0.0 - float(m[0]), 0.0 - float(m[1]))
                    field_ego = motion_field is not None
            pts64 = np.ascontiguousarray(pts, dtype=np.float64)
            out = self._core.step(grey, pts64, u, background, motion_field, field_ego, region)
        except BaseException:
            self._fovea = fovea_before
            if estimated:
                self._ego.undo()
            raise
        self._shape = shape
        self.frame_index += 1
        result = self._result(out, pts, shape)
        result.ego_motion = u
        result.ego_confidence = conf
        result.n_searched = int(out.get("n_searched", 0))
        result.n_refined = int(out.get("n_refined", 0))
        result.xy_sigma = out.get("xy_sigma")
        return result

    def _corners(
        self, grey: np.ndarray, corners: Any
    ) -> tuple[np.ndarray, tuple[float, float, float, float] | None]:
        """The frame's corners and where they were looked for: `corners` checked (the
        whole frame: None), or Harris in the fovea plus margin (that box; None without a
        fovea)."""
        shape = grey.shape
        det_roi = self._detection_roi(shape)
        if corners is None:
            from affinetrack.harris import detect_corners

            cfg = self.config
            pts = detect_corners(
                grey,
                max_corners=cfg.max_corners,
                sigma_d=cfg.harris_sigma_d,
                sigma_i=cfg.harris_sigma_i,
                kappa=cfg.harris_kappa,
                rel_threshold=cfg.harris_rel_threshold,
                min_distance=cfg.harris_min_distance,
                roi=det_roi,
            )
            region = None if det_roi is None else tuple(float(v) for v in det_roi)
        else:
            pts = _check_corners(corners, shape)
            region = None
        return pts, region

    def _result(self, out: dict, pts: np.ndarray, shape: tuple[int, int]) -> FrameResult:
        fovea = self._fovea if self._fovea is not None else (0, 0, shape[1], shape[0])
        result = FrameResult(
            frame_index=self.frame_index,
            ids=out["ids"],
            xy=out["xy"],
            state=out["state"],
            member=out["member"],
            mode=MODE_NAMES[out["mode"]],
            gaze=np.asarray(out["gaze"]),
            com=np.asarray(out["com"]),
            h=np.asarray(out["h"]),
            h_valid=bool(out["h_valid"]),
            rank=int(out["rank"]),
            n_detected=int(out["n_detected"]),
            n_matched=int(out["n_matched"]),
            n_rejected=int(out["n_rejected"]),
            n_forced=int(out["n_forced"]),
            n_new=int(out["n_new"]),
            n_predicted=int(out["n_predicted"]),
            n_tracks=int(out["n_tracks"]),
            rms_error=float(out["rms_error"]),
            basis_inliers=float(out["basis_inliers"]),
            basis_residual=float(out["basis_residual"]),
            structure_variance=float(out["structure_variance"]),
            gaze_speed=float(out["gaze_speed"]),
            fovea=fovea,
            corners=pts,
        )
        if self.roi is not None:
            self._fovea = _centre_box(self._fovea, result.gaze, shape)
        elif self.config.object_fovea:
            # the count is compared only after a frame that had a fovea
            before = self._object_seen if self._fovea is not None else None
            self._fovea, self._object_seen = _object_box(result, self.config, shape, before)
        return result

    # -- saving and restoring a run
    def save_state(self) -> dict[str, Any]:
        """Everything needed to resume this run exactly, as a dict of plain values and NumPy
        arrays: the config, roi, fovea (and object_fovea's last count of the object set's
        seen corners, `object_seen`), frame size and index, the core's tracks (`core`,
        the layout of `CoreTracker.get_state()`, the same for both backends), and the
        ego-motion mode and estimator (`ego`: `EgoMotion.get_state()`, or None).

        `Tracker.load_state(state)` on any Tracker (either backend) continues the run with
        identical results; pickling a Tracker goes through these two methods.
        """
        if self.backend == "reference":
            from affinetrack.state import reference_get_state

            core = reference_get_state(self._core)
            core["frame_shape"] = self._shape
        else:
            core = self._core.get_state()
        return {
            "version": STATE_VERSION,
            "backend": self.backend,
            "config": dataclasses.asdict(self.config),
            "roi": self.roi,
            "shape": self._shape,
            "fovea": self._fovea,
            "object_seen": self._object_seen,
            "frame_index": self.frame_index,
            "core": core,
            "ego_motion": self.ego_motion,
            "ego": None if self._ego is None else self._ego.get_state(),
        }

    def load_state(self, state: dict[str, Any]) -> None:
        """Continue the run saved by `save_state` (from either backend) in this Tracker,
        which keeps its backend and takes the saved config. The state is validated first:
        TypeError/ValueError (ConfigError for a bad config) naming what is wrong, and the
        Tracker is then unchanged."""
        from affinetrack.state import check_state, reference_set_state

        if not isinstance(state, dict):
            raise TypeError(f"state must be a dict from save_state(); got {type(state).__name__}")
        missing = sorted(
            {"version", "config", "roi", "shape", "fovea", "frame_index", "core"} - set(state)
        )
        if missing:
            raise ValueError(f"tracker state is missing {missing}")
        if state["version"] != STATE_VERSION:
            raise ValueError(
                f"tracker state version {state['version']!r} is not supported "
                f"(this build reads {STATE_VERSION})"
            )
        if not isinstance(state["config"], dict):
            raise ValueError("tracker state: config must be a dict")
        config = TrackerConfig.from_kwargs(**state["config"])
        roi = _check_roi(state["roi"])
        shape = _check_int_tuple(state["shape"], 2, "shape")
        if shape is not None and min(shape) < min_frame_side(config):
            raise ValueError(f"tracker state: shape {shape} is smaller than a usable frame")
        fovea = _check_int_tuple(state["fovea"], 4, "fovea")
        seen = state.get("object_seen")  # absent in states saved before object_fovea
        if seen is not None and (
            isinstance(seen, bool) or not isinstance(seen, (int, np.integer)) or seen < 0
        ):
            raise ValueError(
                f"tracker state: object_seen must be None or an int >= 0; got {seen!r}"
            )
        frame_index = state["frame_index"]
        if isinstance(frame_index, bool) or not isinstance(frame_index, (int, np.integer)):
            raise ValueError(f"tracker state: frame_index must be an int; got {frame_index!r}")
        if frame_index < -1:
            raise ValueError(f"tracker state: frame_index must be >= -1; got {frame_index}")
        if (shape is None) != (frame_index < 0):
            raise ValueError("tracker state: shape must be set exactly when a frame was seen")
        core_state = check_state(state["core"], config.core_dict())
        ego_mode = state.get("ego_motion")  # absent in states saved before "auto" existed
        if ego_mode not in EGO_MODES:
            raise ValueError(
                f"tracker state: ego_motion must be one of {EGO_MODES}; got {ego_mode!r}"
            )
        ego_state = state.get("ego")
        if (ego_mode is not None) != isinstance(ego_state, dict):
            raise ValueError(
                "tracker state: ego must be the estimator's dict exactly when ego_motion is set"
            )
        ego = self._make_ego(ego_mode)
        if ego is not None:
            ego.set_state(ego_state)
        core = self._make_core(config)
        if self.backend == "reference":
            reference_set_state(core, core_state)
        else:
            core_state["frame_shape"] = shape
            core.set_state(core_state)
        self.config = config
        self.roi = roi
        self._core = core
        self.ego_motion = ego_mode
        self._ego = ego
        self._shape = shape
        self._fovea = fovea
        self._object_seen = None if seen is None else int(seen)
        self.frame_index = int(frame_index)

    def __getstate__(self) -> dict[str, Any]:
        return self.save_state()

    def __setstate__(self, state: dict[str, Any]) -> None:
        backend = state.get("backend") if isinstance(state, dict) else None
        if backend not in BACKENDS:
            raise ValueError(f"tracker state: backend must be one of {BACKENDS}; got {backend!r}")
        self.backend = backend
        self.load_state(state)


def track(source: Any, *, max_frames: int | None = None, **kwargs: Any) -> Iterator[FrameResult]:
    """Yield a FrameResult per frame of `source` (video file, image folder/glob, camera
    index, or any iterable of frames). Keyword arguments go to `Tracker`."""
    from affinetrack.frames import frames as read_frames

    tracker = Tracker(**kwargs)
    if isinstance(source, (str, int)) or hasattr(source, "__fspath__"):
        stream: Any = read_frames(source, max_frames=max_frames)
    else:
        stream = source
    for k, frame in enumerate(stream):
        if max_frames is not None and k >= max_frames:
            break
        yield tracker.step(frame)


def _check_roi(roi: Any) -> tuple[int, int, int, int] | None:
    if roi is None:
        return None
    try:
        vals = [float(v) for v in roi]
    except (TypeError, ValueError):
        raise ConfigError(f"roi must be (x0, y0, x1, y1) numbers; got {roi!r}") from None
    if len(vals) != 4 or not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"roi must be four finite numbers (x0, y0, x1, y1); got {roi!r}")
    x0, y0, x1, y1 = (int(round(v)) for v in vals)
    if x1 <= x0 or y1 <= y0 or x0 < 0 or y0 < 0:
        raise ConfigError(f"roi must satisfy 0 <= x0 < x1 and 0 <= y0 < y1; got {roi!r}")
    return (x0, y0, x1, y1)


def _clip_box(box, shape) -> tuple[int, int, int, int]:
    x0, y0, x1, y1 = box
    h, w = shape
    if x0 >= w or y0 >= h:
        raise ConfigError(f"roi {box} lies outside the {w}x{h} frame")
    return (x0, y0, min(x1, w), min(y1, h))


def _centre_box(box, centre, shape) -> tuple[int, int, int, int]:
    """The same-size box centred on `centre`, shifted to stay inside the image."""
    x0, y0, x1, y1 = box
    bw, bh = x1 - x0, y1 - y0
    h, w = shape
    cx, cy = float(centre[0]), float(centre[1])
    if not (math.isfinite(cx) and math.isfinite(cy)):
        return box
    nx0 = int(round(cx - bw / 2.0))
    ny0 = int(round(cy - bh / 2.0))
    nx0 = min(max(nx0, 0), max(w - bw, 0))
    ny0 = min(max(ny0, 0), max(h - bh, 0))
    return (nx0, ny0, min(nx0 + bw, w), min(ny0 + bh, h))


def _object_box(
    result: FrameResult, cfg: TrackerConfig, shape, seen_before: int | None
) -> tuple[tuple[int, int, int, int] | None, int | None]:
    """`object_fovea`: the next frame's fovea after `result` (None: the whole frame) and
    the object set's corners seen in `result` (None outside AFFINE mode).
    The fovea is the box of the object set's corners seen this frame (new/matched/forced
    rows of `member` "object"), widened by the largest search radius and the gaze's speed;
    None in KALMAN mode, when the model is unhealthy (basis_inliers below
    OBJECT_FOVEA_MIN_INLIERS, or NaN), or when the object set is losing corners: fewer
    than min_basis_corners seen, or, after a frame with a fovea (`seen_before` its count),
    fewer than OBJECT_FOVEA_MIN_SEEN of that count (one frame on the whole frame then)."""
    if result.mode != "affine":
        return None, None
    obj = result.member == MEMBER_OBJECT
    seen = obj & _SEEN_STATE[result.state]
    n_seen = int(np.count_nonzero(seen))
    if not result.basis_inliers >= OBJECT_FOVEA_MIN_INLIERS or n_seen < cfg.min_basis_corners:
        return None, n_seen
    if seen_before is not None and n_seen < OBJECT_FOVEA_MIN_SEEN * seen_before:
        return None, n_seen
    xy = result.xy[seen]
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    speed = result.gaze_speed if math.isfinite(result.gaze_speed) else 0.0
    reach = max(cfg.max_search_radius, cfg.max_force_radius) + speed
    h, w = shape
    x0 = max(0, math.floor(float(lo[0]) - reach))
    y0 = max(0, math.floor(float(lo[1]) - reach))
    x1 = min(w, math.ceil(float(hi[0]) + reach) + 1)
    y1 = min(h, math.ceil(float(hi[1]) + reach) + 1)
    return (x0, y0, x1, y1), n_seen


def _check_ego(ego: Any) -> tuple[float, float]:
    if ego is None:
        return (0.0, 0.0)
    if isinstance(ego, (str, bytes)):
        raise TypeError(f"ego_motion must be (dx, dy) numbers; got {type(ego).__name__}")
    try:
        dx, dy = (float(v) for v in ego)
    except (TypeError, ValueError):
        raise ValueError(f"ego_motion must be (dx, dy) numbers; got {ego!r}") from None
    if not (math.isfinite(dx) and math.isfinite(dy)):
        raise ValueError(f"ego_motion must be finite; got {ego!r}")
    if max(abs(dx), abs(dy)) > MAX_EGO_MOTION:
        raise ValueError(f"ego_motion must be at most {MAX_EGO_MOTION:g} px per axis; got {ego!r}")
    return (dx, dy)


def _check_int_tuple(value: Any, n: int, name: str) -> tuple[int, ...] | None:
    if value is None:
        return None
    try:
        vals = tuple(int(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"tracker state: {name} must be None or {n} ints; got {value!r}") from None
    if len(vals) != n or min(vals) < 0:
        raise ValueError(f"tracker state: {name} must be None or {n} ints >= 0; got {value!r}")
    return vals


def _check_corners(corners: Any, shape) -> np.ndarray:
    pts = np.asarray(corners)
    if pts.dtype.kind not in "fiu":
        raise TypeError(f"corners must be a numeric (n, 2) array; got dtype {pts.dtype}")
    pts = pts.astype(np.float64).reshape(-1, 2) if pts.size == 0 else pts.astype(np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"corners must have shape (n, 2); got {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError("corners contain NaN or infinite values")
    h, w = shape
    inside = (pts[:, 0] >= -0.5) & (pts[:, 0] <= w - 0.5) & (pts[:, 1] >= -0.5)
    inside &= pts[:, 1] <= h - 0.5
    if not inside.all():
        raise ValueError(f"{int((~inside).sum())} corner(s) lie outside the {w}x{h} frame")
    return pts
