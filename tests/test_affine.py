"""Affine structure against independent truth: pieces, properties, real data, the tracker.

1. Parity of the Rust pieces on real Hopkins155 measurement matrices: `_core.factorize`
   against `reference.factorize` (numpy.linalg.svd), `_core.fit_basis` against
   numpy.linalg.lstsq.
2. Hypothesis properties on known affine structure and cameras: exact and noisy
   factorisation, basis recovery, the prediction-covariance outlier gate, rank 2 (planar
   points), structure from accumulated normal equations, positive definite prediction_cov.
3. Hopkins155: the affine model of one motion group, initialised like the tracker (F = 8
   frames, K = 50 points), predicts that group's points in the later frames and rejects the
   points of the other motions.
4. Oxford model house and Merton I: factorisation of real wide-baseline views against VGG's
   3-D points and camera matrices.
5. The Rust core on the built-in scene: every AFFINE-mode output is consistent with
   h (s, 1), and planted false matches that the Kalman filter accepts are rejected.

The numbers quoted in the docstrings were measured on this data with the defaults of
`TrackerConfig` (R = measurement_sigma² = 2.25 px², gate χ²₂(99 %) = 9.21).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from affinetrack import reference as ref
from affinetrack import synthetic
from affinetrack.config import TrackerConfig
from affinetrack.harris import detect_corners
from affinetrack.reference import FORCED, MATCHED, NEW, PREDICTED, REJECTED

from .conftest import DATA, need_data

core = pytest.importorskip("affinetrack._core", reason="Rust extension not built")

CFG = TrackerConfig()
R = CFG.measurement_sigma**2  # px², the corner localisation variance
GATE = CFG.structure_gate_chi2  # 9.21
F_INIT, K_INIT = 8, 50  # frames and corners of a Tomasi–Kanade initialisation
HOPKINS = DATA / "hopkins155_tracks"
PROPERTY = settings(max_examples=60, deadline=None)


# ─── helpers ─────────────────────────────────────────────────────────────────


def _measurement_matrix(xy: np.ndarray, frames, pts) -> np.ndarray:
    """W (2F, P), rows x_f0, y_f0, x_f1, …, from tracks xy (frames, points, 2)."""
    sub = xy[np.asarray(list(frames))][:, np.asarray(pts)]
    return sub.transpose(0, 2, 1).reshape(2 * sub.shape[0], sub.shape[1])


def _hopkins(seq: str) -> tuple[np.ndarray, np.ndarray]:
    d = np.load(HOPKINS / "sequences" / seq / "tracks.npz")
    return d["xy"].astype(np.float64), d["labels"].astype(np.int64)


def _evenly(idx: np.ndarray, k: int) -> np.ndarray:
    """k members of idx spread evenly over its order (all of them when fewer)."""
    if len(idx) <= k:
        return idx
    return idx[np.round(np.linspace(0, len(idx) - 1, k)).astype(int)]


def _predict(h: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Image positions h (s, 1) of affine coordinates s (n, 3) -> (n, 2)."""
    return s @ h[:, :3].T + h[:, 3]


def _gate_d2(fit: dict, s: np.ndarray, s_cov: np.ndarray, z: np.ndarray, rank: int) -> np.ndarray:
    """dᵀ C⁻¹ d per corner, d = z − h (s, 1), C = `_core.prediction_cov` (R = tracker's)."""
    out = np.empty(len(s))
    d_all = z - _predict(fit["h"], s)
    for i, (si, di) in enumerate(zip(s, d_all)):
        c = core.prediction_cov(fit["h"], fit["cov"], fit["sigma2"], si, s_cov, R, rank)
        out[i] = di @ np.linalg.solve(c, di)
    return out


def _structure_from_bases(motion, centroid, w, rank):
    """Structure of every column of w (2F, n) by least squares from the F bases (rows of
    motion plus centroid), through accumulated normal equations and `_core.solve_structure`.
    Returns s (n, 3) and the common covariance (3, 3)."""
    n_frames = motion.shape[0] // 2
    info = sum(motion[2 * k : 2 * k + 2].T @ motion[2 * k : 2 * k + 2] for k in range(n_frames))
    info = info / R
    vec = motion.T @ (w - centroid[:, None]) / R  # (3, n): Σ_f B_fᵀ (z_f − t_f) / r
    s = np.empty((w.shape[1], 3))
    cov = None
    for p in range(w.shape[1]):
        sol = core.solve_structure(info, vec[:, p], rank)
        assert sol is not None, "the initialisation's information matrix is not positive definite"
        s[p], cov = sol
    return s, cov


def _cond(a: np.ndarray) -> float:
    sv = np.linalg.svd(a, compute_uv=False)
    return float(sv[-1] / sv[0]) if sv[0] > 0 else 0.0


# ─── 1. parity of the pieces on real measurement matrices ───────────────────

PARITY_GROUPS = [
    ("1R2RCT_A", 1),
    ("1RT2TC", 1),
    ("cars3", 2),
    ("truck2", 2),
    ("kanatani1", 1),
    ("2R3RTC", 2),
    ("people1", 2),
    ("dancing", 1),
]


@need_data("hopkins155_tracks")
@pytest.mark.parametrize(("seq", "group"), PARITY_GROUPS)
def test_factorize_matches_numpy_svd_on_hopkins(seq, group):
    """`_core.factorize` (faer) equals `reference.factorize` (numpy.linalg.svd) on real W.

    Two matrices per sequence: the tracker's initialisation (8 frames x 50 points of the
    group) and the whole group over all frames (up to 82 x 472). Measured largest
    differences relative to the largest entry: singular values 1.5e-15, motion 3.5e-15,
    structure 9.4e-15, centroid 0, residual_rms 6e-15; tolerance 1e-10 relative. Ranks equal
    (both rank 2 and rank 3 occur among these groups).
    """
    xy, labels = _hopkins(seq)
    members = np.flatnonzero(labels == group)
    cases = [(range(F_INIT), _evenly(members, K_INIT)), (range(xy.shape[0]), members)]
    for frames, pts in cases:
        w = _measurement_matrix(xy, frames, pts)
        got = core.factorize(w, CFG.degenerate_ratio)
        want = ref.factorize(w, CFG.degenerate_ratio)
        where = f"{seq} group {group}, W {w.shape}"
        assert got["rank"] == want["rank"], where
        for key in ("singular_values", "motion", "structure", "centroid"):
            scale = np.abs(want[key]).max()
            np.testing.assert_allclose(
                got[key], want[key], rtol=0, atol=1e-10 * scale, err_msg=f"{where}: {key}"
            )
        assert got["residual_rms"] == pytest.approx(want["residual_rms"], rel=1e-10), where
        recon = got["motion"] @ got["structure"].T + got["centroid"][:, None]
        rms = math.sqrt(float(np.mean((recon - w) ** 2)))
        assert rms == pytest.approx(got["residual_rms"], rel=1e-8), where


