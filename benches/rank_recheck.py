"""Sensitivity of `rank_recheck_residual` (the rank decided again) on the real sequences.

    python benches/rank_recheck.py [--data DIR] [--seeds 1-5] [--docs]

The threshold was chosen on cmu_hotel at JPEG quality 30. It acts only on an AFFINE
rank-2 model, so the scene family is checked by counting its AFFINE frames at rank 2
(with the recheck off), with the object's box as roi and without one: where there are
none, no threshold changes a family result. Every
real sequence of benches/compare.py, plain and perturbed, runs the affine method at each
value (0 = off); cmu_hotel's are scored by the reference tracks and the local-motion
metric, the others by gaze jitter and track smoothness (docs/compare.md's legend). Writes
compare-out/rank_recheck.md; with --docs also the table between the
`<!-- BEGIN rank_recheck -->` markers of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import compare  # noqa: E402  (the same sequences, runners and metrics)
import sensitivity  # noqa: E402
from affinetrack.config import TrackerConfig  # noqa: E402
from affinetrack.eval.metrics import ReferenceTracks, RunRecord  # noqa: E402
from affinetrack.tracker import Tracker  # noqa: E402

VALUES = (0.0, 0.25, 0.5, 1.0, 2.0)


def run(frames, roi, cfg: TrackerConfig) -> tuple[RunRecord, list[int]]:
    """sensitivity.run_affine, keeping each frame's rank."""
    kw = {f: getattr(cfg, f) for f in cfg.__dataclass_fields__ if f != "method"}
    tr = Tracker(method="affine", roi=roi, **kw)
    t0 = time.perf_counter()
    res = [tr.step(f) for f in frames]
    rec = RunRecord.from_results("affine", res, time.perf_counter() - t0)
    return rec, [r.rank for r in res]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=str(compare.DATA))
    ap.add_argument("--seeds", default="1-5")
    ap.add_argument("--docs", action="store_true", help="also write docs/benchmarks.md's table")
    args = ap.parse_args(argv)
    from affinetrack.eval.synthetic import scene_family

    t_all = time.perf_counter()
    off = replace(TrackerConfig(), rank_recheck_residual=0.0)
    # with the object's box as roi (benches/compare.py) and without (benches/object_fovea.py)
    n_aff, n_rank2 = {True: 0, False: 0}, {True: 0, False: 0}
    for label, scene in scene_family(seeds=compare.parse_seeds(args.seeds)):
        frames = [scene.frame(k) for k in range(scene.n_frames)]
        for with_roi in (True, False):
            rec, ranks = run(frames, scene.object_roi(0) if with_roi else None, off)
            n_aff[with_roi] += sum(m == "affine" for m in rec.modes)
            n_rank2[with_roi] += sum(m == "affine" and r == 2 for m, r in zip(rec.modes, ranks))
        print(f"{label}: {time.perf_counter() - t_all:.0f} s", file=sys.stderr, flush=True)

    seqs = sensitivity.real_sequences(args.data)
    head = ["sequence", "rank_recheck_residual", "rank 2 -> 3 at frame", *sensitivity.REAL_HEAD]
    rows = []
    for seq in seqs:
        mine = []
        for v in VALUES:
            rec, r = run(seq.frames, None, replace(off, rank_recheck_residual=v))
            ref = seq.truth if isinstance(seq.truth, ReferenceTracks) else None
            f = sensitivity.figures(rec, seq.truth, ref)
            up = [k for k in range(1, len(r)) if r[k - 1] == 2 and r[k] == 3]
            mine.append(
                [seq.name, f"{v:g}" + (" (default)" if v == 0.5 else " (off)" if v == 0 else "")]
                + [", ".join(map(str, up)) or "–", *sensitivity.real_cells(f)]
            )
        rows += sensitivity.one_row_if_same(mine)
        print(f"{seq.name}: {time.perf_counter() - t_all:.0f} s", file=sys.stderr, flush=True)
    body = (
        sensitivity.stamp("rank_recheck.py", argv)
        + f"Scene family (seeds {args.seeds}, recheck off), AFFINE frames at rank 2: with the "
        f"object's box as roi (as benches/compare.py runs it) {n_rank2[True]} of "
        f"{n_aff[True]}, without an roi (as benches/object_fovea.py runs it) "
        f"{n_rank2[False]} of {n_aff[False]}; where there are none, no value of "
        "rank_recheck_residual changes a result (docs/object_fovea.md shows the roi-less "
        "family at the default). "
        f"Values tried: {', '.join(f'{v:g}' for v in VALUES)}; a sequence on which no value "
        "changes any figure has one row.\n\n"
        f"{compare.md_table(head, rows)}\n"
    )
    sensitivity.publish(body, "rank_recheck", "rank_recheck_residual", args.docs)
    print(f"{time.perf_counter() - t_all:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
