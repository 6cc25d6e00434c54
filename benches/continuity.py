"""Track continuity on real video: why the budget-filling KLT keeps more correct matches.

    python benches/continuity.py                        # print the table
    python benches/continuity.py --docs                 # also write docs/continuity.md
    python benches/continuity.py --config search_correlation=0.9   # affinetrack overrides

The local-motion metric of docs/compare.md (`score_local_motion`, 5 frames) scores a row of
frame k only when the same track was also observed in frame k - 5, so at an equal number of
observed rows per frame (the corner budget) a tracker whose tracks have gaps or restart
scores fewer correct rows. This script runs affinetrack affine and the fair KLT (same
budget and spacing, `affinetrack.eval.klt`) on cmu_hotel and its perturbations (the
sequences of benches/compare.py) and reports, per frame, `track_continuity`'s figures
(observed rows, rows eligible for the 5-frame metric, unobserved rows of live tracks,
births; the observed rows that are not eligible split into those of tracks born fewer
than 5 frames before and those of tracks not observed 5 frames before) beside the metric's
correct/frame and unscorable rows. For affinetrack it also
sorts every *first miss* (a row not observed whose track was observed in the frame before)
by the nearest Harris corner of that frame to the row's predicted position: within 1 px
and held by another track (two tracks on one corner: the other took it), within 1 px and
free (the match failed its gate or correlation and the search failed too), 1-4 px, none
within 4 px (the detector missed the corner).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))
sys.path.insert(0, str(ROOT / "benches"))

import compare  # noqa: E402
from affinetrack import harris  # noqa: E402
from affinetrack.eval.metrics import (  # noqa: E402
    RunRecord,
    score_local_motion,
    track_continuity,
)
from affinetrack.tracker import Tracker  # noqa: E402

HELD_PX = 1.0  # a first miss with a corner this near its predicted position
NEAR_PX = 4.0


def run_affine(frames: list[np.ndarray], config: dict) -> tuple[RunRecord, dict[str, float]]:
    """affinetrack affine over `frames` (whole frame, the budget of compare.py), and its
    first misses sorted by the nearest detection (per frame)."""
    tracker = Tracker(method="affine", roi=None, max_corners=compare.MAX_CORNERS, **config)
    seen: dict[str, np.ndarray] = {}
    original = harris.detect_corners

    def keep(*args, **kwargs):
        out = original(*args, **kwargs)
        xy = out[0] if isinstance(out, tuple) else out  # (n, 2) x, y; or with responses
        seen["corners"] = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return out

    harris.detect_corners = keep  # Tracker.step imports it at each call
    results, misses = [], {"held": 0, "free": 0, "near": 0, "none": 0}
    try:
        t0 = time.perf_counter()
        prev: set[int] = set()
        for frame in frames:
            r = tracker.step(frame)
            results.append(r)
            corners = seen.get("corners", np.empty((0, 2)))
            obs = np.asarray(r.observed, dtype=bool)
            # the positions the observed tracks hold: their matches (a detection or a
            # searched corner), not the reported ones, which the sub-pixel refinement moves
            core = tracker.save_state()["core"]
            held = np.asarray(core["pos"])[obs]
            for tid, xy, o in zip(r.ids.tolist(), r.xy, obs.tolist()):
                if o or tid not in prev:
                    continue
                d = np.hypot(*(corners - xy).T) if corners.size else np.empty(0)
                if d.size == 0 or d.min() >= NEAR_PX:
                    misses["none"] += 1
                elif d.min() >= HELD_PX:
                    misses["near"] += 1
                else:
                    c = corners[int(np.argmin(d))]
                    taken = held.size and np.hypot(*(held - c).T).min() < 1e-6
                    misses["held" if taken else "free"] += 1
            prev = set(r.ids[obs].tolist())
        seconds = time.perf_counter() - t0
    finally:
        harris.detect_corners = original
    rec = RunRecord.from_results("affinetrack affine", results, seconds)
    n = max(len(frames) - 1, 1)
    return rec, {k: v / n for k, v in misses.items()}


def row(name: str, label: str, rec: RunRecord, truth, misses: dict | None) -> list[str]:
    c = track_continuity(rec, horizon=compare.HORIZON)
    lm = score_local_motion(rec, truth, horizon=compare.HORIZON)
    span = rec.n_frames - compare.HORIZON
    cells = [
        name,
        label,
        f"{c['observed']:.1f}",
        f"{c['eligible']:.1f}",
        f"{c['young']:.1f}",
        f"{c['resumed']:.1f}",
        f"{lm['correct_per_frame']:.1f}",
        f"{lm['unscorable'] / span:.1f}",
        f"{c['unobserved']:.1f}",
        f"{c['births']:.1f}",
        f"{int(c['short'])} ({int(c['short_rows'])})",
    ]
    if misses is None:
        cells += ["–"] * 4
    else:
        cells += [f"{misses[k]:.1f}" for k in ("held", "free", "near", "none")]
    return cells


HEAD = [
    "sequence",
    "tracker",
    "observed/frame",
    "eligible/frame (observed 5 frames before too)",
    "not eligible: track born < 5 frames before",
    "not eligible: track not observed 5 frames before",
    "correct/frame (local motion)",
    "unscorable/frame",
    "unobserved rows/frame",
    "births/frame",
    "tracks < 5 frames (their observed rows)",
    "first misses/frame: corner ≤ 1 px held by another track",
    "≤ 1 px, free",
    "1-4 px",
    "none within 4 px",
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--docs", action="store_true", help="also write docs/continuity.md")
    ap.add_argument("--data", default=str(compare.DATA), help="the shared data folder")
    compare.add_config_option(
        ap, "a TrackerConfig override for affinetrack (repeatable); not with --docs"
    )
    args = ap.parse_args(argv)
    if args.docs and args.config:
        ap.error("--docs writes the published table: run it without --config")
    config = compare.config_overrides(ap, args.config, ("method", "max_corners", "roi"))
    data = Path(args.data)
    if not (data / "cmu_hotel").is_dir():
        print(f"cmu_hotel is absent from {data}: nothing to measure", file=sys.stderr)
        return 2
    skip = {p.name for p in data.iterdir() if p.is_dir() and p.name != "cmu_hotel"}
    seqs = compare.load_sequences(data, None, 0, skip | {"synthetic"}, lambda m: None)
    rows = []
    for seq in seqs:
        t0 = time.perf_counter()
        rec, misses = run_affine(seq.frames, config)
        rows.append(row(seq.name, "affinetrack affine", rec, seq.truth, misses))
        klt = compare.run_tracker(compare.BASELINE, seq, "rust")
        rows.append(row(seq.name, compare.KLT_LABELS["fair"], klt, seq.truth, None))
        print(f"{seq.name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    table = compare.md_table(HEAD, rows)
    cmd = " ".join(["python benches/continuity.py", *(sys.argv[1:] if argv is None else argv)])
    text = f"""# Track continuity on real video

Generated by `{cmd}` ({time.strftime("%Y-%m-%d")}, this repository's build, budget
{compare.MAX_CORNERS} corners for both trackers). Do not edit by hand: rerun the command.

Where the budget-filling KLT keeps more correct matches per frame than affinetrack under
the local-motion metric of docs/compare.md, and why: that metric scores a row only when its
track was also observed 5 frames earlier (*eligible*). Both trackers observe about their
budget every frame, so the difference is in how many of those rows are eligible. The KLT
reports no unobserved rows (a point it loses ends its track), so only its births cost it
eligibility; affinetrack's tracks also pause (predicted rows, each of which keeps the row 5
frames later out too) and restart. A first miss is a row not observed whose track was
observed in the frame before, sorted by the nearest Harris corner of that frame to the
track's predicted position (the legend of `benches/continuity.py`).

{table}
"""
    compare.publish(text, "continuity.md", args.docs)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
