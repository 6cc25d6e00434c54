"""`affinetrack.grey.to_grey`: the one frame converter and the meaning of its values."""

from __future__ import annotations

import numpy as np
import pytest

from affinetrack.errors import FrameError
from affinetrack.grey import to_grey


def test_tracker_input_keeps_values(rng):
    g8 = rng.integers(0, 256, (20, 30), dtype=np.uint8)
    assert to_grey(g8) is g8  # uint8 grey: no copy
    for a in (g8.astype(np.float64), g8.astype(">f4"), g8.astype(np.uint16)):
        out = to_grey(a)
        assert out.dtype == np.float32
        np.testing.assert_array_equal(out, g8.astype(np.float32))
    np.testing.assert_array_equal(to_grey(g8 / 255.0), (g8 / 255.0).astype(np.float32))


def test_colour_is_bgr_luma(rng):
    bgr = rng.integers(0, 256, (10, 12, 3), dtype=np.uint8)
    want = np.rint(bgr.astype(np.float64) @ [0.114, 0.587, 0.299]).astype(np.uint8)
    np.testing.assert_array_equal(to_grey(bgr), want)
    np.testing.assert_array_equal(to_grey(np.dstack([bgr, bgr[..., :1]])), want)
    with pytest.raises(FrameError, match="2-D"):
        to_grey(bgr, colour=False)


def test_uint8_conversion_for_opencv():
    f = np.array([[-3.0, 0.4, 0.6, 254.5, 300.0]])
    np.testing.assert_array_equal(to_grey(f, dtype=np.uint8), [[0, 0, 1, 254, 255]])
    u16 = np.array([[0, 128, 129, 65535]], dtype=np.uint16)
    np.testing.assert_array_equal(to_grey(u16, dtype=np.uint8), [[0, 0, 1, 255]])
    g8 = np.arange(12, dtype=np.uint8).reshape(3, 4)
    assert to_grey(g8, dtype=np.uint8) is g8
    with pytest.raises(ValueError, match="dtype"):
        to_grey(g8, dtype=np.float32)


@pytest.mark.parametrize(
    "frame, exc, words",
    [
        ([[1, 2]], TypeError, "numpy array"),
        (np.zeros((4, 4), np.int32), TypeError, "dtype"),
        (np.zeros(5, np.uint8), FrameError, "2-D"),
        (np.zeros((0, 4), np.uint8), FrameError, "empty"),
        (np.full((4, 4), np.nan), FrameError, "NaN"),
        (np.full((4, 4), 1e300), FrameError, "float32 range"),
    ],
)
def test_bad_frames(frame, exc, words):
    with pytest.raises(exc, match=words):
        to_grey(frame)


def test_check_finite_off_leaves_it_to_the_caller():
    out = to_grey(np.full((3, 3), np.nan), check_finite=False)
    assert out.dtype == np.float32 and np.isnan(out).all()
