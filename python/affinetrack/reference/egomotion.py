"""The twin of the Rust ego-motion estimator (`rust/core/egomotion.rs`), rule for rule.

Same pyramid, same search order, same tie-breaking: for 8-bit frames every grey level and
every SAD is exact in both, and the similarity fit of the consensus is the same
floating-point operations in the same order, so the estimates agree bit for bit
(tests/test_egomotion.py).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from affinetrack.errors import ConfigError

LEVEL1_WIDTH = 320
BLOCK = 16
LEVELS = 4
SIM_ROUNDS = 2  # refits of the similarity consensus (rust: SIM_ROUNDS)
MAX_SIM = 0.05  # largest |scale|, |rotation| of a pair's hypothesis (rust: MAX_SIM)
PAIR_VOTES = 32  # pair hypotheses from the first this many votes (rust: PAIR_VOTES)
REGIONS = 4
EARLY_STOP = 0.5
MIN_TEXTURE = 1.0
MAX_DIAMOND_STEPS = 64
LDSP = [(0, -2), (-1, -1), (1, -1), (-2, 0), (2, 0), (-1, 1), (1, 1), (0, 2)]
SDSP = [(0, -1), (-1, 0), (1, 0), (0, 1)]
HALF = [(-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)]


def level1_stride(cols: int) -> int:
    s = 1
    while cols // s > LEVEL1_WIDTH:
        s *= 2
    return s


def level1(img: np.ndarray, s: int) -> np.ndarray:
    rows, cols = img.shape
    h, w = rows // s, cols // s
    a = img.astype(np.float64)
    if s == 1:
        return a[:h, :w].astype(np.float32)
    o = s // 2 - 1
    y0 = s * np.arange(h) + o
    x0 = s * np.arange(w) + o
    v = a[np.ix_(y0, x0)] + a[np.ix_(y0, x0 + 1)]
    v = v + a[np.ix_(y0 + 1, x0)] + a[np.ix_(y0 + 1, x0 + 1)]
    return (v * 0.25).astype(np.float32)


def halve(lv: np.ndarray) -> np.ndarray:
    h, w = lv.shape[0] // 2, lv.shape[1] // 2
    a = lv.astype(np.float64)
    v = a[0 : 2 * h : 2, 0 : 2 * w : 2] + a[0 : 2 * h : 2, 1 : 2 * w : 2]
    v = v + a[1 : 2 * h : 2, 0 : 2 * w : 2] + a[1 : 2 * h : 2, 1 : 2 * w : 2]
    return (v * 0.25).astype(np.float32)


def pyramid(l1: np.ndarray) -> list[np.ndarray]:
    levels = [l1]
    for _ in range(1, LEVELS):
        levels.append(halve(levels[-1]))
    return levels


def _scaled(box, stride: float):
    if box is None:
        return None
    return (
        math.floor(box[0] / stride),
        math.floor(box[1] / stride),
        math.ceil(box[2] / stride),
        math.ceil(box[3] / stride),
    )


def _outside_mask(h: int, w: int, ex) -> np.ndarray:
    m = np.ones((h, w), dtype=bool)
    if ex is not None:
        x0, y0, x1, y1 = (max(0, v) for v in ex)
        m[min(y0, h) : min(max(y1, 0), h), min(x0, w) : min(max(x1, 0), w)] = False
    return m


def _global_mad(prev, cur, d, outside, min_count):
    """Mean |prev - cur shifted by d| over the overlap where `outside` (the mask of the
    samples outside the fovea, computed once per level) holds."""
    h, w = prev.shape
    xa, xb = max(0, -d[0]), min(w, w - d[0])
    ya, yb = max(0, -d[1]), min(h, h - d[1])
    if xb <= xa or yb <= ya:
        return None
    a = prev[ya:yb, xa:xb].astype(np.float64)
    b = cur[ya + d[1] : yb + d[1], xa + d[0] : xb + d[0]].astype(np.float64)
    m = outside[ya:yb, xa:xb]
    n = int(m.sum())
    if n < min_count or n == 0:
        return None
    return float(np.abs(a - b)[m].sum()) / n


def _min_count(lv: np.ndarray) -> int:
    return max(-(-(lv.shape[0] * lv.shape[1]) // 4), 16)


def _refine(prev, cur, lev, c, exclude, use_ex, stride):
    p, q = prev[lev], cur[lev]
    ex = _scaled(exclude, stride * (1 << lev)) if use_ex else None
    outside = _outside_mask(*p.shape, ex)
    mc = _min_count(p)
    best, bd = math.inf, c
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            d = (c[0] + dx, c[1] + dy)
            m = _global_mad(p, q, d, outside, mc)
            if m is not None and m < best:
                best, bd = m, d
    return bd


def _texture(lv: np.ndarray, bx: int, by: int, side: int) -> float:
    b = lv[by : by + side, bx : bx + side].astype(np.float64)
    return float(np.abs(np.diff(b, axis=1)).sum() + np.abs(np.diff(b, axis=0)).sum())


def _overlaps(e, x0, y0, x1, y1) -> bool:
    return x0 < e[2] and x1 > e[0] and y0 < e[3] and y1 > e[1]


def _select_blocks(p1: np.ndarray, p2: np.ndarray, ex, n_blocks: int, min_inliers: int):
    b, m = BLOCK, BLOCK // 2
    h, w = p1.shape
    blocks: list[tuple[float, int, int]] = []
    for pass_ in range(2):
        e = ex if pass_ == 0 else None
        blocks = []
        by = m
        while by + b + m <= h:
            bx = m
            while bx + b + m <= w:
                if e is None or not _overlaps(e, bx, by, bx + b, by + b):
                    h2 = b // 2  # texture measured on level 2
                    t = _texture(p2, bx // 2, by // 2, h2)
                    if t >= MIN_TEXTURE * (2 * h2 * (h2 - 1)):
                        blocks.append((t, bx, by))
                bx += b
            by += b
        if len(blocks) >= min_inliers or e is None:
            break
    order = sorted(range(len(blocks)), key=lambda k: (-blocks[k][0], k))
    count = [0] * (REGIONS * REGIONS)
    ranked = []
    for k in order:
        _, bx, by = blocks[k]
        r = (by * REGIONS // max(h, 1)) * REGIONS + bx * REGIONS // max(w, 1)
        ranked.append((count[r], len(ranked), blocks[k]))
        count[r] += 1
    ranked.sort(key=lambda t: (t[0], t[1]))
    return [t[2] for t in ranked[:n_blocks]]


def _sad(p, c, bx, by, d, rmax) -> float:
    if abs(d[0]) > rmax or abs(d[1]) > rmax:
        return math.inf
    x0, y0 = bx + d[0], by + d[1]
    h, w = c.shape
    if x0 < 0 or y0 < 0 or x0 + BLOCK > w or y0 + BLOCK > h:
        return math.inf
    a = p[by : by + BLOCK, bx : bx + BLOCK].astype(np.float64)
    q = c[y0 : y0 + BLOCK, x0 : x0 + BLOCK].astype(np.float64)
    return float(np.abs(a - q).sum())


def _sad_half(p, c, bx, by, d, hv) -> float:
    x0, y0 = bx + d[0], by + d[1]
    xl, xh = x0 + min(hv[0], 0), x0 + BLOCK - 1 + max(hv[0], 0)
    yl, yh = y0 + min(hv[1], 0), y0 + BLOCK - 1 + max(hv[1], 0)
    h, w = c.shape
    if xl < 0 or yl < 0 or xh >= w or yh >= h:
        return math.inf
    cf = c.astype(np.float64)
    base = cf[y0 : y0 + BLOCK, x0 : x0 + BLOCK]
    ox = cf[y0 : y0 + BLOCK, x0 + hv[0] : x0 + hv[0] + BLOCK]
    oy = cf[y0 + hv[1] : y0 + hv[1] + BLOCK, x0 : x0 + BLOCK]
    oxy = cf[y0 + hv[1] : y0 + hv[1] + BLOCK, x0 + hv[0] : x0 + hv[0] + BLOCK]
    if hv[0] != 0 and hv[1] == 0:
        v = (base + ox) * 0.5
    elif hv[0] == 0 and hv[1] != 0:
        v = (base + oy) * 0.5
    else:
        v = (base + ox + oy + oxy) * 0.25
    a = p[by : by + BLOCK, bx : bx + BLOCK].astype(np.float64)
    return float(np.abs(a - v).sum())


def _block_vector(p, c, bx, by, starts, rmax):
    best, bd = math.inf, (0, 0)
    for d in starts:
        v = _sad(p, c, bx, by, d, rmax)
        if v < best:
            best, bd = v, d
    if not math.isfinite(best):
        return None

    def step(best, bd, pattern):
        """One step of `pattern` around bd: the first strictly better offset wins."""
        centre = bd
        for dx, dy in pattern:
            d = (centre[0] + dx, centre[1] + dy)
            v = _sad(p, c, bx, by, d, rmax)
            if v < best:
                best, bd = v, d
        return best, bd

    if best > EARLY_STOP * BLOCK * BLOCK:
        for _ in range(MAX_DIAMOND_STEPS):
            centre = bd
            best, bd = step(best, bd, LDSP)
            if bd == centre:
                break
        best, bd = step(best, bd, SDSP)
    half = (0, 0)
    s0 = best
    if best > 0.0:
        for hv in HALF:
            v = _sad_half(p, c, bx, by, bd, hv)
            if v < s0:
                s0, half = v, hv
    # sub-pixel: a V fit per axis through the SADs half a pixel either side
    q2 = (2 * bd[0] + half[0], 2 * bd[1] + half[1])
    fx = _v_fit(
        _sad_q2(p, c, bx, by, (q2[0] - 1, q2[1])), s0, _sad_q2(p, c, bx, by, (q2[0] + 1, q2[1]))
    )
    fy = _v_fit(
        _sad_q2(p, c, bx, by, (q2[0], q2[1] - 1)), s0, _sad_q2(p, c, bx, by, (q2[0], q2[1] + 1))
    )
    return (bd[0] + 0.5 * half[0] + 0.5 * fx, bd[1] + 0.5 * half[1] + 0.5 * fy)


def _sad_q2(p, c, bx, by, q2) -> float:
    """SAD at the displacement q2 / 2 (half-pixel units; rust/core/egomotion.rs sad_q2)."""
    d = (q2[0] // 2, q2[1] // 2)
    h = (q2[0] % 2, q2[1] % 2)
    if h == (0, 0):
        return _sad(p, c, bx, by, d, math.inf)
    return _sad_half(p, c, bx, by, d, h)


def _v_fit(m: float, s0: float, p: float) -> float:
    """The minimum of a V through samples at -1, 0, +1 (rust/core/egomotion.rs v_fit)."""
    if not (math.isfinite(m) and math.isfinite(p)):
        return 0.0
    den = max(m, p) - s0
    if den <= 0.0:
        return 0.0
    return min(max(0.5 * (m - p) / den, -0.5), 0.5)


def _invalid(n_blocks: int = 0, n_inliers: int = 0, glob=None) -> dict[str, Any]:
    return {
        "motion": (0.0, 0.0),
        "global_motion": (0.0, 0.0) if glob is None else glob,
        "has_global": glob is not None,
        "confidence": 0.0,
        "n_blocks": n_blocks,
        "n_inliers": n_inliers,
        "valid": False,
        "scale": 0.0,
        "rotation": 0.0,
        "centre": (0.0, 0.0),
    }


class ReferenceEgoMotion:
    """`affinetrack._core.EgoMotion` in NumPy: the same constructor, estimate, reset,
    get_state and set_state."""

    def __init__(self, max_shift=96.0, n_blocks=32, inlier_px=1.0, min_inliers=6):
        if not (math.isfinite(max_shift) and 1.0 <= max_shift <= 4096.0):
            raise ConfigError(f"EgoMotion: max_shift must be in [1, 4096] px; got {max_shift}")
        if not 1 <= n_blocks <= 4096:
            raise ConfigError(f"EgoMotion: n_blocks must be in [1, 4096]; got {n_blocks}")
        if not (math.isfinite(inlier_px) and 0.0 < inlier_px <= 64.0):
            raise ConfigError(f"EgoMotion: inlier_px must be in (0, 64]; got {inlier_px}")
        if not 1 <= min_inliers <= n_blocks:
            raise ConfigError(
                f"EgoMotion: min_inliers must be in [1, n_blocks={n_blocks}]; got {min_inliers}"
            )
        self.params = {
            "max_shift": float(max_shift),
            "n_blocks": int(n_blocks),
            "inlier_px": float(inlier_px),
            "min_inliers": int(min_inliers),
        }
        self.reset()

    def reset(self) -> None:
        self._prev: list[np.ndarray] | None = None
        self._stride: int | None = None
        self._vector = (0.0, 0.0)
        self._undo: tuple | None = None

    def undo(self) -> None:
        if self._undo is not None:
            self._prev, self._stride, self._vector = self._undo
            self._undo = None

    def get_state(self) -> dict[str, Any]:
        return {
            "params": dict(self.params),
            "stride": self._stride,
            "level1": None if self._prev is None else self._prev[0].copy(),
            "vector": self._vector,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        other = ReferenceEgoMotion(**state["params"])
        if state["level1"] is not None:
            other._prev = pyramid(np.asarray(state["level1"], dtype=np.float32))
            other._stride = int(state["stride"])
        other._vector = (float(state["vector"][0]), float(state["vector"][1]))
        self.__dict__.update(other.__dict__)

    def estimate(self, frame: np.ndarray, exclude=None) -> dict[str, Any]:
        self._undo = (self._prev, self._stride, self._vector)
        s = level1_stride(frame.shape[1])
        cur = pyramid(level1(frame, s))
        prev, pstride = self._prev, self._stride
        if prev is not None and pstride == s and prev[0].shape == cur[0].shape:
            out = self._compare(prev, cur, s, exclude)
        else:
            out = _invalid()
        self._prev, self._stride = cur, s
        if out["valid"]:
            self._vector = (out["motion"][0] / s, out["motion"][1] / s)
        else:
            self._vector = (0.0, 0.0)
        return out

    def _compare(self, prev, cur, s, exclude):
        top = LEVELS - 1
        p4, c4 = prev[top], cur[top]
        if p4.shape[1] < 4 or p4.shape[0] < 4:
            return _invalid()
        stride_top = s * float(1 << top)
        ex = _scaled(exclude, stride_top)
        mc = _min_count(p4)
        outside = _outside_mask(*p4.shape, ex)
        if int(outside.sum()) < mc:
            ex = None
            outside = _outside_mask(*p4.shape, None)
        r = math.ceil(self.params["max_shift"] / stride_top)
        best, bd = math.inf, (0, 0)
        for dy in range(-r, r + 1):
            for dx in range(-r, r + 1):
                m = _global_mad(p4, c4, (dx, dy), outside, mc)
                if m is not None and m < best:
                    best, bd = m, (dx, dy)
        d = bd
        for lev in range(top - 1, 0, -1):
            d = _refine(prev, cur, lev, (2 * d[0], 2 * d[1]), exclude, ex is not None, s)
        glob = (2 * d[0], 2 * d[1])
        gm = (float(s * glob[0]), float(s * glob[1]))
        p1, c1 = prev[0], cur[0]
        ex1 = _scaled(exclude, float(s))
        nb, mi = self.params["n_blocks"], self.params["min_inliers"]
        blocks = _select_blocks(p1, prev[1], ex1, nb, mi)
        rmax = math.ceil(self.params["max_shift"] / s) + 2
        pv = (_round_half_away(self._vector[0]), _round_half_away(self._vector[1]))
        votes, vpos = [], []
        half = float(BLOCK // 2)
        for _, bx, by in blocks:
            v = _block_vector(p1, c1, bx, by, [glob, pv, (0, 0)], rmax)
            if v is not None:
                votes.append(v)
                vpos.append((bx + half, by + half))
        n = len(votes)
        if n < self.params["min_inliers"]:
            return _invalid(n, 0, gm)
        band = self.params["inlier_px"]

        def near(a, b):
            return abs(a[0] - b[0]) <= band and abs(a[1] - b[1]) <= band

        best, best_n = 0, 0
        for i, v in enumerate(votes):
            c = sum(1 for w in votes if near(v, w))
            if c > best_n:
                best, best_n = i, c

        def agrees(h, m: int) -> bool:  # vote m within the band of h at its block
            return near(votes[m], _similarity_at(h, vpos[m]))

        hyp = ((0.0, 0.0), votes[best], 0.0, 0.0)  # the mode, then each pair's similarity
        min_d2 = float(4 * BLOCK * BLOCK)
        n_pair = min(n, PAIR_VOTES)
        for i in range(n_pair):
            for j in range(i + 1, n_pair):
                h = _similarity_through(votes, vpos, i, j, min_d2)
                if h is None:
                    continue
                c = sum(1 for m in range(n) if agrees(h, m))
                if c > best_n:
                    hyp, best_n = h, c
        inl = [agrees(hyp, m) for m in range(n)]
        k = sum(inl)
        if k < self.params["min_inliers"]:
            return _invalid(n, k, gm)
        fit = _similarity_fit(votes, vpos, inl, k)
        for _ in range(SIM_ROUNDS):
            new = [agrees(fit, m) for m in range(n)]
            k2 = sum(new)
            if k2 < self.params["min_inliers"]:
                break
            inl, k = new, k2
            fit = _similarity_fit(votes, vpos, inl, k)
        if exclude is not None:
            centre = (0.5 * (exclude[0] + exclude[2]), 0.5 * (exclude[1] + exclude[3]))
            q = (centre[0] / s, centre[1] / s)
        else:
            q = (0.5 * p1.shape[1], 0.5 * p1.shape[0])
            centre = (s * q[0], s * q[1])
        mx, my = _similarity_at(fit, q)
        return {
            "motion": (s * mx, s * my),
            "scale": fit[2],
            "rotation": fit[3],
            "centre": centre,
            "global_motion": gm,
            "has_global": True,
            "confidence": k / n,
            "n_blocks": n,
            "n_inliers": k,
            "valid": True,
        }


def _similarity_through(votes, vpos, i: int, j: int, min_d2: float):
    """`Similarity::through`: exact at votes i and j, or None."""
    px, py = vpos[j][0] - vpos[i][0], vpos[j][1] - vpos[i][1]
    d2 = px * px + py * py
    if d2 < min_d2:
        return None
    ux, uy = votes[j][0] - votes[i][0], votes[j][1] - votes[i][1]
    sc, rot = (ux * px + uy * py) / d2, (uy * px - ux * py) / d2
    if abs(sc) > MAX_SIM or abs(rot) > MAX_SIM:
        return None
    return (vpos[i], votes[i], sc, rot)


def _similarity_fit(votes, vpos, inl, k: int):
    """(centroid, mean, scale, rotation): `Similarity::fit` of the Rust core."""
    px = py = vx = vy = 0.0
    for i in range(len(votes)):
        if inl[i]:
            px += vpos[i][0]
            py += vpos[i][1]
            vx += votes[i][0]
            vy += votes[i][1]
    px, py, vx, vy = px / k, py / k, vx / k, vy / k
    ss = sa = sb = 0.0
    for i in range(len(votes)):
        if inl[i]:
            dx, dy = vpos[i][0] - px, vpos[i][1] - py
            ux, uy = votes[i][0] - vx, votes[i][1] - vy
            ss += dx * dx + dy * dy
            sa += dx * ux + dy * uy
            sb += dx * uy - dy * ux
    if ss >= float(k) * float(BLOCK * BLOCK):
        return (px, py), (vx, vy), sa / ss, sb / ss
    return (px, py), (vx, vy), 0.0, 0.0


def _similarity_at(fit, p) -> tuple[float, float]:
    """The fitted motion at p (`Similarity::at`)."""
    (cx, cy), (vx, vy), sc, rot = fit
    dx, dy = p[0] - cx, p[1] - cy
    return (vx + sc * dx - rot * dy, vy + sc * dy + rot * dx)


def _round_half_away(v: float) -> int:
    """Rust's f64::round: halves away from zero."""
    return int(math.copysign(math.floor(abs(v) + 0.5), v))