@need_data("hopkins155_tracks")
@pytest.mark.parametrize(("seq", "group"), PARITY_GROUPS)
def test_fit_basis_matches_numpy_lstsq_on_hopkins(seq, group):
    """`_core.fit_basis` equals numpy.linalg.lstsq for every later frame of the sequence.

    Structure: the 8-frame factorisation of 50 group points; xy: those points in each later
    frame (real residuals, up to a few px RMS). Measured largest relative differences: h 5.4e-15,
    cov (AᵀA)⁻¹ 5.2e-16, sigma2 = RSS / (2 (N − r − 1)) 5.4e-14, rms 2.7e-14. Tolerances:
    h and cov 1e-10 of their largest entry, sigma2 and rms 1e-9 relative.
    """
    xy, labels = _hopkins(seq)
    pts = _evenly(np.flatnonzero(labels == group), K_INIT)
    fz = core.factorize(_measurement_matrix(xy, range(F_INIT), pts), CFG.degenerate_ratio)
    s, rank = fz["structure"], fz["rank"]
    cols = list(range(rank)) + [3]
    a = np.column_stack([s, np.ones(len(pts))])[:, cols]
    for f in range(F_INIT, xy.shape[0]):
        z = xy[f, pts]
        got = core.fit_basis(s, z, rank)
        sol, *_ = np.linalg.lstsq(a, z, rcond=None)
        h = np.zeros((2, 4))
        h[:, cols] = sol.T
        cov = np.zeros((4, 4))
        cov[np.ix_(cols, cols)] = np.linalg.inv(a.T @ a)
        rss = float(np.sum((z - a @ sol) ** 2))
        where = f"{seq} group {group} frame {f}"
        np.testing.assert_allclose(got["h"], h, rtol=0, atol=1e-10 * np.abs(h).max(), err_msg=where)
        np.testing.assert_allclose(
            got["cov"], cov, rtol=0, atol=1e-10 * np.abs(cov).max(), err_msg=where
        )
        assert got["sigma2"] == pytest.approx(rss / (2 * (len(pts) - len(cols))), rel=1e-9)
        assert got["rms"] == pytest.approx(math.sqrt(rss / len(pts)), rel=1e-9)


# ─── 2. properties on known affine structure and cameras ────────────────────


def _affine_scene(seed: int, n_pts: int, n_frames: int, planar: bool = False):
    """Random 3-D points (spread 40 units; on a random plane if planar) and n_frames + 1
    random affine cameras (2x3 N(0, 1) plus a translation in [100, 500] px). Returns the
    points, the cameras and the exact W (2 n_frames, P) of the first n_frames cameras."""
    rng = np.random.default_rng(seed)
    if planar:
        pts = rng.normal(0, 40, (n_pts, 2)) @ rng.normal(0, 1, (2, 3)) + rng.normal(0, 20, 3)
    else:
        pts = rng.normal(0, 40, (n_pts, 3))
    cams = [(rng.normal(0, 1, (2, 3)), rng.uniform(100, 500, 2)) for _ in range(n_frames + 1)]
    w = np.vstack([a @ pts.T + t[:, None] for a, t in cams[:n_frames]])
    return rng, pts, cams, w


def _well_posed(pts: np.ndarray, cams, n_frames: int, dims: int = 3) -> bool:
    """Points spanning `dims` dimensions and init cameras spanning 3-D, both not degenerate."""
    centred = pts - pts.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    motion = np.vstack([a for a, _ in cams[:n_frames]])
    return bool(sv[dims - 1] > 1e-3 * sv[0]) and _cond(motion) > 1e-3


@PROPERTY
@given(
    n_pts=st.integers(8, 60),
    n_frames=st.integers(2, 10),
    seed=st.integers(0, 2**32 - 1),
)
def test_factorize_recovers_exact_affine_data(n_pts, n_frames, seed):
    """Exact affine W: rank 3, reconstruction M Sᵀ + c = W to 1e-9 px (measured ≤ 1.2e-10 px
    over 3000 random draws), the structure is the true points up to an affine map (relative
    residual ≤ 1e-9), fit_basis(S, W_f) returns exactly the frame's rows of M and its centroid,
    and fit_basis(true points, W_f) returns the true camera (1e-9 relative)."""
    _, pts, cams, w = _affine_scene(seed, n_pts, n_frames)
    assume(_well_posed(pts, cams, n_frames))
    fz = core.factorize(w, CFG.degenerate_ratio)
    assert fz["rank"] == 3
    recon = fz["motion"] @ fz["structure"].T + fz["centroid"][:, None]
    np.testing.assert_allclose(recon, w, rtol=0, atol=1e-9)
    assert fz["residual_rms"] < 1e-9
    s = fz["structure"]
    a = np.column_stack([s, np.ones(n_pts)])
    sol, *_ = np.linalg.lstsq(a, pts, rcond=None)
    assert np.abs(a @ sol - pts).max() <= 1e-9 * np.abs(pts).max()
    for f in range(n_frames):
        fit = core.fit_basis(s, w[2 * f : 2 * f + 2].T, 3)
        want = np.column_stack([fz["motion"][2 * f : 2 * f + 2], fz["centroid"][2 * f : 2 * f + 2]])
        np.testing.assert_allclose(fit["h"], want, rtol=0, atol=1e-9 * np.abs(want).max())
        assert fit["rms"] < 1e-9
        true = core.fit_basis(pts, w[2 * f : 2 * f + 2].T, 3)
        cam = np.column_stack(cams[f])
        np.testing.assert_allclose(true["h"], cam, rtol=0, atol=1e-9 * np.abs(cam).max())
        assert true["sigma2"] < 1e-18 * np.abs(w).max() ** 2


