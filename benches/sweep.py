"""One TrackerConfig parameter swept over the scene family and every real sequence.

    python benches/sweep.py --param NAME --values V1,V2,... [--seeds 1-5] [--docs]

The affine method runs at each value (every other parameter at its default) on every scene
of the family (`affinetrack.eval.synthetic.scene_family`, the object's box as roi, as
benches/compare.py runs it; mean over the scenes, worst scene in brackets) and on every real
sequence of benches/compare.py, plain and perturbed: cmu_hotel's scored by the reference
tracks and the local-motion metric, the others by gaze jitter and track smoothness
(docs/compare.md's legend). A real sequence on which no value changes any figure gets one
row. Writes compare-out/sweep_NAME.md; with --docs also the table between the
`<!-- BEGIN sweep:NAME -->` markers of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import fields, replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import compare  # noqa: E402  (the same sequences, runners and metrics)
import sensitivity  # noqa: E402
from affinetrack.config import TrackerConfig  # noqa: E402
from affinetrack.eval.metrics import ReferenceTracks, SceneTruth  # noqa: E402


def _value(cfg: TrackerConfig, name: str, text: str):
    kind = type(getattr(cfg, name))
    return kind(float(text)) if kind is int else kind(text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--param", required=True)
    ap.add_argument("--values", required=True, help="comma-separated, the default included")
    ap.add_argument("--seeds", default="1-5")
    ap.add_argument("--data", default=str(compare.DATA))
    ap.add_argument("--docs", action="store_true", help="also write docs/benchmarks.md's table")
    args = ap.parse_args(argv)
    base = TrackerConfig()
    if args.param not in {f.name for f in fields(TrackerConfig)} or args.param == "method":
        ap.error(f"--param must be a TrackerConfig field other than method; got {args.param}")
    values = [_value(base, args.param, v) for v in args.values.split(",") if v.strip()]
    cfgs = [replace(base, **{args.param: v}) for v in values]
    label = [f"{v}" + (" (default)" if v == getattr(base, args.param) else "") for v in values]
    from affinetrack.eval.synthetic import scene_family

    t_all = time.perf_counter()
    fam: list[list[dict]] = [[] for _ in cfgs]
    for name, scene in scene_family(seeds=compare.parse_seeds(args.seeds)):
        frames = [scene.frame(k) for k in range(scene.n_frames)]
        truth, roi = SceneTruth(scene), scene.object_roi(0)
        for i, cfg in enumerate(cfgs):
            fam[i].append(sensitivity.figures(sensitivity.run_affine(frames, roi, cfg), truth))
        print(f"{name}: {time.perf_counter() - t_all:.0f} s", file=sys.stderr, flush=True)

    m = sensitivity.mean_worst

    fam_head = [args.param, "correct/frame, all (worst)", "object (worst)"]
    fam_head += ["false, all (worst)", "false, object (worst)", "gaze fixity px (worst)"]
    fam_rows = [
        [
            label[i],
            m(runs, "correct", ".1f", "min"),
            m(runs, "correct_obj", ".1f", "min"),
            m(runs, "false", "%", "max"),
            m(runs, "false_obj", "%", "max"),
            m(runs, "fixity", ".1f", "max"),
        ]
        for i, runs in enumerate(fam)
    ]

    seqs = sensitivity.real_sequences(args.data)
    head = ["sequence", args.param, *sensitivity.REAL_HEAD]
    rows = []
    for seq in seqs:
        ref = seq.truth if isinstance(seq.truth, ReferenceTracks) else None
        mine = []
        for i, cfg in enumerate(cfgs):
            f = sensitivity.figures(sensitivity.run_affine(seq.frames, None, cfg), seq.truth, ref)
            mine.append([seq.name, label[i], *sensitivity.real_cells(f)])
        rows += sensitivity.one_row_if_same(mine)
        print(f"{seq.name}: {time.perf_counter() - t_all:.0f} s", file=sys.stderr, flush=True)
    body = (
        sensitivity.stamp("sweep.py", argv)
        + f"Scene family: {len(fam[0])} scenes (seeds {args.seeds} x clutter x background), "
        "the object's box as roi; mean over the scenes, worst scene in brackets.\n\n"
        f"{compare.md_table(fam_head, fam_rows)}\n\n"
        "Real sequences (a sequence on which no value changes any figure has one row):\n\n"
        f"{compare.md_table(head, rows)}\n"
    )
    sensitivity.publish(body, f"sweep:{args.param}", args.param, args.docs)
    print(f"{time.perf_counter() - t_all:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
