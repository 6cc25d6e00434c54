"""The one grey-frame converter: what affinetrack accepts as a frame and what it means.

`to_grey(frame)` is used by the tracker (`Tracker.step`) and the Harris detector; frame
readers and the KLT baseline call it with ``dtype=np.uint8``.

Meaning of the pixel values: grey levels, uint8 0-255 and uint16 0-65535 (white = the
largest value); float32/float64 frames are grey levels on the uint8 scale (0 = black,
255 = white; a float frame of 0-255 values is the uint8 frame). The tracker's input
(``dtype=None``) keeps every value as it is (no rescaling: its correlation and the Harris
relative threshold are scale-free, so uint16 or [0, 1] float frames track like their uint8
versions); only the uint8 conversion (``dtype=np.uint8``, for OpenCV consumers) maps
uint16 by round(v / 257) and rounds and clips floats to 0-255 (a [0, 1] float frame comes
out black: scale it by 255 first). Colour frames, (H, W, 3) BGR or (H, W, 4) BGRA as
OpenCV reads them, become luma 0.114 B + 0.587 G + 0.299 R (rounded for uint8).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from affinetrack.errors import FrameError

#: Pixel types a frame may have.
DTYPES = (np.uint8, np.uint16, np.float32, np.float64)
#: BGR -> luma weights.
LUMA_BGR = (0.114, 0.587, 0.299)


def _check_array(frame: Any, colour: bool) -> np.ndarray:
    if not isinstance(frame, np.ndarray):
        raise TypeError(
            "frame must be a numpy array (numpy.ndarray) (H, W) grey"
            + (" or (H, W, 3|4) colour" if colour else "")
            + f"; got {type(frame).__name__}"
        )
    if frame.dtype.type not in DTYPES:
        raise TypeError(f"frame dtype must be uint8, uint16, float32 or float64; got {frame.dtype}")
    if not frame.dtype.isnative:
        frame = frame.astype(frame.dtype.newbyteorder("="))
    return frame


def to_grey(
    frame: Any, *, colour: bool = True, check_finite: bool = True, dtype: Any = None
) -> np.ndarray:
    """Validate a frame and return it as a 2-D grey image (values as in the module doc).

    frame: (H, W) grey or, with `colour`, (H, W, 3|4) BGR/BGRA; dtype uint8, uint16,
    float32 or float64 (either byte order); any memory layout.

    Returns, with ``dtype=None`` (the tracker's input): uint8 grey passed through without
    a copy; uint8 colour as rounded uint8 luma; anything else as float32 (same values;
    float64 rounded to float32). With ``dtype=np.uint8`` (for OpenCV consumers): uint8
    (uint16 by round(v / 257) first, then as uint8; floats rounded and clipped to
    [0, 255]).

    Raises TypeError for a non-array or a wrong dtype (bool, complex, int32, object, ...),
    FrameError (a ValueError) for a wrong shape (0-D, 1-D, 4-D, (H, W, 2), colour when
    `colour` is False) or an empty frame, and — unless ``check_finite=False``, for a
    caller that checks only the part it reads — for NaN/inf values or float64 values
    beyond the float32 range.
    """
    frame = _check_array(frame, colour)
    if dtype is not None and np.dtype(dtype) != np.uint8:
        raise ValueError(f"dtype must be None or numpy.uint8; got {dtype!r}")
    if dtype is not None and frame.dtype == np.uint16:
        # round(v / 257): 257 is odd, so (v + 128) // 257 never meets a tie
        frame = ((frame.astype(np.uint32) + 128) // 257).astype(np.uint8)
    if colour and frame.ndim == 3 and frame.shape[2] in (3, 4):
        grey = frame[..., :3].astype(np.float64) @ np.array(LUMA_BGR, dtype=np.float64)
        frame = np.rint(grey).astype(np.uint8) if frame.dtype == np.uint8 else grey
    elif frame.ndim != 2:
        if colour:
            raise FrameError(
                f"frame must be 2-D (H, W) grey or (H, W, 3|4) colour; got shape {frame.shape}"
            )
        hint = " (convert colour frames to grey first)" if frame.ndim == 3 else ""
        raise FrameError(f"frame must be 2-D (H, W) grey; got shape {frame.shape}{hint}")
    if frame.size == 0:
        raise FrameError(f"frame is empty (shape {frame.shape})")
    if frame.dtype != np.uint8:
        if check_finite and not np.isfinite(frame).all():
            raise FrameError("frame contains NaN or infinite values")
        with np.errstate(over="ignore"):
            frame = frame.astype(np.float32)
        if check_finite and not np.isfinite(frame).all():
            raise FrameError(
                "frame values exceed the float32 range (|v| > 3.4e38); scale the intensities"
            )
    if dtype is not None and frame.dtype != np.uint8:
        frame = np.clip(np.rint(frame), 0, 255).astype(np.uint8)
    return frame


__all__ = ["DTYPES", "LUMA_BGR", "to_grey"]