@PROPERTY
@given(
    n_pts=st.integers(8, 60),
    n_frames=st.integers(2, 10),
    seed=st.integers(0, 2**32 - 1),
    noise=st.floats(0.1, 1.0),
)
def test_factorize_noisy_data_to_noise_level(n_pts, n_frames, seed, noise):
    """W + N(0, σ²), σ = 0.1–1 px: rank 3, the rank-3 fit is within 1.5 σ RMS of the
    noise-free W (measured ≤ 1.17 σ, 99th percentile 0.97 σ over 3000 draws: the fit keeps
    the noise inside the rank-3 subspace, which for 4 x 8 is most of it), residual_rms ≤ 1.2 σ
    (measured ≤ 0.94 σ), and fit_basis(S, W_f) still equals [M_f | c_f] to 1e-9."""
    rng, pts, cams, w0 = _affine_scene(seed, n_pts, n_frames)
    assume(_well_posed(pts, cams, n_frames))
    sv0 = np.linalg.svd(w0 - w0.mean(axis=1, keepdims=True), compute_uv=False)
    # the signal stands clear of the largest noise singular value ~ σ (√2F + √P)
    assume(sv0[2] > 5 * noise * (math.sqrt(2 * n_frames) + math.sqrt(n_pts)))
    w = w0 + rng.normal(0, noise, w0.shape)
    fz = core.factorize(w, CFG.degenerate_ratio)
    assert fz["rank"] == 3
    recon = fz["motion"] @ fz["structure"].T + fz["centroid"][:, None]
    assert math.sqrt(float(np.mean((recon - w0) ** 2))) <= 1.5 * noise
    assert fz["residual_rms"] <= 1.2 * noise
    for f in range(n_frames):
        fit = core.fit_basis(fz["structure"], w[2 * f : 2 * f + 2].T, 3)
        want = np.column_stack([fz["motion"][2 * f : 2 * f + 2], fz["centroid"][2 * f : 2 * f + 2]])
        np.testing.assert_allclose(fit["h"], want, rtol=0, atol=1e-9 * np.abs(want).max())


@PROPERTY
@given(
    n_pts=st.integers(8, 60),
    n_frames=st.integers(2, 10),
    seed=st.integers(0, 2**32 - 1),
    noise=st.floats(0.1, 1.0),
    outlier=st.integers(0, 59),
    offset=st.floats(15.0, 40.0),
    angle=st.floats(0.0, 2 * math.pi),
)
def test_planted_outlier_fails_the_prediction_gate(
    n_pts, n_frames, seed, noise, outlier, offset, angle
):
    """One corner displaced by 15–40 px in the current frame fails dᵀC⁻¹d > 9.21; inliers pass.

    Setup: noisy (σ = 0.1–1 px) factorisation of F init frames gives the structure and its
    covariance (info = Σ BᵀB / R, R = 2.25 px²); the current frame is a new random camera.
    (a) Gate under a basis fitted on the other corners (a corner outside the basis set, or a
    forced-match search): the outlier is rejected and ≥ 99 % of the inliers pass.
    (b) The tracker's two fits: fit 1 over all corners, drop its outliers, fit 2, gate all:
    the same. Measured over 8000 draws: 100 % rejected, 100 % of inliers kept.

    Preconditions (from the true geometry, not from the pieces): the structure's
    contribution to the prediction, R A_c (Σ A_kᵀA_k)⁻¹ A_cᵀ, has variance ≤ R — otherwise
    the depth seen by the current camera is barely determined by the init frames and the
    gate is rightly wide (a 15 px miss then passes in 0.1 % of draws); and the outlier's
    leverage in the basis design is ≤ 0.3 — least squares otherwise absorbs a basis outlier
    (masking: 3.4 % of draws with P ≤ 16 when this is not required).
    """
    rng, pts, cams, w0 = _affine_scene(seed, n_pts, n_frames)
    assume(_well_posed(pts, cams, n_frames))
    j = outlier % n_pts
    stacked = np.vstack([a for a, _ in cams[:n_frames]])
    a_cur, t_cur = cams[n_frames]
    spread = R * a_cur @ np.linalg.inv(stacked.T @ stacked) @ a_cur.T
    assume(np.linalg.eigvalsh(spread).max() <= R)
    design = np.column_stack([pts, np.ones(n_pts)])
    assume(design[j] @ np.linalg.solve(design.T @ design, design[j]) <= 0.3)
    sv0 = np.linalg.svd(w0 - w0.mean(axis=1, keepdims=True), compute_uv=False)
    assume(sv0[2] > 5 * noise * (math.sqrt(2 * n_frames) + math.sqrt(n_pts)))

    w = w0 + rng.normal(0, noise, w0.shape)
    z = (a_cur @ pts.T).T + t_cur + rng.normal(0, noise, (n_pts, 2))
    z[j] += offset * np.array([math.cos(angle), math.sin(angle)])
    fz = core.factorize(w, CFG.degenerate_ratio)
    assert fz["rank"] == 3
    s, s_cov = _structure_from_bases(fz["motion"], fz["centroid"], w, 3)
    np.testing.assert_allclose(s, fz["structure"], rtol=0, atol=1e-9 * np.abs(s).max())
    inliers = np.arange(n_pts) != j

    # (a) the basis from the other corners
    fit = core.fit_basis(s[inliers], z[inliers], 3)
    d2 = _gate_d2(fit, s, s_cov, z, 3)
    assert d2[j] > GATE, f"outlier passed: d2 = {d2[j]:.2f}"
    assert np.mean(d2[inliers] <= GATE) >= 0.99

    # (b) fit 1 over all, drop its outliers, fit 2
    fit1 = core.fit_basis(s, z, 3)
    keep = _gate_d2(fit1, s, s_cov, z, 3) <= GATE
    fit2 = core.fit_basis(s[keep], z[keep], 3)
    d2 = _gate_d2(fit2, s, s_cov, z, 3)
    assert d2[j] > GATE, f"outlier passed the two-fit gate: d2 = {d2[j]:.2f}"
    assert np.mean(d2[inliers] <= GATE) >= 0.99


