"""Parity and boundary tests of the Rust core pieces (affinetrack._core).

Each numeric piece is compared with an independent implementation it names:
the Kalman filter with filterpy's KalmanFilter, patch NCC with OpenCV's
matchTemplate(TM_CCOEFF_NORMED), the factorisation with numpy.linalg.svd, the basis
least squares with numpy.linalg.lstsq, the structure solve with numpy.linalg.solve.
The boundary tests check dtype/shape validation messages, memory orders, that inputs
are not mutated, the exception hierarchy, and that a Rust panic arrives as
AffineTrackError with the interpreter still alive.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

core = pytest.importorskip("affinetrack._core", reason="Rust extension not built")


def value_error(message: str):
    """pytest.raises(ValueError) whose message contains `message` literally."""
    return pytest.raises(ValueError, match=re.escape(message))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20240607)


# ─── kalman ──────────────────────────────────────────────────────────────────


def _filterpy_filter(x0: np.ndarray, p0: np.ndarray, q: float, r: float):
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=4, dim_z=2, dim_u=2)
    kf.F = np.array([[1, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
    kf.H = np.array([[1, 0, 0, 0], [0, 1, 0, 0]], dtype=float)
    # x' = F x − (u, 0, 0): B = −[I₂; 0]
    kf.B = -np.vstack([np.eye(2), np.zeros((2, 2))])
    kf.Q = core.process_noise(q)
    kf.R = r * np.eye(2)
    kf.x = x0.reshape(4, 1).copy()
    kf.P = p0.copy()
    return kf


def test_process_noise_matches_filterpy_white_noise():
    from filterpy.common import Q_discrete_white_noise

    q = 1.7
    want = Q_discrete_white_noise(dim=2, dt=1.0, var=q * q, block_size=2, order_by_dim=False)
    np.testing.assert_allclose(core.process_noise(q), want, rtol=1e-15, atol=0)


def test_kalman_matches_filterpy_over_a_random_sequence(rng):
    q, r = 0.8, 2.25
    x, p = core.kalman_init_from_two(np.array([100.0, 50.0]), np.array([102.0, 49.0]), r)
    kf = _filterpy_filter(x, p, q, r)
    for k in range(300):
        u = rng.normal(0, 2, 2)
        x, p = core.kalman_predict(x, p, q, u)
        kf.predict(u=u.reshape(2, 1))
        np.testing.assert_allclose(x, kf.x.ravel(), rtol=0, atol=1e-10)
        np.testing.assert_allclose(p, kf.P, rtol=0, atol=1e-10)
        if k % 7 == 3:
            continue  # missed detection: predict only
        z = kf.x[:2, 0] + rng.normal(0, 1.5, 2)
        x, p = core.kalman_update(x, p, z, r)
        kf.update(z.reshape(2, 1))
        np.testing.assert_allclose(x, kf.x.ravel(), rtol=0, atol=1e-10)
        np.testing.assert_allclose(p, kf.P, rtol=0, atol=1e-10)
        assert np.array_equal(p, p.T)
        np.linalg.cholesky(p)


def test_kalman_mahalanobis_and_init():
    x, p = core.kalman_init_from_two(
        np.array([1.0, 2.0]), np.array([4.0, 6.0]), 2.0, np.array([0.5, -1.0])
    )
    np.testing.assert_array_equal(x, [4.0, 6.0, 3.5, 3.0])
    np.testing.assert_array_equal(p, [[2, 0, 2, 0], [0, 2, 0, 2], [2, 0, 4, 0], [0, 2, 0, 4]])
    z = np.array([5.0, 4.0])
    s = p[:2, :2] + 1.0 * np.eye(2)
    d = z - x[:2]
    assert core.kalman_mahalanobis2(x, p, z, 1.0) == pytest.approx(
        d @ np.linalg.solve(s, d), rel=1e-14
    )
    assert core.kalman_mahalanobis2(x, -10 * np.eye(4), z, 1.0) is None


def test_kalman_inputs_are_not_mutated_and_any_order_works():
    x = np.array([1.0, 2.0, 3.0, 4.0])
    p = np.asfortranarray(np.diag([1.0, 2.0, 3.0, 4.0]) + 0.1)
    x0, p0 = x.copy(), p.copy()
    xa, pa = core.kalman_predict(x, p, 1.0, np.array([0.0, 0.0]))
    xb, pb = core.kalman_predict(x, np.ascontiguousarray(p), 1.0)
    np.testing.assert_array_equal(x, x0)
    np.testing.assert_array_equal(p, p0)
    np.testing.assert_array_equal(xa, xb)
    np.testing.assert_array_equal(pa, pb)


def test_kalman_bad_inputs():
    x, p = np.zeros(4), np.eye(4)
    with value_error("x must be a 1-D float64 array of shape (4,); got float32 with shape (4,)"):
        core.kalman_predict(x.astype(np.float32), p, 1.0)
    with value_error("P must be a 2-D float64 array of shape (4, 4); got float64 with shape (4,)"):
        core.kalman_update(x, np.zeros(4), np.zeros(2), 1.0)
    with value_error("z must be a 1-D float64 array of shape (2,); got list"):
        core.kalman_update(x, p, [1.0, 2.0], 1.0)
    with pytest.raises(ValueError, match="finite"):
        core.kalman_update(x, p, np.array([np.nan, 0.0]), 1.0)
    with pytest.raises(ValueError, match="measurement variance r must be positive"):
        core.kalman_update(x, p, np.zeros(2), 0.0)
    with pytest.raises(ValueError, match="q must be"):
        core.kalman_predict(x, p, -1.0)
    with pytest.raises(core.NumericalError, match="not positive definite"):
        core.kalman_update(x, -10 * np.eye(4), np.zeros(2), 1.0)


# ─── patch ───────────────────────────────────────────────────────────────────


def _direct_patch(img: np.ndarray, x: float, y: float, half: int) -> np.ndarray | None:
    """The documented formula with NumPy: round, clamp (replicate), zero mean, unit norm."""
    cx, cy = int(np.floor(x + 0.5)), int(np.floor(y + 0.5))
    rows = np.clip(np.arange(cy - half, cy + half + 1), 0, img.shape[0] - 1)
    cols = np.clip(np.arange(cx - half, cx + half + 1), 0, img.shape[1] - 1)
    p = img[np.ix_(rows, cols)].astype(np.float64).ravel()
    p = p - p.mean()
    ss = float(p @ p)
    if ss <= 1e-12 * p.size:
        return None
    return p / np.sqrt(ss)


@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
def test_extract_patch_matches_direct_formula(rng, dtype):
    img = rng.integers(0, 256, (60, 80)).astype(dtype)
    for x, y in [(10.2, 20.7), (0.0, 0.0), (79.4, 59.6), (-5.0, 30.0), (40.5, 12.5), (80.0, 3.0)]:
        got = core.extract_patch(img, x, y, 4)
        want = _direct_patch(img, x, y, 4)
        assert got is not None and want is not None
        assert got.shape == (81,) and got.dtype == np.float64
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)
    # Far outside a corner every sample is the corner pixel: flat, None in both.
    assert core.extract_patch(img, 200.0, -9.0, 4) is None
    assert _direct_patch(img, 200.0, -9.0, 4) is None


def test_extract_patch_any_strides_without_copy_semantics(rng):
    big = rng.integers(0, 256, (90, 70), dtype=np.uint8)
    for view in (np.asfortranarray(big), big[::2, ::-1], big[5:60:3, 10:50]):
        a = core.extract_patch(view, 7.3, 9.6, 3)
        b = core.extract_patch(np.ascontiguousarray(view), 7.3, 9.6, 3)
        np.testing.assert_array_equal(a, b)


def test_extract_patch_flat_and_bad_inputs():
    assert core.extract_patch(np.full((20, 20), 9, np.uint8), 10.0, 10.0, 4) is None
    with value_error(
        "frame must be a 2-D uint8 or float32 array of shape (H, W); got float64 with shape (5, 5)"
    ):
        core.extract_patch(np.zeros((5, 5)), 1.0, 1.0, 1)
    with value_error("got uint8 with shape (5, 5, 3)"):
        core.extract_patch(np.zeros((5, 5, 3), np.uint8), 1.0, 1.0, 1)
    with pytest.raises(ValueError, match="x must be finite"):
        core.extract_patch(np.zeros((5, 5), np.uint8), np.nan, 1.0, 1)
    with pytest.raises(ValueError, match="half must be at most"):
        core.extract_patch(np.zeros((5, 5), np.uint8), 1.0, 1.0, 5000)


def test_ncc_matches_opencv_match_template(rng):
    cv2 = pytest.importorskip("cv2")
    half, side = 4, 9
    img = rng.integers(0, 256, (120, 160), dtype=np.uint8)
    for _ in range(20):
        tx, ty = rng.integers(10, 150), rng.integers(10, 110)
        sx, sy = rng.integers(20, 140), rng.integers(20, 100)
        templ = img[ty - half : ty + half + 1, tx - half : tx + half + 1]
        # Search window of 9×9 candidate centres around (sx, sy).
        win = img[sy - 2 * half : sy + 2 * half + 1, sx - 2 * half : sx + 2 * half + 1]
        scores = cv2.matchTemplate(win, templ, cv2.TM_CCOEFF_NORMED)
        assert scores.shape == (side, side)
        a = core.extract_patch(img, float(tx), float(ty), half)
        for j in range(side):
            for i in range(side):
                b = core.extract_patch(img, float(sx - half + i), float(sy - half + j), half)
                np.testing.assert_allclose(core.ncc(a, b), scores[j, i], rtol=0, atol=1e-6)
    assert core.ncc(a, a) == pytest.approx(1.0, abs=1e-14)


def test_ncc_is_a_plain_dot_product(rng):
    a, b = rng.normal(size=81), rng.normal(size=81)
    assert core.ncc(a, b) == pytest.approx(float(np.dot(a, b)), rel=1e-13)
    with pytest.raises(ValueError, match="same length"):
        core.ncc(a, b[:80])
    with value_error("a must be a 1-D float64 array of shape (n,); got float64 with shape (9, 9)"):
        core.ncc(a.reshape(9, 9), b)


# ─── factor ──────────────────────────────────────────────────────────────────


def _reference_factorize(w: np.ndarray, ratio: float):
    """The NumPy reference (affinetrack.reference.factorize, on numpy.linalg.svd)."""
    from affinetrack.reference import factorize

    return factorize(w, ratio)


def _affine_scene(rng, frames: int, pts: np.ndarray, noise: float) -> np.ndarray:
    rows = []
    for _ in range(frames):
        a = rng.normal(0, 1, (2, 3))
        t = rng.uniform(100, 500, 2)
        rows.append(a @ pts.T + t[:, None])
    w = np.vstack(rows)
    return w + rng.normal(0, noise, w.shape)


@pytest.mark.parametrize(
    ("frames", "npts", "planar"), [(5, 50, False), (8, 12, False), (6, 30, True), (2, 4, False)]
)
def test_factorize_matches_numpy_svd(rng, frames, npts, planar):
    pts = rng.normal(0, 30, (npts, 3))
    if planar:
        pts[:, 2] = 0.0
    w = _affine_scene(rng, frames, pts, noise=0.2)
    got = core.factorize(w, 3.0)
    want = _reference_factorize(w, 3.0)
    assert got["rank"] == want["rank"] == (2 if planar else 3)
    scale = np.abs(w).max()
    for key in ("singular_values", "motion", "structure", "centroid"):
        assert got[key].shape == want[key].shape, key
        np.testing.assert_allclose(got[key], want[key], rtol=1e-9, atol=1e-9 * scale, err_msg=key)
    assert got["residual_rms"] == pytest.approx(want["residual_rms"], rel=1e-9)
    recon = got["motion"] @ got["structure"].T + got["centroid"][:, None]
    assert np.sqrt(np.mean((recon - w) ** 2)) == pytest.approx(got["residual_rms"], rel=1e-6)


def test_factorize_memory_order_and_errors(rng):
    w = _affine_scene(rng, 4, rng.normal(0, 30, (10, 3)), noise=0.1)
    w0 = w.copy()
    a = core.factorize(w)
    b = core.factorize(np.asfortranarray(w))
    np.testing.assert_array_equal(w, w0)
    for key in ("motion", "structure", "singular_values"):
        np.testing.assert_array_equal(a[key], b[key])
    with value_error("W must be a 2-D float64 array of shape (2F, P); got float32 with shape (3,)"):
        core.factorize(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="2F ≥ 4 even and P ≥ 4"):
        core.factorize(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="finite"):
        bad = w.copy()
        bad[1, 2] = np.inf
        core.factorize(bad)
    with pytest.raises(ValueError, match="degenerate_ratio"):
        core.factorize(w, 0.5)
    line = np.outer(np.arange(1.0, 5.0), np.arange(6.0))
    with pytest.raises(core.DegenerateError, match="collinear"):
        core.factorize(line)


# ─── lstsq ───────────────────────────────────────────────────────────────────


@pytest.mark.parametrize(("n", "rank"), [(5, 3), (17, 3), (50, 3), (4, 2), (30, 2)])
def test_fit_basis_matches_numpy_lstsq(rng, n, rank):
    s = rng.normal(0, 1, (n, 3))
    h_true = np.array([[30.0, -4.0, 12.0, 320.0], [5.0, 25.0, -8.0, 240.0]])
    if rank == 2:
        h_true[:, 2] = 0.0
    xy = np.column_stack([s, np.ones(n)]) @ h_true.T + rng.normal(0, 0.5, (n, 2))
    cols = [0, 1, 2, 3] if rank == 3 else [0, 1, 3]
    a = np.column_stack([s, np.ones(n)])[:, cols]
    sol, *_ = np.linalg.lstsq(a, xy, rcond=None)
    want_h = np.zeros((2, 4))
    want_h[:, cols] = sol.T
    want_cov = np.zeros((4, 4))
    want_cov[np.ix_(cols, cols)] = np.linalg.inv(a.T @ a)
    rss = float(np.sum((xy - a @ sol) ** 2))
    got = core.fit_basis(s, xy, rank)
    np.testing.assert_allclose(got["h"], want_h, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got["cov"], want_cov, rtol=1e-9, atol=1e-12)
    if n > len(cols):
        assert got["sigma2"] == pytest.approx(rss / (2 * (n - len(cols))), rel=1e-6)
    assert got["rms"] == pytest.approx(np.sqrt(rss / n), rel=1e-6, abs=1e-12)


def test_fit_basis_degenerate_and_bad_inputs(rng):
    s = rng.normal(0, 1, (4, 3))
    xy = rng.normal(0, 1, (4, 2))
    with pytest.raises(core.DegenerateError, match="at least 5 corners"):
        core.fit_basis(s, xy, 3)
    planar = rng.normal(0, 1, (10, 3))
    planar[:, 2] = 0.0
    with pytest.raises(core.DegenerateError, match="ill-conditioned"):
        core.fit_basis(planar, rng.normal(0, 1, (10, 2)), 3)
    with pytest.raises(ValueError, match="same number of rows"):
        core.fit_basis(rng.normal(0, 1, (6, 3)), rng.normal(0, 1, (5, 2)))
    with value_error(
        "structure must be a 2-D float64 array of shape (N, 3); got float64 with shape (6, 2)"
    ):
        core.fit_basis(rng.normal(0, 1, (6, 2)), rng.normal(0, 1, (6, 2)))
    with pytest.raises(ValueError, match="rank must be 2 or 3"):
        core.fit_basis(s, xy, 4)


def test_prediction_cov_formula(rng):
    s = rng.normal(0, 1, (20, 3))
    xy = rng.normal(0, 1, (20, 2)) + 100
    fit = core.fit_basis(s, xy, 3)
    q = rng.normal(0, 1, 3)
    m = rng.normal(0, 0.1, (3, 3))
    s_cov = m @ m.T + 1e-3 * np.eye(3)
    a = np.append(q, 1.0)
    b = fit["h"][:, :3]
    want = fit["sigma2"] * (a @ fit["cov"] @ a) * np.eye(2) + b @ s_cov @ b.T + 2.0 * np.eye(2)
    got = core.prediction_cov(fit["h"], fit["cov"], fit["sigma2"], q, s_cov, 2.0, 3)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert np.array_equal(got, got.T)


@pytest.mark.parametrize("rank", [2, 3])
def test_solve_structure_matches_numpy_solve(rng, rank):
    m = rng.normal(0, 1, (6, 3))
    info = m.T @ m
    vec = rng.normal(0, 1, 3)
    s, cov = core.solve_structure(info, vec, rank)
    want_s = np.zeros(3)
    want_cov = np.zeros((3, 3))
    want_s[:rank] = np.linalg.solve(info[:rank, :rank], vec[:rank])
    want_cov[:rank, :rank] = np.linalg.inv(info[:rank, :rank])
    np.testing.assert_allclose(s, want_s, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(cov, want_cov, rtol=1e-10, atol=1e-12)
    assert core.solve_structure(-info, vec, rank) is None


# ─── errors and panics ───────────────────────────────────────────────────────


def test_exception_hierarchy():
    assert issubclass(core.AffineTrackError, Exception)
    assert issubclass(core.DegenerateError, core.AffineTrackError)
    assert issubclass(core.NumericalError, core.AffineTrackError)
    assert not issubclass(core.AffineTrackError, ValueError)


def test_panic_becomes_affinetrack_error_and_interpreter_survives():
    with pytest.raises(core.AffineTrackError, match="internal error: deliberate panic"):
        core._test_panic()
    # Still alive, and the module still works.
    assert core.ncc(np.ones(3), np.ones(3)) == 3.0
    with pytest.raises(core.AffineTrackError):
        core._test_panic()


def test_pieces_run_concurrently_from_threads(rng):
    """The GIL is released inside; concurrent calls agree with serial ones (a hang = deadlock)."""
    from concurrent.futures import ThreadPoolExecutor

    ws = [_affine_scene(rng, 6, rng.normal(0, 30, (50, 3)), noise=0.2) for _ in range(8)]
    serial = [core.factorize(w)["singular_values"] for w in ws]
    with ThreadPoolExecutor(max_workers=4) as pool:
        parallel = list(pool.map(lambda w: core.factorize(w)["singular_values"], ws))
    for a, b in zip(serial, parallel):
        np.testing.assert_array_equal(a, b)
