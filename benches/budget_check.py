"""Observed tracks per frame (new, matched, forced) against the corner budget (300), for
affinetrack and the budget-filling KLT, on cmu_hotel and its perturbations (as
benches/compare.py builds them) and the scene family's first two seeds: mean, most, the
frames over the budget and the mean excess a frame. The comparison's "same corner budget"
holds only where affinetrack's excess is zero.

    PYTHONPATH=python python benches/budget_check.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import compare  # noqa: E402
from affinetrack.eval.metrics import SceneTruth  # noqa: E402
from affinetrack.eval.synthetic import scene_family  # noqa: E402

BUDGET = 300


def main() -> None:
    data = Path(__file__).resolve().parents[1].parent / "shared" / "data"
    skip = {p.name for p in data.iterdir() if p.is_dir() and p.name != "cmu_hotel"}
    seqs = compare.load_sequences(data, None, 120, skip | {"synthetic"}, lambda *a: None)
    for label, scene in scene_family(seeds=[1, 2], n_frames=120):
        frames = [scene.frame(k) for k in range(scene.n_frames)]
        seqs.append(compare.Sequence(label, frames, SceneTruth(scene), scene.object_roi(0)))
    print("| sequence | tracker | observed/frame | most | frames over | excess/frame |")
    print("|---|---|---|---|---|---|")
    for seq in seqs:
        for key in ("affine", "klt_fair"):
            rec = compare.run_tracker(key, seq, "rust")
            o = np.array([ob.sum() for ob in rec.frame_observed])
            over = int(np.sum(o > BUDGET))
            excess = float(np.maximum(o - BUDGET, 0).mean())
            print(
                f"| {seq.name} | {key} | {o.mean():.1f} | {o.max()} | {over}/{len(o)} "
                f"| {excess:.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
