"""Harris corner detection (SPEC step 1), fast enough to run on every frame.

Gaussian-derivative structure tensor, response det - kappa * trace**2 in float32,
non-maximum suppression, a relative threshold, the N strongest, sub-pixel quadratic fit.
"""

from __future__ import annotations

import math
import os
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from functools import lru_cache
from numbers import Integral, Real
from typing import Any

import cv2
import numpy as np

from affinetrack.errors import FrameError
from affinetrack.grey import to_grey

__all__ = ["detect_corners", "harris_response"]

_BORDER = cv2.BORDER_REFLECT_101  # mirror without repeating the edge pixel (scipy "mirror")
_MAX_CACHED_FLOATS = 1 << 24  # keep per-thread scratch buffers up to 64 MB


# --------------------------------------------------------------------------- kernels


def _radius(sigma: float) -> int:
    """Filter radius ceil(3 sigma) in pixels."""
    return max(1, math.ceil(3.0 * sigma))


@lru_cache(maxsize=16)
def _derivative_kernels(sigma_d: float) -> tuple[np.ndarray, np.ndarray]:
    """Sampled Gaussian g (sum 1) and its derivative as correlation kernels, float32.

    g(t) = exp(-t^2 / 2 sigma^2) / sum, dg(t) = t / sigma^2 * g(t) for t = -r..r, so that
    sum_t dg(t) I(x + t) is d/dx of the Gaussian-smoothed image (same sign as dI/dx).
    """
    r = _radius(sigma_d)
    t = np.arange(-r, r + 1, dtype=np.float64)
    g = np.exp(-0.5 * (t / sigma_d) ** 2)
    g /= g.sum()
    dg = t / sigma_d**2 * g
    out = (g.astype(np.float32), dg.astype(np.float32))
    for k in out:
        k.flags.writeable = False
    return out


# ------------------------------------------------------------------------ workspace


class _Workspace(threading.local):
    """Per-thread float32 scratch memory, reused across calls (no page faults per frame)."""

    def __init__(self) -> None:
        self.flat = np.empty(0, dtype=np.float32)

    def arrays(self, n: int, size: int) -> list[np.ndarray]:
        """`n` disjoint flat float32 arrays of `size` elements (64-byte aligned starts)."""
        step = (size + 15) // 16 * 16
        need = n * step + 16
        flat = self.flat
        if flat.size < need:
            flat = np.empty(need, dtype=np.float32)
            if need <= _MAX_CACHED_FLOATS:
                self.flat = flat
        skip = (-flat.ctypes.data % 64) // 4
        return [flat[skip + i * step : skip + i * step + size] for i in range(n)]


_WORKSPACE = _Workspace()
_BAND_WORKSPACE = _Workspace()  # each band's own scratch (the caller's holds the result)

# The response is computed in horizontal bands on OpenCV's thread count
# (`cv2.getNumThreads()`; the batch runner's workers set it to 1) when the crop has at
# least this many rows per band: each band is filtered with the filters' reach of rows
# around it, so its rows are bit for bit those of the whole crop (every output pixel reads
# only pixels within that reach; the width, and so OpenCV's vector lanes, are the same).
_MIN_BAND_ROWS = 200
_POOL_LOCK = threading.Lock()
_POOL: dict[str, Any] = {"workers": 0, "pool": None}  # made on first use, grown on demand


def _band_pool(workers: int, fn: Any, spans: list[tuple[int, int]]) -> list[Future]:
    """`fn(y0, y1)` for each span on the bands' thread pool, grown to at least `workers`
    threads first. Submitted under the lock: a pool another thread replaces (and shuts
    down) still runs what was submitted to it, but would refuse anything later."""
    with _POOL_LOCK:
        if _POOL["workers"] < workers:
            if _POOL["pool"] is not None:
                _POOL["pool"].shutdown(wait=False)
            _POOL["pool"] = ThreadPoolExecutor(workers, thread_name_prefix="affinetrack-harris")
            _POOL["workers"] = workers
        return [_POOL["pool"].submit(fn, y0, y1) for y0, y1 in spans]


def _forget_pool() -> None:
    """In a forked child the pool's threads do not exist: make a new pool on first use."""
    _POOL["workers"], _POOL["pool"] = 0, None


os.register_at_fork(after_in_child=_forget_pool)


# ----------------------------------------------------------------------- validation


def _check_frame(frame: Any) -> np.ndarray:
    """`to_grey` of a grey frame (colour is refused), finiteness left to the crop read."""
    frame = to_grey(frame, colour=False, check_finite=False)
    item = frame.itemsize
    if frame.strides[1] != item or frame.strides[0] < frame.shape[1] * item:
        frame = np.ascontiguousarray(frame)  # Fortran order, negative or odd strides
    return frame


