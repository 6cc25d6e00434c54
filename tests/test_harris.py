"""Harris corners: sub-pixel accuracy on rendered corners, parity with independent
implementations (SciPy formula, scikit-image, OpenCV), roi, ordering, and the boundary."""

from __future__ import annotations

import math
import os
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy import ndimage as ndi

from affinetrack.errors import FrameError
from affinetrack.harris import _select, detect_corners, harris_response

DATA = Path(
    os.environ.get("AFFINETRACK_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
)
HOTEL = DATA / "cmu_hotel" / "images" / "hotel.seq0.png"


@pytest.fixture(scope="module")
def hotel() -> np.ndarray:
    if not HOTEL.is_file():
        pytest.skip(f"shared data frame {HOTEL} not found (set AFFINETRACK_DATA)")
    img = cv2.imread(str(HOTEL), cv2.IMREAD_GRAYSCALE)
    assert img is not None and img.shape == (480, 512)
    return img


def textured(seed: int = 0, h: int = 240, w: int = 320, shapes: int = 120) -> np.ndarray:
    """Random anti-aliased rotated rectangles of random grey on grey, plus mild noise."""
    rng = np.random.default_rng(seed)
    img = np.full((h, w), 128, dtype=np.uint8)
    for _ in range(shapes):
        centre = (float(rng.uniform(0, w)), float(rng.uniform(0, h)))
        size = (float(rng.uniform(6, 30)), float(rng.uniform(6, 30)))
        box = cv2.boxPoints((centre, size, float(rng.uniform(0, 180)))).astype(np.int32)
        cv2.fillConvexPoly(img, box, int(rng.integers(0, 256)), lineType=cv2.LINE_AA)
    return np.clip(img + rng.normal(0.0, 2.0, (h, w)), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def synthetic() -> np.ndarray:
    return textured()


# ------------------------------------------------------------------ rendering
# Pixel (i, j) covers [j - 0.5, j + 0.5] x [i - 0.5, i + 0.5]; its centre is (x, y) = (j, i).


def render_x_axis(h: int, w: int, cx: float, cy: float, lo=60.0, hi=190.0) -> np.ndarray:
    """Axis-aligned checkerboard X-junction at (cx, cy), exact area coverage."""
    fx = np.clip(np.arange(w) + 0.5 - cx, 0.0, 1.0)[None, :]  # part of pixel right of cx
    fy = np.clip(np.arange(h) + 0.5 - cy, 0.0, 1.0)[:, None]
    same = fx * fy + (1 - fx) * (1 - fy)  # part in the bottom-right or top-left quadrant
    return (lo + (hi - lo) * same).astype(np.float32)


def render_supersampled(h: int, w: int, value, ss: int = 8) -> np.ndarray:
    """Area average of value(x, y) over each pixel, by ss x ss point samples."""
    o = (np.arange(ss) + 0.5) / ss - 0.5
    ys = np.arange(h)[:, None, None, None] + o[None, None, :, None]
    xs = np.arange(w)[None, :, None, None] + o[None, None, None, :]
    return value(xs, ys).mean(axis=(2, 3)).astype(np.float32)


def render_x_rotated(h: int, w: int, cx: float, cy: float, theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)

    def value(x, y):
        u = (x - cx) * c + (y - cy) * s
        v = -(x - cx) * s + (y - cy) * c
        return np.where(u * v > 0, 190.0, 60.0)

    return render_supersampled(h, w, value)


def render_square(h: int, w: int, x0: float, y0: float, side: float, lo=40.0, hi=200.0):
    """Bright axis-aligned square [x0, x0 + side] x [y0, y0 + side], exact coverage."""
    j, i = np.arange(w), np.arange(h)
    ox = np.clip(np.minimum(j + 0.5, x0 + side) - np.maximum(j - 0.5, x0), 0.0, 1.0)
    oy = np.clip(np.minimum(i + 0.5, y0 + side) - np.maximum(i - 0.5, y0), 0.0, 1.0)
    return (lo + (hi - lo) * oy[:, None] * ox[None, :]).astype(np.float32)


def nearest(points: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each target, the index of and distance to the nearest point."""
    d = np.hypot(points[None, :, 0] - targets[:, None, 0], points[None, :, 1] - targets[:, None, 1])
    return d.argmin(axis=1), d.min(axis=1)


# ------------------------------------------------------------------ accuracy


def _x_junction_errors(rng, n, sigma_i, rotated):
    errors = []
    for _ in range(n):
        cx, cy = 40 + rng.uniform(-0.5, 0.5), 40 + rng.uniform(-0.5, 0.5)
        if rotated:
            theta = math.radians(rng.uniform(15.0, 75.0))
            img = render_x_rotated(81, 81, cx, cy, theta)
        else:
            img = render_x_axis(81, 81, cx, cy)
        xy = detect_corners(img, sigma_i=sigma_i)
        idx, dist = nearest(xy, np.array([[cx, cy]]))
        assert idx[0] == 0, "the junction must be the strongest corner"
        errors.append(dist[0])
    return np.array(errors)


def test_x_junctions_subpixel_within_0p1px():
    """Checkerboard X-junctions (point-symmetric, so Harris has no systematic bias) at
    random sub-pixel positions are found within 0.1 px.

    Measured (seeded, as below): oblique junctions (lines at 15-75 deg to the axes, 8x8
    supersampled) max 0.022 px; axis-aligned (exact coverage) max 0.082 px, both with
    sigma_i = 3. With the default sigma_i = 1.5 (and sigma_d = 1) the response of a sharp
    X-junction is flat-topped over ~1 px and, once the image is blurred by >= 0.5 px,
    splits into four lobes on the diagonals, so the 3-point parabola is off by up to
    ~0.2 px (oblique) / ~0.5 px (axis-aligned); see the next test.
    """
    rng = np.random.default_rng(7)
    oblique = _x_junction_errors(rng, 30, 3.0, rotated=True)
    axis = _x_junction_errors(rng, 30, 3.0, rotated=False)
    assert oblique.max() < 0.1, oblique.max()
    assert axis.max() < 0.1, axis.max()


def test_x_junctions_default_parameters_bounded():
    """Default sigma_i = 1.5: measured max 0.18 px (oblique), 0.47 px (axis-aligned) here;
    a 0-90 deg sweep reaches 0.23 px at 45 deg and 0.62 px within 5 deg of the axes."""
    rng = np.random.default_rng(8)
    oblique = _x_junction_errors(rng, 30, 1.5, rotated=True)
    axis = _x_junction_errors(rng, 30, 1.5, rotated=False)
    assert oblique.max() < 0.3, oblique.max()
    assert axis.max() < 0.6, axis.max()


def test_square_translation_moves_corners_by_the_offset():
    """Translating a rendered square by a sub-pixel offset d moves each corner by d.

    Harris places an L-corner inside the square (measured inward bias 1.15-1.2 px per
    axis with the defaults), but the bias is the same wherever the square sits, so it
    cancels: measured max |moved - d| = 0.081 px over 50 random squares x 4 corners with
    |d| <= 1 px (mean 0.045 px; 0.095 px max over 200 other squares). Absolute per-axis
    error: measured 1.11-1.22 px, asserted < 1.5 px and always inward.
    """
    rng = np.random.default_rng(11)
    side = 20.0
    worst_shift, worst_abs = 0.0, 0.0
    for _ in range(50):
        x0, y0 = 20 + rng.uniform(0, 1), 20 + rng.uniform(0, 1)
        d = rng.uniform(-1.0, 1.0, 2)
        a = detect_corners(render_square(64, 64, x0, y0, side))
        b = detect_corners(render_square(64, 64, x0 + d[0], y0 + d[1], side))
        assert len(a) == 4 and len(b) == 4
        idx, dist = nearest(b, a + d)
        assert len(set(idx.tolist())) == 4
        worst_shift = max(worst_shift, float(np.abs(b[idx] - a - d).max()))
        truth = np.array([[x0, y0], [x0 + side, y0], [x0, y0 + side], [x0 + side, y0 + side]])
        ti, _ = nearest(a, truth)
        err = a[ti] - truth
        inward = np.sign(np.array([x0 + side / 2, y0 + side / 2]) - truth)
        assert (err * inward > 0).all(), "Harris bias on an L-corner points into the square"
        worst_abs = max(worst_abs, float(np.abs(err).max()))
    assert worst_shift < 0.1, worst_shift
    assert worst_abs < 1.5, worst_abs


# ------------------------------------------------------------------ parity


def reference_response(img, sigma_d=1.0, sigma_i=1.5, kappa=0.04) -> np.ndarray:
    """The same definition, written out with scipy.ndimage in float64."""
    f = img.astype(np.float64)
    rd, ri = math.ceil(3 * sigma_d), math.ceil(3 * sigma_i)
    ix = ndi.gaussian_filter(f, sigma_d, order=(0, 1), mode="mirror", radius=rd)
    iy = ndi.gaussian_filter(f, sigma_d, order=(1, 0), mode="mirror", radius=rd)
    sxx = ndi.gaussian_filter(ix * ix, sigma_i, mode="mirror", radius=ri)
    syy = ndi.gaussian_filter(iy * iy, sigma_i, mode="mirror", radius=ri)
    sxy = ndi.gaussian_filter(ix * iy, sigma_i, mode="mirror", radius=ri)
    return sxx * syy - sxy**2 - kappa * (sxx + syy) ** 2


def reference_corners(img, k=100, md=3, border=6, rel=0.01) -> np.ndarray:
    """NMS, threshold, ordering and parabola refinement on the SciPy response, in NumPy."""
    r = reference_response(img)
    h, w = r.shape
    eligible = np.zeros_like(r, dtype=bool)
    eligible[border : h - border, border : w - border] = True
    peak = r == ndi.maximum_filter(r, size=2 * md + 1, mode="constant", cval=-np.inf)
    peak &= eligible & (r > 0) & (r >= rel * r[eligible].max())
    ys, xs = np.nonzero(peak)
    order = np.lexsort((xs, ys, -r[ys, xs]))[:k]
    ys, xs = ys[order], xs[order]

    def offset(lo, c, hi):
        return np.clip(0.5 * (lo - hi) / (lo - 2 * c + hi), -0.5, 0.5)

    return np.stack(
        [
            xs + offset(r[ys, xs - 1], r[ys, xs], r[ys, xs + 1]),
            ys + offset(r[ys - 1, xs], r[ys, xs], r[ys + 1, xs]),
        ],
        axis=1,
    )


@pytest.mark.parametrize("which", ["hotel", "synthetic"])
def test_response_matches_scipy_formula(which, request):
    """Our float32 response vs the float64 SciPy formula over the whole frame, borders
    included (both mirror the edge): measured max error <= 7.3e-7 of max |R| (three
    parameter sets, both images); asserted 1e-5."""
    img = request.getfixturevalue(which)
    ref = reference_response(img)
    got = harris_response(img)
    assert got.dtype == np.float32 and got.shape == img.shape
    assert np.abs(got - ref).max() <= 1e-5 * np.abs(ref).max()
    for sd, si, kappa in [(1.5, 2.0, 0.06), (0.8, 1.2, 0.0)]:
        ref = reference_response(img, sd, si, kappa)
        got = harris_response(img, sigma_d=sd, sigma_i=si, kappa=kappa)
        assert np.abs(got - ref).max() <= 1e-5 * np.abs(ref).max()


@pytest.mark.parametrize("which", ["hotel", "synthetic"])
def test_corners_match_numpy_reference_pipeline(which, request):
    """Same peaks, order and refined positions as the NumPy/SciPy reference pipeline:
    measured 100 of 100 identical (max position difference 2.4e-6 px); asserted 98."""
    img = request.getfixturevalue(which)
    ours = detect_corners(img, max_corners=100, min_distance=3, rel_threshold=0.01)
    ref = reference_corners(img, k=100, md=3, rel=0.01)
    assert ours.shape == ref.shape == (100, 2)
    close = np.abs(ours - ref).max(axis=1) < 1e-3
    assert close.mean() >= 0.98, close.mean()


def _skimage_peaks(img, num_peaks=np.inf):
    """scikit-image Harris set up like ours: Sobel derivatives on an image pre-smoothed by
    sqrt(sigma_d^2 - 0.5) (Sobel's cross smoothing has variance 0.5, so the total is
    ~sigma_d), Gaussian sigma_i = 1.5, k = 0.04, same NMS window, threshold and border."""
    from skimage.feature import corner_harris, corner_peaks

    smooth = ndi.gaussian_filter(img.astype(np.float64), math.sqrt(0.5), mode="mirror")
    resp = corner_harris(smooth, method="k", k=0.04, sigma=1.5)
    rc = corner_peaks(
        resp, min_distance=3, threshold_rel=0.01, exclude_border=6, num_peaks=num_peaks
    )
    return rc[:, ::-1].astype(np.float64)  # (x, y)


@pytest.mark.parametrize("which", ["hotel", "synthetic"])
def test_agrees_with_skimage(which, request):
    """Measured: 98 % (hotel) / 99 % (synthetic) of our top-100 corners have a scikit-image
    peak within 1 px, and 98 % / 100 % of scikit-image's top-100 peaks have one of our
    corners within 1.5 px; asserted 95 %."""
    img = request.getfixturevalue(which)
    ours = detect_corners(img, max_corners=100)
    _, dist = nearest(_skimage_peaks(img), ours)
    assert (dist <= 1.0).mean() >= 0.95, (dist <= 1.0).mean()
    theirs = _skimage_peaks(img, num_peaks=100)
    _, dist = nearest(detect_corners(img, max_corners=100_000), theirs)
    assert (dist <= 1.5).mean() >= 0.95, (dist <= 1.5).mean()


@pytest.mark.parametrize("which", ["hotel", "synthetic"])
def test_agrees_with_opencv_corner_harris(which, request):
    """cv2.cornerHarris (3x3 Sobel, 5x5 box window, k = 0.04) is a different smoothing of
    the same tensor: measured 95 % (hotel) / 93 % (synthetic) of our top-100 have an
    OpenCV peak (same NMS and threshold) within 1.5 px (87 % / 89 % within 1 px);
    asserted 90 % within 1.5 px."""
    img = request.getfixturevalue(which)
    ours = detect_corners(img, max_corners=100)
    resp = cv2.cornerHarris(img.astype(np.float32), 5, 3, 0.04)
    peak = resp == ndi.maximum_filter(resp, size=7, mode="constant", cval=-np.inf)
    peak &= resp >= 0.01 * resp.max()
    peak[:6], peak[-6:], peak[:, :6], peak[:, -6:] = False, False, False, False
    ys, xs = np.nonzero(peak)
    _, dist = nearest(np.stack([xs, ys], axis=1).astype(float), ours)
    assert (dist <= 1.5).mean() >= 0.90, (dist <= 1.5).mean()


# ------------------------------------------------------------------ dtypes, layout


def test_dtypes_agree(synthetic):
    base = detect_corners(synthetic)
    for img in (synthetic.astype(np.float32), synthetic.astype(np.float64)):
        np.testing.assert_allclose(detect_corners(img), base, atol=1e-4)
    deep = synthetic.astype(np.uint16) * 257
    np.testing.assert_allclose(detect_corners(deep), base, atol=1e-3)


def test_layout_and_input_untouched(synthetic):
    base = detect_corners(synthetic)
    fortran = np.asfortranarray(synthetic)
    np.testing.assert_array_equal(detect_corners(fortran), base)
    big = np.zeros((synthetic.shape[0] * 2, synthetic.shape[1] * 2), dtype=np.uint8)
    big[::2, ::2] = synthetic
    np.testing.assert_array_equal(detect_corners(big[::2, ::2]), base)
    flipped = np.ascontiguousarray(synthetic[::-1])[::-1]
    np.testing.assert_array_equal(detect_corners(flipped), base)
    before = synthetic.copy()
    detect_corners(synthetic, roi=(10, 10, 200, 150))
    np.testing.assert_array_equal(synthetic, before)


def test_output_contract(synthetic):
    xy, resp = detect_corners(synthetic, return_response=True)
    assert xy.dtype == np.float64 and xy.shape == (len(resp), 2) and xy.flags.c_contiguous
    assert resp.dtype == np.float64 and resp.ndim == 1
    assert (resp > 0).all() and (np.diff(resp) <= 0).all()
    assert resp[-1] >= 0.01 * resp[0]
    h, w = synthetic.shape
    b = 6
    assert (xy[:, 0] >= b - 0.5).all() and (xy[:, 0] <= w - 1 - b + 0.5).all()
    assert (xy[:, 1] >= b - 0.5).all() and (xy[:, 1] <= h - 1 - b + 0.5).all()
    # A 9x9 patch around the nearest pixel of every corner fits in the frame.
    c = np.rint(xy).astype(int)
    assert (c >= 4).all() and (c[:, 0] <= w - 5).all() and (c[:, 1] <= h - 5).all()
    # Pairwise separation: distinct NMS maxima are more than min_distance apart (Chebyshev,
    # integer peaks), so refined positions are more than min_distance - 1 apart.
    cheb = np.abs(xy[:, None, :] - xy[None, :, :]).max(axis=2)
    np.fill_diagonal(cheb, np.inf)
    assert cheb.min() > 2.0


# ------------------------------------------------------------------ selection


def test_max_corners_respected_and_prefix_stable(hotel):
    full = detect_corners(hotel, max_corners=300)
    assert len(full) == 300
    for k in (1, 10, 57):
        got = detect_corners(hotel, max_corners=k)
        assert len(got) == k
        np.testing.assert_array_equal(got, full[:k])
    assert len(detect_corners(hotel, max_corners=100_000)) > 300


def test_ordering_deterministic_with_exact_ties():
    """Identical squares give identical responses; ties come out in (y, x) order."""
    img = np.full((120, 160), 30, dtype=np.uint8)
    for y, x in [(60, 90), (20, 20), (20, 90), (60, 20)]:
        img[y : y + 16, x : x + 16] = 220
    xy, resp = detect_corners(img, return_response=True)
    assert len(xy) == 16
    again_xy, again_resp = detect_corners(img.copy(), return_response=True)
    np.testing.assert_array_equal(xy, again_xy)
    np.testing.assert_array_equal(resp, again_resp)
    ties = 0
    for i in range(len(resp) - 1):
        assert resp[i] >= resp[i + 1]
        if resp[i] == resp[i + 1]:
            ties += 1
            assert (xy[i, 1], xy[i, 0]) < (xy[i + 1, 1], xy[i + 1, 0])
    assert ties >= 8, "identical squares should produce exactly equal responses"


def test_select_tie_rule():
    ys = np.array([5, 5, 30, 30, 40])
    xs = np.array([5, 6, 10, 50, 1])
    vals = np.array([1.0, 1.0, 0.5, 0.5, 0.7], dtype=np.float32)
    # (5, 6) is an equal maximum 1 px from (5, 5): the same plateau, counted once.
    assert _select(vals, ys, xs, 10, 3).tolist() == [0, 4, 2, 3]
    assert _select(vals, ys, xs, 2, 3).tolist() == [0, 4]  # refilled after the drop
    assert _select(vals, ys, xs, 10, 0).tolist() == [0, 1, 4, 2, 3]


def test_half_pixel_x_junction_gives_one_corner_between_pixels():
    """A junction at (40.5, 40.5) makes a 2x2 plateau of equal maxima: one corner there."""
    xy = detect_corners(render_x_axis(81, 81, 40.5, 40.5))
    _, dist = nearest(xy, np.array([[40.5, 40.5]]))
    assert dist[0] < 0.05
    near = np.hypot(xy[:, 0] - 40.5, xy[:, 1] - 40.5) < 3
    assert near.sum() == 1


@pytest.mark.parametrize("value", [0, 77, 255])
def test_blank_frame_gives_empty_result(value):
    img = np.full((48, 64), value, dtype=np.uint8)
    xy = detect_corners(img)
    assert xy.shape == (0, 2) and xy.dtype == np.float64
    xy, resp = detect_corners(img.astype(np.float32), return_response=True)
    assert xy.shape == (0, 2) and resp.shape == (0,) and resp.dtype == np.float64


def test_rel_threshold_zero_keeps_only_positive_peaks(synthetic):
    xy, resp = detect_corners(
        synthetic, rel_threshold=0.0, max_corners=100_000, return_response=True
    )
    assert (resp > 0).all()
    assert len(xy) > len(detect_corners(synthetic, max_corners=100_000))


# ------------------------------------------------------------------ roi


def test_roi_equals_full_frame_restricted(hotel):
    full, full_r = detect_corners(
        hotel, max_corners=100_000, rel_threshold=0.0, return_response=True
    )
    for roi in [(100, 80, 260, 200), (0, 0, 90, 70), (400, 380, 512, 480), (-20, 50, 30.2, 90)]:
        xy, r = detect_corners(
            hotel, max_corners=100_000, rel_threshold=0.0, roi=roi, return_response=True
        )
        x0, y0, x1, y1 = (max(0, math.ceil(v)) for v in roi)
        peak = np.rint(full).astype(int)  # refined positions stay within 0.5 px of the peak
        inside = (peak[:, 0] >= x0) & (peak[:, 0] < x1) & (peak[:, 1] >= y0) & (peak[:, 1] < y1)
        assert len(xy) == inside.sum() > 0
        np.testing.assert_allclose(xy, full[inside], atol=1e-4)
        np.testing.assert_allclose(r, full_r[inside], rtol=1e-5)


def test_roi_threshold_is_relative_to_roi_maximum(hotel):
    roi = (100, 80, 260, 200)
    allin, r_all = detect_corners(
        hotel, roi=roi, rel_threshold=0.0, max_corners=10_000, return_response=True
    )
    xy, r = detect_corners(
        hotel, roi=roi, rel_threshold=0.5, max_corners=10_000, return_response=True
    )
    keep = r_all >= np.float32(0.5 * r_all.max())
    np.testing.assert_array_equal(xy, allin[keep])


def test_roi_only_reads_roi_plus_margin(hotel):
    """NaN beyond the roi's filter margin (3 + 5 + 3 = 11 px) does not matter; inside it does."""
    img = hotel.astype(np.float32)
    roi = (200, 150, 300, 250)
    expected = detect_corners(img, roi=roi)
    poisoned = np.full_like(img, np.nan)
    poisoned[150 - 11 : 250 + 11, 200 - 11 : 300 + 11] = img[
        150 - 11 : 250 + 11, 200 - 11 : 300 + 11
    ]
    np.testing.assert_array_equal(detect_corners(poisoned, roi=roi), expected)
    poisoned[145, 250] = np.nan  # inside the margin
    with pytest.raises(FrameError, match="NaN"):
        detect_corners(poisoned, roi=roi)


def test_roi_corners_inside_and_border_band(synthetic):
    xy = detect_corners(synthetic, roi=(50, 40, 120, 100))
    assert len(xy) > 0
    assert (xy[:, 0] >= 49.5).all() and (xy[:, 0] <= 119.5).all()
    assert (xy[:, 1] >= 39.5).all() and (xy[:, 1] <= 99.5).all()
    assert detect_corners(synthetic, roi=(0, 0, 6, 6)).shape == (0, 2)  # all within border


@pytest.mark.parametrize(
    "roi",
    [(10, 10, 5, 20), (10, 10, 10, 20), (1000, 0, 2000, 50), (-50, -50, -1, -1), (1, 2, 3), "abcd"],
)
def test_bad_roi_raises(synthetic, roi):
    with pytest.raises(ValueError, match="roi"):
        detect_corners(synthetic, roi=roi)


def test_nan_roi_raises(synthetic):
    with pytest.raises(ValueError, match="finite"):
        detect_corners(synthetic, roi=(0, 0, np.nan, 10))


# ------------------------------------------------------------------ bad input


@pytest.mark.parametrize(
    ("frame", "exc", "match"),
    [
        ([[1, 2], [3, 4]], TypeError, "ndarray"),
        (np.zeros((40, 40), dtype=np.int64), TypeError, "dtype"),
        (np.zeros((40, 40), dtype=bool), TypeError, "dtype"),
        (np.zeros((40, 40, 3), dtype=np.uint8), FrameError, "2-D"),
        (np.zeros(40, dtype=np.uint8), FrameError, "2-D"),
        (np.zeros((0, 40), dtype=np.uint8), FrameError, "empty"),
        (np.zeros((12, 40), dtype=np.uint8), FrameError, "too small"),
        (np.full((40, 40), np.inf, dtype=np.float32), FrameError, "NaN or infinity"),
        (np.full((40, 40), 1e300, dtype=np.float64), FrameError, "NaN or infinity"),
    ],
)
def test_bad_frames_raise(frame, exc, match):
    with pytest.raises(exc, match=match):
        detect_corners(frame)


@pytest.mark.parametrize(
    ("kwargs", "exc"),
    [
        ({"max_corners": 0}, ValueError),
        ({"max_corners": 2.0}, TypeError),
        ({"max_corners": True}, TypeError),
        ({"sigma_d": 0.0}, ValueError),
        ({"sigma_i": -1.0}, ValueError),
        ({"sigma_i": float("nan")}, ValueError),
        ({"kappa": 0.25}, ValueError),
        ({"kappa": -0.01}, ValueError),
        ({"rel_threshold": 1.5}, ValueError),
        ({"min_distance": 0}, ValueError),
        ({"border": 0}, ValueError),
        ({"sigma_d": "1"}, TypeError),
        ({"return_response": 1}, TypeError),
    ],
)
def test_bad_parameters_raise(synthetic, kwargs, exc):
    with pytest.raises(exc, match=next(iter(kwargs))):
        detect_corners(synthetic, **kwargs)


def test_frame_error_is_a_value_error():
    with pytest.raises(ValueError):
        detect_corners(np.zeros((3, 3), dtype=np.uint8))


# ------------------------------------------------------------------ threads


def test_concurrent_calls_match_serial():
    """Scratch buffers are per thread: concurrent calls on different frames do not mix."""
    images = [textured(seed) for seed in range(4)]
    expected = [detect_corners(img) for img in images]
    results: dict[int, list[np.ndarray]] = {}

    def work(i: int) -> None:
        results[i] = [detect_corners(images[i]) for _ in range(20)]

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
        assert not t.is_alive(), "hanging means a deadlock"
    for i, runs in results.items():
        for got in runs:
            np.testing.assert_array_equal(got, expected[i])


@pytest.mark.parametrize("threads", [2, 3, 4])
def test_the_response_in_bands_is_bit_for_bit_the_one_band_response(threads, monkeypatch):
    """With OpenCV's threads at 2 or more, detect_corners filters a crop of at least two
    `_MIN_BAND_ROWS` rows in horizontal bands, one per thread (harris.py
    `_response_banded`). Each band reads the filters' reach of rows around it, so the
    corners and responses must equal those of one band exactly: checked on textured frames
    of 480 x 320 (tall enough for 2 bands at the default minimum) and, with the minimum
    lowered to 40 rows so that 3 and 4 bands fit, of 240 x 320 and with rois whose crops
    start and end inside the frame (the bands' edges then fall on no image edge). With the
    reach one row short (harris.py's `reach` less 1, tried 2026-12-25) all three cases
    fail."""
    import affinetrack.harris as H

    before = cv2.getNumThreads()
    frames = [textured(seed, h=480) for seed in range(3)] + [textured(seed) for seed in (3, 4)]
    rois = [None, (10, 37, 300, 229), (0, 0, 160, 240)]
    try:
        cv2.setNumThreads(1)
        want = [[detect_corners(f, roi=r, return_response=True) for r in rois] for f in frames]
        cv2.setNumThreads(threads)
        if threads > 2:
            monkeypatch.setattr(H, "_MIN_BAND_ROWS", 40)
        calls = []
        real = H._band_pool
        monkeypatch.setattr(
            H, "_band_pool", lambda n, fn, spans: calls.append(n) or real(n, fn, spans)
        )
        for f, per in zip(frames, want, strict=True):
            for r, (xy, resp) in zip(rois, per, strict=True):
                got_xy, got_resp = detect_corners(f, roi=r, return_response=True)
                np.testing.assert_array_equal(got_xy, xy)
                np.testing.assert_array_equal(got_resp, resp)
        assert calls, "no frame was split into bands"
    finally:
        cv2.setNumThreads(before)


def test_one_opencv_thread_filters_in_one_band(monkeypatch):
    """cv2.setNumThreads(1) (the batch runner's workers) keeps the response in the calling
    thread: no band pool is asked for."""
    import affinetrack.harris as H

    before = cv2.getNumThreads()
    calls = []
    monkeypatch.setattr(H, "_band_pool", lambda n, fn, spans: calls.append(n))
    try:
        cv2.setNumThreads(1)
        detect_corners(textured(0, h=480))
    finally:
        cv2.setNumThreads(before)
    assert calls == []
