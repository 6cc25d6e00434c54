"""The baseline: OpenCV's pyramidal KLT with a centre-of-mass object point.

`run_klt` tracks points the way OpenCV's ``samples/python/lk_track.py`` does (written here
from its description, not copied): every frame each point is tracked forward with
``cv2.calcOpticalFlowPyrLK`` and back again, and kept only if it comes back within
``fb_threshold`` px (largest coordinate difference, as lk_track.py measures it) and both
passes report status 1; every ``redetect_every`` frames (frame 0 first) new
``cv2.goodFeaturesToTrack`` points are added where the mask allows (not within
``mask_radius`` px of a tracked point, and inside the detection region). Each point is a
track with its own id; the object point (the gaze) is the centre of mass of the current
points.

Two configurations are used in every comparison (`KLT_CONFIGS`):

- ``"lk_track"`` — lk_track.py's own settings: up to 500 new points per detection,
  qualityLevel 0.3, minDistance 7, blockSize 7, mask radius 5, no cap on live points, and
  both pyramids rebuilt inside every LK call on the whole frame.
- ``"fair"`` — the same budget and spacing as affinetrack: at most ``max_corners`` live
  points (a detection only refills the budget), qualityLevel 0.001 (low enough that
  goodFeaturesToTrack fills the budget on textured scenes), minDistance and mask radius =
  affinetrack's Harris spacing (``harris_min_distance``), LK and detection on the fovea plus
  a margin (not the whole frame). OpenCV's Python binding does not accept prebuilt
  pyramids (``buildOpticalFlowPyramid``'s output is refused by ``calcOpticalFlowPyrLK``,
  opencv/opencv#4777, still so in 4.14), so each LK call builds the pyramids of its two
  images; on the crop that costs little.

In both, when a region of interest is given the detection region follows the object point
like affinetrack's fovea: a box of the roi's size re-centred on the centre of mass after
every frame, plus ``margin`` px (affinetrack's ``fovea_margin``). Without roi: the whole
frame.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from affinetrack.eval.metrics import RunRecord
from affinetrack.grey import to_grey

__all__ = ["KLT_CONFIGS", "klt_config", "run_klt"]

_LK_ITERATIONS, _LK_EPSILON = 10, 0.03  # termination criteria (lk_track.py)

#: The two KLT configurations of the comparison (see the module docstring). The "fair"
#: entries marked None are filled by `klt_config` from affinetrack's TrackerConfig.
KLT_CONFIGS: dict[str, dict[str, Any]] = {
    "lk_track": dict(
        max_corners=500,
        cap=False,
        quality_level=0.3,
        min_distance=7,
        mask_radius=5,
        block_size=7,
        crop=False,
    ),
    "fair": dict(
        max_corners=None,
        cap=True,
        quality_level=0.001,
        min_distance=None,
        mask_radius=None,
        block_size=7,
        crop=True,
    ),
}

#: Row labels used in the tables.
KLT_LABELS = {
    "lk_track": "KLT, lk_track.py settings",
    "fair": "KLT, same budget and spacing",
}


def klt_config(kind: str, tracker_config: Any = None) -> dict[str, Any]:
    """Keyword arguments of `run_klt` for configuration `kind` ("lk_track" or "fair");
    the "fair" budget, spacing and margin come from `tracker_config` (an
    `affinetrack.TrackerConfig`, default its defaults)."""
    if kind not in KLT_CONFIGS:
        raise ValueError(f"kind must be one of {sorted(KLT_CONFIGS)}; got {kind!r}")
    if tracker_config is None:
        from affinetrack.config import TrackerConfig

        tracker_config = TrackerConfig()
    out = dict(KLT_CONFIGS[kind])
    out["margin"] = int(tracker_config.fovea_margin)
    if out["max_corners"] is None:
        out["max_corners"] = int(tracker_config.max_corners)
    if out["min_distance"] is None:
        out["min_distance"] = int(tracker_config.harris_min_distance)
    if out["mask_radius"] is None:
        out["mask_radius"] = int(tracker_config.harris_min_distance)
    out["name"] = KLT_LABELS[kind]
    return out


def _grey_uint8(frame: np.ndarray) -> np.ndarray:
    """A 2-D uint8 image for OpenCV (`affinetrack.grey.to_grey`: colour BGR to luma, uint16
    by v/257, floats as grey levels on the 0-255 scale, rounded and clipped)."""
    return np.ascontiguousarray(to_grey(frame, dtype=np.uint8))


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


def _grow(box, pad, shape):
    """`box` grown by `pad` px on every side, clipped to the image."""
    x0, y0, x1, y1 = box
    h, w = shape
    return (max(x0 - pad, 0), max(y0 - pad, 0), min(x1 + pad, w), min(y1 + pad, h))


def run_klt(
    frames: Sequence[np.ndarray],
    *,
    max_corners: int = 300,
    roi: tuple[int, int, int, int] | None = None,
    redetect_every: int = 5,
    fb_threshold: float = 1.0,
    win: int = 15,
    levels: int = 2,
    quality_level: float = 0.001,
    min_distance: int = 1,
    mask_radius: int | None = None,
    block_size: int = 7,
    margin: int = 16,
    cap: bool = True,
    crop: bool = True,
    name: str = "klt",
) -> RunRecord:
    """Track `frames` (grey uint8 (H, W) arrays, all the same size) with forward-backward
    checked pyramidal KLT; returns a `RunRecord` (every row observed; gaze = com = centre of
    mass of the current points, NaN when there are none).

    The defaults are the "fair" configuration for affinetrack's default TrackerConfig; use
    ``run_klt(frames, **klt_config("lk_track"))`` for lk_track.py's settings.

    roi (x0, y0, x1, y1), x1/y1 exclusive: initial detection box (see the module doc).
    win: LK window side (px); levels: pyramid levels above the base (cv2 maxLevel).
    cap: never hold more than `max_corners` live points (a detection refills up to it);
    otherwise each detection may add up to `max_corners` new points. mask_radius: no new
    point this close to a tracked one (default: min_distance). crop: LK and detection run
    on the detection region plus the LK window (only with a roi).
    `seconds` covers the loop (tracking and detection); `timing` splits it into
    "flow" (LK, pyramids included) and "detect". Raises ValueError for bad parameters or sizes.
    """
    if redetect_every < 1:
        raise ValueError(f"redetect_every must be >= 1; got {redetect_every}")
    if max_corners < 1:
        raise ValueError(f"max_corners must be >= 1; got {max_corners}")
    if min_distance < 1:
        raise ValueError(f"min_distance must be >= 1; got {min_distance}")
    if not (0.0 < quality_level < 1.0):
        raise ValueError(f"quality_level must be in (0, 1); got {quality_level}")
    radius = int(min_distance if mask_radius is None else mask_radius)
    win_size = (int(win), int(win))
    lk = dict(
        winSize=win_size,
        maxLevel=int(levels),
        criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, _LK_ITERATIONS, _LK_EPSILON),
    )
    # The LK search reaches about win/2 * 2^levels px beyond a point: the crop keeps that.
    lk_pad = int(margin + (win // 2 + 1) * (2 ** int(levels)))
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
        full = (0, 0, shape[1], shape[0])
        region = _grow(box, lk_pad, shape) if (crop and box is not None) else full
        rx0, ry0, rx1, ry1 = region
        cur_img = grey[ry0:ry1, rx0:rx1]
        if prev is not None and len(pts):
            off = np.array([rx0, ry0], dtype=np.float32)
            local = pts - off
            p_img = np.ascontiguousarray(prev[ry0:ry1, rx0:rx1])
            c_img = np.ascontiguousarray(cur_img)
            fwd, st1, _ = cv2.calcOpticalFlowPyrLK(p_img, c_img, local, None, **lk)
            back, st0, _ = cv2.calcOpticalFlowPyrLK(c_img, p_img, fwd, None, **lk)
            fb = np.abs(local - back).reshape(-1, 2).max(axis=1)
            keep = (fb < fb_threshold) & (st1.reshape(-1) == 1) & (st0.reshape(-1) == 1)
            pts, ids = fwd[keep] + off, ids[keep]
        t1 = time.perf_counter()
        room = max_corners - len(pts) if cap else max_corners
        if k % redetect_every == 0 and room > 0:
            det = _grow(box, margin, shape) if box is not None else full
            dx0, dy0, dx1, dy1 = det
            if crop and box is not None:
                # detect on the crop (the region contains the detection box)
                mask = np.zeros((ry1 - ry0, rx1 - rx0), dtype=np.uint8)
                mask[dy0 - ry0 : dy1 - ry0, dx0 - rx0 : dx1 - rx0] = 255
                img, ox, oy = cur_img, rx0, ry0
            else:
                mask = np.zeros(shape, dtype=np.uint8)
                mask[dy0:dy1, dx0:dx1] = 255
                img, ox, oy = grey, 0, 0
            for x, y in np.int32(np.rint(pts.reshape(-1, 2) - (ox, oy))):
                cv2.circle(mask, (int(x), int(y)), radius, 0, -1)
            new = cv2.goodFeaturesToTrack(
                np.ascontiguousarray(img),
                maxCorners=int(room),
                qualityLevel=float(quality_level),
                minDistance=float(min_distance),
                mask=mask,
                blockSize=int(block_size),
            )
            if new is not None and len(new):
                new = new.reshape(-1, 1, 2).astype(np.float32) + np.float32([ox, oy])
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