@PROPERTY
@given(
    n_pts=st.integers(8, 60),
    n_frames=st.integers(2, 10),
    seed=st.integers(0, 2**32 - 1),
)
def test_planar_points_give_rank_2_and_still_reconstruct(n_pts, n_frames, seed):
    """Points on a random plane: rank 2 with γ ≡ 0 (third structure column and third motion
    column exactly 0), W reconstructed to 1e-9 px, the rank-2 structure is the plane's
    coordinates up to an affine map, and fit_basis(S, W_f, rank=2) returns [M_f | c_f] with
    h[:, 2] = 0."""
    _, pts, cams, w = _affine_scene(seed, n_pts, n_frames, planar=True)
    assume(_well_posed(pts, cams, n_frames, dims=2))
    fz = core.factorize(w, CFG.degenerate_ratio)
    assert fz["rank"] == 2
    assert np.all(fz["structure"][:, 2] == 0.0) and np.all(fz["motion"][:, 2] == 0.0)
    recon = fz["motion"] @ fz["structure"].T + fz["centroid"][:, None]
    np.testing.assert_allclose(recon, w, rtol=0, atol=1e-9)
    a = np.column_stack([fz["structure"][:, :2], np.ones(n_pts)])
    sol, *_ = np.linalg.lstsq(a, pts, rcond=None)
    assert np.abs(a @ sol - pts).max() <= 1e-9 * np.abs(pts).max()
    for f in range(n_frames):
        fit = core.fit_basis(fz["structure"], w[2 * f : 2 * f + 2].T, 2)
        want = np.column_stack([fz["motion"][2 * f : 2 * f + 2], fz["centroid"][2 * f : 2 * f + 2]])
        assert np.all(fit["h"][:, 2] == 0.0)
        np.testing.assert_allclose(fit["h"], want, rtol=0, atol=1e-9 * np.abs(want).max())


@PROPERTY
@given(
    n_frames=st.integers(2, 10),
    seed=st.integers(0, 2**32 - 1),
    rank=st.sampled_from([2, 3]),
    noise=st.sampled_from([0.0, 0.5]),
)
def test_solve_structure_from_accumulated_normal_equations(n_frames, seed, rank, noise):
    """Structure from info = Σ BᵀB / r and vec = Σ Bᵀ(z − t) / r accumulated frame by frame
    (as the tracker does): exact data gives the true s to 1e-9 relative from the second
    frame on; noisy data gives the stacked least-squares solution (numpy.linalg.lstsq) to
    1e-9; the covariance is info⁻¹ and its trace never grows as frames are added."""
    rng = np.random.default_rng(seed)
    s_true = rng.normal(0, 1, 3)
    if rank == 2:
        s_true[2] = 0.0
    info, vec = np.zeros((3, 3)), np.zeros(3)
    rows, rhs = [], []
    last_trace = math.inf
    for k in range(n_frames):
        b = rng.normal(0, 40, (2, 3))
        if rank == 2:
            b[:, 2] = 0.0
        t = rng.uniform(100, 500, 2)
        z = b @ s_true + t + rng.normal(0, noise, 2) * (noise > 0)
        info += b.T @ b / R
        vec += b.T @ (z - t) / R
        rows.append(b[:, :rank])
        rhs.append(z - t)
        if k == 0:
            continue
        stacked = np.vstack(rows)
        assume(_cond(stacked) > 1e-3)
        sol = core.solve_structure(info, vec, rank)
        assert sol is not None
        s, cov = sol
        want = np.zeros(3)
        want[:rank] = np.linalg.lstsq(stacked, np.concatenate(rhs), rcond=None)[0]
        np.testing.assert_allclose(s, want, rtol=0, atol=1e-9 * max(1.0, np.abs(want).max()))
        if noise == 0.0:
            np.testing.assert_allclose(s, s_true, rtol=0, atol=1e-9)
        want_cov = np.zeros((3, 3))
        want_cov[:rank, :rank] = np.linalg.inv(info[:rank, :rank])
        np.testing.assert_allclose(cov, want_cov, rtol=1e-9, atol=1e-15)
        assert np.trace(cov) <= last_trace * (1 + 1e-12)
        last_trace = float(np.trace(cov))


@PROPERTY
@given(
    n_pts=st.integers(5, 60),
    seed=st.integers(0, 2**32 - 1),
    rank=st.sampled_from([2, 3]),
    r=st.floats(0.01, 10.0),
)
def test_prediction_cov_is_symmetric_positive_definite(n_pts, seed, rank, r):
    """C = σ_h²(aᵀ cov a) I + B Σ_s Bᵀ + r I from `_core.prediction_cov` is exactly
    symmetric, its eigenvalues are ≥ r (the other two terms are positive semi-definite), and
    it equals `reference.prediction_cov` to 1e-12 relative (rank 2 and 3)."""
    rng = np.random.default_rng(seed)
    assume(n_pts >= rank + 2)
    s_all = rng.normal(0, 1, (n_pts, 3))
    xy = rng.normal(0, 30, (n_pts, 2)) + 300
    fit = core.fit_basis(s_all, xy, rank)
    s = rng.normal(0, 2, 3)
    m = rng.normal(0, 0.3, (3, 3))
    s_cov = m @ m.T
    if rank == 2:
        s[2] = 0.0
        s_cov[2, :] = s_cov[:, 2] = 0.0
    c = core.prediction_cov(fit["h"], fit["cov"], fit["sigma2"], s, s_cov, r, rank)
    assert np.array_equal(c, c.T)
    assert np.linalg.eigvalsh(c).min() >= r * (1 - 1e-12)
    want = ref.prediction_cov(fit, s, s_cov, r, rank)
    np.testing.assert_allclose(c, want, rtol=1e-12, atol=0)


# ─── 3. Hopkins155: one motion's affine model against the others ────────────

# (sequence, group, rank of its 8-frame factorisation), chosen with distinct motions.
HOPKINS_GROUPS = [
    ("1R2RCT_A", 1, 3),
    ("1RT2TC", 1, 3),
    ("1RT2TCRT_A", 1, 3),
    ("1RT2RTCRT_B", 1, 3),
    ("cars3", 2, 3),
    ("cars1", 2, 3),
    ("truck2", 2, 2),
    ("kanatani1", 1, 2),
]


def _hopkins_gate(seq: str, group: int, degenerate_ratio: float = CFG.degenerate_ratio):
    """Initialise on frames 0–7 with 50 points of the group, then gate every point in every
    later frame under the basis fitted (fit_basis) on those 50 points in that frame.

    Structure of every point (the group's other points and the other groups' points alike)
    by least squares from the 8 init bases; for the 50 this equals the factorisation's.
    Returns (rank, kept fraction of the 50, kept fraction of the group's other points,
    rejected fraction of the other groups' points)."""
    xy, labels = _hopkins(seq)
    members = np.flatnonzero(labels == group)
    basis = _evenly(members, K_INIT)
    rest = np.setdiff1d(members, basis)
    others = np.flatnonzero(labels != group)
    fz = core.factorize(_measurement_matrix(xy, range(F_INIT), basis), degenerate_ratio)
    rank = fz["rank"]
    w_all = _measurement_matrix(xy, range(F_INIT), np.arange(xy.shape[1]))
    s, s_cov = _structure_from_bases(fz["motion"], fz["centroid"], w_all, rank)
    np.testing.assert_allclose(s[basis], fz["structure"], rtol=0, atol=1e-9)
    ok = []
    for f in range(F_INIT, xy.shape[0]):
        fit = core.fit_basis(s[basis], xy[f, basis], rank)
        ok.append(_gate_d2(fit, s, s_cov, xy[f], rank) <= GATE)
    ok = np.array(ok)
    return (
        rank,
        float(ok[:, basis].mean()),
        float(ok[:, rest].mean()) if len(rest) else math.nan,
        float(1.0 - ok[:, others].mean()),
    )


