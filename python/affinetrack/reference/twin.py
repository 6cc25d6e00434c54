"""The twin: a pure-NumPy copy of the Rust core's per-frame step (SPEC steps 2-10).

The twin follows the Rust core (`affinetrack._core.CoreTracker`) rule for rule, code-only
choices included (tie-breaks, orders, fall-backs): same inputs (a grey frame and its
detected corners), same outputs, same decisions. `tests/test_parity.py` runs both on the
same sequences and requires equal ids, states and modes and positions equal to 1e-9. It is
a check that the Rust code does what its NumPy transcription does, not an independent
check of the algorithm: those are the Hopkins155 / Oxford / exact-truth tests. Every rule
is documented once, in docs/algorithm.md; keep the two in step.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np

from affinetrack.codes import (
    AFFINE,
    FORCED,
    KALMAN,
    MATCHED,
    MEMBER_BACKGROUND,
    MEMBER_OBJECT,
    MEMBER_UNKNOWN,
    NEW,
    PREDICTED,
    REJECTED,
    TRACK_COLUMNS,
    column_zero,
    refine_windows,
    template_window,
)

#: Initialisation: the affine origin goes under the mean structure of this many corners
#: nearest the gaze (docs/algorithm.md, "Gaze continuity").
GAZE_NEIGHBOURS = 5
#: anchors that hold the origin (rust/track/structure.rs GAZE_ANCHORS)
GAZE_ANCHORS = 12
# the initialisation's consensus search (rust/track/init.rs): minimal hypotheses seeded at
# this many columns nearest the gaze, each with every three of its nearest neighbours, and
# the re-fits of a minimal winner
CONSENSUS_SEEDS = 8
CONSENSUS_NEIGHBOURS = 7
CONSENSUS_REFITS = 3
# corners in each local group of the basis fit that regains consensus (rust/track/affine.rs)
LOCAL_FIT_CORNERS = 8
#: rust/track/affine.rs CONSENSUS_SHARE: a first fit with fewer of the basis set inside the
#: gate has lost consensus too.
CONSENSUS_SHARE = 0.9
#: Motion coherence (rust/track/coherence.rs): neighbours compared, their radius (px), and
#: how many must move like a match for it to be kept.
COHERENCE_NEIGHBOURS, COHERENCE_RADIUS, COHERENCE_AGREE = 8, 40.0, 2
#: largest |weight| of a gaze anchor (rust/track/structure.rs MAX_ANCHOR_WEIGHT)
MAX_ANCHOR_WEIGHT = 10.0
#: frames of structure a gaze anchor needs (rust/track/structure.rs MIN_ANCHOR_FRAMES)
MIN_ANCHOR_FRAMES = 20
#: Background displacement from the surround: at least this many corners outside the
#: object set's box, and at least MIN_OBJECT_BOX admitted corners to make the box.
MIN_SURROUND, MIN_OBJECT_BOX = 8, 4
#: Below this fraction of the object set's tracks seen in the previous frame matched, the
#: unmatched ones are matched again at their last position (rust/track/match_.rs).
STILL_FRACTION = 0.5
#: A searched corner closer than this (px) to a corner another track holds is dropped.
DUPLICATE_PX = 1.0
#: A new track's search centre (rust/track/search.rs `new_track_centres`): the median
#: displacement of its nearest matched neighbours (at most this many, within this radius
#: in px, at least CENTRE_LEAST of them).
CENTRE_NEIGHBOURS, CENTRE_RADIUS, CENTRE_LEAST = 8, 40.0, 2
#: The search's parabola refines a peak only when its second difference is below -this
#: (rust/track/search.rs FLAT_CURVATURE): a flat peak stays on its integer offset.
FLAT_CURVATURE = 1e-9

F_MAT = np.array([[1.0, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]])
_EYE2, _EYE4 = np.eye(2), np.eye(4)  # read-only identities (not rebuilt per call)
_EYE2.flags.writeable = _EYE4.flags.writeable = False


# --------------------------------------------------------------------------- Kalman filter
def process_noise(q: float) -> np.ndarray:
    """White-acceleration Q for state (x, y, vx, vy), dt = 1 frame: q^2 [[1/4, 1/2], [1/2, 1]]."""
    qq = np.zeros((4, 4))
    for a in (0, 1):
        qq[a, a] = 0.25 * q * q
        qq[a, a + 2] = qq[a + 2, a] = 0.5 * q * q
        qq[a + 2, a + 2] = q * q
    return qq


def kalman_predict(x, p, q, u):
    """x' = F x - (u, 0); P' = F P F^T + Q."""
    x = F_MAT @ x - np.array([u[0], u[1], 0.0, 0.0])
    p = F_MAT @ p @ F_MAT.T + q
    return x, p


def kalman_update(x, p, z, r):
    """Standard update with the Joseph form (as filterpy's KalmanFilter.update)."""
    s = p[:2, :2] + r * _EYE2  # S = H P H^T + R
    pht = p[:, :2]  # P H^T
    k = np.linalg.solve(s, pht.T).T  # K = P H^T S^-1
    x = x + k @ (np.asarray(z) - x[:2])
    ikh = _EYE4.copy()
    ikh[:, :2] -= k
    p = ikh @ p @ ikh.T + r * (k @ k.T)
    return x, 0.5 * (p + p.T)


def init_from_two(z_prev, z, u, r):
    """Filter from two observations: velocity = displacement (+ ego-motion)."""
    x = np.array([z[0], z[1], z[0] - z_prev[0] + u[0], z[1] - z_prev[1] + u[1]])
    p = np.zeros((4, 4))
    for a in (0, 1):
        p[a, a] = r
        p[a + 2, a + 2] = 2 * r
        p[a, a + 2] = p[a + 2, a] = r
    return x, p


# --------------------------------------------------------------------------- patches
def extract_patch(img: np.ndarray, x: float, y: float, half: int) -> np.ndarray | None:
    """Zero-mean, unit-norm patch around (floor(x+.5), floor(y+.5)), border replicated.

    Returns None when the patch is flat (sum of squares <= 1e-12 * side^2).
    """
    h, w = img.shape
    cx, cy = math.floor(x + 0.5), math.floor(y + 0.5)
    if half <= cx < w - half and half <= cy < h - half:  # inside: the same pixels, sliced
        p = img[cy - half : cy + half + 1, cx - half : cx + half + 1].astype(np.float64).ravel()
    else:
        rows = np.clip(np.arange(cy - half, cy + half + 1), 0, h - 1)
        cols = np.clip(np.arange(cx - half, cx + half + 1), 0, w - 1)
        p = img[np.ix_(rows, cols)].astype(np.float64).ravel()
    p = p - p.mean()
    ss = float(p @ p)
    if ss <= 1e-12 * p.size:
        return None
    return p / math.sqrt(ss)


# --------------------------------------------------------------------------- sub-pixel
#: rust/track/refine.rs: iterations, stop (|step|^2), gate (px), template condition.
REFINE_ITERATIONS, REFINE_STOP2, REFINE_GATE_PX, MIN_CONDITION = 5, 1e-4, 3.0, 1e-4
REFINE_MIN_NCC = 0.9  # the last iteration's correlation (an occluder's edge: no refinement)


def sample_window(img: np.ndarray, x: float, y: float, k: int) -> np.ndarray | None:
    """Bilinear samples of the (2k+1)^2 window around (x, y); None if a sample needs a
    pixel outside the frame."""
    rows, cols = img.shape
    if not (math.isfinite(x) and math.isfinite(y)):
        return None
    fx, fy = math.floor(x), math.floor(y)
    ax, ay = x - fx, y - fy
    if fx - k < 0 or fy - k < 0 or fx + k + 1 > cols - 1 or fy + k + 1 > rows - 1:
        return None
    a = np.ascontiguousarray(img[fy - k : fy + k + 2, fx - k : fx + k + 2], dtype=np.float64)
    w00, w01, w10, w11 = (1 - ay) * (1 - ax), (1 - ay) * ax, ay * (1 - ax), ay * ax
    return w00 * a[:-1, :-1] + w01 * a[:-1, 1:] + w10 * a[1:, :-1] + w11 * a[1:, 1:]


def normalised(p: np.ndarray | None) -> np.ndarray | None:
    """Samples as a normalised patch (mean removed, unit norm; rust/core/patch.rs
    normalise), flattened; None for None or a flat patch."""
    if p is None:
        return None
    p = p.ravel() - p.mean()
    ss = float(p @ p)
    if ss <= 1e-12 * p.size:
        return None
    return p / math.sqrt(ss)


def has_template(lk: np.ndarray) -> bool:
    """Whether a track holds a refinement template (zeros: none; refine.rs has_template)."""
    return bool(np.any(lk != 0.0))


#: why an alignment was refused (rust/track/refine.rs Refusal); the last two are evidence
#: against the match (refine_drop)
CONDITION, WINDOW, GATE, CORRELATION = "condition", "window", "gate", "correlation"
AGAINST_MATCH = (GATE, CORRELATION)


def has_wide(lk: np.ndarray, big: int, w: int) -> bool:
    """Whether a (big+2)^2 refinement template holds the wider window: any sample outside
    its central (w+2)^2 (rust/track/refine.rs has_wide)."""
    if big == w:
        return True
    r = lk.reshape(big + 2, big + 2).copy()
    o = (big - w) // 2
    r[o : o + w + 2, o : o + w + 2] = 0.0
    return bool(np.any(r != 0.0))


def align(
    img: np.ndarray, ring: np.ndarray, w: int, z: np.ndarray, big: int | None = None
) -> tuple:
    """Translation Lucas-Kanade (inverse compositional, gain and offset removed) of the
    (w+2)^2 ring template from z: (the aligned position, None) or (None, why refused)
    (rust/track/refine.rs align); with `big`, of the central (w+2)^2 of a (big+2)^2
    template (refine.rs align_centre)."""
    big = w if big is None else big
    o = (big - w) // 2
    r = ring.reshape(big + 2, big + 2)[o : o + w + 2, o : o + w + 2]
    t = r[1:-1, 1:-1].copy()
    gx = 0.5 * (r[1:-1, 2:] - r[1:-1, :-2])
    gy = 0.5 * (r[2:, 1:-1] - r[:-2, 1:-1])
    gx = gx - gx.mean()
    gy = gy - gy.mean()
    hxx, hxy, hyy = float((gx * gx).sum()), float((gx * gy).sum()), float((gy * gy).sum())
    det = hxx * hyy - hxy * hxy
    tr = hxx + hyy
    if not (det > 0.0 and det >= MIN_CONDITION * tr * tr):
        return None, CONDITION
    t = t - t.mean()
    tss = float((t * t).sum())
    tn = math.sqrt(tss)
    n = w * w
    p = np.array(z, dtype=np.float64)
    ncc = -math.inf
    for _ in range(REFINE_ITERATIONS):
        im = sample_window(img, float(p[0]), float(p[1]), w // 2)
        if im is None:
            return None, WINDOW
        im = im - im.mean()
        iss = float((im * im).sum())
        if not iss > 1e-12 * n:
            return None, WINDOW
        e = im * (tn / math.sqrt(iss)) - t
        bx, by = float((gx * e).sum()), float((gy * e).sum())
        ncc = 1.0 - float((e * e).sum()) / (2.0 * tss)
        dx = (hyy * bx - hxy * by) / det
        dy = (hxx * by - hxy * bx) / det
        p = np.array([p[0] - dx, p[1] - dy])
        if not math.hypot(p[0] - z[0], p[1] - z[1]) <= REFINE_GATE_PX:
            return None, GATE
        if dx * dx + dy * dy < REFINE_STOP2:
            break
    return (p, None) if ncc >= REFINE_MIN_NCC else (None, CORRELATION)


# --------------------------------------------------------------------------- structure
def factorize(w: np.ndarray, degenerate_ratio: float) -> dict[str, Any]:
    """Tomasi–Kanade: centred W (2F x P) = U S V^T, rank r in {2, 3}.

    motion M = U_r S_r / sqrt(P) (px), structure = sqrt(P) V_r^T (unit RMS per coordinate);
    sign: the largest-|.| entry of each u_i is positive. The rank is 2 (degenerate: planar
    object or motion) unless sigma3 > degenerate_ratio * max(sigma4, 1e-9 sigma1); rank 2
    leaves the third column of M and the third structure coordinate 0.
    """
    rows, cols = w.shape
    centroid = w.mean(axis=1)
    u, sv, vt = np.linalg.svd(w - centroid[:, None], full_matrices=False)
    for i in range(3):
        if u[np.argmax(np.abs(u[:, i])), i] < 0:
            u[:, i] = -u[:, i]
            vt[i] = -vt[i]
    tol = sv[0] * max(rows, cols) * np.finfo(float).eps  # numpy's matrix_rank tolerance
    if not (sv[0] > 0 and sv[1] > tol):
        raise ValueError("measurement matrix has rank < 2: the points are collinear")
    # rank 3 when sigma3 stands clear of the noise floor sigma4 (exact data: sigma4 = 0)
    floor = max(sv[3] if sv.size > 3 else 0.0, 1e-9 * sv[0])
    rank = 3 if (sv[2] > degenerate_ratio * floor and sv[2] > tol) else 2
    motion = np.zeros((rows, 3))
    structure = np.zeros((cols, 3))
    motion[:, :rank] = u[:, :rank] * sv[:rank] / math.sqrt(cols)
    structure[:, :rank] = math.sqrt(cols) * vt[:rank].T
    resid = math.sqrt(float(np.sum(sv[rank:] ** 2)) / (rows * cols))
    return dict(
        singular_values=sv,
        rank=rank,
        motion=motion,
        structure=structure,
        centroid=centroid,
        residual_rms=resid,
    )


def fit_basis(structure: np.ndarray, xy: np.ndarray, rank: int) -> dict[str, Any] | None:
    """Least squares (x, y)^T = h (a, b, [g], 1)^T over N corners; None if degenerate."""
    n = structure.shape[0]
    if n < rank + 2:
        return None
    a = np.ones((n, rank + 1))
    a[:, :rank] = structure[:, :rank]
    ata = a.T @ a
    if 1.0 / np.linalg.cond(ata) < 1e-12:
        return None
    sol, _, _, _ = np.linalg.lstsq(a, xy, rcond=None)  # (r+1, 2)
    resid = xy - a @ sol
    rss = float(np.sum(resid**2))
    h = np.zeros((2, 4))
    h[:, :rank] = sol[:rank].T
    h[:, 3] = sol[rank]
    idx = list(range(rank)) + [3]
    cov = np.zeros((4, 4))
    cov[np.ix_(idx, idx)] = np.linalg.inv(ata)
    return dict(h=h, cov=cov, sigma2=rss / (2 * (n - (rank + 1))), rms=math.sqrt(rss / n))


def _inside_hull(pos: np.ndarray, g: np.ndarray) -> bool:
    """Is g inside (or on) the convex hull of pos (Andrew's monotone chain; False for a
    degenerate hull): rust/track/init.rs inside_hull."""
    p = sorted({(float(x), float(y)) for x, y in pos})
    if len(p) < 3:
        return False

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    hull: list = []
    for pts in (p, p[::-1]):
        start = len(hull)
        for q in pts:
            while len(hull) >= start + 2 and cross(hull[-2], hull[-1], q) <= 0.0:
                hull.pop()
            hull.append(q)
        hull.pop()
    if len(hull) < 3:
        return False
    gg = (float(g[0]), float(g[1]))
    return all(cross(hull[k], hull[(k + 1) % len(hull)], gg) >= 0.0 for k in range(len(hull)))


def _project_out(q: list, d: np.ndarray) -> np.ndarray:
    """d (2F, or 2F x P) less its projection on each orthonormal vector of q in turn."""
    for qk in q:
        d = d - np.multiply.outer(qk, qk @ d)
    return d


def _inliers_within(d: np.ndarray, tol: float) -> np.ndarray:
    """Columns of the residual d (2F x P) with RMS <= tol px."""
    return np.sqrt(np.sum(d * d, axis=0) / d.shape[0]) <= tol


def consensus(w: np.ndarray, inl: np.ndarray, cfg, ratio: float) -> np.ndarray:
    """The initialisation's consensus search (rust/track/init.rs consensus): the inlier
    mask of the winning hypothesis among hypothesis 0 (all columns, mask `inl`) and the
    minimal ones, four columns fixing a rank-3 motion (the first's trajectory and the
    span of the differences to it): each of the CONSENSUS_SEEDS columns nearest the gaze
    (the columns come sorted by that distance) with every three of its
    CONSENSUS_NEIGHBOURS nearest (last-frame positions). Winner: >= M inliers, then most of
    the GAZE_NEIGHBOURS nearest columns in, then the most inliers, then the earlier
    hypothesis; a minimal winner is re-fitted (the rank-r factorisation of its inliers,
    whose inliers are taken) until they settle, at most CONSENSUS_REFITS times."""
    rows, p = w.shape
    m = cfg["min_affine_corners"]
    if p <= m:
        return inl
    tol = cfg["max_affine_residual"]
    pos = w[rows - 2 : rows].T
    g_n = min(GAZE_NEIGHBOURS, p)

    def score(mask):
        n = int(np.count_nonzero(mask))
        return (n >= m, 2 * int(np.count_nonzero(mask[:g_n])) > g_n, n)

    best, best_mask, minimal = score(inl), inl, False
    for seed in range(min(CONSENSUS_SEEDS, p)):
        d2 = np.sum((pos - pos[seed]) ** 2, axis=1)
        others = np.array([c for c in range(p) if c != seed])
        neigh = others[np.argsort(d2[others], kind="stable")][:CONSENSUS_NEIGHBOURS]
        for a, b, c in itertools.combinations(neigh, 3):
            q: list = []
            for col in (a, b, c):
                v = _project_out(q, w[:, col] - w[:, seed])
                nn = float(v @ v)
                if nn > 1e-12:
                    q.append(v / math.sqrt(nn))
            cand = _inliers_within(_project_out(q, w - w[:, seed : seed + 1]), tol)
            s = score(cand)
            if s > best:
                best, best_mask, minimal = s, cand, True
    for _ in range(CONSENSUS_REFITS if minimal else 0):
        try:
            fac = factorize(w[:, best_mask], ratio)
        except (ValueError, np.linalg.LinAlgError):
            break
        cols = [fac["motion"][:, k] for k in range(fac["rank"])]  # orthogonal: U S / sqrt(P)
        q = [c / math.sqrt(float(c @ c)) for c in cols if float(c @ c) > 0.0]
        cand = _inliers_within(_project_out(q, w - fac["centroid"][:, None]), tol)
        if np.array_equal(cand, best_mask) or np.count_nonzero(cand) < m:
            break
        best_mask = cand
    return best_mask


def predict_xy(h: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Image position of affine coordinates s through basis h: h (a, b, g, 1)^T."""
    return h[:, :3] @ s + h[:, 3]


def prediction_cov(fit, s, s_cov, r, rank) -> np.ndarray:
    """C = sigma2 (a^T cov a) I + B Sigma_s B^T + r I, a = (s, 1) in the active unknowns."""
    a = np.array([s[0], s[1], s[2], 1.0])
    if rank == 2:
        a[2] = 0.0
    b = fit["h"][:, :3]
    return fit["sigma2"] * float(a @ fit["cov"] @ a) * _EYE2 + b @ s_cov @ b.T + r * _EYE2


def solve_structure(info: np.ndarray, vec: np.ndarray, rank: int):
    """s = info^-1 vec on the active r x r block (Cholesky); None if not positive definite
    or numerically singular (|info_r|_inf |info_r^-1|_inf > 1e12, as the Rust core)."""
    try:
        c = np.linalg.cholesky(info[:rank, :rank])
    except np.linalg.LinAlgError:
        return None
    inv_c = np.linalg.inv(c)
    cov_r = inv_c.T @ inv_c
    kappa = np.abs(info[:rank, :rank]).sum(axis=1).max() * np.abs(cov_r).sum(axis=1).max()
    if not kappa * 1e-12 <= 1.0:
        return None
    s = np.zeros(3)
    cov = np.zeros((3, 3))
    s[:rank] = cov_r @ vec[:rank]
    cov[:rank, :rank] = cov_r
    return s, cov


def _median(q: np.ndarray) -> float:
    """The element at n // 2 of the sorted values (the upper median; rust/track/affine.rs)."""
    return float(np.sort(q)[len(q) // 2])


def mahalanobis2(d: np.ndarray, c: np.ndarray) -> float:
    """d^T C^-1 d for a 2-vector and a 2 x 2 covariance, through the explicit inverse in
    the order of rust/track/gate.rs (nalgebra's 2 x 2 `try_inverse`); inf for a singular C
    (no gate: outside it)."""
    c00, c01, c10, c11 = float(c[0, 0]), float(c[0, 1]), float(c[1, 0]), float(c[1, 1])
    det = c00 * c11 - c10 * c01
    if det == 0.0:
        return math.inf
    i00, i01, i10, i11 = c11 / det, -c01 / det, -c10 / det, c00 / det
    d0, d1 = float(d[0]), float(d[1])
    return d0 * (i00 * d0 + i01 * d1) + d1 * (i10 * d0 + i11 * d1)


def mahalanobis2_rows(d: np.ndarray, c: np.ndarray) -> np.ndarray:
    """mahalanobis2 of every row of d (k x 2) against one C: the same operations in the
    same order, elementwise, so each entry equals mahalanobis2(d[i], c) to the bit."""
    c00, c01, c10, c11 = float(c[0, 0]), float(c[0, 1]), float(c[1, 0]), float(c[1, 1])
    det = c00 * c11 - c10 * c01
    if det == 0.0:
        return np.full(d.shape[0], math.inf)
    i00, i01, i10, i11 = c11 / det, -c01 / det, -c10 / det, c00 / det
    d0, d1 = d[:, 0], d[:, 1]
    return d0 * (i00 * d0 + i01 * d1) + d1 * (i10 * d0 + i11 * d1)


def greedy_assign(pairs: list[tuple[float, int, int]]) -> dict[int, int]:
    """One-to-one assignment by score: best pairs first (ties: lower track, lower corner)."""
    pairs.sort(key=lambda t: (-t[0], t[1], t[2]))
    used_t, used_d, out = set(), set(), {}
    for _, i, j in pairs:
        if i in used_t or j in used_d:
            continue
        used_t.add(i)
        used_d.add(j)
        out[i] = j
    return out


# --------------------------------------------------------------------------- the tracker
#: A track's last match correlated with its template at most this much less than a searched
#: peak must (rust/track/search.rs CORRELATION_DROP).
CORRELATION_DROP = 0.03
#: A searched peak in [search_correlation, search_correlation + this) refreshes its track's
#: template from the frame's patch at the grid peak (rust/track/search.rs REFRESH_MARGIN).
REFRESH_MARGIN = 0.01
#: ... and only when that patch correlates at least this with the track's birth template
#: (rust/track/search.rs REFRESH_BIRTH).
REFRESH_BIRTH = 0.9


def least_correlation(cfg, obj: bool, last: float) -> float:
    """The least correlation of a searched peak (rust/track/search.rs least_correlation):
    search_correlation; for a track of the object set while the structure tests it, its
    last match's correlation less CORRELATION_DROP, within [search_correlation_object,
    search_correlation] (last <= 0: no history)."""
    if not obj or last <= 0.0:
        return cfg["search_correlation"]
    return max(
        min(last - CORRELATION_DROP, cfg["search_correlation"]), cfg["search_correlation_object"]
    )


class Track:
    """One track of the twin: one attribute per `affinetrack.codes.TRACK_COLUMNS` entry,
    each starting at its zero (`column_zero`)."""

    __slots__ = tuple(TRACK_COLUMNS)

    def __init__(self, patch_size: int, history_frames: int, refine_window: int = 0):
        for name in TRACK_COLUMNS:
            setattr(self, name, column_zero(name, patch_size, history_frames, refine_window))


class ReferenceCore:
    """Per-frame core in NumPy with the interface of the Rust `CoreTracker`.

    `step(frame, corners, ego_motion)` takes a 2-D uint8/float32 frame, corners (n, 2)
    float64 (x, y) and the camera displacement (dx, dy) in px since the last frame, and
    returns a dict of per-corner and per-frame outputs (see `Tracker.step`).
    """

    def __init__(self, cfg: dict[str, Any]):
        self.cfg = dict(cfg)
        self.reset()

    def reset(self) -> None:
        self.tracks: list[Track] = []
        self.next_id = 0
        self.mode = KALMAN
        self.rank = 3
        self.frame_index = -1
        self.gaze: np.ndarray | None = None
        self.com: np.ndarray | None = None
        self.h = np.zeros((2, 4))
        self.h_valid = False
        self.bg_d = np.zeros(2)  # this frame's background displacement (not persistent)
        # this frame's motion field: each track's offset (id -> (2,)), and whether the
        # background and the prediction use it (rust/track/mod.rs field_offsets)
        self._delta: dict[int, np.ndarray] = {}
        self._field_bg = self._field_ego = False

    # -- helpers
    def _clear_structure(self) -> None:
        for t in self.tracks:
            t.admitted = False
            t.zz = 0.0
            t.bad_run = 0
            t.s_known = False
            t.s = np.zeros(3)
            t.s_cov = np.zeros((3, 3))
            t.info = np.zeros((3, 3))
            t.ivec = np.zeros(3)
            t.s_count = 0

    def _observe(self, t: Track, z: np.ndarray, tmpl: np.ndarray | None, u, refresh=None) -> None:
        """Track t observed at z: a detection's patch `tmpl` refreshes its template (and
        its correlation with the old one is the track's ncc); None = a searched corner (the
        template stays unless the search gave a `refresh` patch (`_search`); ncc = the
        search's peak, `self._best`)."""
        r = self.cfg["measurement_sigma"] ** 2
        if t.has_filter:
            t.x, t.p = kalman_update(t.x, t.p, z, r)
        else:
            t.x, t.p = init_from_two(t.pos, z, self._ego_of(t, u), r)
            t.has_filter = True
        # position relative to the background: the run's own displacement minus the
        # background's (only differences within a run of consecutive frames are used)
        b = t.bhist[-1] + ((z - t.pos) - self._background_of(t))
        t.bhist = np.vstack([t.bhist[1:], b[None]])
        t.bsum = np.zeros(2)
        t.pos = z.copy()
        if tmpl is None:
            t.ncc = self._best[id(t)]
            if refresh is not None:
                t.tmpl = refresh
        else:
            t.ncc = float(np.dot(t.tmpl, tmpl))
            t.tmpl = tmpl
        t.hits += 1
        t.seen += 1
        t.missed = 0
        t.hist = np.vstack([t.hist[1:], z[None]])
        t.out = z.copy()

    def _background_of(self, t: Track) -> np.ndarray:
        """The track's background displacement this frame (Scratch::background_of)."""
        if self._field_bg:
            return self.bg_d + self._delta[id(t)]
        return self.bg_d

    def _ego_of(self, t: Track, u) -> tuple[float, float]:
        """The track's camera displacement this frame (Scratch::ego_of)."""
        if self._field_ego:
            d = self._delta[id(t)]
            return (u[0] - float(d[0]), u[1] - float(d[1]))
        return u

    def _field_offsets(self, field, field_ego: bool, measured: bool) -> None:
        self._delta = {}
        self._field_bg = self._field_ego = False
        if field is None:
            return
        sc, rot, cx, cy = (float(v) for v in field)
        for t in self.tracks:
            dx, dy = float(t.pos[0]) - cx, float(t.pos[1]) - cy
            self._delta[id(t)] = np.array([sc * dx - rot * dy, sc * dy + rot * dx])
        self._field_bg = measured
        self._field_ego = bool(field_ego)

    def _accumulate(self, t: Track, z: np.ndarray, h: np.ndarray) -> None:
        """Structure normal equations: info += B^T B / r, ivec += B^T (z - t) / r."""
        r = self.cfg["measurement_sigma"] ** 2
        b = h[:, :3].copy()
        if self.rank == 2:
            b[:, 2] = 0.0
        d = z - h[:, 3]
        t.info = t.info + b.T @ b / r
        t.ivec = t.ivec + b.T @ d / r
        t.zz = t.zz + float(d @ d) / r
        t.s_count += 1
        if t.s_count >= 2:
            sol = solve_structure(t.info, t.ivec, self.rank)
            if sol is None:
                t.s_known = False
                t.admitted = False
                return
            t.s, t.s_cov = sol
            t.s_known = True
            self._admit(t)

    def _gaze_anchors(self):
        """The gaze's anchors (rust/track/structure.rs): the GAZE_ANCHORS admitted
        corners with known structure from >= MIN_ANCHOR_FRAMES frames nearest the previous
        gaze (this frame's positions; ties: lower id) and the least-norm affine weights
        (sum 1) that make their structure the origin, before this frame's update; None with
        fewer, a singular system or a weight beyond MAX_ANCHOR_WEIGHT."""
        g = self.gaze
        adm = [
            t for t in self.tracks if t.admitted and t.s_known and t.s_count >= MIN_ANCHOR_FRAMES
        ]
        if len(adm) < GAZE_ANCHORS or g is None:
            return None
        adm.sort(key=lambda t: (float(np.sum((t.out - g) ** 2)), t.id))
        anc = adm[:GAZE_ANCHORS]
        r = self.rank
        a = np.vstack([np.array([t.s[:r] for t in anc]).T, np.ones(len(anc))])
        b = np.zeros(r + 1)
        b[r] = 1.0
        try:
            lam = a.T @ np.linalg.solve(a @ a.T, b)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(lam)) or np.abs(lam).max() > MAX_ANCHOR_WEIGHT:
            return None
        return anc, lam

    def _reanchor(self, anchors, h):
        """Move the affine origin to the anchors' point c = sum lam s (their structure after
        this frame's update): every track's normal equations re-expressed for s' = s - c,
        s -= c, and h's translation += B c; every prediction is unchanged and the gaze stays
        on the same object point while the structure estimates settle."""
        anc, lam = anchors
        if not all(t.s_known for t in anc):  # (tracks are dropped after this stage)
            return h
        r = self.rank
        c = np.zeros(3)
        c[:r] = sum(w * t.s[:r] for w, t in zip(lam, anc))
        for t in self.tracks:
            if t.s_count == 0:
                continue
            t.zz = t.zz - 2.0 * float(c @ t.ivec) + float(c @ t.info @ c)
            t.ivec = t.ivec - t.info @ c
            if t.s_known:
                t.s = t.s - c
        h = h.copy()
        b = h[:, :3].copy()
        if r == 2:
            b[:, 2] = 0.0
        h[:, 3] = h[:, 3] + b @ c
        return h

    def _structure_chi2(self, t: Track) -> float:
        """Residual of the track's structure fit per degree of freedom:
        (zz - ivec . s) / (2 s_count - r), zz = sum |z - t|^2 / r over its frames."""
        dof = 2 * t.s_count - self.rank
        return max(t.zz - float(t.ivec @ t.s), 0.0) / max(dof, 1)

    def _admit(self, t: Track) -> None:
        """Admission to the object set: `admit_frames` frames of structure whose fit is
        good (chi2/dof <= admit_chi2) and a motion that is not the background's; an
        admitted corner whose fit degrades (chi2/dof > revoke_chi2) leaves the set."""
        cfg = self.cfg
        chi = self._structure_chi2(t)
        if t.admitted:
            if chi > cfg["revoke_chi2"]:
                self._demote(t)
            return
        a = cfg["admit_frames"]
        # the background test over the frames with structure only (s_count: AFFINE frames
        # since initialisation or birth), whose background motion was estimated; before
        # initialisation it was assumed static (-u), which a panning background is not
        if t.s_count >= a and chi <= cfg["admit_chi2"]:
            if self._moves_with_background(t, a, t.s_count) is False:
                t.admitted = True

    @staticmethod
    def _demote(t: Track) -> None:
        """Out of the object set; the structure stays, for outlier rejection."""
        t.admitted = False
        t.bad_run = 0

    def _moves_with_background(
        self, t: Track, min_frames: int, max_frames: int | None = None
    ) -> bool | None:
        """Has the track stayed within `background_px` of the background's motion over its
        last n = min(hits, F, max_frames) consecutive frames? None with fewer than
        min_frames."""
        f = self.cfg["history_frames"]
        n = min(t.hits, f) if max_frames is None else min(t.hits, f, max_frames)
        if n < min_frames:
            return None
        dev = t.bhist[f - n :] - t.bhist[f - n]
        return bool(np.max(np.hypot(dev[:, 0], dev[:, 1])) <= self.cfg["background_px"])

    def _member(self, t: Track) -> int:
        if t.admitted:
            return MEMBER_OBJECT
        if self._moves_with_background(t, self.cfg["admit_frames"]):
            return MEMBER_BACKGROUND
        return MEMBER_UNKNOWN

    def _background(self, match: dict[int, int], z_all: np.ndarray, u, core, measured=None):
        """This frame's background displacement: `measured` when given (the surround's image
        motion from the ego-motion estimator); else in AFFINE mode the median displacement
        of the Kalman-matched, non-admitted corners seen in the previous frame outside the
        box of the object's core `core` (the basis set: the basis_corners admitted ones
        with the longest structure history, ties: lower id) (>= MIN_SURROUND of them,
        >= MIN_OBJECT_BOX in the core), else the static world moved by the ego-motion, -u."""
        if measured is not None:
            return np.array(measured, dtype=np.float64)
        bg = -np.array(u, dtype=np.float64)
        if self.mode != AFFINE:
            return bg
        if len(core) < MIN_OBJECT_BOX:
            return bg
        obj = np.array([self.tracks[i].pos for i in core])
        lo, hi = obj.min(axis=0), obj.max(axis=0)
        d = []
        for i in sorted(match):
            t = self.tracks[i]
            if t.admitted or t.missed != 0:
                continue
            if (t.pos < lo).any() or (t.pos > hi).any():
                d.append(z_all[match[i]] - t.pos)
        if len(d) < MIN_SURROUND:
            return bg
        return np.median(np.array(d), axis=0)

    def _kalman_gaze(self, g: np.ndarray, match: dict[int, int], z_all: np.ndarray):
        """KALMAN-mode gaze of the affine method: the fixation point moves with the
        corners around it, g += sum w d / sum w over the Kalman-matched corners seen in the
        previous frame (d = displacement, w = exp(-|pos - g|^2 / (2 gaze_sigma^2)) on their previous
        positions); unchanged when the weights vanish."""
        sig2 = self.cfg["gaze_sigma"] ** 2
        wsum = 0.0
        acc = np.zeros(2)
        for i in sorted(match):
            t = self.tracks[i]
            if t.missed != 0:  # not seen in the previous frame: no one-frame displacement
                continue
            dp = t.pos - g
            w = math.exp(-float(dp @ dp) / (2.0 * sig2))
            wsum += w
            acc = acc + w * (z_all[match[i]] - t.pos)
        if not wsum > 1e-300:
            return g.copy()
        return g + acc / wsum

    # -- the step
    def step(
        self,
        frame: np.ndarray,
        corners: np.ndarray,
        ego_motion=(0.0, 0.0),
        background=None,
        field=None,
        field_ego: bool = False,
        region=None,
    ) -> dict:
        cfg = self.cfg
        half = cfg["patch_size"] // 2
        side2 = (2 * half + 1) ** 2
        u = (float(ego_motion[0]), float(ego_motion[1]))
        # where the detector looked for `corners` (x0, y0, x1, y1; None: everywhere)
        if region is not None:
            r = tuple(float(v) for v in region)
            if not (len(r) == 4 and all(map(math.isfinite, r)) and r[0] <= r[2] and r[1] <= r[3]):
                raise ValueError(
                    "region must be finite (x0, y0, x1, y1) with x0 <= x1 and y0 <= y1; "
                    f"got {region!r}"
                )
            region = r
        self._region = region
        q = process_noise(cfg["process_noise"])
        self.frame_index += 1
        h_img, w_img = frame.shape
        z_all = np.array(corners, dtype=np.float64).reshape(-1, 2)  # a copy: refined below
        m = z_all.shape[0]
        if self.gaze is None:
            # before any match: the mean of the first corners (or the image centre)
            if m:
                self.gaze = z_all.mean(axis=0)
            else:
                self.gaze = np.array([(w_img - 1) / 2.0, (h_img - 1) / 2.0])
            self.com = self.gaze.copy()
        prev_gaze = self.gaze.copy()
        self.h_valid = False
        dpatch = np.zeros((m, side2))
        dvalid = np.zeros(m, dtype=bool)
        for j in range(m):
            pj = extract_patch(frame, z_all[j, 0], z_all[j, 1], half)
            if pj is not None:
                dpatch[j] = pj
                dvalid[j] = True

        # 1. predict (each track with its own camera displacement under a motion field)
        self._field_offsets(field, field_ego, background is not None)
        preds = np.zeros((len(self.tracks), 2))
        for i, t in enumerate(self.tracks):
            ut = self._ego_of(t, u)
            if t.has_filter:
                t.x, t.p = kalman_predict(t.x, t.p, q, ut)
                preds[i] = t.x[:2]
            else:
                preds[i] = t.pos - np.array(ut)
            t.state = PREDICTED
            t.out = preds[i].copy()

        # 2. gate + correlate, 3. one-to-one assignment
        pairs = []
        for i, t in enumerate(self.tracks):
            if m == 0:
                break
            if t.has_filter:
                near = self._gated(t, preds[i], z_all)
            else:
                d = z_all - preds[i]
                dist2 = np.einsum("ij,ij->i", d, d)
                rad2 = cfg["init_search_radius"] ** 2
                near = {int(j): dist2[j] / rad2 for j in np.nonzero(dist2 <= rad2)[0]}
            self._scored(i, t, near, dpatch, dvalid, pairs)
        match = greedy_assign(pairs)
        match.update(self._rematch_still(match, z_all, dpatch, dvalid))
        # tracks the detector missed, searched for directly (rust/track/search.rs); the
        # searched corners are appended after the frame's m corners
        n_searched = 0
        self._weak: set[int] = set()  # searched below search_correlation (search.rs weak)
        refresh: dict[int, np.ndarray] = {}  # searched corner -> its refreshing patch
        if cfg["search_radius"] > 0:
            found = self._search(frame, preds, match, z_all)
            if found:
                n_searched = len(found)
                for k, (i, _, patch) in enumerate(found):
                    match[i] = m + k
                    if patch is not None:
                        refresh[m + k] = patch
                # no patches: a searched corner starts no track and is never a candidate
                # of another track (rows only to keep the shapes; not dvalid, so never
                # forced)
                z_all = np.vstack([z_all] + [z[None] for _, z, _ in found])
                dpatch = np.vstack([dpatch, np.zeros((len(found), side2))])
                dvalid = np.concatenate([dvalid, np.zeros(len(found), dtype=bool)])
        # a match of a track without structure that moves unlike its neighbours (opt-in;
        # rust/track/coherence.rs)
        if cfg["coherence_px"] > 0:  # a dropped searched match no longer counts
            n_searched -= self._coherence(match, z_all, m)
        # the corner budget (update.rs evict): when more tracks took a corner than
        # max_tracks, the ones beyond it end (their corners freed, the tracks dropped at
        # the frame's end): first those outside the object set that come back after a miss,
        # then the rest outside it, then the object set's that come back, then the object
        # set's seen the frame before, the youngest (highest index) first within each;
        # forced matches below only while it has room
        evicted: set[int] = set()
        excess = len(match) - cfg["max_tracks"]
        if excess > 0:

            def budget_class(i: int) -> int:
                t = self.tracks[i]
                return 2 * int(t.admitted) + int(t.missed == 0)

            for i in sorted(match, key=lambda i: (budget_class(i), -i))[:excess]:
                n_searched -= int(match.pop(i) >= m)
                evicted.add(id(self.tracks[i]))
        self._evicted = evicted
        # every match to sub-pixel against its track's template (rust/track/refine.rs), by
        # corner; reported at the end of the frame only (every stage below uses z_all); with
        # refine_drop a track outside the object set loses a match its template refuses
        # the template's side (the window of a track outside the object set) and the object
        # set's window (refine_windows: a key absent in a config from before it, one window)
        w_ref, w_obj = refine_windows(cfg)
        refined: dict[int, np.ndarray] = {}
        if w_ref:
            lam = cfg["refine_weight"]
            for i, j in sorted(match.items()):
                ti = self.tracks[i]
                wide = not ti.admitted and self.mode == AFFINE and has_wide(ti.lk, w_ref, w_obj)
                p_al, why = align(frame, ti.lk, w_ref if wide else w_obj, z_all[j], big=w_ref)
                if p_al is not None:
                    refined[j] = z_all[j] + lam * (p_al - z_all[j])
                elif cfg["refine_drop"] and why in AGAINST_MATCH and not self.tracks[i].admitted:
                    n_searched -= int(j >= m)
                    del match[i]
        n_refined = len(refined)
        kalman_matched = sorted(match)
        if kalman_matched:
            self.com = np.mean([z_all[match[i]] for i in kalman_matched], axis=0)
        # the structure's candidates and the basis set (rust/track/affine.rs select): the
        # basis_corners admitted with the longest structure history, the object's core
        cand = [i for i in kalman_matched if self.tracks[i].s_known]
        # a weak searched match (below search_correlation) fits no basis (affine.rs select)
        admitted = [i for i in cand if self.tracks[i].admitted and i not in self._weak]
        basis_set = sorted(admitted, key=lambda i: (-self.tracks[i].s_count, self.tracks[i].id))
        basis_set = basis_set[: cfg["basis_corners"]]
        # background motion (used by the observations below) and the KALMAN-mode gaze,
        # both from this frame's Kalman matches
        self.bg_d = self._background(match, z_all, u, basis_set, background)
        for t in self.tracks:  # the background's motion since each track was last seen
            t.bsum = t.bsum + self._background_of(t)
        kalman_gaze = self._kalman_gaze(prev_gaze, match, z_all)

        # 5-8. affine structure
        n_rejected = n_forced = 0
        deferred: list = []  # the surround's searched matches, kept if the budget has room
        rms_error = math.nan
        basis_inliers = basis_residual = math.nan
        forced: dict[int, int] = {}
        rejected: dict[int, int] = {}
        structure_ok = False
        h_frame = None
        if self.mode == AFFINE:
            fit1 = self._fit(basis_set, match, z_all)
            fit2 = None
            if fit1 is not None:
                # the model's health: the median normalised residual (C without the fit's
                # own variance: rust/track/affine.rs median_residual); a model that has
                # lost consensus gets the best local first fit; the share inside the gate
                basis_residual = self._median_residual(fit1, basis_set, match, z_all)
                out1 = self._outliers(fit1, basis_set, match, z_all)
                first = fit1
                fit1, basis_residual = self._regain_consensus(
                    fit1, basis_residual, basis_set, match, z_all, out1
                )
                if fit1 is not first:
                    # the gate that chose it (sigma2 0): a local group's own variance,
                    # extrapolated over the basis set, admits every corner far from it
                    out1 = self._outliers(dict(fit1, sigma2=0.0), basis_set, match, z_all)
                basis_inliers = (len(basis_set) - len(out1)) / len(basis_set)
                fit2 = self._fit([i for i in basis_set if i not in out1], match, z_all)
            if fit2 is None:
                self.mode = KALMAN
                self._clear_structure()
            else:
                structure_ok = True
                h_frame = fit2["h"]
                bad = self._outliers(fit2, cand, match, z_all)
                good = [i for i in cand if i not in bad]
                for i in cand:  # consecutive frames as a structure outlier
                    t = self.tracks[i]
                    t.bad_run = t.bad_run + 1 if i in bad else 0
                kept = [i for i in good if self.tracks[i].admitted]  # the object set's
                if kept:
                    res = [z_all[match[i]] - predict_xy(h_frame, self.tracks[i].s) for i in kept]
                    rms_error = math.sqrt(float(np.mean(np.sum(np.square(res), axis=1))))
                keep, deferred = self._keep_background(bad, match, z_all, m)
                bad -= keep
                if cfg["apply_structure"]:
                    for i in sorted(bad):
                        rejected[i] = match.pop(i)
                    n_rejected = len(rejected)
                    forced = self._force(fit2, match, z_all, dpatch, dvalid)
                    # only while the corner budget has room: the youngest beyond it are not
                    # made (update.rs cap_forced)
                    room = max(cfg["max_tracks"] - len(match), 0)
                    for i in sorted(forced)[room:]:
                        del forced[i]
                    n_forced = len(forced)

        # 6/10. update observed tracks (a rejected track may still be forced elsewhere)
        for i, j in rejected.items():
            self.tracks[i].state = REJECTED
            self.tracks[i].out = z_all[j].copy()
        for i, j in match.items():
            t = self.tracks[i]
            # a detection refreshes the template; a searched corner keeps it (no drift)
            # unless its appearance has changed (REFRESH_MARGIN)
            self._observe(t, z_all[j], dpatch[j] if j < m else None, u, refresh.get(j))
            t.state = MATCHED
        for i, j in forced.items():
            t = self.tracks[i]
            self._observe(t, z_all[j], dpatch[j], u)
            t.state = FORCED
        for t in self.tracks:
            if t.state in (PREDICTED, REJECTED):
                t.missed += 1
                t.hits = 0

        # new tracks from every corner no track took
        taken = set(match.values()) | set(forced.values())
        n_new = 0
        # the frame's own corners only, none a searched corner lies on (update.rs
        # at_searched), while fewer than max_tracks tracks are observed
        searched = [z_all[j] for j in match.values() if j >= m]
        observed = sum(t.state in (MATCHED, FORCED) for t in self.tracks)
        for j in range(m):
            if j in taken:
                continue
            if observed >= cfg["max_tracks"]:
                break
            if any(
                math.hypot(c[0] - z_all[j, 0], c[1] - z_all[j, 1]) < DUPLICATE_PX for c in searched
            ):
                continue
            observed += 1
            # every other column starts at its zero (codes.column_zero)
            t = Track(cfg["patch_size"], cfg["history_frames"], w_ref)
            t.id = self.next_id
            self.next_id += 1
            t.pos = z_all[j].copy()
            t.tmpl = dpatch[j]
            t.tmpl0 = dpatch[j]
            t.hits = 1
            t.seen = 1
            t.hist[-1] = z_all[j]
            t.state = NEW
            t.out = z_all[j].copy()
            t.ncc = 1.0  # its own template
            self.tracks.append(t)
            n_new += 1
        # the surround's searched matches, while the budget has room, else predicted: not
        # a rejection either way (update.rs keep_deferred)
        for i, j, hits in deferred:
            t = self.tracks[i]
            if t.state != REJECTED:
                continue  # forced elsewhere
            n_rejected -= 1
            if observed >= cfg["max_tracks"]:
                t.state = PREDICTED  # took no corner; the miss is counted
                t.out = preds[i].copy()
                continue
            t.hits = hits  # the rejection was counted as a miss
            self._observe(t, z_all[j], None, u, refresh.get(j))
            t.state = MATCHED
            observed += 1

        # 7. structure of every corner seen this frame
        if structure_ok:
            anchors = self._gaze_anchors()
            for i, t in enumerate(self.tracks):
                if t.admitted and t.bad_run >= cfg["revoke_after"]:
                    self._demote(t)
                # a weak searched match (still the track's observation: MATCHED) adds nothing
                # to its structure (structure.rs)
                weak_match = t.state == MATCHED and i in self._weak
                if t.state in (MATCHED, FORCED, NEW) and not weak_match:
                    self._accumulate(t, t.out, h_frame)
            if anchors is not None:
                h_frame = self._reanchor(anchors, h_frame)
            self.h = h_frame.copy()
            self.h_valid = True

        # 9. gaze
        if self.mode == AFFINE and structure_ok and cfg["apply_structure"]:
            self.gaze = h_frame[:, 3].copy()
        elif cfg["apply_structure"]:
            self.gaze = kalman_gaze
        else:
            self.gaze = self.com.copy()

        # 3/4. KALMAN mode: try Tomasi–Kanade initialisation
        mode_out = self.mode if cfg["apply_structure"] else KALMAN
        if self.mode == KALMAN:
            self._try_initialise()
        elif (
            cfg["apply_structure"]
            and self.rank == 2
            and 0 < cfg["rank_recheck_residual"] < basis_residual
        ):
            # a planar model that misfits its basis set: the rank decided again
            # (rust/track/init.rs recheck_rank); if re-seeded, the frame's gaze is the new
            # model's translation
            if self._try_initialise(ratio=1.0, recheck=True):
                self.gaze = self.h[:, 3].copy()

        # the refined positions of the matches the structure kept, reported only
        # (refine.rs report), and the refinement templates of the tracks seen at their
        # reported positions (zeros where the window leaves the frame)
        if w_ref:
            for i, j in match.items():
                if self.tracks[i].state == MATCHED and j in refined:
                    self.tracks[i].out = refined[j].copy()
            # with refine_blend b < 1 a matched track's template is a running mean (where
            # the wider window leaves the frame the object set's alone is kept, zeros
            # around it; the band around it blended only between wide windows; refine.rs
            # capture)
            b = cfg["refine_blend"]
            o = (w_ref - w_obj) // 2
            for t in self.tracks:
                if t.state in (MATCHED, FORCED, NEW):
                    x, y = float(t.out[0]), float(t.out[1])
                    win = sample_window(frame, x, y, w_ref // 2 + 1)
                    wide = win is not None
                    if not wide and w_ref > w_obj:
                        narrow = sample_window(frame, x, y, w_obj // 2 + 1)
                        if narrow is not None:
                            win = np.zeros((w_ref + 2, w_ref + 2))
                            win[o : o + w_obj + 2, o : o + w_obj + 2] = narrow
                    if win is None:
                        t.lk = np.zeros((w_ref + 2) ** 2)
                        continue
                    if b < 1.0 and t.state == MATCHED and has_template(t.lk):
                        both_wide = wide and has_wide(t.lk, w_ref, w_obj)
                        lk = ((1.0 - b) * t.lk + b * win.ravel()).reshape(win.shape)
                        if not both_wide:  # the band: the new window's
                            inner = lk[o : o + w_obj + 2, o : o + w_obj + 2].copy()
                            lk = win.copy()
                            lk[o : o + w_obj + 2, o : o + w_obj + 2] = inner
                        t.lk = lk.ravel()
                    else:
                        t.lk = win.ravel()

        # drop stale tracks
        keep = []
        for t in self.tracks:
            if (not t.has_filter and t.missed >= 1) or id(t) in evicted:
                continue
            limit = cfg["max_missed_structured"] if t.s_known else cfg["max_missed"]
            if t.missed > limit:
                continue
            keep.append(t)
        self.tracks = keep

        n = len(self.tracks)
        for t in self.tracks:
            t.member = self._member(t)
        states = np.array([t.state for t in self.tracks], dtype=np.uint8)
        var = [np.trace(t.s_cov) / self.rank for t in self.tracks if t.s_known]
        return dict(
            ids=np.array([t.id for t in self.tracks], dtype=np.int64),
            xy=np.array([t.out for t in self.tracks], dtype=np.float64).reshape(n, 2),
            state=states,
            member=np.array([t.member for t in self.tracks], dtype=np.uint8),
            xy_sigma=np.array(
                [
                    math.sqrt(max(0.5 * (t.p[0, 0] + t.p[1, 1]), 0.0))
                    if t.has_filter
                    else cfg["measurement_sigma"]
                    for t in self.tracks
                ],
                dtype=np.float64,
            ),
            mode=int(mode_out),
            gaze=self.gaze.copy(),
            com=self.com.copy(),
            h=self.h.copy(),
            h_valid=bool(self.h_valid),
            rank=int(self.rank),
            n_detected=int(m),
            n_matched=int(np.sum(states == MATCHED)),
            n_rejected=int(n_rejected),
            n_forced=int(n_forced),
            n_searched=int(n_searched),
            n_refined=int(n_refined),
            n_new=int(n_new),
            n_predicted=int(np.sum(states == PREDICTED)),
            n_tracks=int(n),
            rms_error=float(rms_error),
            basis_inliers=float(basis_inliers),
            basis_residual=float(basis_residual),
            structure_variance=float(np.mean(var)) if var else math.nan,
            gaze_speed=float(np.hypot(*(self.gaze - prev_gaze))),
        )

    def _fit(self, idx, match, z_all):
        if len(idx) < self.cfg["min_basis_corners"]:
            return None
        s = np.array([self.tracks[i].s for i in idx])
        xy = np.array([z_all[match[i]] for i in idx])
        return fit_basis(s, xy, self.rank)

    def _median_residual(self, fit, idx, match, z_all) -> float:
        return _median(self._distances(dict(fit, sigma2=0.0), idx, match, z_all))

    def _regain_consensus(self, fit1, res1, basis_set, match, z_all, out1):
        """A first fit whose median exceeds robust_fit_residual (0 = never), or under which
        fewer than CONSENSUS_SHARE of the basis set lie inside the gate, is replaced by the
        fit of a local group (each basis corner with its LOCAL_FIT_CORNERS - 1 nearest,
        match positions; ties: earlier in the basis set) whose median over the basis set is
        within robust_fit_residual, with the least truncated cost over the basis set, if
        lower than fit1's (_consensus; ties: the earlier seed;
        rust/track/affine.rs regain_consensus); out1: the basis set's outliers under fit1."""
        limit = self.cfg["robust_fit_residual"]
        if not limit > 0:
            return fit1, res1
        nb = len(basis_set)
        if not res1 > limit and nb - len(out1) >= CONSENSUS_SHARE * nb:
            return fit1, res1
        best_cost = self._consensus(fit1, basis_set, match, z_all)[0]
        m = min(max(LOCAL_FIT_CORNERS, self.cfg["min_basis_corners"]), nb)
        z = np.array([z_all[match[i]] for i in basis_set])
        best = (fit1, res1)
        for seed in range(nb):
            d2 = (z[:, 0] - z[seed, 0]) ** 2 + (z[:, 1] - z[seed, 1]) ** 2
            group = [basis_set[k] for k in np.argsort(d2, kind="stable")[:m]]
            f = self._fit(group, match, z_all)
            if f is None:
                continue
            c, r = self._consensus(f, basis_set, match, z_all)
            if r <= limit and c < best_cost:
                best_cost, best = c, (f, r)
        return best

    def _consensus(self, fit, idx, match, z_all) -> tuple[float, float]:
        """(the truncated cost of idx under fit: the mean of min(q, robust_fit_residual),
        their median) over the normalised residuals q of _median_residual
        (rust/track/affine.rs consensus)."""
        q = self._distances(dict(fit, sigma2=0.0), idx, match, z_all)
        tau = self.cfg["robust_fit_residual"]
        cost = 0.0
        for v in q:  # in order, as the Rust sum
            cost += min(float(v), tau)
        return cost / max(len(q), 1), _median(q)

    def _keep_background(self, bad, match, z_all, n_real) -> tuple[set[int], list]:
        """The structure outliers outside the object set, not moving otherwise than the
        background over their recent frames, whose displacement since last seen is
        within background_keep_px of the background's over the same frames (bsum):
        correct matches on the surround (rust/track/affine.rs keep_background). Returns
        those matched to a detected corner (index < n_real), kept, and [(track, corner,
        hits)] of the searched ones, in track order, observed only if the corner budget
        has room after the births (else predicted)."""
        tol = self.cfg["background_keep_px"]
        keep: set[int] = set()
        deferred: list = []
        if not tol > 0:
            return keep, deferred
        for i in sorted(bad):
            t = self.tracks[i]
            if t.admitted:
                continue
            d = (z_all[match[i]] - t.pos) - t.bsum
            # a track whose own recent frames did not move with the background is no
            # corner of the surround; its history is read only for a match the
            # displacement test would keep (affine.rs)
            if (
                math.hypot(d[0], d[1]) <= tol
                and self._moves_with_background(t, self.cfg["admit_frames"]) is not False
            ):
                if match[i] < n_real:
                    keep.add(i)
                else:
                    deferred.append((i, match[i], t.hits))
        return keep, deferred

    def _distances(self, fit, idx, match, z_all) -> np.ndarray:
        """d^T C^-1 d of each track's match under `fit`, C its prediction covariance (inf
        when singular): rust/track/affine.rs distance2."""
        r = self.cfg["measurement_sigma"] ** 2
        q = np.empty(len(idx))
        for k, i in enumerate(idx):
            t = self.tracks[i]
            c = prediction_cov(fit, t.s, t.s_cov, r, self.rank)
            d = z_all[match[i]] - predict_xy(fit["h"], t.s)
            q[k] = mahalanobis2(d, c)
        return q

    def _outliers(self, fit, idx, match, z_all) -> set[int]:
        chi2 = self.cfg["structure_gate_chi2"]
        return {i for i, q in zip(idx, self._distances(fit, idx, match, z_all)) if q > chi2}

    def _coherence(self, match: dict[int, int], z_all: np.ndarray, n_real: int) -> int:
        """Drop the matches of tracks without structure whose velocity differs by more
        than coherence_px (times the frames since last seen) from all but fewer than
        COHERENCE_AGREE of their COHERENCE_NEIGHBOURS nearest matched tracks within
        COHERENCE_RADIUS px (rust/track/coherence.rs); returns how many of them were
        searched corners (index >= n_real)."""
        if len(match) <= COHERENCE_AGREE:
            return 0
        tau = self.cfg["coherence_px"]
        idx = np.array(sorted(match))
        pos = np.array([self.tracks[i].pos for i in idx])
        gap = np.array([self.tracks[i].missed + 1.0 for i in idx])
        vel = np.array([z_all[match[i]] - self.tracks[i].pos for i in idx]) / gap[:, None]
        drop = []
        for a, i in enumerate(idx):
            if self.tracks[i].s_known:
                continue  # the structure tests it (method kalman alike)
            d = pos - pos[a]
            d2 = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]
            d2[a] = np.inf
            near = [o for o in np.lexsort((idx, d2)) if d2[o] <= COHERENCE_RADIUS**2]
            near = near[:COHERENCE_NEIGHBOURS]
            if len(near) < COHERENCE_AGREE:
                continue
            dv = vel[near] - vel[a]
            agree = int(np.sum(np.hypot(dv[:, 0], dv[:, 1]) * gap[a] <= tau))
            if agree < COHERENCE_AGREE:
                drop.append(int(i))
        n_searched = sum(1 for i in drop if match[i] >= n_real)
        for i in drop:
            del match[i]
        return n_searched

    def _search(self, frame, preds, match, z_all) -> list:
        """Filtered tracks that took no corner: the template correlation
        hill-climbed from the prediction over integer offsets within search_radius (centres
        on the frame only), the peak inside the Kalman gate, refined by a parabola per axis
        unless flat; [(track, z, patch)] for those at least `least_correlation`
        (search_correlation; for a track of the object set seen in the previous frame while
        the structure is applied, its own last correlation less CORRELATION_DROP), not
        within DUPLICATE_PX of a corner another track holds; patch: the frame's patch at the
        grid peak when the peak is below search_correlation + REFRESH_MARGIN (and at least
        search_correlation) and that patch correlates at least REFRESH_BIRTH with the birth
        template `tmpl0`, else None."""
        cfg = self.cfg
        rad = cfg["search_radius"]
        r = cfg["measurement_sigma"] ** 2
        half = cfg["patch_size"] // 2
        held = [z_all[j] for j in match.values()]
        tests = cfg["apply_structure"] and self.mode == AFFINE  # the structure tests a match
        self._best: dict[int, float] = {}
        found = []
        centres = self._new_track_centres(preds, match, z_all)
        for i, t in enumerate(self.tracks):
            if i in match or not (t.has_filter or i in centres):
                continue
            # a new track (born the frame before, no filter yet; search_new_tracks) has no
            # gate: its search radius is its only bound (search.rs)
            s = None
            if t.has_filter:
                s = t.p[:2, :2] + r * _EYE2
                if np.linalg.det(s) == 0.0:
                    continue
            p = preds[i] if t.has_filter else centres[i]
            cx, cy = math.floor(p[0] + 0.5), math.floor(p[1] + 0.5)
            tmpl = self._search_template(t)
            ncc: dict[tuple[int, int], float] = {}
            bx, by = 0, 0
            while True:  # hill-climb over the 3x3 neighbourhood, within rad
                nxt = (bx, by)
                # the centre first (it is what a neighbour must beat), then row-major
                ring = [(nx, ny) for ny in range(by - 1, by + 2) for nx in range(bx - 1, bx + 2)]
                for nx, ny in [(bx, by)] + ring:
                    if (nx, ny) not in ncc:
                        x, y = cx + nx, cy + ny
                        inside = 0 <= x <= frame.shape[1] - 1 and 0 <= y <= frame.shape[0] - 1
                        pj = extract_patch(frame, float(x), float(y), half) if inside else None
                        ncc[nx, ny] = -math.inf if pj is None else float(tmpl @ pj)
                    if abs(nx) <= rad and abs(ny) <= rad and ncc[nx, ny] > ncc[nxt]:
                        nxt = (nx, ny)
                if nxt == (bx, by):
                    break
                bx, by = nxt
            best = ncc[bx, by]
            d = np.array([cx + bx - p[0], cy + by - p[1]])
            # lowered only for a track seen in the previous frame (search.rs)
            least = least_correlation(cfg, tests and t.admitted and t.missed == 0, t.ncc)
            self._best[id(t)] = best
            if s is not None and mahalanobis2(d, s) > cfg["gate_chi2"]:
                continue

            def sub(lo, c, hi):
                den = lo - 2.0 * c + hi
                if den < -FLAT_CURVATURE and math.isfinite(lo) and math.isfinite(hi):
                    return min(max(0.5 * (lo - hi) / den, -0.5), 0.5)
                return 0.0

            ox = sub(ncc[bx - 1, by], best, ncc[bx + 1, by])
            oy = sub(ncc[bx, by - 1], best, ncc[bx, by + 1])
            z = np.array([cx + bx + ox, cy + by + oy], dtype=np.float64)
            if best < least:
                # judged again at the sub-pixel peak: the bilinear patch centred there
                pz = normalised(sample_window(frame, float(z[0]), float(z[1]), half))
                if pz is not None:
                    best = max(best, float(tmpl @ pz))
                    self._best[id(t)] = best
                if best < least:
                    continue
            if any(math.hypot(c[0] - z[0], c[1] - z[1]) < DUPLICATE_PX for c in held):
                continue
            held.append(z)
            floor = cfg["search_correlation"]
            fresh = None
            if floor <= best < floor + REFRESH_MARGIN:
                fresh = extract_patch(frame, float(cx + bx), float(cy + by), half)
                if fresh is not None and float(t.tmpl0 @ fresh) < REFRESH_BIRTH:
                    fresh = None
            found.append((i, z, fresh))
            if best < floor:
                self._weak.add(i)
        return found

    def _new_track_centres(self, preds, match, z_all) -> dict[int, np.ndarray]:
        """With search_new_tracks, the search centre of each new track (no filter, not
        matched) whose last position lies in the frame's detection region: its position
        moved by the median displacement (per axis; the mean of the middle two for an even
        count) of its CENTRE_NEIGHBOURS nearest tracks within CENTRE_RADIUS px (last
        positions; ties: lower index) that took a corner this frame and were seen in the
        previous one, with at least CENTRE_LEAST of them; else its prediction
        (rust/track/search.rs `new_track_centres`). {track index: centre}."""
        if not self.cfg["search_new_tracks"]:
            return {}
        reg = self._region
        todo = [
            i
            for i, t in enumerate(self.tracks)
            if i not in match
            and not t.has_filter
            and (reg is None or (reg[0] <= t.pos[0] < reg[2] and reg[1] <= t.pos[1] < reg[3]))
        ]
        centres = {i: preds[i] for i in todo}
        seen = [i for i in sorted(match) if self.tracks[i].missed == 0]
        if len(seen) < CENTRE_LEAST:
            return centres
        pos = np.array([self.tracks[i].pos for i in seen])
        disp = np.array([z_all[match[i]] - self.tracks[i].pos for i in seen])
        order = np.arange(len(seen))
        for i in todo:
            x, y = self.tracks[i].pos
            dx, dy = pos[:, 0] - x, pos[:, 1] - y
            d2 = dx * dx + dy * dy
            near = [b for b in np.lexsort((order, d2)) if d2[b] <= CENTRE_RADIUS**2]
            near = near[:CENTRE_NEIGHBOURS]
            if len(near) < CENTRE_LEAST:
                continue
            # the median per axis, as the surround's background displacement
            centres[i] = self.tracks[i].pos + np.median(disp[near], axis=0)
        return centres

    def _search_template(self, t: Track) -> np.ndarray:
        """The template a search correlates: with search_running_mean the normalised central
        patch_size^2 of the track's refinement template (the running mean of its aligned
        windows) when it has one and it is not flat, else its last detection's patch
        (search.rs `centre_of`)."""
        cfg = self.cfg
        ps, w = cfg["patch_size"], cfg["refine_window"]
        if not cfg["search_running_mean"] or w < ps or not has_template(t.lk):
            return t.tmpl
        m = template_window(cfg) + 2
        o = (m - ps) // 2
        c = normalised(t.lk.reshape(m, m)[o : o + ps, o : o + ps])
        return t.tmpl if c is None else c

    def _rematch_still(self, match, z_all, dpatch, dvalid) -> dict[int, int]:
        """When fewer than STILL_FRACTION of the object set's tracks seen in the previous
        frame (admitted, filtered, not missed; >= min_basis_corners of them) matched, the
        motion model failed (a stop, a reversal): each unmatched one is matched again among
        the free corners, same gate and radius, centred on its last position moved by the
        ego-motion (the prediction less one frame's velocity). Method affine only."""
        cfg = self.cfg
        seen = [
            i for i, t in enumerate(self.tracks) if t.admitted and t.has_filter and t.missed == 0
        ]
        hit = sum(1 for i in seen if i in match)
        m = z_all.shape[0]
        if (
            not cfg["apply_structure"]
            or m == 0
            or len(seen) < cfg["min_basis_corners"]
            or hit >= STILL_FRACTION * len(seen)
        ):
            return {}
        free = np.ones(m, dtype=bool)
        free[list(match.values())] = False
        pairs: list[tuple[float, int, int]] = []
        for i in seen:
            if i in match:
                continue
            t = self.tracks[i]
            near = self._gated(t, np.array([t.x[0] - t.x[2], t.x[1] - t.x[3]]), z_all, free)
            self._scored(i, t, near, dpatch, dvalid, pairs)
        return greedy_assign(pairs)

    def _gated(self, t, centre, z_all, free=None) -> dict[int, float]:
        """The corners (free ones, when `free` is given) within max_search_radius of
        `centre` and inside filtered track t's gate, S = P[:2, :2] + R: {corner: its
        normalised distance d^T S^-1 d / gate_chi2} (rust/track/match_.rs `candidates`)."""
        cfg = self.cfg
        d = z_all - centre
        dist2 = np.einsum("ij,ij->i", d, d)
        ok = dist2 <= cfg["max_search_radius"] ** 2
        if free is not None:
            ok &= free
        cand = np.nonzero(ok)[0]
        m2 = mahalanobis2_rows(d[cand], t.p[:2, :2] + cfg["measurement_sigma"] ** 2 * _EYE2)
        inside = m2 <= cfg["gate_chi2"]
        return dict(zip(cand[inside].tolist(), (m2[inside] / cfg["gate_chi2"]).tolist()))

    def _scored(self, i, t, near, dpatch, dvalid, pairs) -> None:
        """Append (score, i, corner) for every valid corner of `near` that correlates with
        track t's template at least min_correlation; score = the correlation minus
        match_distance_weight times the normalised distance (rust/track/match_.rs)."""
        cfg = self.cfg
        for j, q_near in near.items():
            if dvalid[j]:
                sc = float(t.tmpl @ dpatch[j])
                if sc >= cfg["min_correlation"]:
                    pairs.append((sc - cfg["match_distance_weight"] * q_near, i, j))

    def _force(self, fit, match, z_all, dpatch, dvalid) -> dict[int, int]:
        """SPEC step 8: correlate near the structure-predicted position of unmatched corners."""
        cfg = self.cfg
        r = cfg["measurement_sigma"] ** 2
        free = np.ones(z_all.shape[0], dtype=bool)
        free[list(match.values())] = False
        pairs = []
        for i, t in enumerate(self.tracks):
            # a track the corner budget ended this frame is forced nowhere (forced.rs)
            if i in match or not t.admitted or not free.any() or id(t) in self._evicted:
                continue
            p = predict_xy(fit["h"], t.s)
            c = prediction_cov(fit, t.s, t.s_cov, r, self.rank)
            d = z_all - p
            dist2 = np.einsum("ij,ij->i", d, d)
            cand = np.nonzero(free & dvalid & (dist2 <= cfg["max_force_radius"] ** 2))[0]
            for j, m2 in zip(cand.tolist(), mahalanobis2_rows(d[cand], c).tolist()):
                if m2 <= cfg["structure_gate_chi2"]:
                    sc = float(t.tmpl @ dpatch[j])
                    if sc >= cfg["min_correlation"]:
                        w = cfg["match_distance_weight"]
                        pairs.append((sc - w * (m2 / cfg["structure_gate_chi2"]), i, j))
        return greedy_assign(pairs)

    def _origin_under_gaze(self, pos, structure, h, rank) -> np.ndarray:
        """The structure s0 that becomes the new affine origin: h (s0, 1) = the gaze, so the
        gaze does not jump at the switch. Depth from the mean structure s_bar of the
        GAZE_NEIGHBOURS corners nearest the gaze (last-frame positions `pos`); the target
        is the gaze when the nearest corner is within gaze_hull_px or the gaze lies inside
        the convex hull of the factorised corners, else those corners' mean position (the
        gaze stays on the object set). s0 = s_bar + B^T (B B^T)^-1
        (target - t - B s_bar) for rank 3 (B^-1 (...) for rank 2), B = h[:, :rank]."""
        g = self.gaze
        d2 = np.sum((pos - g) ** 2, axis=1)
        near = np.argsort(d2, kind="stable")[:GAZE_NEIGHBOURS]
        target = g.copy()
        if d2[near[0]] > self.cfg["gaze_hull_px"] ** 2 and not _inside_hull(pos, g):
            target = pos[near].mean(axis=0)
        s0 = structure[near].mean(axis=0)
        b = h[:, :rank]
        resid = target - h[:, 3] - b @ s0[:rank]
        try:
            if rank == 3:
                s0[:3] = s0[:3] + b.T @ np.linalg.solve(b @ b.T, resid)
            else:
                s0[:2] = s0[:2] + np.linalg.solve(b, resid)
        except np.linalg.LinAlgError:  # singular basis: the neighbours' mean structure
            pass
        return s0

    def _try_initialise(self, ratio: float | None = None, recheck: bool = False) -> bool:
        """Tomasi-Kanade initialisation; with `recheck` (the rank decided again,
        rust/track/init.rs recheck_rank) from the object set's corners only, without the
        background test, and only a rank-3 result is taken. Whether the model was seeded."""
        cfg = self.cfg
        if ratio is None:
            ratio = cfg["degenerate_ratio"]
        f = cfg["history_frames"]
        elig = [t for t in self.tracks if t.state == MATCHED and t.hits >= f]
        if recheck:
            elig = [t for t in elig if t.admitted]
        if len(elig) < cfg["min_affine_corners"]:
            return False
        # corners that moved with the background over the F frames are not the object
        # (unless too few others are left: then nothing tells them apart)
        if not recheck:
            moving = [t for t in elig if self._moves_with_background(t, f) is False]
            if len(moving) >= cfg["min_affine_corners"]:
                elig = moving
        g = self.gaze  # the K nearest the fixation point: the object under the fovea
        elig.sort(key=lambda t: ((t.out[0] - g[0]) ** 2 + (t.out[1] - g[1]) ** 2, t.id))
        elig = elig[: cfg["basis_corners"]]
        w = np.zeros((2 * f, len(elig)))
        for col, t in enumerate(elig):
            w[0::2, col] = t.hist[:, 0]
            w[1::2, col] = t.hist[:, 1]
        try:
            fac = factorize(w, ratio)
            # the consensus search: keep the corners one rank-r motion explains to within
            # max_affine_residual (RMS px); background corners in the fovea are out
            fit = fac["motion"] @ fac["structure"].T + fac["centroid"][:, None]
            resid = np.sqrt(np.mean((w - fit) ** 2, axis=0))
            mask = consensus(w, resid <= cfg["max_affine_residual"], cfg, ratio)
            inl = [c for c in range(len(elig)) if mask[c]]
            if len(inl) < cfg["min_affine_corners"]:
                return False
            if len(inl) < len(elig):
                elig = [elig[c] for c in inl]
                w = w[:, inl]
                fac = factorize(w, ratio)
        except (ValueError, np.linalg.LinAlgError):
            return False
        if fac["residual_rms"] > cfg["max_affine_residual"] or (recheck and fac["rank"] != 3):
            return False
        self._clear_structure()
        rank = fac["rank"]
        r = cfg["measurement_sigma"] ** 2
        mot = fac["motion"]
        info = np.zeros((3, 3))
        for k in range(f):
            b = mot[2 * k : 2 * k + 2]
            info += b.T @ b / r
        fitw = mot @ fac["structure"].T + fac["centroid"][:, None]
        res2 = np.sum((w - fitw) ** 2, axis=0) / r  # each corner's fit residual
        h = np.zeros((2, 4))
        h[:, :3] = mot[2 * f - 2 : 2 * f]
        h[:, 3] = fac["centroid"][2 * f - 2 : 2 * f]
        s0 = self._origin_under_gaze(w[2 * f - 2 : 2 * f].T, fac["structure"], h, rank)
        st = fac["structure"] - s0
        h[:, 3] = h[:, 3] + h[:, :3] @ s0
        for col, t in enumerate(elig):
            s = st[col]
            t.info = info.copy()
            t.ivec = info @ s
            t.s_count = f
            t.zz = float(t.ivec @ s) + float(res2[col])
            sol = solve_structure(t.info, t.ivec, rank)
            if sol is not None:
                t.s, t.s_cov = sol
                t.s_known = True
                t.admitted = True
        self.rank = rank
        self.h = h
        self.h_valid = True
        self.mode = AFFINE
        return True
