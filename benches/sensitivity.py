"""Sensitivity of affinetrack's tuned defaults over the scene family and cmu_hotel.

    python benches/sensitivity.py [--seeds 1-5] [--out DIR] [--docs] [--quick]

Each tuned default (`harris_min_distance`, `history_frames`, `degenerate_ratio`,
`harris_rel_threshold`, `basis_corners` = the corners nearest the fixation point taken at
initialisation, `search_radius`, `search_correlation` and `search_correlation_object`
(the object set's floor, 0.95 = off) of the direct search, radius 0 turning it off;
`match_distance_weight`, the distance term of the matching score; `refine_window` and
`refine_weight` of the sub-pixel refinement, window 0 = off) is varied one at a time, all
others at their defaults, and the affine method is scored on every scene of the family
(`affinetrack.synthetic.scene_family`) and on cmu_hotel (reference tracks: displacement
since association, and the local-motion metric).
For `harris_min_distance` the fair KLT runs at the same spacing beside it. Writes
OUT/sensitivity.md (default compare-out/); with --docs also the table between the
`<!-- BEGIN sensitivity -->` markers of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import re
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import compare  # noqa: E402  (benches/compare.py, the same runners and metrics)
from affinetrack.config import TrackerConfig  # noqa: E402
from affinetrack.eval.klt import klt_config, run_klt  # noqa: E402
from affinetrack.eval.metrics import (  # noqa: E402
    ReferenceTracks,
    RunRecord,
    SceneTruth,
    load_suspect_ids,
    score,
    score_local_motion,
)
from affinetrack.tracker import Tracker  # noqa: E402

#: parameter -> values tried (the default is marked in the table).
GRID = {
    "harris_min_distance": (1, 2, 3, 5),
    "history_frames": (4, 6, 8),
    "degenerate_ratio": (1.5, 2.0, 3.0),
    "harris_rel_threshold": (0.001, 0.003, 0.01),
    "basis_corners": (25, 50, 100),
    "search_radius": (0, 1, 2, 3),
    "search_correlation": (0.85, 0.9, 0.95),
    "search_correlation_object": (0.85, 0.9, 0.95),
    "match_distance_weight": (0.0, 0.02, 0.05, 0.1, 0.2),
    "refine_window": (0, 7, 9, 11, 15),
    "refine_weight": (0.5, 0.8, 0.9, 1.0),
}
#: parameters that only act with another one set: varied with it (none at the defaults:
#: refine_weight weighs the refinement, on by default).
WITH: dict[str, dict[str, object]] = {}


def configs() -> list[tuple[str, object, TrackerConfig]]:
    base = TrackerConfig()
    out = [("(defaults)", "", base)]
    for name, values in GRID.items():
        extra = WITH.get(name, {})
        for v in values:
            if v == getattr(base, name) and not extra:
                continue
            label = f"{v} ({', '.join(f'{k} {x}' for k, x in extra.items())})" if extra else v
            out.append((name, label, replace(base, **extra, **{name: v})))
    return out


def run_affine(frames, roi, cfg: TrackerConfig) -> RunRecord:
    kw = {f: getattr(cfg, f) for f in cfg.__dataclass_fields__ if f != "method"}
    tr = Tracker(method="affine", roi=roi, **kw)
    t0 = time.perf_counter()
    res = [tr.step(f) for f in frames]
    return RunRecord.from_results("affine", res, time.perf_counter() - t0)


def figures(rec: RunRecord, truth, local_ref=None) -> dict[str, float]:
    res = score(rec, truth)
    local = score_local_motion(rec, local_ref) if local_ref is not None else None
    return compare.summarise(rec, res, local)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="1-5")
    ap.add_argument("--out", default="compare-out")
    ap.add_argument("--docs", action="store_true", help="also write docs/benchmarks.md's table")
    ap.add_argument("--quick", action="store_true", help="seed 1, 20 frames (a smoke run)")
    ap.add_argument("--data", default=str(compare.DATA))
    args = ap.parse_args(argv)
    if args.docs and args.quick:
        ap.error("--docs writes the published table: run it without --quick")
    from affinetrack.eval.synthetic import scene_family

    seeds = compare.parse_seeds(args.seeds)[: 1 if args.quick else None]
    n_frames = 20 if args.quick else 120
    cfgs = configs()
    # per config: list of family summaries; hotel summary
    fam: dict[int, list[dict]] = {i: [] for i in range(len(cfgs))}
    klt: dict[int, list[dict]] = {}
    t_all = time.perf_counter()
    for label, scene in scene_family(seeds=seeds, n_frames=n_frames):
        t0 = time.perf_counter()
        frames = [scene.frame(k) for k in range(scene.n_frames)]
        truth, roi = SceneTruth(scene), scene.object_roi(0)
        for i, (name, _v, cfg) in enumerate(cfgs):
            fam[i].append(figures(run_affine(frames, roi, cfg), truth))
            if name in ("(defaults)", "harris_min_distance"):
                kc = {**klt_config("fair", cfg), "roi": roi}
                klt.setdefault(i, []).append(figures(run_klt(frames, **kc), truth))
        print(f"{label}: {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    hotel: dict[int, dict] = {}
    hotel_klt: dict[int, dict] = {}
    hdir = Path(args.data) / "cmu_hotel"
    if (hdir / "images").is_dir():
        from affinetrack.frames import frames as read_frames

        hf = list(read_frames(hdir / "images", max_frames=20 if args.quick else None))
        rdir = hdir / "reference_tracks"
        ref = ReferenceTracks(
            rdir / "reference_tracks.csv",
            ignore=load_suspect_ids(rdir / "reference_tracks_quality.csv"),
        )
        for i, (_name, _v, cfg) in enumerate(cfgs):
            hotel[i] = figures(run_affine(hf, None, cfg), ref, ref)
            if i in klt:
                hotel_klt[i] = figures(run_klt(hf, **klt_config("fair", cfg)), ref, ref)

    m = mean_worst

    def h(d: dict | None, key: str, spec: str) -> str:
        return "n/a" if d is None else compare.fmt(d[key], spec)

    head = [
        "parameter",
        "value",
        "tracker",
        "family: correct/frame, all (worst)",
        "object (worst)",
        "false, all (worst)",
        "false, object (worst)",
        "gaze fixity px (worst)",
        "cmu_hotel: correct/frame",
        "false",
        "local motion: correct/frame",
        "false",
        "median px",
    ]
    rows = []
    for i, (name, v, _cfg) in enumerate(cfgs):
        for who, runs, hd in (
            ("affine", fam[i], hotel.get(i)),
            ("fair KLT", klt.get(i), hotel_klt.get(i)),
        ):
            if runs is None:
                continue
            rows.append(
                [
                    name,
                    str(v) if name != "(defaults)" else "",
                    who,
                    m(runs, "correct", ".1f", "min"),
                    m(runs, "correct_obj", ".1f", "min"),
                    m(runs, "false", "%", "max"),
                    m(runs, "false_obj", "%", "max"),
                    m(runs, "fixity", ".1f", "max"),
                    h(hd, "correct", ".1f"),
                    h(hd, "false", "%"),
                    h(hd, "lm_correct", ".1f"),
                    h(hd, "lm_false", "%"),
                    h(hd, "lm_median", ".2f"),
                ]
            )
    table = compare.md_table(head, rows)
    date = _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    cmd = " ".join(["python benches/sensitivity.py", *(sys.argv[1:] if argv is None else argv)])
    n_sc = len(fam[0])
    defaults = ", ".join(f"{k} {getattr(TrackerConfig(), k)}" for k in GRID)
    body = (
        f"<!-- generated by `{cmd}`, {date} -->\n"
        f"Defaults: {defaults}. Family: {n_sc} scenes (seeds {args.seeds} x clutter x "
        f"background), {n_frames} frames each; mean over the scenes, worst scene in "
        f"brackets. One parameter changed per row.\n\n{table}\n"
    )
    print(body)
    print(f"{time.perf_counter() - t_all:.0f} s", file=sys.stderr)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sensitivity.md").write_text("# Sensitivity of the tuned defaults\n\n" + body)
    if args.docs:
        write_docs_section("sensitivity", body)
    return 0


def mean_worst(runs: list[dict], key: str, spec: str, worst: str | None = None) -> str:
    """The mean of `key` over the runs (finite values), with the worst ("min" or "max") in
    brackets when `worst` is given; "n/a" without values."""
    v = np.array([r[key] for r in runs], dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return "n/a"
    s = compare.fmt(float(v.mean()), spec)
    if worst:
        w = v.min() if worst == "min" else v.max()
        s += f" ({compare.fmt(float(w), spec)})"
    return s


#: The real-sequence columns the per-parameter sweeps (sweep.py, rank_recheck.py) print
#: after their own (`real_cells`).
REAL_HEAD = [
    "correct/frame (truth)", "false (truth)", "correct/frame (local motion)",
    "false (local motion)", "median px (local motion)", "gaze jitter px/f²",
    "track smoothness px/f²",
]  # fmt: skip


def real_sequences(data: str | Path) -> list:
    """The comparison's real sequences, plain and perturbed, that the sweeps run (no roi,
    longer than the local-motion horizon)."""
    seqs = compare.load_sequences(Path(data), None, 120, {"synthetic"}, print)
    return [s for s in seqs if s.roi is None and len(s.frames) > compare.HORIZON]


def real_cells(f: dict[str, float]) -> list[str]:
    """`figures`' values formatted for the REAL_HEAD columns."""
    cells = [f["correct"], f["false"], f["lm_correct"], f["lm_false"], f["lm_median"]]
    cells += [f["jitter"], f["smooth"]]
    specs = [".1f", "%", ".1f", "%", ".2f", ".2f", ".2f"]
    return [compare.fmt(c, s) for c, s in zip(cells, specs)]