@need_data("hopkins155_tracks")
@pytest.mark.parametrize(("seq", "group", "rank"), HOPKINS_GROUPS)
def test_hopkins_motion_group_kept_other_motions_rejected(seq, group, rank):
    """One motion group's 8-frame affine model predicts its own points; other motions fail.

    Per later frame: basis by fit_basis on the 50 init points, gate dᵀC⁻¹d ≤ 9.21 with C
    from prediction_cov. Measured (kept of the 50 / kept of the group's other points /
    rejected of the other groups' points, over all later frames):

        1R2RCT_A g1     1.000 / 1.000 / 1.000     cars3 g2      1.000 / 0.986 / 0.994
        1RT2TC g1       0.995 / 0.986 / 0.988     cars1 g2      0.988 / 0.986 / 1.000
        1RT2TCRT_A g1   1.000 / 1.000 / 1.000     truck2 g2     1.000 / 1.000 / 1.000
        1RT2RTCRT_B g1  1.000 / 1.000 / 1.000     kanatani1 g1  1.000 / 1.000 / 1.000

    Required: ≥ 95 % kept (both), ≥ 80 % rejected. Over all 107 groups of ≥ 50 points in the
    51 sequences the rejected fraction ranges 0.10–1.00: motions that differ little over
    the sequence (e.g. 2RT3RCR g2, 2RT3RC g3: camera-only or slow motions) are not separable
    by the gate, as expected; 49 of the 107 are called rank 2 from their 8 init frames.
    """
    got_rank, kept_basis, kept_rest, rejected = _hopkins_gate(seq, group)
    msg = f"{seq} g{group}: kept {kept_basis:.3f}/{kept_rest:.3f}, rejected {rejected:.3f}"
    assert got_rank == rank, msg
    assert kept_basis >= 0.95, msg
    assert kept_rest >= 0.95, msg
    assert rejected >= 0.80, msg


@need_data("hopkins155_tracks")
def test_hopkins_rank_3_model_of_a_rotating_object():
    """2R3RTC group 2 (a rotating rigid object) over frames 0–7 has singular values
    2112, 351, 12.5, 5.0: σ₃/σ₄ = 2.5 (rank 2 under the earlier default ratio 3,
    rank 3 under the current 2; see the test below). Forced to rank 3
    (degenerate_ratio = 1) its model keeps 93 % of the 50 and 95 % of the group's other
    points over frames 8–28 and rejects 80 % of the other motions' points (required
    ≥ 90 %, ≥ 90 %, ≥ 75 %). The whole 29-frame
    factorisation of the group is rank 3 at the default ratio."""
    rank, kept_basis, kept_rest, rejected = _hopkins_gate("2R3RTC", 2, degenerate_ratio=1.0)
    assert rank == 3
    assert kept_basis >= 0.90 and kept_rest >= 0.90, (kept_basis, kept_rest)
    assert rejected >= 0.75, rejected


@need_data("hopkins155_tracks")
def test_hopkins_default_rank_call_keeps_a_rotating_object():
    """The default initialisation models 2R3RTC group 2 (a rotating rigid object) well
    enough to keep ≥ 90 % of its points in the later frames. With the earlier rank rule
    σ₃/σ₄ > 3 it was called planar (σ₃/σ₄ = 2.5) and its rank-2 model kept only 0.574 of
    the 50 and 0.523 of the others; the default degenerate_ratio is now 2 (rank 3 unless
    σ₃ is within 2× the noise floor σ₄)."""
    _, kept_basis, kept_rest, _ = _hopkins_gate("2R3RTC", 2)
    assert kept_basis >= 0.90 and kept_rest >= 0.90, (kept_basis, kept_rest)


# ─── 4. Oxford model house / Merton I ────────────────────────────────────────

OXFORD = {
    # folder: (views, camera file pattern, 3-D points file)
    "oxford_model_house": ((0, 1, 2, 3, 4), "gt/3D/house.{:03d}.P", "gt/3D/house.p3d"),
    "oxford_merton1": ((0, 1, 2), "gt/2D/{:03d}.P", "gt/3D/p3d"),
}


def _oxford(folder: str):
    """W (2V, P) of the points seen in all the views used, their ids, 3-D points and the
    3 x 4 camera matrices (merton's files are numbered from 1)."""
    views, cam_pattern, p3d = OXFORD[folder]
    rows = np.loadtxt(DATA / folder / "gt_tracks.csv", delimiter=",", skiprows=1)
    seen = [set(rows[rows[:, 0] == v, 1].astype(int)) for v in views]
    common = np.array(sorted(set.intersection(*seen)))
    w = np.empty((2 * len(views), len(common)))
    for k, v in enumerate(views):
        sel = rows[rows[:, 0] == v]
        sel = sel[np.argsort(sel[:, 1])]
        at = np.searchsorted(sel[:, 1].astype(int), common)
        w[2 * k], w[2 * k + 1] = sel[at, 2], sel[at, 3]
    first = 1 if folder == "oxford_merton1" else 0
    cams = [np.loadtxt(DATA / folder / cam_pattern.format(v + first)) for v in views]
    x3 = np.loadtxt(DATA / folder / p3d)[common]
    return w, common, x3, cams


def _affine_map_residual(s: np.ndarray, x3: np.ndarray) -> float:
    """Relative RMS residual of the least-squares affine map x3 ≈ A s + b (vs x3's spread)."""
    a = np.column_stack([s, np.ones(len(s))])
    sol, *_ = np.linalg.lstsq(a, x3, rcond=None)
    res = np.sum((x3 - a @ sol) ** 2, axis=1)
    spread = np.sum((x3 - x3.mean(axis=0)) ** 2, axis=1)
    return math.sqrt(float(res.mean()) / float(spread.mean()))


