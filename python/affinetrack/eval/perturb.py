"""Perturbations of a real sequence, for the real-video evaluation (issue "Real video").

Each returns new frames (the input is not modified) and what a scorer needs to know:

- `sweep_bar`: a vertical bar with a real texture (cut from another sequence) sweeps
  across the frames; returns the frames and a per-frame boolean mask of the bar's pixels,
  so that a test can check that no track is reported as seen on it.
- `drop_frames`: irregular frame drops; returns the kept frames and their indices in the
  original sequence (the truth's frame map).
- `brightness`: a smooth gain and offset change over the sequence.
- `jpeg`: JPEG compression at a given quality (OpenCV's encoder).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

__all__ = ["brightness", "drop_frames", "jpeg", "sweep_bar"]


def _grey_frames(frames: Sequence[np.ndarray]) -> list[np.ndarray]:
    out = []
    for k, f in enumerate(frames):
        a = np.asarray(f)
        if a.ndim != 2 or a.dtype != np.uint8:
            raise ValueError(f"frame {k}: expected a 2-D uint8 grey frame, got {a.dtype} {a.shape}")
        out.append(a)
    if not out:
        raise ValueError("no frames")
    return out


def sweep_bar(
    frames: Sequence[np.ndarray],
    texture: np.ndarray,
    *,
    width: int = 60,
    start: float = 0.1,
    end: float = 0.9,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Paste a `width`-px vertical bar cut from `texture` (a grey uint8 image at least as
    tall as the frames and `width` wide) over the frames: it enters from the left at
    fraction `start` of the sequence and has left on the right at `end`, moving at constant
    speed; its texture moves with it (a solid object in front). Returns (frames, masks):
    masks[k] is True on the bar's pixels of frame k."""
    fr = _grey_frames(frames)
    h, w = fr[0].shape
    tex = np.asarray(texture)
    if tex.ndim != 2 or tex.dtype != np.uint8 or tex.shape[0] < h or tex.shape[1] < width:
        raise ValueError(f"texture must be a 2-D uint8 image of at least {h}x{width} (HxW)")
    if not (isinstance(width, int) and 1 <= width < w):
        raise ValueError(f"width must be an int in [1, {w}); got {width!r}")
    if not (0.0 <= start < end <= 1.0):
        raise ValueError(f"need 0 <= start < end <= 1; got start={start}, end={end}")
    n = len(fr)
    bar = tex[:h, :width]
    k0, k1 = start * (n - 1), end * (n - 1)
    out, masks = [], []
    for k, f in enumerate(fr):
        g = f.copy()
        m = np.zeros((h, w), dtype=bool)
        if k0 <= k <= k1:
            t = (k - k0) / max(k1 - k0, 1e-9)
            x0 = int(round(-width + t * (w + width)))  # from just off the left to off the right
            a, b = max(x0, 0), min(x0 + width, w)
            if b > a:
                g[:, a:b] = bar[:, a - x0 : b - x0]
                m[:, a:b] = True
        out.append(g)
        masks.append(m)
    return out, masks


def drop_frames(
    frames: Sequence[np.ndarray], *, p: float = 0.25, seed: int = 0
) -> tuple[list[np.ndarray], np.ndarray]:
    """Drop each frame but the first with probability `p` (irregular, never two in a row
    more than twice); returns (kept frames, their indices in the input)."""
    fr = _grey_frames(frames)
    if not 0.0 <= p < 1.0:
        raise ValueError(f"p must be in [0, 1); got {p}")
    rng = np.random.default_rng(seed)
    keep, run = [0], 0
    for k in range(1, len(fr)):
        if run < 2 and rng.random() < p:
            run += 1
            continue
        run = 0
        keep.append(k)
    idx = np.array(keep, dtype=np.int64)
    return [fr[k] for k in idx], idx


def brightness(
    frames: Sequence[np.ndarray], *, gain: tuple[float, float] = (1.0, 0.6), offset: float = 20.0
) -> list[np.ndarray]:
    """Grey levels g * v + o, the gain going linearly from gain[0] to gain[1] over the
    sequence and the offset from 0 to `offset`; clipped to [0, 255]."""
    fr = _grey_frames(frames)
    n = len(fr)
    out = []
    for k, f in enumerate(fr):
        t = k / max(n - 1, 1)
        gk = gain[0] + t * (gain[1] - gain[0])
        out.append(
            np.clip(np.rint(gk * f.astype(np.float64) + t * offset), 0, 255).astype(np.uint8)
        )
    return out


def jpeg(frames: Sequence[np.ndarray], *, quality: int = 30) -> list[np.ndarray]:
    """Each frame encoded as JPEG at `quality` (1..100) and decoded again."""
    fr = _grey_frames(frames)
    if not (isinstance(quality, int) and 1 <= quality <= 100):
        raise ValueError(f"quality must be an int in [1, 100]; got {quality!r}")
    out = []
    for f in fr:
        ok, buf = cv2.imencode(".jpg", f, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if not ok:
            raise RuntimeError("OpenCV could not encode a JPEG")
        out.append(cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE))
    return out