def one_row_if_same(rows: list[list[str]]) -> list[list[str]]:
    """A sequence's rows, one per value ([name, value, cells...]); a single "every value"
    row when no value changes any cell."""
    if all(r[2:] == rows[0][2:] for r in rows):
        return [[rows[0][0], "every value", *rows[0][2:]]]
    return rows


def stamp(script: str, argv: list[str] | None) -> str:
    """The `<!-- generated by ... -->` line of a table: the command and the time."""
    date = _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    cmd = " ".join([f"python benches/{script}", *(sys.argv[1:] if argv is None else argv)])
    return f"<!-- generated by `{cmd}`, {date} -->\n"


def publish(body: str, name: str, title: str, docs: bool) -> None:
    """Print the table, write compare-out/NAME.md, and with `docs` the docs/benchmarks.md
    section NAME (`write_docs_section`)."""
    print(body)
    out = Path("compare-out")
    out.mkdir(exist_ok=True)
    (out / f"{name.replace(':', '_')}.md").write_text(f"# {title}\n\n" + body)
    if docs:
        write_docs_section(name, body)


def write_docs_section(name: str, body: str) -> None:
    """Replace the text between docs/benchmarks.md's `<!-- BEGIN name -->` markers."""
    p = compare.REPO / "docs" / "benchmarks.md"
    text = p.read_text()
    pat = re.compile(rf"(<!-- BEGIN {name} -->\n).*?(<!-- END {name} -->)", re.S)
    if not pat.search(text):
        raise SystemExit(f"docs/benchmarks.md has no <!-- BEGIN {name} --> marker pair")
    p.write_text(pat.sub(lambda mt: mt.group(1) + body + mt.group(2), text))


if __name__ == "__main__":
    sys.exit(main())
