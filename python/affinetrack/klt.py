"""The baseline: OpenCV's pyramidal KLT with a centre-of-mass object point.

`run_klt` re-implements the behaviour of OpenCV's ``samples/python/lk_track.py`` (written
here from its description, not copied): every frame each point is tracked forward with
``cv2.calcOpticalFlowPyrLK`` and back again, and kept only if it comes back within
``fb_threshold`` px (largest coordinate difference, as lk_track.py measures it); every
``redetect_every`` frames (frame 0 first) new ``cv2.goodFeaturesToTrack`` points are added
where the mask allows: not within 5 px of an existing point, and inside the region of
interest. Each point is a track with its own id; the object point (the gaze) is the centre
of mass of the current points.

Differences from lk_track.py, each chosen so that the comparison is fair to KLT:
- qualityLevel 0.003 (lk_track.py: 0.3), the same relative threshold as affinetrack's
  Harris detector, so that KLT gets the same corner budget (max_corners, default 300;
  lk_track.py: 500) instead of a handful of very strong corners.
- the status flags of both LK passes must be set as well (lk_track.py ignores them; a
  point with status 0 has no defined position, so dropping it can only help KLT).
- the region of interest follows the object point like affinetrack's fovea: a box of the
  roi's size re-centred on the centre of mass after every frame, detection allowed in it
  plus ``margin`` px (affinetrack's ``fovea_margin``). Without roi: the whole frame.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import cv2
import numpy as np

from affinetrack.evaluate import RunRecord

__all__ = ["run_klt"]

_MASK_RADIUS = 5  # px: no new point this close to a tracked one (lk_track.py)
_LK_ITERATIONS, _LK_EPSILON = 10, 0.03  # termination criteria (lk_track.py)


def _grey_uint8(frame: np.ndarray) -> np.ndarray:
    """A 2-D uint8 image for OpenCV; colour (BGR) is converted, other dtypes clipped."""
    img = np.asarray(frame)
    if img.ndim == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_BGR2GRAY)
    if img.ndim != 2:
        raise ValueError(f"frame must be 2-D grey or (H, W, 3) colour; got shape {img.shape}")
    if img.dtype != np.uint8:
        img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img)


def _centred(box, centre, shape):
    """The same-size box centred on `centre` (kept inside the image); unchanged if NaN."""
    x0, y0, x1, y1 = box
    bw, bh = x1 - x0, y1 - y0
    h, w = shape
    cx, cy = float(centre[0]), float(centre[1])
    if not (math.isfinite(cx) and math.isfinite(cy)):
        return box
    nx0 = min(max(int(round(cx - bw / 2.0)), 0), max(w - bw, 0))
    ny0 = min(max(int(round(cy - bh / 2.0)), 0), max(h - bh, 0))
    return (nx0, ny0, min(nx0 + bw, w), min(ny0 + bh, h))


def run_klt(
    frames: Sequence[np.ndarray],
    *,
    max_corners: int = 300,
    roi: tuple[int, int, int, int] | None = None,
    redetect_every: int = 5,
    fb_threshold: float = 1.0,
    win: int = 15,
    levels: int = 2,
    quality_level: float = 0.003,
    min_distance: int = 7,
    block_size: int = 7,
    margin: int = 16,
    name: str = "klt",
) -> RunRecord:
    """Track `frames` (grey uint8 (H, W) arrays, all the same size) with forward-backward
    checked pyramidal KLT; returns a `RunRecord` (every row observed; gaze = com = centre of
    mass of the current points, NaN when there are none).

    roi (x0, y0, x1, y1), x1/y1 exclusive: initial detection box (see the module doc).
    win: LK window side (px); levels: pyramid levels above the base (cv2 maxLevel).
    `seconds` covers the loop (tracking and detection); `timing` splits it into
    "flow" and "detect". Raises ValueError for bad parameters or frame sizes.
    """
    if redetect_every < 1:
        raise ValueError(f"redetect_every must be >= 1; got {redetect_every}")
    if max_corners < 1:
        raise ValueError(f"max_corners must be >= 1; got {max_corners}")
    lk = dict(
        winSize=(int(win), int(win)),
        maxLevel=int(levels),
        criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, _LK_ITERATIONS, _LK_EPSILON),
    )
    pts = np.zeros((0, 1, 2), dtype=np.float32)
    ids = np.zeros(0, dtype=np.int64)
    next_id = 0
    box = None
    shape = None
    prev = None
    out_ids, out_xy, com = [], [], []
    t_flow = t_det = 0.0
    t_start = time.perf_counter()
    for k, frame in enumerate(frames):
        grey = _grey_uint8(frame)
        if shape is None:
            shape = grey.shape
            if roi is not None:
                x0, y0, x1, y1 = (int(round(v)) for v in roi)
                box = (max(x0, 0), max(y0, 0), min(x1, shape[1]), min(y1, shape[0]))
                if box[2] <= box[0] or box[3] <= box[1]:
                    raise ValueError(f"roi {roi} lies outside the {shape[1]}x{shape[0]} frame")
        elif grey.shape != shape:
            raise ValueError(f"frame {k} has shape {grey.shape}; earlier frames {shape}")
        t0 = time.perf_counter()
        if prev is not None and len(pts):
            fwd, st1, _ = cv2.calcOpticalFlowPyrLK(prev, grey, pts, None, **lk)
            back, st0, _ = cv2.calcOpticalFlowPyrLK(grey, prev, fwd, None, **lk)
            fb = np.abs(pts - back).reshape(-1, 2).max(axis=1)
            keep = (fb < fb_threshold) & (st1.reshape(-1) == 1) & (st0.reshape(-1) == 1)
            pts, ids = fwd[keep], ids[keep]
        t1 = time.perf_counter()
        if k % redetect_every == 0:
            mask = np.zeros(shape, dtype=np.uint8)
            if box is None:
                mask[:] = 255
            else:
                bx0, by0, bx1, by1 = box
                mask[
                    max(by0 - margin, 0) : min(by1 + margin, shape[0]),
                    max(bx0 - margin, 0) : min(bx1 + margin, shape[1]),
                ] = 255
            for x, y in np.int32(np.rint(pts.reshape(-1, 2))):
                cv2.circle(mask, (int(x), int(y)), _MASK_RADIUS, 0, -1)
            new = cv2.goodFeaturesToTrack(
                grey,
                maxCorners=int(max_corners),
                qualityLevel=float(quality_level),
                minDistance=float(min_distance),
                mask=mask,
                blockSize=int(block_size),
            )
            if new is not None and len(new):
                new = new.reshape(-1, 1, 2).astype(np.float32)
                pts = np.concatenate((pts, new))
                ids = np.concatenate((ids, np.arange(next_id, next_id + len(new))))
                next_id += len(new)
        t_det += time.perf_counter() - t1
        t_flow += t1 - t0
        xy = pts.reshape(-1, 2).astype(np.float64)
        c = xy.mean(axis=0) if len(xy) else np.array([np.nan, np.nan])
        if box is not None:
            box = _centred(box, c, shape)
        out_ids.append(ids.copy())
        out_xy.append(xy)
        com.append(c)
        prev = grey
    seconds = time.perf_counter() - t_start
    com_arr = np.array(com, dtype=np.float64).reshape(-1, 2)
    return RunRecord(
        name=name,
        frame_ids=out_ids,
        frame_xy=out_xy,
        frame_observed=[np.ones(i.size, dtype=bool) for i in out_ids],
        gaze=com_arr.copy(),
        com=com_arr,
        seconds=seconds,
        timing={"flow": t_flow, "detect": t_det},
    )
