"""Tracker configuration: every parameter with its default, unit and valid range.

`TrackerConfig` is validated on construction; a bad value raises `ConfigError` (a
`ValueError`) naming the parameter. Parameters are split into those a user tunes and the
internal ones (kept public for experiments, but the defaults are what is tested).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from affinetrack.errors import ConfigError

METHODS = ("affine", "kalman")
#: object_fovea: the whole frame again when fewer than this share of the object set's
#: corners were seen in a frame (the object set is losing corners) ...
OBJECT_FOVEA_MIN_SEEN = 0.8
#: ... or when the basis set's share inside the structure gate (FrameResult.basis_inliers)
#: is below this: the model is unhealthy. Both were set a priori, not tuned; their
#: sensitivity on the family and cmu_hotel: docs/object_fovea.md.
OBJECT_FOVEA_MIN_INLIERS = 0.9


def _check_int(name: str, value: Any, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{name} must be an int in [{lo}, {hi}]; got {value!r}")
    if not lo <= value <= hi:
        raise ConfigError(f"{name} must be in [{lo}, {hi}]; got {value}")


def _check_float(
    name: str, value: Any, lo: float, hi: float, *, open_lo: bool = False, open_hi: bool = False
) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{name} must be a number; got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(f"{name} must be finite; got {value!r}")
    below = v <= lo if open_lo else v < lo
    above = v >= hi if open_hi else v > hi
    if below or above:
        interval = f"{'(' if open_lo else '['}{lo}, {hi}{')' if open_hi else ']'}"
        raise ConfigError(f"{name} must be in {interval}; got {value}")


@dataclass(frozen=True)
class TrackerConfig:
    """All tracker parameters. Pixels are px, times are frames.

    For the user:
        method: "affine" (Kalman matching + affine structure, the default) or "kalman"
            (Reid–Murray Kalman matching only; the structure is still fitted, never applied).
        max_corners: the corner budget N: the strongest Harris corners kept per frame, and
            the most tracks observed in a frame (matched, forced or new: a new track
            starts only while fewer are observed, and when more tracks took a corner than
            the budget, the ones beyond it end: docs/algorithm.md step 10).
        patch_size: side of the square correlation template (odd, px).
        min_correlation: least normalised cross-correlation that counts as a match, in
            (0, 1) (identical patches correlate to 1 only up to rounding).
        measurement_sigma: corner localisation std (px); R = sigma^2 I.
        process_noise: white-acceleration std of the constant-velocity filter (px/frame^2).
        fovea_margin: detection extends this far beyond the fovea (px).
        object_fovea: without an roi, detect only around the object once it is tracked:
            in AFFINE mode the next frame's fovea is the box of the object set's corners
            seen this frame, widened by the largest search radius (max_search_radius,
            max_force_radius) and the gaze's speed; back to the whole frame while the
            object set is losing corners (fewer than OBJECT_FOVEA_MIN_SEEN of its corners
            seen), the model is unhealthy (basis_inliers below OBJECT_FOVEA_MIN_INLIERS)
            or in KALMAN mode. False (the default): without an roi the whole frame, every
            frame. No effect with an roi (the fovea then follows the gaze).

    Internal (defaults are the tested ones):
        gate_chi2: Kalman gate on d^T S^-1 d (chi^2_2 at 99 % = 9.21).
        init_search_radius: search radius of a corner without a filter yet (px).
        max_search_radius: cap on any Kalman search radius (px).
        max_missed: frames a track without structure may go unobserved before it is dropped.
        max_missed_structured: the same for a track whose affine structure is known.
        history_frames: F, frames of match history for Tomasi–Kanade initialisation.
        min_affine_corners: M, corners with F frames of history needed to initialise.
        basis_corners: K, the fixed number of longest-tracked corners used by SVD and basis.
        min_basis_corners: fewest corners with structure for a basis fit.
        degenerate_ratio: rank 2 (planar) unless sigma3 > ratio * sigma4 (the noise floor).
        rank_recheck_residual: a rank-2 model whose basis set's median normalised
            residual (FrameResult.basis_residual) exceeds this has its rank decided again:
            re-initialised from the current history, ids kept, at rank 3 whenever that
            history is not exactly planar (a planar model that misfits is the evidence);
            0 turns it off. The expected median at the assumed measurement_sigma is 1.39;
            docs/algorithm.md, "Rank decided again".
        coherence_px: motion coherence of the matches the structure cannot test (tracks
            without structure: new ones, every track in KALMAN mode; method "kalman" tests
            the same ones): such a match is
            dropped (the track is `predicted` this frame) when its velocity differs by more
            than this (px, times the frames since the track was last seen) from that of all
            but fewer than 2 of its 8 nearest matched neighbours within 40 px; 3 by
            default, 0 turns it off. docs/algorithm.md, "2d. Motion coherence"; what each
            value does on the family and the real sequences: docs/benchmarks.md.
        background_keep_px: a structure outlier outside the object set (not admitted)
            keeps its match, instead of being rejected, when its displacement since it was
            last seen is within this distance (px) of the background's motion over the same
            frames (each frame's own, summed): a correct match on the surround, which the
            object's structure cannot test. A match of the direct search is kept only if
            the corner budget has room after the new tracks. 0 rejects every outlier (the paper).
            docs/algorithm.md, "3–6"; what each value does: docs/benchmarks.md.
        robust_fit_residual: when the basis set's median normalised residual under the
            first basis fit exceeds this, or fewer than 90 % of the basis set lie inside
            its gate (the model has lost consensus: e.g. an occluder's corners matched in
            place of the object's), the first fit is replaced by the best of fits to local
            groups of the basis set (the least median among those with no fewer of the
            basis set inside the gate) before the outliers are dropped; 0 turns it off
            (both triggers). The expected median at the
            assumed measurement_sigma is 1.39; a healthy model stays far below it.
            docs/algorithm.md, "5–6"; what each value does: docs/benchmarks.md.
        max_affine_residual: RMS (px) of the rank-r fit above which the affine model fails.
        structure_gate_chi2: gate of outlier rejection and forced-match windows.
        max_force_radius: cap on a forced-match search radius (px).
        admit_frames: frames of structure before a corner may join the object set (the
            basis set, forced matches, the gaze).
        admit_chi2: largest structure-fit residual per degree of freedom (in units of
            measurement_sigma^2) for admission to the object set.
        revoke_chi2: an admitted corner whose fit residual per degree of freedom exceeds
            this leaves the object set (its structure stays, for outlier rejection).
        revoke_after: ... or that is a structure outlier this many frames in a row.
        background_px: a corner whose track stayed within this distance (px) of the
            background's motion over its recent frames moves with the background: it is
            not admitted, and not taken for initialisation.
        gaze_sigma: KALMAN mode of the affine method: the gaze moves with the corners
            around it, weighted by a Gaussian of this width (px).
        gaze_hull_px: at initialisation the affine origin goes under the gaze when a
            corner of the new object set is within this distance (px) or the gaze lies
            inside the convex hull of the new object set, else under the mean of the 5
            nearest (the gaze stays on the object set).
        search_radius: a filtered track that took no detected corner (seen in the previous
            frame or predicted since) is searched for directly: its template correlated
            with the frame at every integer offset within this many px of its prediction
            (0 turns the search off).
        search_correlation: the least correlation of such a searched match (it is then
            `matched`, refined to sub-pixel, tested by the structure like any match); a
            peak below it on the pixel grid is judged again at its sub-pixel position (the
            bilinear patch there). No new track starts within 1 px of a searched match.
        search_correlation_object: the floor of a lower threshold for a track of the
            object set seen in the previous frame while the structure is applied (AFFINE
            mode), whose match the structure tests: it needs its last match's correlation
            with its template less 0.03, between this and search_correlation (a track
            predicted since needs search_correlation), so a corner the detector no longer
            reports keeps being followed while its appearance changes slowly (or under
            compression noise), and an abrupt change (an occluder's edge) still ends the
            match; such a match fits no basis and adds nothing to the track's structure.
            The default 0.95 (= search_correlation) leaves it off: lowered, cmu_hotel keeps
            more correct matches per frame, but the gaze is less steady at the sparse
            scene's seed-4 occluder crossing and, at 0.9, over the family (docs/benchmarks.md,
            sensitivity; docs/algorithm.md, "Direct search").
        search_new_tracks: search for a new track too (born the frame before, no filter
            yet) that took no corner, with no gate but search_radius, where the detector
            looked this frame (the fovea plus its margin), from its position moved by its
            matched neighbours' median displacement: without it a corner the detector
            reports once and misses in the next frame starts a track that ends at once
            (cmu_hotel under JPEG: most of the births). On by default (since 2026-12-25,
            with refine_drop_window): every real sequence and family level keeps more
            correct matches a frame than without it (docs/new_track_search.md, against
            False).
        search_running_mean: search with the running mean of the track's aligned windows
            (the central patch_size^2 of its refinement template, refine_blend) instead of
            its last detection's patch; a track without a refinement template (a new one)
            searches with the detection's patch. Needs refine_window >= patch_size. The
            mean follows the appearance through the frames the detector misses, and averages
            out compression noise: cmu_hotel keeps more correct matches a frame under every
            perturbation, but the template may follow a track off its corner (no
            detection checks it): the scene family's false rates and gaze are worse
            (docs/search_running_mean.md). Off by default.
        match_distance_weight: a candidate corner's score in Kalman and forced matching is
            its correlation minus this times its normalised distance from the prediction
            (d^2 / chi^2 inside the gate, |d|^2 / radius^2 for a track without a filter;
            0..1), so that among near-equal correlations the nearer corner wins; in [0, 1].
        refine_window: every match a track keeps (a detection or a searched corner the
            structure did not reject) is reported aligned to sub-pixel against the track's
            own template, the window of this side (odd, px) around its last reported
            position, by translation Lucas-Kanade with gain and offset removed. Only the
            reported position changes: the filters, the structure, the gaze and the
            matching use the detection, so the gaze and every track's state are those
            without refinement (but with object_fovea=True, whose fovea follows the
            reported positions). 0 turns it off (positions are then the detections'). The
            default 11 is the window measured best on real video (docs/refine.md).
            docs/algorithm.md, "Sub-pixel positions".
        refine_weight: the reported position is refine_weight x the aligned one plus
            (1 - refine_weight) x the detection, so that the alignment's error decays
            instead of accumulating from frame to frame (in [0, 1]; 1 = the aligned
            position alone, 0 = the detection).
        refine_blend: the weight of the new window in a matched track's refinement
            template, in (0, 1]: with b < 1 the template is a running mean,
            (1 - b) x template + b x the window at the reported position (aligned to it),
            so the noise that differs from frame to frame (JPEG's blocks, the sensor's)
            averages out of it; a new or forced track takes the window. 1 keeps the
            last window alone; the default 0.5 was chosen among 0.2, 0.3, 0.5 and 1
            (docs/benchmarks.md, its sensitivity; docs/refine_blend.md, against 1).
        refine_drop: a track outside the object set (the structure vouches for none of
            its matches) whose alignment to its own refinement template is refused
            against its match — the aligned window correlates less than 0.9 with the
            template, or the alignment runs more than 3 px from the match — loses the
            match: it is `predicted` this frame and the corner is free. True by default;
            no effect with refine_window 0. docs/algorithm.md, "2c. Sub-pixel
            positions"; measured against False in docs/refine_drop.md.
        refine_drop_window: with refine_drop, the side of the refinement window of a
            track outside the object set (the tracks refine_drop tests; its reported
            position is aligned in it too): the larger of this and refine_window (0 =
            refine_window). A wider window refuses more of the matches that slid off
            their corner (the scene family's false rate is lower at every level), while
            the object set keeps refine_window's precision. Odd, at most 31; the default
            15 and its sensitivity: docs/benchmarks.md.
        harris_sigma_d, harris_sigma_i, harris_kappa, harris_rel_threshold,
        harris_min_distance: Harris detector (SPEC step 1).
    """

    method: str = "affine"
    max_corners: int = 300
    patch_size: int = 9
    min_correlation: float = 0.8
    measurement_sigma: float = 1.5
    process_noise: float = 1.0
    fovea_margin: int = 16
    object_fovea: bool = False
    gate_chi2: float = 9.21
    init_search_radius: float = 10.0
    max_search_radius: float = 25.0
    max_missed: int = 5
    max_missed_structured: int = 25
    history_frames: int = 6
    min_affine_corners: int = 8
    basis_corners: int = 50
    min_basis_corners: int = 6
    degenerate_ratio: float = 2.0
    rank_recheck_residual: float = 0.5
    coherence_px: float = 3.0
    background_keep_px: float = 1.0
    robust_fit_residual: float = 3.0
    max_affine_residual: float = 1.5
    structure_gate_chi2: float = 9.21
    max_force_radius: float = 20.0
    admit_frames: int = 3
    admit_chi2: float = 1.0
    revoke_chi2: float = 4.0
    revoke_after: int = 3
    background_px: float = 1.0
    gaze_sigma: float = 30.0
    gaze_hull_px: float = 20.0
    search_radius: int = 2
    search_correlation: float = 0.95
    search_correlation_object: float = 0.95
    search_new_tracks: bool = True
    search_running_mean: bool = False
    match_distance_weight: float = 0.1
    refine_window: int = 11
    refine_weight: float = 0.9
    refine_blend: float = 0.5
    refine_drop: bool = True
    refine_drop_window: int = 15
    harris_sigma_d: float = 1.0
    harris_sigma_i: float = 1.5
    harris_kappa: float = 0.04
    harris_rel_threshold: float = 0.003
    harris_min_distance: int = 1

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(f"method must be one of {METHODS}; got {self.method!r}")
        _check_int("max_corners", self.max_corners, 1, 100_000)
        _check_int("patch_size", self.patch_size, 3, 31)
        if self.patch_size % 2 == 0:
            raise ConfigError(f"patch_size must be odd; got {self.patch_size}")
        # open at 1: the NCC of identical patches is 1 only up to rounding
        _check_float("min_correlation", self.min_correlation, 0.0, 1.0, open_lo=True, open_hi=True)
        _check_float("measurement_sigma", self.measurement_sigma, 0.0, 50.0, open_lo=True)
        _check_float("process_noise", self.process_noise, 0.0, 100.0, open_lo=True)
        _check_int("fovea_margin", self.fovea_margin, 0, 10_000)
        if not isinstance(self.object_fovea, bool):
            raise ConfigError(f"object_fovea must be True or False; got {self.object_fovea!r}")
        _check_float("gate_chi2", self.gate_chi2, 0.0, 1e6, open_lo=True)
        _check_float("init_search_radius", self.init_search_radius, 0.0, 1e4, open_lo=True)
        _check_float("max_search_radius", self.max_search_radius, 0.0, 1e4, open_lo=True)
        _check_int("max_missed", self.max_missed, 0, 10_000)
        _check_int("max_missed_structured", self.max_missed_structured, 0, 10_000)
        _check_int("history_frames", self.history_frames, 2, 100)
        _check_int("min_affine_corners", self.min_affine_corners, 4, 100_000)
        _check_int("basis_corners", self.basis_corners, 4, 100_000)
        _check_int("min_basis_corners", self.min_basis_corners, 4, 100_000)
        if self.basis_corners < self.min_affine_corners:
            raise ConfigError(
                f"basis_corners ({self.basis_corners}) must be >= min_affine_corners "
                f"({self.min_affine_corners})"
            )
        _check_float("degenerate_ratio", self.degenerate_ratio, 1.0, 1e6)
        _check_float("rank_recheck_residual", self.rank_recheck_residual, 0.0, 1e6)
        _check_float("coherence_px", self.coherence_px, 0.0, 1e4)
        _check_float("background_keep_px", self.background_keep_px, 0.0, 1e4)
        _check_float("robust_fit_residual", self.robust_fit_residual, 0.0, 1e6)
        _check_float("max_affine_residual", self.max_affine_residual, 0.0, 1e4, open_lo=True)
        _check_float("structure_gate_chi2", self.structure_gate_chi2, 0.0, 1e6, open_lo=True)
        _check_float("max_force_radius", self.max_force_radius, 0.0, 1e4, open_lo=True)
        _check_int("admit_frames", self.admit_frames, 2, 100)
        _check_float("admit_chi2", self.admit_chi2, 0.0, 1e6, open_lo=True)
        _check_float("revoke_chi2", self.revoke_chi2, 0.0, 1e6, open_lo=True)
        _check_int("revoke_after", self.revoke_after, 1, 10_000)
        _check_float("background_px", self.background_px, 0.0, 1e4)
        _check_float("gaze_sigma", self.gaze_sigma, 0.0, 1e4, open_lo=True)
        _check_float("gaze_hull_px", self.gaze_hull_px, 0.0, 1e4)
        _check_int("search_radius", self.search_radius, 0, 16)
        _check_float(
            "search_correlation", self.search_correlation, 0.0, 1.0, open_lo=True, open_hi=True
        )
        _check_float(
            "search_correlation_object",
            self.search_correlation_object,
            0.0,
            1.0,
            open_lo=True,
            open_hi=True,
        )
        if not isinstance(self.search_new_tracks, bool):
            raise ConfigError(
                f"search_new_tracks must be True or False; got {self.search_new_tracks!r}"
            )
        if not isinstance(self.search_running_mean, bool):
            raise ConfigError(
                f"search_running_mean must be True or False; got {self.search_running_mean!r}"
            )
        if not isinstance(self.refine_drop, bool):
            raise ConfigError(f"refine_drop must be True or False; got {self.refine_drop!r}")
        _check_float("match_distance_weight", self.match_distance_weight, 0.0, 1.0)
        _check_int("refine_window", self.refine_window, 0, 31)
        if self.refine_window != 0 and (self.refine_window < 3 or self.refine_window % 2 == 0):
            raise ConfigError(
                f"refine_window must be 0 (off) or odd and >= 3; got {self.refine_window}"
            )
        _check_int("refine_drop_window", self.refine_drop_window, 0, 31)
        if self.refine_drop_window % 2 == 0 and self.refine_drop_window != 0:
            raise ConfigError(
                "refine_drop_window must be 0 (= refine_window) or odd; "
                f"got {self.refine_drop_window}"
            )
        _check_float("refine_weight", self.refine_weight, 0.0, 1.0)
        _check_float("refine_blend", self.refine_blend, 0.0, 1.0, open_lo=True)
        if self.search_running_mean and self.refine_window < self.patch_size:
            raise ConfigError(
                "search_running_mean needs refine_window >= patch_size (the refinement "
                f"template holds the running mean); got refine_window {self.refine_window}, "
                f"patch_size {self.patch_size}"
            )
        _check_float("harris_sigma_d", self.harris_sigma_d, 0.0, 20.0, open_lo=True)
        _check_float("harris_sigma_i", self.harris_sigma_i, 0.0, 20.0, open_lo=True)
        _check_float("harris_kappa", self.harris_kappa, 0.0, 0.25, open_lo=True, open_hi=True)
        _check_float("harris_rel_threshold", self.harris_rel_threshold, 0.0, 1.0)
        _check_int("harris_min_distance", self.harris_min_distance, 1, 100)

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> TrackerConfig:
        """Build from keyword arguments; an unknown keyword raises ConfigError naming it."""
        names = {f.name for f in dataclasses.fields(cls) if not f.name.startswith("_")}
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise ConfigError(
                f"unknown tracker parameter(s) {unknown}; valid ones: {sorted(names)}"
            )
        return cls(**kwargs)

    def core_dict(self) -> dict[str, Any]:
        """The parameters the per-frame core (Rust or the NumPy reference) reads."""
        keys = (
            "patch_size", "min_correlation", "measurement_sigma", "process_noise",
            "gate_chi2", "init_search_radius", "max_search_radius", "max_missed",
            "max_missed_structured", "history_frames", "min_affine_corners",
            "basis_corners", "min_basis_corners", "degenerate_ratio", "rank_recheck_residual",
            "coherence_px", "background_keep_px", "robust_fit_residual",
            "max_affine_residual", "structure_gate_chi2", "max_force_radius",
            "admit_frames", "admit_chi2", "revoke_chi2", "revoke_after", "background_px",
            "gaze_sigma", "gaze_hull_px", "search_radius", "search_correlation",
            "search_correlation_object", "search_new_tracks", "search_running_mean",
            "match_distance_weight", "refine_window", "refine_weight", "refine_blend",
            "refine_drop", "refine_drop_window",
        )  # fmt: skip
        d = {k: getattr(self, k) for k in keys}
        d["max_tracks"] = self.max_corners  # the corner budget caps the observed tracks too
        d["apply_structure"] = self.method == "affine"
        return d
