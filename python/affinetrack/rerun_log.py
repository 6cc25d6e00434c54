"""A run as a Rerun recording (``--rerun out.rrd``; needs ``pip install 'affinetrack[rerun]'``).

`RerunRecorder(path)` writes, per frame, on the timeline ``frame`` (and ``time`` in
seconds when the source has timestamps):

    video/image          the frame (colour when the source is)
    video/tracks         every track as a point, coloured by state (labels: state words,
                         class ids: the state codes), the track id as instance key
    video/fovea          the fovea box
    video/gaze           the gaze point; video/com the centre of mass
    plots/matches/...    matched, forced, rejected, total per frame
    plots/gaze/x, y      the gaze coordinates; plots/rms_error
    plots/health/...     the model's health in AFFINE frames: basis_inliers, basis_residual

Open it with ``rerun out.rrd``. The file is written under a temporary name next to
`path` and renamed onto it by `close()`.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from affinetrack.reference import STATE_NAMES

__all__ = ["RERUN_INSTALL", "RerunRecorder", "import_rerun"]

RERUN_INSTALL = "pip install 'affinetrack[rerun]'"
# RGB (Rerun's order) of the states, the same hues as the overlay.
_STATE_RGB = {
    "new": (255, 230, 0),
    "matched": (0, 210, 0),
    "forced": (0, 200, 255),
    "rejected": (255, 40, 40),
    "predicted": (150, 150, 150),
}


def import_rerun() -> Any:
    """The `rerun` module; ImportError naming the install command when it is missing."""
    try:
        import rerun
    except ImportError:
        raise ImportError(
            f"--rerun needs the Rerun SDK, which is not installed: {RERUN_INSTALL}"
        ) from None
    return rerun


class RerunRecorder:
    """Log frames and tracker results into a Rerun ``.rrd`` recording at `path`."""

    def __init__(self, path: str | os.PathLike[str], *, name: str = "affinetrack"):
        from affinetrack.io_csv import part_path

        rr = import_rerun()
        self._rr = rr
        self.path = Path(path)
        self._part = part_path(self.path)
        self._rec = rr.RecordingStream(name)
        self._rec.save(str(self._part))
        colours = [_STATE_RGB[s] for s in STATE_NAMES]
        self._colours = np.asarray(colours, dtype=np.uint8)
        self._rec.log(
            "video/tracks",
            rr.AnnotationContext([(k, s, _STATE_RGB[s]) for k, s in enumerate(STATE_NAMES)]),
            static=True,
        )
        self.frames_logged = 0
        self._closed = False

    def log(self, frame: np.ndarray, result: Any, t: float = math.nan) -> None:
        """Log one frame (grey (h, w) or BGR (h, w, 3) uint8) and its FrameResult."""
        rr, rec = self._rr, self._rec
        rec.set_time("frame", sequence=int(result.frame_index))
        if math.isfinite(t):
            rec.set_time("time", duration=float(t))
        img = np.asarray(frame)
        if img.ndim == 3:
            img = img[:, :, 2::-1]  # BGR -> RGB
        rec.log("video/image", rr.Image(np.ascontiguousarray(img)))
        xy = np.asarray(result.xy, dtype=np.float64).reshape(-1, 2)
        codes = np.asarray(result.state).reshape(-1).astype(np.int64)
        ids = np.asarray(result.ids).reshape(-1)
        labels = [STATE_NAMES[c] for c in codes.tolist()]
        rec.log(
            "video/tracks",
            rr.Points2D(
                xy,
                colors=self._colours[codes] if len(codes) else None,
                class_ids=codes.astype(np.uint16),
                labels=labels,
                radii=2.0,
            ),
            rr.AnyValues(track_id=ids.astype(np.int64)),
        )
        fov = getattr(result, "fovea", None)
        if fov is not None:
            x0, y0, x1, y1 = (float(v) for v in fov)
            rec.log(
                "video/fovea",
                rr.Boxes2D(mins=[x0 - 0.5, y0 - 0.5], sizes=[x1 - x0, y1 - y0],
                           colors=[(255, 0, 255)], labels=["fovea"]),
            )  # fmt: skip
        gaze = np.asarray(result.gaze, dtype=np.float64).reshape(-1)
        if np.isfinite(gaze).all():
            rec.log("video/gaze", rr.Points2D([gaze], colors=[(255, 0, 255)], radii=5.0))
            rec.log("plots/gaze/x", rr.Scalars(float(gaze[0])))
            rec.log("plots/gaze/y", rr.Scalars(float(gaze[1])))
        com = np.asarray(result.com, dtype=np.float64).reshape(-1)
        if np.isfinite(com).all():
            rec.log("video/com", rr.Points2D([com], colors=[(255, 140, 0)], radii=4.0))
        for key in ("n_matched", "n_forced", "n_rejected"):
            rec.log(f"plots/matches/{key[2:]}", rr.Scalars(float(getattr(result, key))))
        rec.log("plots/matches/total", rr.Scalars(float(result.n_matched + result.n_forced)))
        if math.isfinite(float(result.rms_error)):
            rec.log("plots/rms_error", rr.Scalars(float(result.rms_error)))
        for key in ("basis_inliers", "basis_residual"):
            v = float(getattr(result, key, math.nan))
            if math.isfinite(v):
                rec.log(f"plots/health/{key}", rr.Scalars(v))
        self.frames_logged += 1

    def close(self) -> Path | None:
        """Finish the file and rename it onto `path` (None when nothing was logged)."""
        if self._closed:
            return self.path if self.frames_logged else None
        self._closed = True
        self._rec.flush()
        self._rec.disconnect()
        if not self.frames_logged:
            self._part.unlink(missing_ok=True)
            return None
        os.replace(self._part, self.path)
        return self.path

    def discard(self) -> None:
        """Stop and keep nothing."""
        if not self._closed:
            self._closed = True
            self._rec.disconnect()
        self._part.unlink(missing_ok=True)
