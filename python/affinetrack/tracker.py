"""The user-facing tracker: frames in, corner correspondences and a gaze point out.

`Tracker.step(frame)` validates the frame, detects Harris corners in the fovea (plus a
margin), runs the per-frame core (Rust by default, or the NumPy reference) and returns a
`FrameResult`. `track(source)` does the same over a video, image folder or camera.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from affinetrack.config import TrackerConfig
from affinetrack.errors import ConfigError, FrameError
from affinetrack.reference import MODE_NAMES, STATE_NAMES

BACKENDS = ("rust", "reference")
_DTYPES = (np.uint8, np.uint16, np.float32, np.float64)


@dataclass
class FrameResult:
    """Everything the tracker knows after one frame.

    Per corner (n rows, the tracks alive after this frame, oldest first):
        ids (n,) int64; xy (n, 2) float64 px; state (n,) uint8 codes, names in
        `STATE_NAMES` = ("new", "matched", "forced", "rejected", "predicted").
        Only new/matched/forced rows claim the corner was seen at xy; a rejected row is
        where the false match was; a predicted row is the filter's prediction.
    Per frame:
        mode "kalman" | "affine"; gaze (2,) the fixation point; com (2,) the centre of mass
        of the Kalman-matched corners; h (2, 4) the affine basis of this frame (columns
        alpha, beta, gamma, translation; valid when h_valid); rank 2 or 3; counts;
        rms_error: RMS px error of the structure prediction over matched corners (NaN
        without a basis); structure_variance: mean variance of the affine coordinates
        (NaN when no structure is known); gaze_speed px/frame; fovea (x0, y0, x1, y1).
    """

    frame_index: int
    ids: np.ndarray
    xy: np.ndarray
    state: np.ndarray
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


def as_grey(frame: Any) -> np.ndarray:
    """Validate a frame and return it as a 2-D uint8 or float32 grey image.

    Accepts (H, W) grey or (H, W, 3|4) colour (BGR/BGRA order, as OpenCV reads), dtypes
    uint8, uint16, float32, float64, all values finite. uint8 grey is passed through
    without a copy; anything else is converted. Raises TypeError for a non-array or a
    wrong dtype, FrameError (a ValueError) for a wrong shape, empty or non-finite frame.
    """
    if not isinstance(frame, np.ndarray):
        raise TypeError(f"frame must be a numpy array; got {type(frame).__name__}")
    if frame.dtype not in _DTYPES:
        raise TypeError(
            f"frame dtype must be uint8, uint16, float32 or float64; got {frame.dtype}"
        )
    if frame.ndim == 3 and frame.shape[2] in (3, 4):
        w = np.array([0.114, 0.587, 0.299], dtype=np.float64)  # BGR -> luma
        grey = frame[..., :3].astype(np.float64) @ w
        frame = np.rint(grey).astype(np.uint8) if frame.dtype == np.uint8 else grey
    elif frame.ndim != 2:
        raise FrameError(
            f"frame must be 2-D (H, W) grey or (H, W, 3|4) colour; got shape {frame.shape}"
        )
    if frame.size == 0:
        raise FrameError(f"frame is empty (shape {frame.shape})")
    if frame.dtype != np.uint8:
        if not np.isfinite(frame).all():
            raise FrameError("frame contains NaN or infinite values")
        frame = frame.astype(np.float32)
    return frame


class Tracker:
    """Track an object's corners through a stream of frames.

    Tracker(method="affine", roi=None, backend="rust", **config): `roi=(x0, y0, x1, y1)`
    sets the initial fovea (px, x1/y1 exclusive); the fovea then follows the gaze. Without
    roi the whole frame is searched. Config keywords are `TrackerConfig` fields
    (`max_corners`, `patch_size`, `min_correlation`, ...). Bad values raise ConfigError.
    """

    def __init__(
        self,
        method: str = "affine",
        roi: tuple[int, int, int, int] | None = None,
        *,
        backend: str = "rust",
        **config: Any,
    ):
        self.config = TrackerConfig.from_kwargs(method=method, **config)
        if backend not in BACKENDS:
            raise ConfigError(f"backend must be one of {BACKENDS}; got {backend!r}")
        self.backend = backend
        self.roi = _check_roi(roi)
        self._core = self._make_core()
        self.reset()

    def _make_core(self):
        cfg = self.config.core_dict()
        if self.backend == "reference":
            from affinetrack.reference import ReferenceCore

            return ReferenceCore(cfg)
        from affinetrack._core import CoreTracker

        return CoreTracker(cfg)

    def reset(self) -> None:
        """Forget every track and the frame size: the next frame starts a new stream."""
        self._core.reset()
        self._shape: tuple[int, int] | None = None
        self._fovea: tuple[int, int, int, int] | None = None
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
        image moves by minus that); default zero. corners: optional (n, 2) float64 corner
        positions to use instead of the built-in Harris detector. A frame that is rejected
        (TypeError/ValueError) leaves the tracker exactly as it was.
        """
        grey = as_grey(frame)
        shape = grey.shape
        if self._shape is not None and shape != self._shape:
            raise FrameError(
                f"frame size changed from {self._shape[1]}x{self._shape[0]} to "
                f"{shape[1]}x{shape[0]} (W x H); call reset() to start a new stream"
            )
        side = self.config.patch_size
        if shape[0] < side + 2 or shape[1] < side + 2:
            raise FrameError(
                f"frame {shape[1]}x{shape[0]} is too small: at least "
                f"{side + 2}x{side + 2} px needed for patch_size={side}"
            )
        u = _check_ego(ego_motion)
        if self._fovea is None and self.roi is not None:
            self._fovea = _clip_box(self.roi, shape)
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
        else:
            pts = _check_corners(corners, shape)
        out = self._core.step(grey, np.ascontiguousarray(pts, dtype=np.float64), u)
        self._shape = shape
        self.frame_index += 1
        fovea = self._fovea if self._fovea is not None else (0, 0, shape[1], shape[0])
        result = FrameResult(
            frame_index=self.frame_index,
            ids=out["ids"],
            xy=out["xy"],
            state=out["state"],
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
            structure_variance=float(out["structure_variance"]),
            gaze_speed=float(out["gaze_speed"]),
            fovea=fovea,
            corners=pts,
        )
        if self._fovea is not None:
            self._fovea = _centre_box(self._fovea, result.gaze, shape)
        return result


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


def _check_ego(ego: Any) -> tuple[float, float]:
    if ego is None:
        return (0.0, 0.0)
    try:
        dx, dy = (float(v) for v in ego)
    except (TypeError, ValueError):
        raise ValueError(f"ego_motion must be (dx, dy) numbers; got {ego!r}") from None
    if not (math.isfinite(dx) and math.isfinite(dy)):
        raise ValueError(f"ego_motion must be finite; got {ego!r}")
    return (dx, dy)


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