def _camera_jacobians(cams, x0: np.ndarray) -> np.ndarray:
    """(2V, 3) affine approximation of each projective camera at x0: ∂(x, y)/∂X."""
    rows = []
    for p in cams:
        hom = p @ np.append(x0, 1.0)
        u = hom[:2] / hom[2]
        rows.append((p[:2, :3] - np.outer(u, p[2, :3])) / hom[2])
    return np.vstack(rows)


# folder: (degenerate_ratio, points, residual_rms bound, median error bound, 3-D bound,
#          camera bound)
OXFORD_CHECKS = {
    "oxford_model_house": (CFG.degenerate_ratio, 182, 3.0, 1.5, 0.15, 0.03),
    "oxford_merton1": (1.5, 241, 4.5, 3.0, 0.15, 0.02),
}


@pytest.mark.parametrize(
    "folder",
    [
        pytest.param("oxford_model_house", marks=need_data("oxford_model_house")),
        pytest.param("oxford_merton1", marks=need_data("oxford_merton1")),
    ],
)
def test_oxford_affine_structure_against_vgg_truth(folder):
    """Factorisation of real wide-baseline views against VGG's points and cameras.

    Model house, views 0–4 (182 points in all five): rank 3 at the default ratio
    (σ = 4316, 1917, 307, 94.3: σ₃/σ₄ = 3.25), residual_rms 2.29 px, per-point error median
    0.94 px (95th percentile 7.6, max 20 px: the nearest points, perspective), affine map to
    p3d relative residual 0.120, bases vs the true cameras' affine approximation (Jacobian
    at the points' centroid, up to a common 3 x 3 map) relative residual 0.015.
    Merton I, 3 views (241 points): σ = 7587, 3770, 212, 125; at degenerate_ratio = 1.5:
    rank 3, residual_rms 3.38 px, median error 2.0 px (max 15 px), 3-D relative residual
    0.117, cameras 0.0073. (VGG's own projective reprojection is 0.1–0.4 px, so these errors
    are the affine model's, i.e. perspective: the depth varies by 5–12 % across the points.)
    The same structure against shuffled 3-D points gives a residual > 0.9.
    """
    ratio, n_pts, res_max, med_max, map_max, cam_max = OXFORD_CHECKS[folder]
    w, common, x3, cams = _oxford(folder)
    assert len(common) == n_pts
    fz = core.factorize(w, ratio)
    assert fz["rank"] == 3, fz["singular_values"][:5]
    assert fz["residual_rms"] < res_max
    recon = fz["motion"] @ fz["structure"].T + fz["centroid"][:, None]
    err = np.hypot(*(recon - w).reshape(-1, 2, n_pts).transpose(1, 0, 2))
    assert np.median(err) < med_max
    s = fz["structure"]
    assert _affine_map_residual(s, x3) < map_max
    shuffled = np.random.default_rng(0).permutation(n_pts)
    assert _affine_map_residual(s, x3[shuffled]) > 0.9
    jac = _camera_jacobians(cams, x3.mean(axis=0))
    q, *_ = np.linalg.lstsq(fz["motion"], jac, rcond=None)
    assert np.linalg.norm(fz["motion"] @ q - jac) / np.linalg.norm(jac) < cam_max


@need_data("oxford_merton1")
def test_oxford_merton_default_rank_call_and_affine_refusal():
    """Merton I at the default degenerate_ratio (2): σ₄ = 125 (perspective) is 59 % of
    σ₃ = 212 (σ₃/σ₄ = 1.7 < 2), so the call is rank 2 although the scene is not planar
    (its 3-D points have a thickness of 1.7 units on a 4.0-unit spread). The rank-2
    residual_rms is 6.5 px, far above max_affine_residual = 1.5 px, so the tracker
    would stay in KALMAN mode here —
    the mislabel does not reach the tracker, but "rank 2" does not mean "planar"."""
    w, _, _, _ = _oxford("oxford_merton1")
    fz = core.factorize(w, CFG.degenerate_ratio)
    assert fz["rank"] == 2
    assert fz["residual_rms"] > 4 * CFG.max_affine_residual


# ─── 5. the Rust core on the built-in scene ──────────────────────────────────


@pytest.fixture(scope="module")
def scene_run():
    """Scene(n_frames=30) with its Harris corners (the Tracker's detector settings), on the
    whole frame and restricted to those the scene's truth puts on the object."""
    scene = synthetic.Scene(n_frames=30)
    frames = list(scene.frames())
    full, on_object = [], []
    for k, frame in enumerate(frames):
        c = detect_corners(
            frame,
            max_corners=CFG.max_corners,
            sigma_d=CFG.harris_sigma_d,
            sigma_i=CFG.harris_sigma_i,
            kappa=CFG.harris_kappa,
            rel_threshold=CFG.harris_rel_threshold,
            min_distance=CFG.harris_min_distance,
        )
        _, on = scene.backproject(k, c)
        full.append(c)
        on_object.append(c[on])
    return frames, {"full": full, "object": on_object}


def _run_core(frames, corners, config=None):
    """CoreTracker over the frames; per frame (state before the step, output, corners)."""
    # the detections themselves reported (refinement off), so that a matched row can be
    # compared with its corner
    tracker = core.CoreTracker(config or TrackerConfig(refine_window=0).core_dict())
    log = []
    for frame, c in zip(frames, corners):
        pre = tracker.get_state()
        log.append((pre, tracker.step(frame, c), c))
    log.append((tracker.get_state(), None, None))  # the state after the last step
    return log


# corner set: (largest rms_error, largest median rms_error over the AFFINE frames), px
RMS_BOUNDS = {"object": (2.5, 1.2), "full": (4.5, 2.5)}


