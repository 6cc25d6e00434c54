"""Accuracy of a tracker run against ground truth.

A `RunRecord` is one run of any tracker (affinetrack, the KLT baseline, ...): per frame the
track ids, positions and which rows claim the corner was seen there, plus the gaze and the
centre of mass. A truth object says where a tracked point really is in every frame:

- `SceneTruth`: exact truth from `affinetrack.synthetic.Scene` (surface points, visibility);
- `ReferenceTracks`: a ``frame,point_id,x,y`` CSV (cmu_hotel reference tracks, oxford
  ``gt_tracks.csv``; points may be absent from some frames);
- `FlowTruth`: a dense ground-truth flow between two frames (Middlebury pairs).

`score(record, truth)` returns a dict of metrics. The rules (also in docs/compare.md):

Binding. Each track id is bound to a truth point at its first observed row (its birth):
SceneTruth takes the front-most surface point under the birth position — on the object, the
background, the occluder or the second object (`Scene.surface_at`), so every reported track
is scored, and the figures are also given per surface (``groups``: "object", "background",
"occluder", "second object"); only a track born off the image is unbound. ReferenceTracks
takes the nearest reference point within ``bind_px`` = 1.5 px in that frame (none: unbound;
the nearest is an ignored id: unbound too); FlowTruth binds every track born in the first
frame where the flow is known. Unbound tracks are excluded from the accuracy counts but
counted (``n_unbound``, ``unbound_rows``).

Rows. Every later observed row of a bound track is compared with its truth point's
position moved by the track's offset at birth (birth position minus the truth point's
position there): what is scored is the displacement since association, so two detectors
that place the same corner 1 px apart are scored alike (for SceneTruth the offset is 0 by
construction). A row is *correct* if the truth point is visible (present) in that frame and
the row is at most ``correct_px`` from it; *false* if the error exceeds ``false_px`` or the
point is not visible / absent; otherwise *inaccurate* (neither). The birth row itself is
not scored.

Recoveries. A row whose state (``RunRecord.frame_state``) is forced after at least
`RECOVERY_GAP` = 3 frames in which its track was not observed is a recovery; it is correct
when the row is correct (within ``correct_px`` of the truth), false otherwise.

Metrics (NaN with a reason in ``reasons`` when they cannot be computed):

- ``correct_per_frame``: mean number of correct rows per frame over frames 1..F-1 (frame 0
  cannot hold a match).
- ``false_rate``: false rows / scored rows (all later observed rows of bound tracks).
- ``median_error``: median px error over scored rows whose truth point is visible/present.
- ``survival``: mean over bound tracks observed at least once after birth of the number of
  frames from birth to the last correct row of the initial run of correct rows (the run
  ends at the first scored row that is not correct; frames in which the track is not
  observed do not end it, so a corner recovered after an occlusion keeps surviving).
  A track that was never observed after its birth is a detection, not a track, and is not
  counted (``n_single``).
- ``survival_end``: of the tracks bound in the first frame, the fraction whose row in the
  last frame is correct and still in its initial correct run.
- ``gaze_fixity`` / ``com_fixity``: RMS px distance of the gaze (centre of mass) from the
  best fixed object point. SceneTruth: the 3-D object point X minimising
  sum_k |g_k - project_k(X)|^2 (linear start, then Gauss-Newton). ReferenceTracks: the
  affine motion of the reference points present in every frame by Tomasi-Kanade (rank 3),
  then the fixed affine point by least squares; `ReferenceTracks.fixity_floor` gives the
  same measure of the reference points themselves (its resolution on that sequence).
  FlowTruth: NaN (two frames).
- ``gaze_jitter`` / ``com_jitter``: RMS of the second difference g_{k+1} - 2 g_k + g_{k-1}
  (px/frame^2), no truth needed.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "FlowTruth",
    "ReferenceTracks",
    "RunRecord",
    "SceneTruth",
    "fixity_affine",
    "jitter",
    "load_suspect_ids",
    "reference_as_record",
    "score",
    "score_local_motion",
    "switch_jumps",
    "membership",
    "track_continuity",
]


# --------------------------------------------------------------------------- the run record
@dataclass
class RunRecord:
    """One tracker run, tracker-agnostic.

    name: label of the run. Per frame k (lists of length F):
        frame_ids[k] (n_k,) int64 track ids, unique within the frame;
        frame_xy[k] (n_k, 2) float64 positions (x, y) px;
        frame_observed[k] (n_k,) bool, rows that claim the corner was seen at xy.
    gaze (F, 2), com (F, 2) float64 px (NaN where undefined); seconds: tracking-loop time
    (detection included, decoding excluded). modes: optional per-frame mode names;
    timing: optional split of `seconds` by stage (name -> seconds). frame_state: optional
    per-frame (n_k,) int state codes of affinetrack (2 = forced; used for recoveries).
    frame_member: optional per-frame (n_k,) int membership codes of affinetrack (0 unknown,
    1 object set, 2 background; used by `membership`).
    Raises ValueError on inconsistent lengths, shapes or repeated ids within a frame.
    """

    name: str
    frame_ids: list[np.ndarray]
    frame_xy: list[np.ndarray]
    frame_observed: list[np.ndarray]
    gaze: np.ndarray
    com: np.ndarray
    seconds: float
    modes: list[str] = field(default_factory=list)
    timing: dict[str, float] = field(default_factory=dict)
    frame_state: list[np.ndarray] = field(default_factory=list)
    frame_member: list[np.ndarray] = field(default_factory=list)

    def __post_init__(self) -> None:
        n = len(self.frame_ids)
        if len(self.frame_xy) != n or len(self.frame_observed) != n:
            raise ValueError(
                f"{self.name}: frame_ids, frame_xy, frame_observed have lengths "
                f"{n}, {len(self.frame_xy)}, {len(self.frame_observed)}"
            )
        ids_l, xy_l, obs_l = [], [], []
        for k in range(n):
            ids = np.asarray(self.frame_ids[k], dtype=np.int64).reshape(-1)
            xy = np.asarray(self.frame_xy[k], dtype=np.float64)
            if xy.size == 0:
                xy = xy.reshape(0, 2)
            obs = np.asarray(self.frame_observed[k], dtype=bool).reshape(-1)
            if xy.ndim != 2 or xy.shape[1] != 2:
                raise ValueError(f"{self.name}, frame {k}: xy must be (n, 2); got {xy.shape}")
            if xy.shape[0] != ids.size or obs.size != ids.size:
                raise ValueError(
                    f"{self.name}, frame {k}: {ids.size} ids, {xy.shape[0]} positions, "
                    f"{obs.size} observed flags"
                )
            if np.unique(ids).size != ids.size:
                raise ValueError(f"{self.name}, frame {k}: track ids repeat within the frame")
            ids_l.append(ids)
            xy_l.append(xy)
            obs_l.append(obs)
        self.frame_ids, self.frame_xy, self.frame_observed = ids_l, xy_l, obs_l
        self.gaze = np.asarray(self.gaze, dtype=np.float64).reshape(-1, 2)
        self.com = np.asarray(self.com, dtype=np.float64).reshape(-1, 2)
        if self.gaze.shape[0] != n or self.com.shape[0] != n:
            raise ValueError(
                f"{self.name}: gaze has {self.gaze.shape[0]} rows and com "
                f"{self.com.shape[0]}; expected one per frame ({n})"
            )
        self.seconds = float(self.seconds)
        self.modes = list(self.modes)
        self.frame_state = self._per_row("frame_state", self.frame_state, "states")
        self.frame_member = self._per_row("frame_member", self.frame_member, "member codes")

    def _per_row(self, what: str, rows: list, noun: str) -> list[np.ndarray]:
        """Optional per-frame int codes, one per row of frame_ids (an empty list: none)."""
        if not rows:
            return []
        n = len(self.frame_ids)
        if len(rows) != n:
            raise ValueError(f"{self.name}: {what} has {len(rows)} frames")
        out = [np.asarray(c, dtype=np.int64).reshape(-1) for c in rows]
        for k, c in enumerate(out):
            if c.size != self.frame_ids[k].size:
                raise ValueError(
                    f"{self.name}, frame {k}: {c.size} {noun} for {self.frame_ids[k].size} ids"
                )
        return out

    @property
    def n_frames(self) -> int:
        return len(self.frame_ids)

    @property
    def fps(self) -> float:
        """Frames per second of the tracking loop (NaN when no time was measured)."""
        return self.n_frames / self.seconds if self.seconds > 0 else math.nan

    @classmethod
    def from_results(cls, name: str, results: Sequence[Any], seconds: float) -> RunRecord:
        """Build from a list of `affinetrack.tracker.FrameResult` (one per frame)."""
        return cls(
            name=name,
            frame_ids=[np.asarray(r.ids) for r in results],
            frame_xy=[np.asarray(r.xy) for r in results],
            frame_observed=[np.asarray(r.observed) for r in results],
            gaze=np.array([r.gaze for r in results], dtype=np.float64).reshape(-1, 2),
            com=np.array([r.com for r in results], dtype=np.float64).reshape(-1, 2),
            seconds=seconds,
            modes=[str(r.mode) for r in results],
            frame_state=[np.asarray(r.state) for r in results],
            frame_member=(
                [np.asarray(r.member) for r in results]
                if all(hasattr(r, "member") for r in results)
                else []
            ),
        )


# --------------------------------------------------------------------------- truths
def _frame_map(frames: Iterable[int] | None, n_truth: int) -> np.ndarray:
    """Record frame j -> truth frame; identity by default. Raises ValueError if out of range."""
    if frames is None:
        return np.arange(n_truth)
    fmap = np.asarray(list(frames), dtype=np.int64).reshape(-1)
    if fmap.size and (fmap.min() < 0 or fmap.max() >= n_truth):
        raise ValueError(f"frames must lie in [0, {n_truth - 1}]; got {fmap.min()}..{fmap.max()}")
    return fmap


class SceneTruth:
    """Exact truth from an `affinetrack.synthetic.Scene`.

    frames: the scene frame shown at each record frame (default 0, 1, 2, ...; pass e.g.
    ``range(0, n, 2)`` for a run on every second frame). A track handle is the object
    surface point (x, y, z) under the track's birth position.
    """

    kind = "exact (synthetic)"
    unbound_word = "off-image"
    group_names = {0: "object", 1: "background", 2: "occluder", 3: "second object"}

    def __init__(self, scene: Any, frames: Iterable[int] | None = None):
        self.scene = scene
        self.frames = _frame_map(frames, scene.n_frames)

    @property
    def n_frames(self) -> int:
        return int(self.frames.size)

    def bind(self, k: int, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(handles (n, 4) = surface code and surface coordinates, bound (n,)) for tracks
        born at xy in frame k: the front-most surface under each point (object, background
        or occluder); points off the image (or NaN) are unbound."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if hasattr(self.scene, "surface_at"):
            surf, coords = self.scene.surface_at(int(self.frames[k]), xy)
        else:  # a scene without surface truth: the object only
            coords, on = self.scene.backproject(int(self.frames[k]), xy)
            surf = np.where(on, 0, -1)
        surf = np.asarray(surf, dtype=np.int64).reshape(-1)
        handles = np.column_stack((surf.astype(np.float64), coords))
        return handles, surf >= 0

    def group(self, handles: np.ndarray) -> np.ndarray:
        """(n,) surface code of each handle (0 object, 1 background, 2 occluder, -1 none)."""
        h = np.asarray(handles, dtype=np.float64).reshape(-1, 4)
        return h[:, 0].astype(np.int64)

    def locate(self, k: int, handles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(true xy (n, 2), visible (n,)) of bound points in frame k."""
        h = np.asarray(handles, dtype=np.float64).reshape(-1, 4)
        surf = h[:, 0].astype(np.int64)
        if hasattr(self.scene, "locate"):
            xy, vis = self.scene.locate(int(self.frames[k]), surf, h[:, 1:])
        else:
            xy, vis = self.scene.project(int(self.frames[k]), h[:, 1:])
        return xy, np.asarray(vis, dtype=bool)

    def fixity(self, traj: np.ndarray) -> tuple[float, str, np.ndarray | None]:
        """RMS px distance of `traj` (F, 2) from the projections of the best fixed 3-D
        object point; returns (rms, reason if NaN, the point (3,) or None)."""
        ok = np.isfinite(traj).all(axis=1)
        if ok.sum() < 2:
            return math.nan, "fewer than 2 frames with a defined point", None
        ks = self.frames[: traj.shape[0]][ok]
        g = traj[ok]
        if hasattr(self.scene, "to_still"):  # a moving camera: back to the still image
            g = np.array([self.scene.to_still(int(k), p[None])[0] for k, p in zip(ks, g)])
        poses = [self.scene.pose(int(k)) for k in ks]
        rot = np.array([p[0] for p in poses])  # (m, 3, 3)
        t = np.array([p[1] for p in poses])  # (m, 3)
        f, cx, cy = float(self.scene.focal), float(self.scene.cx), float(self.scene.cy)
        # Linear start: a (R2 X + t2) = R0 X + t0 with a = (u - cx) / f, same for v.
        a = (g[:, 0] - cx) / f
        b = (g[:, 1] - cy) / f
        rows = np.concatenate(
            (a[:, None] * rot[:, 2] - rot[:, 0], b[:, None] * rot[:, 2] - rot[:, 1])
        )
        rhs = np.concatenate((t[:, 0] - a * t[:, 2], t[:, 1] - b * t[:, 2]))
        x = np.linalg.lstsq(rows, rhs, rcond=None)[0]

        def residual(xp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            p = rot @ xp + t  # (m, 3) camera coordinates
            z = p[:, 2:3]
            proj = f * p[:, :2] / z + np.array([cx, cy])
            r = (g - proj).reshape(-1)
            # d proj / dX = f (R_{0,1} / z - p_{0,1} R_2 / z^2)
            jac = f * (
                rot[:, :2, :] / z[:, :, None] - p[:, :2, None] * rot[:, 2:3, :] / z[:, :, None] ** 2
            )
            return r, jac.reshape(-1, 3)

        r, jac = residual(x)
        cost = float(r @ r)
        for _ in range(50):  # Gauss-Newton with step halving
            step = np.linalg.lstsq(jac, r, rcond=None)[0]
            for _half in range(20):
                cand = x + step
                r_c, jac_c = residual(cand)
                c_c = float(r_c @ r_c)
                if np.isfinite(c_c) and c_c <= cost:
                    break
                step = 0.5 * step
            else:
                break
            done = cost - c_c <= 1e-12 * max(cost, 1e-300)
            x, r, jac, cost = cand, r_c, jac_c, c_c
            if done:
                break
        return math.sqrt(cost / g.shape[0]), "", x


def load_suspect_ids(path: str | os.PathLike[str]) -> set[int]:
    """Point ids flagged ``suspect=1`` in a ``point_id,...,suspect`` CSV (cmu_hotel quality)."""
    out: set[int] = set()
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            if int(row["suspect"]):
                out.add(int(row["point_id"]))
    return out


class ReferenceTracks:
    """Truth from a ``frame,point_id,x,y`` CSV (0-based pixel-centre coordinates).

    path: the CSV (cmu_hotel ``reference_tracks.csv``, oxford ``gt_tracks.csv``). ignore:
    point ids to leave out (e.g. `load_suspect_ids` of ``reference_tracks_quality.csv``): a
    track whose nearest reference point is ignored is unbound. frames: the CSV frame shown
    at each record frame (default 0, 1, 2, ...). bind_px: binding radius (px). Points may be
    absent from some frames (they are then "not visible" there). A handle is the point's
    column in `table`.
    """

    kind = "reference tracks"
    unbound_word = "unbound"
    group_names = {0: "reference"}

    def __init__(
        self,
        path: str | os.PathLike[str],
        ignore: Iterable[int] = (),
        frames: Iterable[int] | None = None,
        bind_px: float = 1.5,
    ):
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        if data.shape[1] != 4:
            raise ValueError(f"{path}: expected columns frame,point_id,x,y")
        fr = data[:, 0].astype(np.int64)
        pid = data[:, 1].astype(np.int64)
        if fr.min() < 0:
            raise ValueError(f"{path}: negative frame index")
        self.point_ids = np.unique(pid)
        col = np.searchsorted(self.point_ids, pid)
        n_csv = int(fr.max()) + 1
        #: (frames in the CSV, points, 2) positions, NaN where a point is absent.
        self.table = np.full((n_csv, self.point_ids.size, 2), np.nan)
        self.table[fr, col] = data[:, 2:4]
        ign = set(int(i) for i in ignore)
        self.ignored = np.isin(self.point_ids, sorted(ign))
        self.frames = _frame_map(frames, n_csv)
        self.bind_px = float(bind_px)
        self.path = os.fspath(path)

    @property
    def n_frames(self) -> int:
        return int(self.frames.size)

    def bind(self, k: int, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(handles (n, 1) point columns, bound (n,)): nearest reference point of frame k
        within bind_px that is not ignored."""
        ref = self.table[self.frames[k]]
        present = np.flatnonzero(np.isfinite(ref).all(axis=1))
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        handles = np.full((xy.shape[0], 1), -1.0)
        bound = np.zeros(xy.shape[0], dtype=bool)
        if present.size == 0 or xy.shape[0] == 0:
            return handles, bound
        d2 = ((xy[:, None, :] - ref[present][None, :, :]) ** 2).sum(axis=2)
        near = np.argmin(d2, axis=1)
        col = present[near]
        within = d2[np.arange(xy.shape[0]), near] <= self.bind_px**2
        bound = within & ~self.ignored[col]
        handles[bound, 0] = col[bound]
        return handles, bound

    def group(self, handles: np.ndarray) -> np.ndarray:
        return np.zeros(np.asarray(handles).reshape(-1, 1).shape[0], dtype=np.int64)

    def locate(self, k: int, handles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        col = np.asarray(handles, dtype=np.float64).reshape(-1).astype(np.int64)
        xy = self.table[self.frames[k]][col]
        return xy, np.isfinite(xy).all(axis=1)

    def fixity(self, traj: np.ndarray) -> tuple[float, str, np.ndarray | None]:
        """RMS px distance of `traj` (F, 2) from the best fixed affine point of the reference
        points' Tomasi-Kanade motion; returns (rms, reason if NaN, the affine point or None)."""
        fr = self.frames[: traj.shape[0]]
        ok = np.isfinite(traj).all(axis=1)
        pts = self.table[fr]  # (F, P, 2)
        full = np.isfinite(pts).all(axis=(0, 2)) & ~self.ignored
        if full.sum() < 4:
            return math.nan, "fewer than 4 reference points present in every frame", None
        return fixity_affine(traj, pts[:, full, :], ok)

    def fixity_floor(self) -> np.ndarray:
        """The fixity of the reference points themselves: for each point present in every
        frame (and not ignored), `fixity_affine` of its own track against the motion of the
        others (leave-one-out), px. A tracker's gaze is one object point seen through the
        same affine model, so differences well below these values are below what this
        measure resolves on the sequence (the model's residual on a real, perspective
        scene). Empty when fewer than 5 such points exist."""
        pts = self.table[self.frames]
        full = np.flatnonzero(np.isfinite(pts).all(axis=(0, 2)) & ~self.ignored)
        if full.size < 5:
            return np.empty(0)
        out = np.empty(full.size)
        for i, col in enumerate(full):
            others = pts[:, np.delete(full, i), :]
            out[i] = fixity_affine(pts[:, col, :], others)[0]
        return out


def fixity_affine(
    traj: np.ndarray, points: np.ndarray, ok: np.ndarray | None = None
) -> tuple[float, str, np.ndarray | None]:
    """RMS distance of traj (F, 2) from the best fixed point of the affine motion of
    points (F, P, 2) (complete tracks). Tomasi-Kanade: W (2F x P) centred per frame, rank-3
    SVD W ~ M S; the fixed point X (3,) minimises sum_k |g_k - c_k - M_k X|^2 over the frames
    in `ok`. Returns (rms, reason if NaN, X or None)."""
    n_f = points.shape[0]
    if ok is None:
        ok = np.isfinite(traj).all(axis=1)
    if ok.sum() < 3:
        return math.nan, "fewer than 3 frames: a fixed affine point fits any path", None
    cen = points.mean(axis=1)  # (F, 2)
    w = (points - cen[:, None, :]).transpose(0, 2, 1).reshape(2 * n_f, -1)
    u, s, _ = np.linalg.svd(w, full_matrices=False)
    r = min(3, s.size)
    m = (u[:, :r] * s[:r]).reshape(n_f, 2, r)
    a = m[ok].reshape(-1, r)
    b = (traj[ok] - cen[ok]).reshape(-1)
    x = np.linalg.lstsq(a, b, rcond=None)[0]
    res = b - a @ x
    return math.sqrt(float(res @ res) / ok.sum()), "", x


class FlowTruth:
    """Dense ground-truth flow from frame 0 to frame 1 (Middlebury pairs).

    u, v (H, W): the pixel centred at integer (x, y) of frame 0 moves to
    (x + u[y, x], y + v[y, x]) in frame 1; NaN = unknown. Tracks born in frame 0 where the
    (bilinear) flow is known are bound; the handle is the birth position.
    """

    kind = "dense flow (2 frames)"
    unbound_word = "unbound"
    group_names = {0: "flow"}
    n_frames = 2

    def __init__(self, u: np.ndarray, v: np.ndarray):
        self.u = np.asarray(u, dtype=np.float64)
        self.v = np.asarray(v, dtype=np.float64)
        if self.u.shape != self.v.shape or self.u.ndim != 2:
            raise ValueError("u and v must be 2-D arrays of the same shape")

    @classmethod
    def from_npz(cls, path: str | os.PathLike[str]) -> FlowTruth:
        with np.load(path) as z:
            return cls(z["u"], z["v"])

    def _flow(self, xy: np.ndarray) -> np.ndarray:
        h, w = self.u.shape
        x, y = xy[:, 0], xy[:, 1]
        out = np.full(xy.shape, np.nan)
        ok = (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
        if not ok.any():
            return out
        x0 = np.minimum(np.floor(x[ok]).astype(np.int64), w - 2)
        y0 = np.minimum(np.floor(y[ok]).astype(np.int64), h - 2)
        fx, fy = x[ok] - x0, y[ok] - y0
        for c, img in enumerate((self.u, self.v)):
            out[ok, c] = (
                img[y0, x0] * (1 - fx) * (1 - fy)
                + img[y0, x0 + 1] * fx * (1 - fy)
                + img[y0 + 1, x0] * (1 - fx) * fy
                + img[y0 + 1, x0 + 1] * fx * fy
            )
        return out

    def bind(self, k: int, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if k != 0:
            return np.full(xy.shape, np.nan), np.zeros(xy.shape[0], dtype=bool)
        return xy.copy(), np.isfinite(self._flow(xy)).all(axis=1)

    def group(self, handles: np.ndarray) -> np.ndarray:
        return np.zeros(np.asarray(handles).reshape(-1, 2).shape[0], dtype=np.int64)

    def locate(self, k: int, handles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        handles = np.asarray(handles, dtype=np.float64).reshape(-1, 2)
        xy = handles + self._flow(handles) if k == 1 else handles.copy()
        return xy, np.isfinite(xy).all(axis=1)

    def fixity(self, traj: np.ndarray) -> tuple[float, str, np.ndarray | None]:
        return math.nan, "two frames only: any path has a fixed point", None


# --------------------------------------------------------------------------- metrics
def jitter(traj: np.ndarray) -> float:
    """RMS px/frame^2 of the second difference of traj (F, 2), over frames where three
    consecutive points are defined; NaN if there are none."""
    traj = np.asarray(traj, dtype=np.float64).reshape(-1, 2)
    if traj.shape[0] < 3:
        return math.nan
    d2 = traj[2:] - 2.0 * traj[1:-1] + traj[:-2]
    ok = np.isfinite(d2).all(axis=1)
    if not ok.any():
        return math.nan
    return math.sqrt(float((d2[ok] ** 2).sum(axis=1).mean()))


_ACCURACY_KEYS = (
    "correct_per_frame",
    "false_rate",
    "median_error",
    "survival",
    "survival_end",
)

#: State code of a forced match in `RunRecord.frame_state` (affinetrack's state codes).
FORCED = 2
#: A recovery is a forced match after at least this many frames in which the track was
#: not observed.
RECOVERY_GAP = 3


def _nan_metrics(out: dict[str, Any], reasons: dict[str, str], why: str) -> None:
    for key in _ACCURACY_KEYS:
        out[key] = math.nan
        reasons[key] = why


def _aggregate(
    rows: dict[str, np.ndarray],
    slots: dict[str, np.ndarray],
    select: np.ndarray,
    n_f: int,
) -> tuple[dict[str, Any], dict[str, str]]:
    """Accuracy metrics over the scored rows of the bound tracks in `select` (per slot)."""
    out: dict[str, Any] = {}
    reasons: dict[str, str] = {}
    sel_rows = select[rows["slot"]] if rows["slot"].size else np.zeros(0, bool)
    good, bad = rows["good"][sel_rows], rows["bad"][sel_rows]
    frame, err, vis = rows["frame"][sel_rows], rows["err"][sel_rows], rows["vis"][sel_rows]
    per_correct = np.bincount(frame[good], minlength=n_f)[:n_f]
    per_false = np.bincount(frame[bad], minlength=n_f)[:n_f]
    n_scored = int(sel_rows.sum())
    bound = slots["bound"] & select
    out.update(
        n_bound=int(bound.sum()),
        n_single=int((bound & ~slots["seen_again"]).sum()),
        scored=n_scored,
        correct=int(good.sum()),
        false=int(bad.sum()),
        false_absent=int((~vis).sum()),
        inaccurate=int((~good & ~bad).sum()),
        per_frame_correct=per_correct,
        per_frame_false=per_false,
    )
    if n_f >= 2:
        out["correct_per_frame"] = float(per_correct[1:].mean())
    else:
        out["correct_per_frame"] = math.nan
        reasons["correct_per_frame"] = "a single frame holds no match"
    if n_scored:
        out["false_rate"] = out["false"] / n_scored
    else:
        out["false_rate"] = math.nan
        reasons["false_rate"] = "no observed row of a bound track after its birth"
    errs = err[vis & np.isfinite(err)]
    if errs.size:
        out["median_error"] = float(np.median(errs))
    else:
        out["median_error"] = math.nan
        reasons["median_error"] = "no scored row with a visible truth point"
    tracked = bound & slots["seen_again"]
    if tracked.any():
        out["survival"] = float(slots["span"][tracked].mean())
    else:
        out["survival"] = math.nan
        reasons["survival"] = "no bound track observed after its birth"
    first = np.flatnonzero(bound & (slots["birth"] == 0))
    if first.size and n_f >= 2:
        out["survival_end"] = float(slots["end_ok"][first].mean())
    else:
        out["survival_end"] = math.nan
        reasons["survival_end"] = "no track bound in the first frame, or a single frame"
    rec = rows["recovery"][sel_rows]
    out["recoveries"] = int(rec.sum())
    out["recoveries_correct"] = int((rec & good).sum())
    out["recoveries_false"] = int((rec & ~good).sum())
    return out, reasons


def score(
    record: RunRecord, truth: Any = None, *, correct_px: float = 2.0, false_px: float = 5.0
) -> dict[str, Any]:
    """Score `record` against `truth` (SceneTruth, ReferenceTracks, FlowTruth or None).

    Every observed row of every bound track after its birth is scored against the truth of
    the point it was bound to (synthetic: the object, background or occluder point under its
    birth position). Returns a dict: the metrics of the module docstring over all bound
    tracks (``correct_per_frame``, ``false_rate``, ``median_error``, ``survival``,
    ``survival_end``, ``gaze_fixity``, ``com_fixity``, ``gaze_jitter``, ``com_jitter``),
    ``fps``, counts (``n_tracks``, ``n_bound``, ``n_unbound``, ``unbound_rows``, ``n_single``,
    ``scored``, ``correct``, ``false``, ``false_absent`` (false because not visible/absent),
    ``inaccurate``), recoveries checked against truth (``recoveries``,
    ``recoveries_correct``, ``recoveries_false``; a recovery is a forced match after at least
    `RECOVERY_GAP` unseen frames, correct when within `correct_px` of the truth; zero
    without ``frame_state``), ``per_frame_correct`` / ``per_frame_false`` (F,) arrays,
    ``groups``: group name -> the same metrics over the tracks bound to that group only
    (synthetic: "object", "background", "occluder"; reference/flow truth: "reference"),
    ``truth`` (its kind), the fixed points found (``gaze_point``, ``com_point``) and
    ``reasons``: metric -> why it is NaN. Raises ValueError if the record has more frames
    than the truth.
    """
    n_f = record.n_frames
    out: dict[str, Any] = {
        "name": record.name,
        "n_frames": n_f,
        "fps": record.fps,
        "seconds": record.seconds,
        "gaze_jitter": jitter(record.gaze),
        "com_jitter": jitter(record.com),
        "truth": None if truth is None else truth.kind,
        "reasons": {},
        "groups": {},
    }
    reasons: dict[str, str] = out["reasons"]
    for key in ("gaze_jitter", "com_jitter"):
        if math.isnan(out[key]):
            reasons[key] = "fewer than 3 consecutive frames with a defined point"
    all_ids = np.concatenate(record.frame_ids) if n_f else np.zeros(0, np.int64)
    out["n_tracks"] = int(np.unique(all_ids).size)
    if truth is None:
        _nan_metrics(out, reasons, "no ground truth")
        for key in ("gaze_fixity", "com_fixity"):
            out[key] = math.nan
            reasons[key] = "no ground truth"
        return out
    if n_f > truth.n_frames:
        raise ValueError(f"record has {n_f} frames but the truth only {truth.n_frames}")

    for key, traj in (("gaze", record.gaze), ("com", record.com)):
        val, why, point = truth.fixity(traj)
        out[f"{key}_fixity"] = val
        out[f"{key}_point"] = point
        if why:
            reasons[f"{key}_fixity"] = why

    slot_of: dict[int, int] = {}
    handles: list[np.ndarray] = []  # per slot
    offset_l: list[np.ndarray] = []  # birth position minus the truth point's there
    group_l: list[int] = []
    bound_l: list[bool] = []
    birth_l: list[int] = []
    alive_l: list[bool] = []  # still in its initial run of correct rows
    last_ok_l: list[int] = []  # frame of the last correct row of that run
    last_obs_l: list[int] = []  # frame of the last observed row
    seen_again_l: list[bool] = []
    end_ok_l: list[bool] = []
    unbound_rows = 0
    cols: dict[str, list[np.ndarray]] = {
        c: [] for c in ("slot", "frame", "good", "bad", "err", "vis", "recovery")
    }
    has_state = bool(record.frame_state)

    for k in range(n_f):
        obs = record.frame_observed[k]
        ids = record.frame_ids[k][obs]
        xy = record.frame_xy[k][obs]
        forced = record.frame_state[k][obs] == FORCED if has_state else np.zeros(ids.size, bool)
        slots = np.array([slot_of.get(int(i), -1) for i in ids], dtype=np.int64)
        new = slots < 0
        if new.any():
            h_new, b_new = truth.bind(k, xy[new])
            b_new = np.asarray(b_new, dtype=bool)
            g_new = truth.group(h_new)
            off = np.zeros((int(new.sum()), 2))
            if b_new.any():
                t_b, v_b = truth.locate(k, h_new[b_new])
                d = xy[new][b_new] - t_b
                d[~np.isfinite(d).all(axis=1)] = 0.0
                off[b_new] = d
            for j, i in enumerate(ids[new]):
                slot_of[int(i)] = len(bound_l)
                handles.append(h_new[j])
                offset_l.append(off[j])
                group_l.append(int(g_new[j]))
                bound_l.append(bool(b_new[j]))
                birth_l.append(k)
                alive_l.append(bool(b_new[j]))
                last_ok_l.append(k)
                last_obs_l.append(k)
                seen_again_l.append(False)
                end_ok_l.append(False)
        old = ~new
        if not old.any():
            continue
        s_old = slots[old]
        is_bound = np.array([bound_l[s] for s in s_old], dtype=bool)
        unbound_rows += int((~is_bound).sum())
        gap = k - np.array([last_obs_l[s] for s in s_old], dtype=np.int64) - 1
        for s in s_old.tolist():
            last_obs_l[s] = k
        s_b = s_old[is_bound]
        if s_b.size == 0:
            continue
        true_xy, vis = truth.locate(k, np.array([handles[s] for s in s_b]))
        true_xy = true_xy + np.array([offset_l[s] for s in s_b]).reshape(-1, 2)
        err = np.linalg.norm(xy[old][is_bound] - true_xy, axis=1)
        vis = np.asarray(vis, dtype=bool)
        good = vis & (err <= correct_px)
        bad = ~vis | ~(err <= false_px)  # NaN error (behind the camera) is false
        cols["slot"].append(s_b)
        cols["frame"].append(np.full(s_b.size, k, dtype=np.int64))
        cols["good"].append(good)
        cols["bad"].append(bad)
        cols["err"].append(np.where(vis, err, np.nan))
        cols["vis"].append(vis)
        cols["recovery"].append(forced[old][is_bound] & (gap[is_bound] >= RECOVERY_GAP))
        for s, g in zip(s_b.tolist(), good.tolist()):
            seen_again_l[s] = True
            if alive_l[s]:
                if g:
                    last_ok_l[s] = k
                else:
                    alive_l[s] = False
            if k == n_f - 1:
                end_ok_l[s] = g and alive_l[s]

    dtypes = {"slot": np.int64, "frame": np.int64, "err": np.float64}
    rows = {
        c: np.concatenate(v) if v else np.zeros(0, dtype=dtypes.get(c, bool))
        for c, v in cols.items()
    }
    birth = np.array(birth_l, dtype=np.int64)
    slots_a = {
        "bound": np.array(bound_l, dtype=bool),
        "birth": birth,
        "seen_again": np.array(seen_again_l, dtype=bool),
        "span": np.array(last_ok_l, dtype=np.int64) - birth + 1,
        "end_ok": np.array(end_ok_l, dtype=bool),
    }
    group = np.array(group_l, dtype=np.int64)
    everything = np.ones(group.size, dtype=bool)
    metrics, why = _aggregate(rows, slots_a, everything, n_f)
    out.update(metrics)
    reasons.update(why)
    out.update(
        n_unbound=int((~slots_a["bound"]).sum()),
        unbound_word=truth.unbound_word,
        unbound_rows=unbound_rows,
        has_states=has_state,
    )
    for code, gname in truth.group_names.items():
        sel = group == code
        if not (sel & slots_a["bound"]).any() and len(truth.group_names) > 1:
            g_out: dict[str, Any] = {"n_bound": 0, "reasons": {}}
            _nan_metrics(g_out, g_out["reasons"], f"no track born on the {gname}")
        else:
            g_out, g_why = _aggregate(rows, slots_a, sel, n_f)
            g_out["reasons"] = g_why
        out["groups"][gname] = g_out
    return out


# --------------------------------------------------------------------------- local motion
def score_local_motion(
    record: RunRecord,
    ref: ReferenceTracks,
    *,
    horizon: int = 5,
    radius: float = 30.0,
    exclude_px: float = 1.0,
    min_points: int = 4,
    correct_px: float = 2.0,
    false_px: float = 5.0,
) -> dict[str, Any]:
    """Detector-independent accuracy on real video: every track, whatever found it.

    Each observed row of a track in frame k whose track was also observed in frame
    j = k - `horizon` is predicted from its own report in frame j (the anchor), carried to
    frame k by the local affine motion of the reference points around it: least squares
    over the reference points present in both frames within `radius` px of the anchor in
    frame j, leaving out any within `exclude_px` of the anchor (the point itself). The
    row's error is its distance from that prediction: *correct* at most `correct_px`,
    *false* above `false_px`. A row with fewer than `min_points` such neighbours, or with
    (nearly) collinear ones, is *unscorable* (counted, not scored). A short horizon keeps
    the predictor's own error small (the reference tracks scored as a tracker come out at
    about 0 % false, tests/test_evaluate.py).

    Returns a dict: ``correct_per_frame`` (mean correct rows per frame over frames
    horizon..F-1), ``false_rate`` (false / scored), ``median_error``, ``scored``,
    ``correct``, ``false``, ``unscorable``, ``eligible`` (rows with an anchor),
    ``per_frame_correct`` and ``reasons`` (metric -> why it is NaN).
    """
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1; got {horizon}")
    if min_points < 3:
        raise ValueError(
            f"min_points must be >= 3 (an affine map has 6 unknowns); got {min_points}"
        )
    n_f = record.n_frames
    if n_f > ref.n_frames:
        raise ValueError(f"record has {n_f} frames but the reference only {ref.n_frames}")
    per_correct = np.zeros(n_f, dtype=np.int64)
    n_false = n_scored = n_unscorable = n_eligible = 0
    errors: list[np.ndarray] = []
    keep = ~ref.ignored
    for k in range(horizon, n_f):
        j = k - horizon
        obs_k, obs_j = record.frame_observed[k], record.frame_observed[j]
        ids_k, ids_j = record.frame_ids[k][obs_k], record.frame_ids[j][obs_j]
        common, ik, ij = np.intersect1d(ids_k, ids_j, return_indices=True)
        if common.size == 0:
            continue
        n_eligible += int(common.size)
        anchor = record.frame_xy[j][obs_j][ij]
        report = record.frame_xy[k][obs_k][ik]
        pj, pk = ref.table[ref.frames[j]], ref.table[ref.frames[k]]
        present = np.isfinite(pj).all(axis=1) & np.isfinite(pk).all(axis=1) & keep
        pj, pk = pj[present], pk[present]
        if pj.shape[0] < min_points:
            n_unscorable += int(common.size)
            continue
        dx = pj[None, :, :] - anchor[:, None, :]  # (a, p, 2) neighbour offsets in frame j
        dy = pk[None, :, :] - anchor[:, None, :]
        dist = np.hypot(dx[..., 0], dx[..., 1])
        w = ((dist <= radius) & (dist > exclude_px)).astype(np.float64)
        count = w.sum(axis=1)
        x = np.concatenate((dx, np.ones(dx.shape[:2] + (1,))), axis=2)  # (a, p, 3)
        m = np.einsum("ap,api,apj->aij", w, x, x)
        b = np.einsum("ap,api,apj->aij", w, x, dy)
        ok = count >= min_points
        if ok.any():
            # the spread of the neighbours (2x2 covariance) must not be degenerate
            cov = m[ok, :2, :2] / count[ok, None, None] - np.einsum(
                "ai,aj->aij", m[ok, :2, 2], m[ok, :2, 2]
            ) / (count[ok, None, None] ** 2)
            ok[np.flatnonzero(ok)] = np.linalg.eigvalsh(cov)[:, 0] > 1.0  # px^2
        n_unscorable += int((~ok).sum())
        if not ok.any():
            continue
        sol = np.linalg.solve(m[ok], b[ok])  # (n, 3, 2): rows for dx, dy, constant
        pred = anchor[ok] + sol[:, 2, :]
        err = np.linalg.norm(report[ok] - pred, axis=1)
        per_correct[k] = int((err <= correct_px).sum())
        n_false += int((err > false_px).sum())
        n_scored += int(ok.sum())
        errors.append(err)
    out: dict[str, Any] = {
        "name": record.name,
        "horizon": horizon,
        "scored": n_scored,
        "correct": int(per_correct.sum()),
        "false": n_false,
        "unscorable": n_unscorable,
        "eligible": n_eligible,
        "per_frame_correct": per_correct,
        "reasons": {},
    }
    if n_f > horizon:
        out["correct_per_frame"] = float(per_correct[horizon:].mean())
    else:
        out["correct_per_frame"] = math.nan
        out["reasons"]["correct_per_frame"] = f"no frame {horizon} frames after another"
    if n_scored:
        out["false_rate"] = n_false / n_scored
        out["median_error"] = float(np.median(np.concatenate(errors)))
    else:
        for key in ("false_rate", "median_error"):
            out[key] = math.nan
            out["reasons"][key] = "no scorable row"
    return out


def reference_as_record(ref: ReferenceTracks, n_frames: int | None = None) -> RunRecord:
    """The reference tracks as if a tracker had reported them (ignored points left out):
    the self-test of `score_local_motion`."""
    n = ref.n_frames if n_frames is None else int(n_frames)
    ids, xys, obs = [], [], []
    cols = np.flatnonzero(~ref.ignored)
    for k in range(n):
        xy = ref.table[ref.frames[k]][cols]
        ok = np.isfinite(xy).all(axis=1)
        ids.append(ref.point_ids[cols][ok])
        xys.append(xy[ok])
        obs.append(np.ones(int(ok.sum()), dtype=bool))
    g = np.full((n, 2), np.nan)
    return RunRecord("reference tracks", ids, xys, obs, g, g, 0.0)


def track_smoothness(record: RunRecord) -> float:
    """RMS second difference (px/frame²) of every track's observed positions over runs of
    three consecutive frames in which it was observed: the truth-free measure of how
    steadily reports follow a smoothly moving point (lower is smoother; a track that jumps
    between points or jitters on a noisy detector scores high). NaN without such runs."""
    last: dict[int, tuple[int, np.ndarray, np.ndarray | None]] = {}
    acc, cnt = 0.0, 0
    for k in range(record.n_frames):
        ids, xy, obs = record.frame_ids[k], record.frame_xy[k], record.frame_observed[k]
        now: dict[int, tuple[int, np.ndarray, np.ndarray | None]] = {}
        for tid, p, seen in zip(ids.tolist(), xy, obs.tolist()):
            if not seen:
                continue
            prev = last.get(tid)
            if prev is not None and prev[0] == k - 1:
                if prev[2] is not None:
                    d2 = p - 2.0 * prev[1] + prev[2]
                    acc += float(d2 @ d2)
                    cnt += 1
                now[tid] = (k, p, prev[1])
            else:
                now[tid] = (k, p, None)
        last = now
    return math.sqrt(acc / cnt) if cnt else math.nan


def membership(record: RunRecord, truth: SceneTruth) -> dict[str, Any]:
    """How well affinetrack's per-corner membership (``RunRecord.frame_member``: object set /
    background / unknown) tells the object from the rest, against the surface each track
    was born on (bound as in `score`: the front-most surface under its first observed row).

    Over the observed rows of frames 1..F-1 of tracks born on a surface (a track born off
    the image is left out): ``object_set_rows`` (rows in the object set, per frame);
    ``purity`` (the fraction of those whose track was born on the object) and
    ``object_set_by_birth`` (per frame, rows in the object set by birth surface name);
    ``object_recall`` (of the rows of tracks born on the object, the fraction in the object
    set); ``background_precision`` (of the rows classed background, the fraction born on
    the background) and ``background_recall`` (of the rows of tracks born on the background,
    the fraction classed background). NaN where nothing was counted. Raises ValueError
    without membership codes."""
    if not record.frame_member:
        raise ValueError(f"{record.name}: no membership codes (frame_member) to score")
    birth: dict[int, int] = {}
    n_f = record.n_frames
    names = truth.group_names
    in_set = {g: 0 for g in names}
    born = {g: 0 for g in names}
    bg_class = bg_class_bg = bg_born_class = 0
    for k in range(n_f):
        ids, xy, obs = record.frame_ids[k], record.frame_xy[k], record.frame_observed[k]
        mem = record.frame_member[k]
        fresh = [r for r in np.flatnonzero(obs) if int(ids[r]) not in birth]
        if fresh:
            handles, bound = truth.bind(k, xy[fresh])
            groups = truth.group(handles)
            for r, g, b in zip(fresh, groups.tolist(), bound.tolist()):
                birth[int(ids[r])] = int(g) if b else -1
        if k == 0:
            continue
        for r in np.flatnonzero(obs):
            g, m = birth[int(ids[r])], int(mem[r])
            if g in born:
                born[g] += 1
            if m == 1 and g in in_set:
                in_set[g] += 1
            if m == 2:
                bg_class += 1
                bg_class_bg += g == 1
            if m == 2 and g == 1:
                bg_born_class += 1
    span = max(n_f - 1, 1)
    total = sum(in_set.values())

    def frac(a: int, b: int) -> float:
        return a / b if b else math.nan

    return {
        "object_set_rows": total / span,
        "purity": frac(in_set.get(0, 0), total),
        "object_set_by_birth": {names[g]: v / span for g, v in in_set.items()},
        "object_recall": frac(in_set.get(0, 0), born.get(0, 0)),
        "background_precision": frac(bg_class_bg, bg_class),
        "background_recall": frac(bg_born_class, born.get(1, 0)),
    }


def track_continuity(record: RunRecord, horizon: int = 5) -> dict[str, float]:
    """Where a tracker's observed rows go, truth-free: how many of them can enter a
    `horizon`-frame displacement metric (`score_local_motion` scores a row of frame k only
    when its track was also observed in frame k - horizon), and what keeps the others out.

    Per-frame means over frames horizon..F-1 (NaN with fewer frames): ``observed`` (rows
    that claim the corner was seen), ``eligible`` (observed rows whose track was observed
    `horizon` frames earlier too), the other observed rows split into ``young`` (their
    track's first row is fewer than `horizon` frames earlier) and ``resumed`` (their track
    had a row `horizon` frames earlier, not observed), so observed = eligible + young +
    resumed; ``unobserved`` (rows of live tracks that are not observed: predicted or
    rejected). Over frames 1..F-1: ``births`` (tracks whose first row
    is in that frame; frame 0's are the start). Over the run: ``tracks`` (distinct ids),
    ``short`` (tracks whose first and last rows are fewer than `horizon` frames apart) and
    ``short_rows`` (the observed rows of those tracks)."""
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1; got {horizon}")
    n_f = record.n_frames
    first: dict[int, int] = {}
    last: dict[int, int] = {}
    seen_rows: dict[int, int] = {}
    observed: list[set[int]] = []
    n_obs = n_elig = n_unobs = n_young = n_resumed = 0
    for k in range(n_f):
        ids, obs = record.frame_ids[k], record.frame_observed[k]
        for tid in ids.tolist():
            first.setdefault(tid, k)
            last[tid] = k
        now = set(ids[obs].tolist())
        for tid in now:
            seen_rows[tid] = seen_rows.get(tid, 0) + 1
        observed.append(now)
        if k >= horizon:
            n_obs += len(now)
            anchored = now & observed[k - horizon]
            n_elig += len(anchored)
            later = [t for t in now - anchored if first[t] > k - horizon]
            n_young += len(later)
            n_resumed += len(now) - len(anchored) - len(later)
            n_unobs += int((~obs).sum())
    span = n_f - horizon
    births = sum(1 for f in first.values() if f > 0)
    short = [t for t in first if last[t] - first[t] < horizon]
    return {
        "observed": n_obs / span if span > 0 else math.nan,
        "eligible": n_elig / span if span > 0 else math.nan,
        "young": n_young / span if span > 0 else math.nan,
        "resumed": n_resumed / span if span > 0 else math.nan,
        "unobserved": n_unobs / span if span > 0 else math.nan,
        "births": births / (n_f - 1) if n_f > 1 else math.nan,
        "tracks": float(len(first)),
        "short": float(len(short)),
        "short_rows": float(sum(seen_rows.get(t, 0) for t in short)),
    }


def switch_jumps(record: RunRecord, truth: Any = None) -> list[dict[str, float]]:
    """The gaze's jump at every KALMAN -> AFFINE switch of `record` (needs ``modes``).

    For each frame k whose mode is affine after a kalman frame k - 1: ``jump`` = |g_k -
    g_{k-1}| px, and, where `truth` can tell, ``object_motion`` = how far the object moved
    in the image that frame (SceneTruth: the largest displacement of the object's checker
    corners; ReferenceTracks: the 95th percentile of the reference points' displacement),
    so that a jump within the object's own motion can be told from a jump of the model.
    """
    out: list[dict[str, float]] = []
    modes = record.modes
    for k in range(1, min(len(modes), record.n_frames)):
        if not (modes[k] == "affine" and modes[k - 1] == "kalman"):
            continue
        jump = float(np.hypot(*(record.gaze[k] - record.gaze[k - 1])))
        motion = math.nan
        if isinstance(truth, SceneTruth):
            pts = truth.scene.checker_points
            a, _ = truth.scene.project(int(truth.frames[k - 1]), pts)
            b, _ = truth.scene.project(int(truth.frames[k]), pts)
            d = np.hypot(*(b - a).T)
            motion = float(np.nanmax(d)) if np.isfinite(d).any() else math.nan
        elif isinstance(truth, ReferenceTracks):
            a = truth.table[truth.frames[k - 1]]
            b = truth.table[truth.frames[k]]
            d = np.hypot(*(b - a).T)
            d = d[np.isfinite(d)]
            motion = float(np.percentile(d, 95)) if d.size else math.nan
        out.append({"frame": float(k), "jump": jump, "object_motion": motion})
    return out
