"""Detection only around the object without an roi (`object_fovea=True`): what it costs
and gains in the tracks, against the default (whole frame every frame) and the fair KLT.

    python benches/object_fovea.py [--seeds 1-5] [--workers 2] [--out DIR] [--docs] [--quick]

Every run has roi=None (with an roi the fovea follows the gaze and object_fovea has no
effect). Sequences: the scene family (`affinetrack.synthetic.scene_family`, sparse / old /
dense clutter, static / panning background, the given seeds, 120 frames) scored with its
exact truth, and the real sequences of benches/compare.py (plain and perturbed, the same
loader) scored with their reference tracks where they have them (cmu_hotel also by the
local-motion metric). Trackers: affinetrack affine with the defaults, the same with
object_fovea=True, and the fair KLT (`klt_config("fair")`, roi=None: the whole frame);
then object_fovea's two thresholds (`OBJECT_FOVEA_MIN_SEEN`, `OBJECT_FOVEA_MIN_INLIERS`)
varied one at a time (`THRESHOLDS`), a sensitivity table.
Figures are compare.py's (`compare.summarise`); in addition "narrow" is the share of
frames whose fovea (`FrameResult.fovea`) was smaller than the frame and "area" the mean
share of the frame it covered. ms/frame is each run's wall clock while `--workers`
sequences run at once (the speed instrument is benches/scaling.py, run alone).

Writes OUT/object_fovea.md (default compare-out/); with --docs also docs/object_fovea.md.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import math
import sys
import time
from multiprocessing import Pool
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import compare  # noqa: E402  (the same loaders, runners and metrics)
from affinetrack import tracker as tracker_mod  # noqa: E402
from affinetrack.eval.klt import klt_config, run_klt  # noqa: E402
from affinetrack.eval.metrics import (  # noqa: E402
    ReferenceTracks,
    RunRecord,
    SceneTruth,
    score,
    score_local_motion,
)
from affinetrack.tracker import Tracker  # noqa: E402

#: (key, row label) of the runs, in table order.
RUNS = (
    ("default", "affine, whole frame (default)"),
    ("object", "affine, object_fovea=True"),
    ("klt_fair", "fair KLT, whole frame"),
)
#: object_fovea's two thresholds (OBJECT_FOVEA_MIN_SEEN, OBJECT_FOVEA_MIN_INLIERS in
#: affinetrack.config): the defaults, then each varied alone (the sensitivity table).
THRESHOLDS = ((tracker_mod.OBJECT_FOVEA_MIN_SEEN, tracker_mod.OBJECT_FOVEA_MIN_INLIERS),
              (0.6, 0.9), (0.9, 0.9), (0.8, 0.8), (0.8, 0.95))  # fmt: skip


def run_one(key: str, frames: list[np.ndarray]) -> tuple[RunRecord, dict[str, float]]:
    """One run; key "default", "klt_fair", "object" or "object@SEEN,INLIERS" (the
    thresholds set on affinetrack.tracker for this run, bench-only)."""
    if key == "klt_fair":
        return run_klt(frames, roi=None, **klt_config("fair")), {}
    saved = (tracker_mod.OBJECT_FOVEA_MIN_SEEN, tracker_mod.OBJECT_FOVEA_MIN_INLIERS)
    if "@" in key:
        seen, inl = (float(v) for v in key.split("@")[1].split(","))
        tracker_mod.OBJECT_FOVEA_MIN_SEEN, tracker_mod.OBJECT_FOVEA_MIN_INLIERS = seen, inl
    try:
        tr = Tracker(method="affine", roi=None, object_fovea=key.startswith("object"))
        t0 = time.perf_counter()
        res = [tr.step(f) for f in frames]
    finally:
        tracker_mod.OBJECT_FOVEA_MIN_SEEN, tracker_mod.OBJECT_FOVEA_MIN_INLIERS = saved
    rec = RunRecord.from_results(f"affine {key}", res, time.perf_counter() - t0)
    full = frames[0].shape[0] * frames[0].shape[1]
    areas = [(r.fovea[2] - r.fovea[0]) * (r.fovea[3] - r.fovea[1]) / full for r in res]
    return rec, {"narrow": float(np.mean([a < 1.0 for a in areas])), "area": float(np.mean(areas))}


def variant_keys() -> list[str]:
    return [f"object@{a},{b}" for a, b in THRESHOLDS[1:]]


def run_sequence(item: tuple[str, str, list[np.ndarray], object]) -> tuple[str, str, dict]:
    group, label, frames, truth = item
    out = {}
    for key in [k for k, _ in RUNS] + variant_keys():
        rec, extra = run_one(key, frames)
        local = None
        if isinstance(truth, ReferenceTracks) and rec.n_frames > compare.HORIZON:
            local = score_local_motion(rec, truth, horizon=compare.HORIZON)
        s = compare.summarise(rec, score(rec, truth), local) if truth is not None else {}
        if truth is None:
            s = {"smooth": compare.track_smoothness(rec), "fps": rec.fps}
        s["ms_per_frame"] = 1e3 * rec.seconds / max(rec.n_frames, 1)
        s.update(extra)
        out[key] = s
    return group, label, out


def items(args: argparse.Namespace, log) -> list[tuple[str, str, list, object]]:
    from affinetrack.eval.synthetic import scene_family

    n = compare.QUICK_FRAMES if args.quick else None
    seeds = compare.parse_seeds(args.seeds)[: 1 if args.quick else None]
    out = []
    for label, sc in scene_family(seeds=seeds, n_frames=120):
        k = sc.n_frames if n is None else min(n, sc.n_frames)
        out.append(("family", label, [sc.frame(i) for i in range(k)], SceneTruth(sc)))
    seqs = compare.load_sequences(Path(args.data), n, 120, {"synthetic"}, log)
    for s in seqs:
        if len(s.frames) > 2:  # not the two-frame flow pairs (never in AFFINE mode)
            out.append(("real", s.name, s.frames, s.truth))
    return out


def _f(v: float | None, spec: str) -> str:
    return compare.fmt(v if v is not None else math.nan, spec)


def family_table(fam: dict[str, dict[str, list[dict]]]) -> str:
    head = ["level", "run", "correct/frame", "object correct/frame", "false", "object false",
            "gaze fixity (px)", "narrow", "area", "ms/frame"]  # fmt: skip
    rows = []
    for level, runs in fam.items():
        for key, label in RUNS:
            rs = runs[key]

            def mw(name: str, spec: str, worst: str | None = None, rs=rs) -> str:
                vals = [r.get(name, math.nan) for r in rs]
                m = _f(float(np.nanmean(vals)) if vals else math.nan, spec)
                if worst is None or not vals:
                    return m
                w = np.nanmin(vals) if worst == "min" else np.nanmax(vals)
                return f"{m} ({_f(float(w), spec)})"

            rows.append([level, label, mw("correct", ".1f", "min"),
                         mw("correct_obj", ".1f", "min"), mw("false", "%", "max"),
                         mw("false_obj", "%", "max"), mw("fixity", ".1f", "max"),
                         mw("narrow", ".2f"), mw("area", ".2f"),
                         mw("ms_per_frame", ".2f")])  # fmt: skip
    return compare.md_table(head, rows)


def real_table(real: list[tuple[str, dict]]) -> str:
    head = ["sequence", "run", "correct/frame", "false", "median error (px)",
            "local motion: correct/frame", "false", "smoothness (px)", "narrow", "area",
            "ms/frame"]  # fmt: skip
    rows = []
    for name, runs in real:
        for key, label in RUNS:
            r = runs[key]
            rows.append([name, label, _f(r.get("correct"), ".1f"), _f(r.get("false"), "%"),
                         _f(r.get("median"), ".2f"), _f(r.get("lm_correct"), ".1f"),
                         _f(r.get("lm_false"), "%"), _f(r.get("smooth"), ".2f"),
                         _f(r.get("narrow"), ".2f"), _f(r.get("area"), ".2f"),
                         _f(r.get("ms_per_frame"), ".2f")])  # fmt: skip
    return compare.md_table(head, rows)


def sensitivity_table(fam: dict[str, dict[str, list[dict]]], real: list[tuple[str, dict]]) -> str:
    """Per threshold pair: over the family (every level and seed) the mean object
    correct/frame, object false rate, gaze fixity and narrow share; cmu_hotel plain and
    with the textured bar."""
    head = ["OBJECT_FOVEA_MIN_SEEN", "OBJECT_FOVEA_MIN_INLIERS", "family: object correct/frame",
            "object false", "gaze fixity (px)", "narrow", "cmu_hotel: correct/frame", "false",
            "+ textured bar: correct/frame", "false"]  # fmt: skip
    named = dict(real)
    rows = []
    for k, (a, b) in enumerate(THRESHOLDS):
        key = "object" if k == 0 else f"object@{a},{b}"
        runs = [r for lv in fam.values() for r in lv[key]]

        def m(name: str, spec: str, runs=runs) -> str:
            return _f(float(np.nanmean([r.get(name, math.nan) for r in runs])), spec)

        def c(seq: str, name: str, spec: str, key=key) -> str:
            return _f(named[seq][key].get(name), spec) if seq in named else "n/a"

        mark = " (default)" if k == 0 else ""
        rows.append([f"{a}{mark}", f"{b}{mark}", m("correct_obj", ".1f"), m("false_obj", "%"),
                     m("fixity", ".1f"), m("narrow", ".2f"), c("cmu_hotel", "correct", ".1f"),
                     c("cmu_hotel", "false", "%"), c("cmu_hotel + textured bar", "correct", ".1f"),
                     c("cmu_hotel + textured bar", "false", "%")])  # fmt: skip
    return compare.md_table(head, rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="1-5", help="seeds of the scene family (e.g. 1-5)")
    ap.add_argument("--workers", type=int, default=2, help="sequences run at once")
    ap.add_argument("--quick", action="store_true", help="20 frames, seed 1")
    ap.add_argument("--out", default="compare-out", help="output folder (default compare-out)")
    ap.add_argument("--data", default=str(compare.DATA), help="the shared data folder")
    ap.add_argument("--docs", action="store_true", help="also write docs/object_fovea.md")
    args = ap.parse_args(argv)
    if args.docs and args.quick:
        ap.error("--docs writes the published tables: run it without --quick")
    if args.workers < 1:
        ap.error("--workers must be >= 1")

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    work = items(args, log)
    log(f"{len(work)} sequences decoded/rendered in {time.perf_counter() - t0:.1f} s")
    fam: dict[str, dict[str, list[dict]]] = {}
    real: list[tuple[str, dict]] = []
    with Pool(args.workers) as pool:
        for k, (group, label, runs) in enumerate(pool.imap(run_sequence, work), 1):
            log(f"[{k}/{len(work)}] {label}")
            if group == "family":
                level = label.rsplit("/", 1)[0]
                for key, s in runs.items():
                    fam.setdefault(level, {}).setdefault(key, []).append(s)
            else:
                real.append((label, runs))
    info = compare.machine()
    date = _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    cmd = " ".join(["python benches/object_fovea.py", *(sys.argv[1:] if argv is None else argv)])
    md = [
        "# Detection around the object without an roi (`object_fovea`)",
        "",
        f"Written by `{cmd}` ({date}; {info['cpu']}, {info['cores']} cores; Python "
        f"{info['python']}, NumPy {info['numpy']}, OpenCV {info['opencv']}); do not edit by "
        "hand. Every run has roi=None; the budget is 300 corners for every tracker. "
        f"{args.workers} sequences ran at once, so ms/frame is indicative only (the speed "
        "instrument is benches/scaling.py, docs/scaling.md).",
        "",
        f"## The scene family (seeds {args.seeds}, 120 frames; mean, worst seed in brackets)",
        "",
        family_table(fam),
        "",
        "## Real sequences (../shared/data, plain and perturbed)",
        "",
        real_table(real),
        "",
        "## Sensitivity of object_fovea's two thresholds",
        "",
        "Each varied alone, object_fovea=True, the same sequences (family: mean over every "
        "level and seed).",
        "",
        sensitivity_table(fam, real),
        "",
        "correct/frame, false, median error: compare.py's metrics (docs/compare.md's legend), "
        "every reported track scored; object: the tracks born on the object (the family's "
        "truth); narrow: share of frames whose fovea was smaller than the frame; area: mean "
        "share of the frame the fovea covered (the detection region is the fovea plus "
        "fovea_margin); n/a: no ground truth (smoothness only) or not applicable.",
        "",
    ]
    text = "\n".join(md)
    print(text)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "object_fovea.md").write_text(text)
    if args.docs:
        (compare.REPO / "docs" / "object_fovea.md").write_text(text)
        log("wrote docs/object_fovea.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