@pytest.mark.parametrize("which", ["object", "full"])
def test_core_affine_frames_agree_with_structure_prediction(scene_run, which):
    """Every AFFINE frame of the Rust core is consistent with z ≈ h (s, 1).

    With s the structure before the step, moved by the frame's re-anchoring shift −c (read
    off the tracks not observed this frame, whose structure moves by exactly that; all of
    them must agree to 1e-9, and some frame must re-anchor), and h this frame's basis:
    `rms_error` equals the
    RMS of |z − h (s, 1)| over the kept Kalman matches of the object set (admitted before
    the step; 1e-9); every
    rejected match lies > √(9.21 R) = 4.55 px from h (s, 1) (C ⪰ R I); every forced match
    within max_force_radius; gaze = translation column of h. Counts agree with the states
    (#rejected ≤ n_rejected ≤ #rejected + #forced: a rejected track may be forced elsewhere),
    observed positions are detected corners, one track each (but for the n_searched
    matches found by the template search); KALMAN frames have no rejected
    or forced rows. AFFINE from frame ≤ 10.

    Measured rms_error (history_frames = 6, AFFINE from frame 6), object set only:
    - object corners only: 0.63–1.47 px, median 0.85 px (required max < 2.5, median < 1.2);
    - whole frame: 0.74–2.19 px, median 1.33 px (required < 4.5, median < 2.5). Before the
      object set (issue "Object-selective structure") the static background's corners got
      structure from two frames, entered the basis set and the whole-frame RMS reached
      3.56 px; now a corner enters the basis only once admitted.
    """
    frames, corner_sets = scene_run
    log = _run_core(frames, corner_sets[which])
    rms, first_affine = [], None
    min_reject = math.sqrt(GATE * R)
    n_shift = 0
    for k, (pre, out, corners) in enumerate(log[:-1]):
        post = log[k + 1][0]
        state = out["state"]
        counts = np.bincount(state, minlength=5)
        where = f"{which} frame {k}"
        assert counts[MATCHED] == out["n_matched"] and counts[FORCED] == out["n_forced"], where
        assert counts[NEW] == out["n_new"] and counts[PREDICTED] == out["n_predicted"], where
        assert counts[REJECTED] <= out["n_rejected"] <= counts[REJECTED] + counts[FORCED], where
        seen = out["xy"][state <= FORCED]
        dist = np.hypot(*(seen[:, None, :] - corners[None, :, :]).transpose(2, 0, 1))
        # observed rows sit on detected corners, one track each, except the searched
        # matches (tracks the detector missed, found by their template: search.rs)
        on = dist.min(axis=1) == 0.0
        assert (~on).sum() <= out["n_searched"], f"{where}: observed off any corner"
        assert len(np.unique(dist.argmin(axis=1)[on])) == on.sum(), f"{where}: corner shared"
        if out["mode"] == 0:
            assert out["n_rejected"] == out["n_forced"] == 0, where
            assert counts[REJECTED] == counts[FORCED] == 0, where
            continue
        assert out["h_valid"], where
        first_affine = k if first_affine is None else first_affine
        h = out["h"]
        np.testing.assert_array_equal(out["gaze"], h[:, 3], err_msg=where)
        row = {int(i): n for n, i in enumerate(pre["id"])}
        prior = np.array([row.get(int(i), -1) for i in out["ids"]])
        known = prior >= 0
        known[known] = pre["s_known"][prior[known]]
        # h is re-anchored after the structure update (structure.rs): h (s − c, 1) =
        # fit (s, 1) with every structure moved by the same c. A track not observed this
        # frame keeps its equations, so its structure moves by exactly −c: all of them agree.
        prow = {int(i): n for n, i in enumerate(post["id"])}
        shifts = [
            pre["s"][row[int(i)]] - post["s"][prow[int(i)]]
            for n, i in enumerate(out["ids"])
            if state[n] in (PREDICTED, REJECTED)
            and int(i) in row
            and int(i) in prow
            and pre["s_known"][row[int(i)]]
            and post["s_known"][prow[int(i)]]
        ]
        if not shifts:
            continue
        c = shifts[0]
        np.testing.assert_allclose(shifts, np.broadcast_to(c, (len(shifts), 3)), atol=1e-9)
        n_shift += bool(np.any(c != 0.0))
        s = np.zeros((len(prior), 3))
        s[known] = pre["s"][prior[known]] - c
        miss = np.hypot(*(out["xy"] - _predict(h, s)).T)
        admitted = np.zeros(len(prior), dtype=bool)  # the object set, before this frame
        admitted[prior >= 0] = pre["admitted"][prior[prior >= 0]]
        kept = known & (state == MATCHED) & admitted
        assert kept.any(), where
        assert math.sqrt(float(np.mean(miss[kept] ** 2))) == pytest.approx(
            out["rms_error"], rel=1e-9
        ), where
        rejected = state == REJECTED
        assert np.all(known[rejected]), f"{where}: rejected without structure"
        assert np.all(miss[rejected] > min_reject), f"{where}: {miss[rejected]}"
        forced = state == FORCED
        assert np.all(known[forced]), f"{where}: forced without structure"
        assert np.all(miss[forced] <= CFG.max_force_radius), f"{where}: {miss[forced]}"
        rms.append(out["rms_error"])
    assert first_affine is not None and first_affine <= 10
    assert len(rms) >= 15
    assert n_shift >= 1, "the origin was never re-anchored"
    worst, median = RMS_BOUNDS[which]
    assert max(rms) < worst, np.round(rms, 2)
    assert float(np.median(rms)) < median, np.round(rms, 2)


def _plant(frame, corners, j, shift, half):
    """Copy the neighbourhood of corner j to corner j + shift (integer px) and move the
    detection there: the same patch, displaced. None when it would leave the frame."""
    z = corners[j]
    cx, cy = math.floor(z[0] + 0.5), math.floor(z[1] + 0.5)
    dx, dy = shift
    h, w = frame.shape
    lo = half + 1 + max(abs(dx), abs(dy))
    if not (lo <= cx < w - lo and lo <= cy < h - lo):
        return None
    r = half + 1
    out = frame.copy()
    out[cy + dy - r : cy + dy + r + 1, cx + dx - r : cx + dx + r + 1] = frame[
        cy - r : cy + r + 1, cx - r : cx + r + 1
    ]
    moved = corners.copy()
    moved[j] = z + np.array([dx, dy], dtype=np.float64)
    return out, moved


