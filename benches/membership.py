"""The object set's membership against the truth, on the built-in scene and the family.

    python benches/membership.py                 # print the table
    python benches/membership.py --docs          # also write docs/membership.md
    python benches/membership.py --config admit_frames=5 --seeds 1-2

affinetrack affine reports each corner's membership every frame (FrameResult.member,
tracks.csv "member": object set / background / unknown). This script scores it with
`affinetrack.eval.metrics.membership` against the surface each track was born on (exact
truth): how many rows per frame the object set holds, which fraction of them was born on
the object (purity), how many were born on the background, the occluder or the second
object, which fraction of the object's rows the set holds (recall), and how well the
"background" class matches the background's tracks. The scenes and the budget are those of
benches/compare.py (the built-in `Scene()`, the family of seeds 1-5 at every clutter level,
static and panning, and old clutter with a second object; roi = the object's box in frame 0;
300 corners).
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
from affinetrack.eval.metrics import RunRecord, SceneTruth, membership  # noqa: E402
from affinetrack.eval.synthetic import Scene, scene_family  # noqa: E402
from affinetrack.tracker import Tracker  # noqa: E402


def run(scene: Scene, config: dict) -> dict:
    tracker = Tracker(
        method="affine", roi=scene.object_roi(0), max_corners=compare.MAX_CORNERS, **config
    )
    results = [tracker.step(scene.frame(k)) for k in range(scene.n_frames)]
    return membership(RunRecord.from_results("affinetrack affine", results, 0.0), SceneTruth(scene))


def cell(vals: list[float], spec: str, worst) -> str:
    """Mean (worst seed) of `vals`; `worst` picks the worst (min or max)."""
    v = np.asarray(vals, dtype=np.float64)
    if v.size == 1:
        return format(v[0], spec)
    return f"{format(v.mean(), spec)} ({format(worst(v), spec)})"


HEAD = [
    "scenes",
    "object-set rows/frame",
    "purity: born on the object",
    "born on the background, rows/frame",
    "born on the occluder",
    "born on the second object",
    "object recall",
    "background class: precision",
    "recall",
]


def row(label: str, runs: list[dict]) -> list[str]:
    by = [r["object_set_by_birth"] for r in runs]
    pct = ".1%"
    return [
        label,
        cell([r["object_set_rows"] for r in runs], ".1f", np.min),
        cell([r["purity"] for r in runs], pct, np.min),
        cell([b["background"] for b in by], ".1f", np.max),
        cell([b["occluder"] for b in by], ".1f", np.max),
        cell([b["second object"] for b in by], ".1f", np.max),
        cell([r["object_recall"] for r in runs], pct, np.min),
        cell([r["background_precision"] for r in runs], pct, np.min),
        cell([r["background_recall"] for r in runs], pct, np.min),
    ]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--docs", action="store_true", help="also write docs/membership.md")
    ap.add_argument("--seeds", default="1-5", help="seeds of the scene family (e.g. 1-5)")
    ap.add_argument("--frames", type=int, default=120, help="length of the scenes")
    ap.add_argument(
        "--config",
        action="append",
        metavar="KEY=VALUE",
        help="a TrackerConfig override (repeatable); not with --docs",
    )
    args = ap.parse_args(argv)
    if args.docs and (args.config or args.seeds != "1-5" or args.frames != 120):
        ap.error("--docs writes the published table: run it at the defaults")
    config = compare.config_overrides(ap, args.config, ("method", "max_corners", "roi"))
    try:
        seeds = compare.parse_seeds(args.seeds)
    except ValueError as exc:
        ap.error(f"--seeds: {exc}")
    groups: dict[str, list[dict]] = {}
    t0 = time.perf_counter()
    groups["built-in Scene()"] = [run(Scene(n_frames=args.frames), config)]
    scenes = list(scene_family(seeds=seeds, n_frames=args.frames))
    scenes += [
        (label.rsplit("/", 1)[0] + " + second object/" + label.rsplit("/", 1)[1], sc)
        for label, sc in scene_family(
            seeds=seeds, clutter=(1.0,), n_frames=args.frames, second_object=True
        )
    ]
    for label, sc in scenes:
        groups.setdefault(label.rsplit("/", 1)[0], []).append(run(sc, config))
        print(f"{label}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    rows = [row(label, runs) for label, runs in groups.items()]
    table = compare.md_table(HEAD, rows)
    cmd = " ".join(["python benches/membership.py", *(sys.argv[1:] if argv is None else argv)])
    text = f"""# The object set's membership against the truth

Generated by `{cmd}` ({time.strftime("%Y-%m-%d")}, this repository's build). Do not edit
by hand: rerun the command.

Every observed row of frames 1..F-1 of affinetrack affine, by the track's membership that
frame (FrameResult.member) and the surface the track was born on (the front-most surface
under its first observed row, as `score` binds it). Family rows: the mean over seeds
{args.seeds}, the worst seed in brackets (the lowest fraction, the most rows born off the
object). Purity: the object set's rows born on the object; object recall: the rows of
tracks born on the object that are in the object set; background class: of the rows
classed background, the fraction born on the background (precision), and of the rows of
tracks born on the background, the fraction classed background (recall; a background
track that has not yet moved with the background's motion over `admit_frames` frames is
unknown). `affinetrack.eval.metrics.membership` computes each figure.

{table}
"""
    compare.publish(text, "membership.md", args.docs)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
