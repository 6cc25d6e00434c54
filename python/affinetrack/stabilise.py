"""The wanted and the unwanted camera motion: a smoothed camera path and its jitter.

From the per-frame camera displacements a run reports (``FrameResult.ego_motion``, or the
``ego_dx, ego_dy`` columns of gaze.csv), `camera_path` builds the camera's path (the
running sum), a smoothed path (the intended motion: a pan, a walk) and the jitter (path
minus smoothed path: the shake). The image of frame k is displaced by minus the path;
shifting it (and its tracks) by `stabilising_shift` leaves it displaced by minus the
smoothed path only: a stabilised view for an overlay.

    path, smooth, jitter = camera_path(gaze["ego_dx"], gaze["ego_dy"], sigma=8)
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["camera_path", "stabilising_shift"]


def _check(dx, dy) -> np.ndarray:
    u = np.column_stack((np.asarray(dx, dtype=np.float64), np.asarray(dy, dtype=np.float64)))
    if u.ndim != 2 or u.shape[1] != 2:
        raise ValueError("dx and dy must be 1-D sequences of the same length")
    if not np.isfinite(u).all():
        raise ValueError("dx and dy must be finite (a frame without an estimate reports 0)")
    return u


def camera_path(
    dx, dy, *, sigma: float = 8.0, causal: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(path, smooth, jitter), each (n, 2) px, from n per-frame camera displacements.

    path[k] = sum of the displacements of frames 1..k (path[0] = 0; frame 0's entry is
    ignored: there is no earlier frame). smooth: the path under a Gaussian of `sigma`
    frames (offline, centred, the end values repeated beyond the ends), or with
    ``causal=True`` an exponential moving average with time constant `sigma` frames (live
    use: frame k uses frames <= k only; it lags a pan by about sigma frames).
    jitter = path - smooth.
    """
    u = _check(dx, dy)
    if not (isinstance(sigma, (int, float)) and math.isfinite(sigma) and sigma > 0):
        raise ValueError(f"sigma must be a positive number of frames; got {sigma!r}")
    n = u.shape[0]
    path = np.zeros((n, 2))
    if n > 1:
        path[1:] = np.cumsum(u[1:], axis=0)
    if n == 0:
        return path, path.copy(), path.copy()
    if causal:
        a = 1.0 / (1.0 + sigma)
        smooth = np.empty_like(path)
        smooth[0] = path[0]
        for k in range(1, n):
            smooth[k] = smooth[k - 1] + a * (path[k] - smooth[k - 1])
    else:
        r = max(1, int(math.ceil(3.0 * sigma)))
        t = np.arange(-r, r + 1, dtype=np.float64)
        w = np.exp(-0.5 * (t / sigma) ** 2)
        w /= w.sum()
        pad = np.pad(path, ((r, r), (0, 0)), mode="edge")
        smooth = np.column_stack([np.convolve(pad[:, a], w, mode="valid") for a in range(2)])
    return path, smooth, path - smooth


def stabilising_shift(jitter: np.ndarray) -> np.ndarray:
    """(n, 2) px: the shift to apply to each frame's image (and to its tracks) so that the
    shake is removed and the smoothed motion kept: the image of frame k sits at minus the
    path, and shifting it by path - smooth = jitter leaves it at minus the smoothed path."""
    return np.asarray(jitter, dtype=np.float64).copy()