def test_planted_false_matches_rejected_by_structure(scene_run):
    """A false corner 8 px from the true one, with the true one's patch, is accepted by the
    Kalman filter (method "kalman" keeps it as the track's match) and rejected by the
    affine structure (method "affine", same state before the frame).

    Object corners of frame 18 (AFFINE mode); every track Kalman-matched there with known
    structure, in 8 directions (shifts (±8, 0), (0, ±8), (±6, ±6)); the true detection is
    replaced by the planted one. Measured: 364 planted matches accepted by "kalman", of
    which "affine" rejects 99.3 % for tracks with ≥ 8 frames of structure (297) and 91 %
    for younger ones (67), 97.8 % overall (required ≥ 90 % of ≥ 100 cases).
    """
    frames, corner_sets = scene_run
    k = 18
    log = _run_core(frames[: k + 1], corner_sets["object"][: k + 1])
    pre, out, corners = log[k]
    assert out["mode"] == 1
    half = CFG.patch_size // 2
    row = {int(i): n for n, i in enumerate(pre["id"])}
    kalman_state = dict(pre, config=dict(pre["config"], apply_structure=False))
    affine, kalman = core.CoreTracker(pre["config"]), core.CoreTracker(kalman_state["config"])
    shifts = [(8, 0), (0, 8), (-8, 0), (0, -8), (6, 6), (-6, 6), (6, -6), (-6, -6)]
    outcomes = []
    for n, tid in enumerate(out["ids"]):
        p = row.get(int(tid))
        if out["state"][n] != MATCHED or p is None or not pre["s_known"][p]:
            continue
        j = int(np.argmin(np.hypot(*(corners - out["xy"][n]).T)))
        for shift in shifts:
            planted = _plant(frames[k], corners, j, shift, half)
            if planted is None:
                continue
            frame, moved = planted
            results = []
            for tracker, state in ((kalman, kalman_state), (affine, pre)):
                tracker.set_state(state)
                o = tracker.step(frame, moved)
                m = int(np.flatnonzero(o["ids"] == tid)[0])
                results.append((o["state"][m], np.array_equal(o["xy"][m], moved[j])))
            if results[0] == (MATCHED, True):
                outcomes.append(results[1] == (REJECTED, True))
    assert len(outcomes) >= 100, len(outcomes)
    assert np.mean(outcomes) >= 0.90, (np.mean(outcomes), len(outcomes))


def _planted_group(scene_run, config):
    """Frame 18 of the scene run with 40 % of the object set's Kalman-matched corners
    (output order) planted 10 px to the right: the clean and the planted step from the same
    state under `config`, and how many planted corners there are."""
    frames, corner_sets = scene_run
    k = 18
    log = _run_core(frames[: k + 1], corner_sets["object"][: k + 1], config)
    pre, clean, corners = log[k]
    assert clean["mode"] == 1 and clean["basis_inliers"] >= 0.98
    row = {int(i): n for n, i in enumerate(pre["id"])}
    group = []
    for n, tid in enumerate(clean["ids"]):
        p = row.get(int(tid))
        if clean["state"][n] == MATCHED and p is not None and pre["admitted"][p]:
            group.append(int(np.argmin(np.hypot(*(corners - clean["xy"][n]).T))))
    frame, moved = frames[k], corners
    n_planted = 0
    for j in group[: int(0.4 * len(group))]:
        planted = _plant(frame, moved, j, (10, 0), CFG.patch_size // 2)
        if planted is not None:
            frame, moved = planted
            n_planted += 1
    tracker = core.CoreTracker(pre["config"])
    tracker.set_state(pre)
    out = tracker.step(frame, moved)
    assert out["mode"] == 1
    return clean, out, n_planted


def test_model_health_flags_a_coherent_false_group(scene_run):
    """The model's health figures (`basis_residual`, `basis_inliers`) see a basis set that
    has lost consensus: at frame 18 (AFFINE mode) the first 40 % of the object set's
    Kalman-matched corners (in output order) are replaced by copies of themselves 10 px
    to the right, one coherent false group, as a repeated texture or a reflection gives.
    With the regain off (robust_fit_residual=0), as before it existed.

    Measured (same state before the frame): basis_residual 0.047 clean → 3.99 planted
    (85×), basis_inliers 1.00 → 0.84, and the gaze moved 3.9 px (the least squares is
    dragged: only 18 of the 36 planted matches are rejected). Required: ≥ 20× the clean
    residual (a quarter of the measured ratio) and at most 0.95 inside the gate, while the
    clean frame keeps ≥ 0.98.
    """
    clean, out, _ = _planted_group(scene_run, {**CFG.core_dict(), "robust_fit_residual": 0.0})
    assert out["basis_residual"] >= 20 * clean["basis_residual"], (
        out["basis_residual"],
        clean["basis_residual"],
    )
    assert out["basis_inliers"] <= 0.95, out["basis_inliers"]


def test_a_coherent_false_group_does_not_drag_the_fit(scene_run):
    """The same planted group at the default robust_fit_residual (3): the first fit has lost
    consensus (fewer than 90 % of the basis set inside the gate), the local fit of a group
    of the basis set with the least truncated cost replaces it, and the planted corners
    are the outliers. Measured (2026-12-25; 27 planted, 11 of them in the basis set of
    47): the gaze moves 0.07 px from the clean frame's (1.92 px with the regain off),
    basis_inliers 0.77 (the 36 unplanted), no planted corner reported matched. When the
    least-median local fit needed at least as many of the basis set inside the gate as the
    first fit (before 2026-12-25) it lost to the dragged fit (36 against 41 inside) and the
    gaze moved 3.43 px. With coherence_px 3 the default (2026-12-25, later): the object set
    at frame 18 is larger, so 39 are planted; the gaze moves 0.49 px (3.43 px with the
    regain off), basis_inliers 0.70, no planted corner matched. Required:
    the gaze within 0.6 px (set at measured + 0.5; now + 0.11) and a third of the move
    without it; at most 0.80 inside the gate (the planted group outside it; the clean frame
    has >= 0.98); at most 2 planted corners matched."""
    clean, out, n = _planted_group(scene_run, CFG.core_dict())
    _, off, _ = _planted_group(scene_run, {**CFG.core_dict(), "robust_fit_residual": 0.0})
    move = float(np.hypot(*(np.asarray(out["gaze"]) - np.asarray(clean["gaze"]))))
    move_off = float(np.hypot(*(np.asarray(off["gaze"]) - np.asarray(clean["gaze"]))))
    # matched rows more than 5 px from the same track's clean row: the planted ones
    at_clean = {int(t): xy for t, xy in zip(clean["ids"], clean["xy"])}
    planted = [
        int(t)
        for t, xy, state in zip(out["ids"], out["xy"], out["state"])
        if state == MATCHED and int(t) in at_clean and np.hypot(*(xy - at_clean[int(t)])) > 5
    ]
    print(
        f"\n{n} planted: the gaze moves {move:.2f} px ({move_off:.2f} px without the regain), "
        f"basis_inliers {out['basis_inliers']:.2f}, {len(planted)} matched 5+ px off"
    )
    assert move <= 0.6, move
    assert move <= move_off / 3.0, (move, move_off)
    assert out["basis_inliers"] <= 0.80, out["basis_inliers"]
    assert len(planted) <= 2, planted