def _check_int(name: str, value: Any, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise TypeError(f"{name} must be an int, got {type(value).__name__}")
    if value < lo:
        raise ValueError(f"{name} must be >= {lo}, got {value}")
    return int(value)


def _check_real(
    name: str, value: Any, lo: float, hi: float, *, lo_open: bool, hi_open: bool
) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    v = float(value)
    below = v <= lo if lo_open else v < lo
    above = v >= hi if hi_open else v > hi
    if not math.isfinite(v) or below or above:
        interval = f"{'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
        raise ValueError(f"{name} must be in {interval}, got {value}")
    return v


def _check_roi(roi: Any, width: int, height: int) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) pixel indices, x1/y1 exclusive, clipped to the image."""
    if roi is None:
        return 0, 0, width, height
    try:
        vals = [float(v) for v in roi]
    except (TypeError, ValueError):
        raise ValueError(f"roi must be (x0, y0, x1, y1) numbers, got {roi!r}") from None
    if len(vals) != 4 or any(isinstance(v, bool) for v in roi):
        raise ValueError(f"roi must be (x0, y0, x1, y1) numbers, got {roi!r}")
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"roi must be finite, got {roi!r}")
    # Pixel i is inside when x0 <= i < x1, so fractional bounds round up.
    x0, y0, x1, y1 = (math.ceil(v) for v in vals)
    if x1 <= x0 or y1 <= y0:
        raise ValueError(f"roi {roi!r} is empty: need x1 > x0 and y1 > y0")
    cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
    if cx1 <= cx0 or cy1 <= cy0:
        raise ValueError(f"roi {roi!r} does not overlap the {width}x{height} (W x H) frame")
    return cx0, cy0, cx1, cy1


# ------------------------------------------------------------------------- response


def _response_into(
    img: np.ndarray,
    sigma_d: float,
    sigma_i: float,
    kappa: float,
    bufs: list[np.ndarray],
) -> np.ndarray:
    """Harris response of `img` (uint8/uint16/float32 2-D) into float32 scratch `bufs`.

    Uses 4 buffers of img.size; returns the response as a view of bufs[2]; bufs[0],
    bufs[1] and bufs[3] are free afterwards.
    """
    h, w = img.shape
    ix, iy, sxx, sxy = (b.reshape(h, w) for b in bufs[:4])
    g, dg = _derivative_kernels(sigma_d)
    # Ix = d/dx (G_sd * I), Iy = d/dy (G_sd * I); separable, correlation kernels.
    ix = cv2.sepFilter2D(img, cv2.CV_32F, dg, g, dst=ix, borderType=_BORDER)
    iy = cv2.sepFilter2D(img, cv2.CV_32F, g, dg, dst=iy, borderType=_BORDER)
    sxy = cv2.multiply(ix, iy, dst=sxy)
    sxx = cv2.multiply(ix, ix, dst=sxx)
    iy = cv2.multiply(iy, iy, dst=iy)
    syy = iy
    # Structure tensor entries G_si * (Ix Ix), G_si * (Iy Iy), G_si * (Ix Iy), in place.
    k = 2 * _radius(sigma_i) + 1
    sxx = cv2.GaussianBlur(sxx, (k, k), sigma_i, dst=sxx, sigmaY=sigma_i, borderType=_BORDER)
    syy = cv2.GaussianBlur(syy, (k, k), sigma_i, dst=syy, sigmaY=sigma_i, borderType=_BORDER)
    sxy = cv2.GaussianBlur(sxy, (k, k), sigma_i, dst=sxy, sigmaY=sigma_i, borderType=_BORDER)
    # R = Sxx Syy - Sxy^2 - kappa (Sxx + Syy)^2, all float32, in place.
    tr = cv2.add(sxx, syy, dst=ix)
    tr = cv2.multiply(tr, tr, dst=tr, scale=kappa)
    det = cv2.multiply(sxx, syy, dst=sxx)
    sxy = cv2.multiply(sxy, sxy, dst=sxy)
    det = cv2.subtract(det, sxy, dst=det)
    resp = cv2.subtract(det, tr, dst=det)
    if not np.shares_memory(resp, bufs[2]):  # cv2 reallocated (never expected): copy back
        bufs[2].reshape(h, w)[...] = resp
        return bufs[2].reshape(h, w)
    return resp


def _response_banded(
    img: np.ndarray,
    sigma_d: float,
    sigma_i: float,
    kappa: float,
    bufs: list[np.ndarray],
) -> np.ndarray:
    """`_response_into`, the same bits, in horizontal bands on OpenCV's threads.

    With one thread (or a crop of fewer than 2 `_MIN_BAND_ROWS` rows) it is
    `_response_into` itself. Otherwise each band of rows is filtered, with the filters'
    reach of rows (ceil(3 sigma_d) + ceil(3 sigma_i)) above and below it, in its thread's
    own scratch, and its rows are copied into bufs[2]; the first band runs in the calling
    thread. Returns the response as a view of bufs[2], as `_response_into`.
    """
    h, w = img.shape
    n = min(cv2.getNumThreads(), h // _MIN_BAND_ROWS)
    if n < 2:
        return _response_into(img, sigma_d, sigma_i, kappa, bufs)
    reach = _radius(sigma_d) + _radius(sigma_i)
    out = bufs[2].reshape(h, w)
    edges = [h * k // n for k in range(n + 1)]

    def band(y0: int, y1: int) -> None:
        a, b = max(y0 - reach, 0), min(y1 + reach, h)
        sub = img[a:b]
        r = _response_into(sub, sigma_d, sigma_i, kappa, _BAND_WORKSPACE.arrays(4, sub.size))
        out[y0:y1] = r[y0 - a : y1 - a]

    jobs = _band_pool(n - 1, band, [(edges[k], edges[k + 1]) for k in range(1, n)])
    band(edges[0], edges[1])
    for job in jobs:
        job.result()
    return out


def _to_filter_input(crop: np.ndarray) -> np.ndarray:
    """The crop as cv2 filters take it (float64 -> float32), checked finite if floating."""
    if crop.dtype == np.float64:
        with np.errstate(over="ignore"):
            crop = crop.astype(np.float32)
    if crop.dtype == np.float32 and not cv2.checkRange(crop)[0]:
        raise FrameError("frame contains NaN or infinity (or float64 values beyond float32)")
    return crop


def harris_response(
    frame: np.ndarray, *, sigma_d: float = 1.0, sigma_i: float = 1.5, kappa: float = 0.04
) -> np.ndarray:
    """The Harris response map R = det(M) - kappa * trace(M)^2 of a whole frame.

    M = G_sigma_i * [[Ix^2, Ix Iy], [Ix Iy, Iy^2]] with Ix, Iy the derivative-of-Gaussian
    (sigma_d) gradients; borders are mirrored (cv2.BORDER_REFLECT_101). Units: the
    frame's intensity units to the 4th power. Returns a new (h, w) float32 array.

    Raises:
        TypeError: frame is not an ndarray of uint8/uint16/float32/float64.
        FrameError (a ValueError): frame is not 2-D, is empty or has NaN/inf.
        ValueError: sigma_d, sigma_i <= 0 or kappa outside [0, 0.25).
    """
    img = _check_frame(frame)
    sigma_d = _check_real("sigma_d", sigma_d, 0.0, math.inf, lo_open=True, hi_open=True)
    sigma_i = _check_real("sigma_i", sigma_i, 0.0, math.inf, lo_open=True, hi_open=True)
    kappa = _check_real("kappa", kappa, 0.0, 0.25, lo_open=False, hi_open=True)
    img = _to_filter_input(img)
    bufs = [np.empty(img.size, dtype=np.float32) for _ in range(4)]
    return _response_into(img, sigma_d, sigma_i, kappa, bufs)


# ------------------------------------------------------------------------ selection


def _drop_plateau_twins(
    order: np.ndarray, vals: np.ndarray, ys: np.ndarray, xs: np.ndarray, md: int
) -> np.ndarray:
    """Among exactly equal maxima closer than `md` (Chebyshev) keep the first in raster
    order. `order` is sorted by value descending, ties in raster order."""
    sv = vals[order]
    same = sv[1:] == sv[:-1]
    if not same.any():
        return order
    keep = np.ones(order.size, dtype=bool)
    starts = np.flatnonzero(np.concatenate(([True], ~same)))
    ends = np.append(starts[1:], order.size)
    for s, e in zip(starts, ends, strict=True):
        if e - s < 2:
            continue
        grp = order[s:e]
        gy, gx = ys[grp], xs[grp]
        near = np.maximum(np.abs(gy[:, None] - gy[None, :]), np.abs(gx[:, None] - gx[None, :]))
        near = near <= md
        alive = np.ones(grp.size, dtype=bool)
        for j in range(grp.size):
            if alive[j]:
                later = near[j].copy()
                later[: j + 1] = False
                alive &= ~later
        keep[s:e] = alive
    return order[keep]


def _select(vals: np.ndarray, ys: np.ndarray, xs: np.ndarray, k: int, md: int) -> np.ndarray:
    """Indices of the `k` strongest candidates, strongest first, ties by (y, x) ascending.

    Candidates are in raster order. Partition to the k-th value, then a stable sort of the
    few survivors by value descending keeps raster order among equal values.
    """
    n = vals.size
    take = min(k, n)
    while True:
        if take < n:
            kth = np.partition(vals, n - take)[n - take]
            idx = np.flatnonzero(vals >= kth)  # all ties of the k-th value, raster order
        else:
            idx = np.arange(n)
        order = idx[np.argsort(-vals[idx], kind="stable")]
        order = _drop_plateau_twins(order, vals, ys, xs, md)
        if order.size >= k or idx.size == n:
            return order[:k]
        take = min(n, take + k - order.size)


def _empty(return_response: bool) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    xy = np.empty((0, 2), dtype=np.float64)
    return (xy, np.empty(0, dtype=np.float64)) if return_response else xy


# --------------------------------------------------------------------------- public


def detect_corners(
    frame: np.ndarray,
    *,
    max_corners: int = 300,
    sigma_d: float = 1.0,
    sigma_i: float = 1.5,
    kappa: float = 0.04,
    rel_threshold: float = 0.01,
    min_distance: int = 3,
    border: int = 6,
    roi: tuple[float, float, float, float] | None = None,
    return_response: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Harris corners of a grey frame, strongest first, with sub-pixel positions.

    frame: (h, w) array of uint8, uint16, float32 or float64 (not modified; any strides).
    Response R = det(M) - kappa * trace(M)^2, M = G_sigma_i * [[Ix^2, IxIy], [IxIy, Iy^2]],
    Ix, Iy derivative-of-Gaussian gradients with sigma_d (filter radii ceil(3 sigma) px,
    mirrored borders), computed in float32 (see `harris_response`).

    A pixel is a corner when it is the maximum of its (2 min_distance + 1)^2 window,
    R > 0, R >= rel_threshold * (largest R of the eligible pixels), and it is at least
    `border` px from every image edge (default 6: a 9x9 patch around any corner, after
    refinement, fits in the frame). Exactly equal maxima closer than min_distance count
    once (the first in raster order). The `max_corners` strongest are kept, ties broken by
    (y, x) ascending, so the output is deterministic. Each is refined by a 1-D parabola
    through R in x and in y (offset clipped to +-0.5 px).

    Accuracy (rendered tests): an L-corner sits ~1.2 px inside the corner per axis, the
    same wherever it is (translation moves it by the translation within 0.1 px); an
    X-junction is unbiased in principle, but with sigma_i = 1.5 its response is flat-topped
    (errors up to ~0.2 px oblique, ~0.5 px axis-aligned); sigma_i = 3 gives < 0.1 px.

    roi: (x0, y0, x1, y1) pixel bounds, x1/y1 exclusive, clipped to the frame. Only the
    roi plus the filters' margin is processed, only corners whose integer peak lies in
    the roi are returned (in full-frame coordinates), and the relative threshold is
    relative to the strongest response in the roi. An roi inside the border band gives
    no corners.

    Returns (n, 2) float64 (x, y) px, (0, 0) = centre of the top-left pixel, n <=
    max_corners (n may be 0: shape (0, 2)); with return_response=True, (xy, response)
    where response (n,) float64 is R at each integer peak (intensity units^4).

    Raises:
        TypeError: frame is not an ndarray of a supported dtype, or a parameter has the
            wrong type.
        FrameError (a ValueError): frame is not 2-D, is empty, has NaN/inf, or is not
            larger than 2 * border px in each direction.
        ValueError: a parameter is out of range (max_corners, min_distance, border >= 1;
            sigma_d, sigma_i > 0; 0 <= kappa < 0.25; 0 <= rel_threshold <= 1), or roi is
            malformed, empty or outside the frame.
    """
    img = _check_frame(frame)
    max_corners = _check_int("max_corners", max_corners, 1)
    md = _check_int("min_distance", min_distance, 1)
    border = _check_int("border", border, 1)
    sigma_d = _check_real("sigma_d", sigma_d, 0.0, math.inf, lo_open=True, hi_open=True)
    sigma_i = _check_real("sigma_i", sigma_i, 0.0, math.inf, lo_open=True, hi_open=True)
    kappa = _check_real("kappa", kappa, 0.0, 0.25, lo_open=False, hi_open=True)
    rel = _check_real("rel_threshold", rel_threshold, 0.0, 1.0, lo_open=False, hi_open=False)
    if not isinstance(return_response, (bool, np.bool_)):
        raise TypeError(f"return_response must be a bool, got {type(return_response).__name__}")
    h, w = img.shape
    if h <= 2 * border or w <= 2 * border:
        raise FrameError(
            f"frame of {w}x{h} (W x H) px is too small for border={border}: "
            f"need more than {2 * border} px in each direction"
        )
    x0, y0, x1, y1 = _check_roi(roi, w, h)

    # Eligible pixels: inside the roi and at least `border` from the frame edges.
    ex0, ey0, ex1, ey1 = max(x0, border), max(y0, border), min(x1, w - border), min(y1, h - border)
    if ex1 <= ex0 or ey1 <= ey0:
        return _empty(return_response)
    # R at eligible pixels and their NMS windows must not see the crop's edges.
    margin = _radius(sigma_d) + _radius(sigma_i) + md
    cx0, cy0, cx1, cy1 = (
        max(ex0 - margin, 0),
        max(ey0 - margin, 0),
        min(ex1 + margin, w),
        min(ey1 + margin, h),
    )
    crop = _to_filter_input(img[cy0:cy1, cx0:cx1])
    ch, cw = crop.shape
    bufs = _WORKSPACE.arrays(4, ch * cw)
    resp = _response_banded(crop, sigma_d, sigma_i, kappa, bufs)

    # Eligible window and its NMS support, in crop coordinates.
    wx0, wy0, wx1, wy1 = ex0 - cx0, ey0 - cy0, ex1 - cx0, ey1 - cy0
    win = resp[wy0:wy1, wx0:wx1]
    rmax = float(win.max())
    if not math.isfinite(rmax):
        raise FrameError("Harris response overflowed float32; scale the frame's intensities")
    if rmax <= 0.0:
        return _empty(return_response)
    thr = float(np.float32(rel * rmax))
    strong = (thr, cv2.CMP_GE) if thr > 0.0 else (0.0, cv2.CMP_GT)  # and always R > 0
    if win.size == 1:  # OpenCV takes a 1x1 array with a scalar for two scalars: (4, 1) out
        strong = (np.full_like(win, strong[0]), strong[1])
    dx0, dy0, dx1, dy1 = max(wx0 - md, 0), max(wy0 - md, 0), min(wx1 + md, cw), min(wy1 + md, ch)
    dil = bufs[0][: (dy1 - dy0) * (dx1 - dx0)].reshape(dy1 - dy0, dx1 - dx0)
    kernel = np.ones((2 * md + 1, 2 * md + 1), dtype=np.uint8)
    dil = cv2.dilate(resp[dy0:dy1, dx0:dx1], kernel, dst=dil)
    dwin = dil[wy0 - dy0 : wy1 - dy0, wx0 - dx0 : wx1 - dx0]
    # Peaks: R equal to its window maximum (R >= dilate(R) <=> equal) and R >= threshold.
    is_max = cv2.compare(win, dwin, cv2.CMP_GE)
    is_peak = cv2.bitwise_and(is_max, cv2.compare(win, *strong), dst=is_max)
    found = cv2.findNonZero(is_peak)  # int32 (x, y) pairs in raster order, or None
    if found is None or found.size == 0:
        return _empty(return_response)
    found = found.reshape(-1, 2).astype(np.intp)
    xs, ys = found[:, 0], found[:, 1]
    vals = win[ys, xs]
    order = _select(vals, ys, xs, max_corners, md)

    # Sub-pixel refinement: 1-D parabola through (left, centre, right) and (up, centre, down).
    py = ys[order] + wy0
    px = xs[order] + wx0
    c = resp[py, px].astype(np.float64)
    left, right = resp[py, px - 1].astype(np.float64), resp[py, px + 1].astype(np.float64)
    up, down = resp[py - 1, px].astype(np.float64), resp[py + 1, px].astype(np.float64)
    xy = np.empty((order.size, 2), dtype=np.float64)
    xy[:, 0] = px + cx0 + _parabola_offset(left, c, right)
    xy[:, 1] = py + cy0 + _parabola_offset(up, c, down)
    if return_response:
        return xy, c
    return xy


def _parabola_offset(lo: np.ndarray, c: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Vertex offset of the parabola through (-1, lo), (0, c), (1, hi), clipped to +-0.5."""
    curv = lo - 2.0 * c + hi
    safe = curv < 0.0  # a strict maximum curves down; flat -> offset 0
    off = np.zeros_like(c)
    np.divide(0.5 * (lo - hi), curv, out=off, where=safe)
    return np.clip(off, -0.5, 0.5)
