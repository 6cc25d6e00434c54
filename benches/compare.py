"""affinetrack against OpenCV's pyramidal KLT, side by side, on the same preloaded frames.

    PYTHONPATH=python python benches/compare.py [--frames N] [--quick] [--markdown PATH]

Sequences: the built-in synthetic scene (`Scene()`, exact truth, roi = its object box in
frame 0) and every sequence with images under ../shared/data (relative to the repository
root; or $AFFINETRACK_DATA, or --data): cmu_hotel (reference tracks, suspect ones
ignored), oxford_merton1 (3 views, VGG correspondences), the Middlebury pairs (dense
flow), and klt_example_sequence, hamburg_taxi, pepsi_can (no truth). Folders without
images (hopkins155_tracks, oxford_model_house) are skipped and named. Each tracker
(affinetrack method="affine", method="kalman", KLT) runs on the same list of decoded
frames; the timed loop includes corner detection, not decoding. Metrics:
`affinetrack.evaluate.score`.

Prints one table and writes it, with the machine, versions, date and per-run details, to
--markdown (default docs/compare.md).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from affinetrack import harris
from affinetrack.config import TrackerConfig
from affinetrack.evaluate import (
    FlowTruth,
    ReferenceTracks,
    RunRecord,
    SceneTruth,
    jitter,
    load_suspect_ids,
    score,
)
from affinetrack.frames import frames as read_frames
from affinetrack.klt import run_klt
from affinetrack.synthetic import Scene
from affinetrack.tracker import Tracker

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("AFFINETRACK_DATA", REPO.parent / "shared" / "data"))
# The same corner budget and detection margin for every tracker: affinetrack's defaults.
MAX_CORNERS = TrackerConfig().max_corners
MARGIN = TrackerConfig().fovea_margin
QUICK_FRAMES = 20
NO_TRUTH = "n/a (no ground truth)"


@dataclass
class Sequence:
    name: str
    frames: list[np.ndarray]
    truth: Any  # SceneTruth | ReferenceTracks | FlowTruth | None
    roi: tuple[int, int, int, int] | None
    note: str = ""


# --------------------------------------------------------------------------- loading
def _read(folder: Path, limit: int | None) -> list[np.ndarray]:
    return list(read_frames(folder, max_frames=limit))


def load_sequences(
    data: Path, limit: int | None, synthetic_frames: int, skip: set[str], log
) -> list[Sequence]:
    """Decode every sequence up front (decoding is not timed)."""
    seqs: list[Sequence] = []
    if "synthetic" not in skip:
        scene = Scene(n_frames=synthetic_frames)
        n = scene.n_frames if limit is None else min(limit, scene.n_frames)
        seqs.append(
            Sequence(
                "synthetic",
                [scene.frame(k) for k in range(n)],
                SceneTruth(scene),
                scene.object_roi(0),
                f"Scene(n_frames={synthetic_frames}), {scene.width}x{scene.height}, "
                "occluder, background clutter, abrupt reversal",
            )
        )
    if not data.is_dir():
        log(f"skipped: the real sequences, {data} is absent")
        return seqs
    for folder in sorted(p for p in data.iterdir() if p.is_dir()):
        name = folder.name
        if name in skip:
            continue
        pairs = sorted(p for p in folder.iterdir() if (p / "frame10.png").is_file())
        if pairs:  # Middlebury: frame10 -> frame11 with dense flow
            for pair in pairs:
                pname = f"{name.split('_')[0]}/{pair.name}"
                if pname in skip or pair.name in skip:
                    continue
                frs = [_read(pair / f, None)[0] for f in ("frame10.png", "frame11.png")]
                flow = FlowTruth.from_npz(pair / "gt_flow10.npz")
                seqs.append(Sequence(pname, frs, flow, None, "2 frames, dense GT flow"))
            continue
        if not (folder / "images").is_dir():
            log(f"skipped: {name} (no images)")
            continue
        frs = _read(folder / "images", limit)
        truth, note = None, "no ground truth"
        if name == "cmu_hotel":
            ref = folder / "reference_tracks"
            ignore = load_suspect_ids(ref / "reference_tracks_quality.csv")
            truth = ReferenceTracks(ref / "reference_tracks.csv", ignore=ignore)
            note = f"course reference tracks (KLT-type, not manual), {len(ignore)} suspect ignored"
        elif (folder / "gt_tracks.csv").is_file():
            truth = ReferenceTracks(folder / "gt_tracks.csv")
            note = "VGG ground-truth correspondences (points absent from some views)"
        seqs.append(Sequence(name, frs, truth, None, note))
    return seqs


# --------------------------------------------------------------------------- running
class _TimedCore:
    """Proxy of the tracker's per-frame core that accumulates the time spent in step()."""

    def __init__(self, core: Any):
        self._core, self.seconds = core, 0.0

    def step(self, *args: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return self._core.step(*args)
        finally:
            self.seconds += time.perf_counter() - t0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._core, name)


def run_affinetrack(seq: Sequence, method: str, backend: str) -> RunRecord:
    """Tracker(method, roi, backend).step over the preloaded frames, timed, with the time
    split into Harris detection, the per-frame core and the Python glue around them."""
    tracker = Tracker(method=method, roi=seq.roi, backend=backend, max_corners=MAX_CORNERS)
    core = None
    if hasattr(tracker, "_core"):  # bench-only instrumentation of a private attribute
        core = _TimedCore(tracker._core)
        tracker._core = core
    det = [0.0, 0]
    original = harris.detect_corners

    def timed_detect(*args: Any, **kwargs: Any) -> np.ndarray:
        t0 = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            det[0] += time.perf_counter() - t0
            det[1] += 1

    harris.detect_corners = timed_detect  # Tracker.step imports it at each call
    try:
        t0 = time.perf_counter()
        results = [tracker.step(f) for f in seq.frames]
        seconds = time.perf_counter() - t0
    finally:
        harris.detect_corners = original
    rec = RunRecord.from_results(f"affinetrack {method}", results, seconds)
    if core is not None and det[1] == len(seq.frames):
        rec.timing = {
            "detect": det[0],
            "core": core.seconds,
            "glue": seconds - det[0] - core.seconds,
        }
    return rec


def run_all(seq: Sequence, backend: str, repeat: int) -> list[tuple[RunRecord, dict]]:
    """Run the three trackers; timing is the fastest of `repeat` runs (metrics: the first)."""
    runners = [
        ("affine", lambda: run_affinetrack(seq, "affine", backend)),
        ("kalman", lambda: run_affinetrack(seq, "kalman", backend)),
        (
            "klt",
            lambda: run_klt(
                seq.frames, max_corners=MAX_CORNERS, roi=seq.roi, margin=MARGIN, name="KLT"
            ),
        ),
    ]
    out = []
    for _, run in runners:
        rec = run()
        for _ in range(repeat - 1):
            again = run()
            if again.seconds < rec.seconds:
                rec.seconds, rec.timing = again.seconds, again.timing
        out.append((rec, score(rec, seq.truth)))
    return out


# --------------------------------------------------------------------------- formatting
_SHORT_REASONS = {
    "no ground truth": NO_TRUTH,
    "two frames only: any path has a fixed point": "n/a (2 frames)",
    "fewer than 3 frames: a fixed affine point fits any path": "n/a (< 3 frames)",
    "fewer than 3 consecutive frames with a defined point": "n/a (< 3 frames)",
}

COLUMNS = [
    ("sequence", None),
    ("truth", None),
    ("tracker", None),
    ("fps", "fps"),
    ("correct/frame (≤2 px)", "correct_per_frame"),
    ("false rate (>5 px or hidden)", "false_rate"),
    ("median err px", "median_error"),
    ("survival frames", "survival"),
    ("gaze fixity px", "gaze_fixity"),
    ("gaze jitter px/f²", "gaze_jitter"),
    ("affinetrack/KLT", None),
]
_FORMATS = {
    "fps": "{:.1f}",
    "correct_per_frame": "{:.1f}",
    "false_rate": "{:.1%}",
    "median_error": "{:.2f}",
    "survival": "{:.1f}",
    "gaze_fixity": "{:.2f}",
    "gaze_jitter": "{:.2f}",
}
# Ratio shown for each metric in the last column (lower is better for the last three).
_RATIOS = (
    ("fps", "fps"),
    ("correct", "correct_per_frame"),
    ("false", "false_rate"),
    ("fixity", "gaze_fixity"),
    ("jitter", "gaze_jitter"),
)


def _cell(res: dict, key: str) -> str:
    val = res.get(key, math.nan)
    if isinstance(val, float) and math.isnan(val):
        why = res["reasons"].get(key, "")
        return _SHORT_REASONS.get(why, "n/a")
    return _FORMATS[key].format(val)


def _ratio(res: dict, base: dict) -> str:
    parts = []
    for label, key in _RATIOS:
        a, b = res.get(key, math.nan), base.get(key, math.nan)
        if not (math.isfinite(a) and math.isfinite(b)):
            continue
        if b == 0:
            parts.append(f"{label} {'=' if a == 0 else '∞'}")
        else:
            parts.append(f"{label} {a / b:.2f}×")
    return ", ".join(parts) if parts else "n/a"


def table_rows(all_runs: list[tuple[Sequence, list[tuple[RunRecord, dict]]]]) -> list[list[str]]:
    rows = []
    for seq, runs in all_runs:
        base = runs[-1][1]  # KLT
        truth = "none" if seq.truth is None else seq.truth.kind
        for rec, res in runs:
            row = [seq.name, truth, rec.name]
            row += [_cell(res, key) for _, key in COLUMNS[3:-1]]
            row.append("baseline" if res is base else _ratio(res, base))
            rows.append(row)
    return rows


def format_text(rows: list[list[str]]) -> str:
    head = [c for c, _ in COLUMNS]
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths))]
    lines.append("  ".join("-" * w for w in widths))
    prev = None
    for r in rows:
        shown = list(r)
        if r[0] == prev:
            shown[0] = shown[1] = ""
        prev = r[0]
        lines.append("  ".join(c.ljust(w) for c, w in zip(shown, widths)).rstrip())
    return "\n".join(lines)


def format_markdown(rows: list[list[str]], head: list[str]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    out += ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows]
    return "\n".join(out)


def details_rows(all_runs) -> list[list[str]]:
    rows = []
    for seq, runs in all_runs:
        for rec, res in runs:
            t = rec.timing
            split = ", ".join(f"{k} {v / rec.n_frames * 1e3:.1f}" for k, v in t.items()) or "–"
            n_aff = sum(m == "affine" for m in rec.modes)
            acc = res["truth"] is not None

            def num(key: str, fmt: str = "{}", res=res, acc=acc) -> str:
                val = res.get(key)
                if not acc or val is None or (isinstance(val, float) and math.isnan(val)):
                    return "–"
                return fmt.format(val)

            fix_aff = jit_aff = "–"
            if rec.modes and n_aff >= 3:
                g = rec.gaze.copy()
                g[np.array(rec.modes) != "affine"] = np.nan
                val = jitter(g)
                jit_aff = f"{val:.2f}" if math.isfinite(val) else "–"
                val = seq.truth.fixity(g)[0] if acc else math.nan
                fix_aff = f"{val:.2f}" if math.isfinite(val) else "–"
            rows.append(
                [
                    seq.name,
                    rec.name,
                    str(rec.n_frames),
                    f"{rec.seconds / rec.n_frames * 1e3:.1f}",
                    split,
                    f"{n_aff}/{rec.n_frames}" if rec.modes else "–",
                    str(res["n_tracks"]),
                    num("n_bound") + (f" / {num('n_unbound')}" if acc else ""),
                    num("scored"),
                    num("correct"),
                    num("false") + (f" ({num('false_absent')})" if acc else ""),
                    num("inaccurate"),
                    num("survival_end", "{:.0%}"),
                    fix_aff,
                    jit_aff,
                    num("com_fixity", "{:.2f}"),
                    f"{res['com_jitter']:.2f}" if math.isfinite(res["com_jitter"]) else "–",
                ]
            )
    return rows


DETAILS_HEAD = [
    "sequence",
    "tracker",
    "frames",
    "ms/frame",
    "ms/frame by stage",
    "affine-mode frames",
    "tracks",
    "bound / unbound",
    "scored rows",
    "correct",
    "false (hidden/absent)",
    "2–5 px",
    "survival to end",
    "gaze fixity, affine frames px",
    "gaze jitter, affine frames",
    "com fixity px",
    "com jitter",
]

LEGEND = """\
Columns (rules in `python/affinetrack/evaluate.py`):
- fps: frames per second of the tracking loop on preloaded frames (corner detection
  included, decoding excluded); single process, fastest of --repeat runs.
- correct/frame: mean number, over frames 1..F-1, of observed rows of bound tracks within
  2 px of their truth point's true position (the point visible there). A track is bound to a
  truth point at its birth (first observed row): synthetic = the object surface point under
  it (tracks born off the object are excluded), reference tracks = the nearest reference
  point within 1.5 px, flow = every track born in frame 0.
- false rate: rows > 5 px from the truth, or whose point is hidden (occluded, back-facing,
  absent from the reference), over all later observed rows of bound tracks.
- median err: median px error of those rows where the truth point is visible/present.
- survival: mean number of frames from a bound track's birth to the last correct row of its
  initial run of correct rows (frames it is not observed in do not end the run; tracks never
  observed after birth are not counted).
- gaze fixity: RMS px distance of the gaze (affinetrack: the projected affine origin; KLT: the
  centre of mass of its points) from the best fixed object point (synthetic: 3-D point by
  Gauss-Newton; reference tracks: fixed affine point of their Tomasi-Kanade motion).
- gaze jitter: RMS of the gaze's second difference, px/frame² (no truth needed; the true
  object motion contributes a little).
- affinetrack/KLT: ratios of fps, correct/frame, false rate, gaze fixity, gaze jitter to the
  KLT row of the same sequence (fps and correct: higher is better; the rest: lower)."""


def machine() -> dict[str, str]:
    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": str(os.cpu_count()),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "opencv": f"{cv2.__version__} ({cv2.getNumThreads()} threads)",
        "platform": platform.platform(),
    }


def pick_backend(requested: str) -> tuple[str, str]:
    if requested != "auto":
        return requested, ""
    try:
        import affinetrack._core  # noqa: F401
    except ImportError as exc:
        return "reference", f"Rust core not importable ({exc}); using the NumPy reference"
    return "rust", ""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=None, help="at most N frames per sequence")
    ap.add_argument(
        "--quick", action="store_true", help=f"at most {QUICK_FRAMES} frames per sequence"
    )
    ap.add_argument("--markdown", default=str(REPO / "docs" / "compare.md"), help="output .md")
    ap.add_argument("--backend", choices=("auto", "rust", "reference"), default="auto")
    ap.add_argument("--repeat", type=int, default=1, help="time each run N times, keep fastest")
    ap.add_argument("--synthetic-frames", type=int, default=120, help="length of the Scene")
    ap.add_argument("--data", default=str(DATA), help="the shared data folder")
    ap.add_argument("--skip", default="", help="comma-separated sequence names to leave out")
    args = ap.parse_args(argv)
    limit = args.frames
    if args.quick:
        limit = QUICK_FRAMES if limit is None else min(limit, QUICK_FRAMES)
    if limit is not None and limit < 2:
        ap.error("--frames must be >= 2")

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    backend, why = pick_backend(args.backend)
    if why:
        log(why)
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    t0 = time.perf_counter()
    seqs = load_sequences(Path(args.data), limit, args.synthetic_frames, skip, log)
    log(f"decoded {len(seqs)} sequences in {time.perf_counter() - t0:.1f} s")
    all_runs = []
    for seq in seqs:
        t0 = time.perf_counter()
        all_runs.append((seq, run_all(seq, backend, max(args.repeat, 1))))
        log(f"{seq.name}: {len(seq.frames)} frames, {time.perf_counter() - t0:.1f} s")

    rows = table_rows(all_runs)
    head = [c for c, _ in COLUMNS]
    print(format_text(rows))
    print(f"\n(affinetrack backend: {backend}; details in {args.markdown})")

    info = machine()
    date = _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    cmd = " ".join(["python benches/compare.py", *(sys.argv[1:] if argv is None else argv)])
    md = [
        "# affinetrack vs KLT",
        "",
        f"Generated by `{cmd}` on {date}.",
        "",
        f"Machine: {info['cpu']}, {info['cores']} cores ({info['platform']}); Python "
        f"{info['python']}, NumPy {info['numpy']}, OpenCV {info['opencv']}. affinetrack "
        f"backend: **{backend}**{' (' + why + ')' if why else ''}. Corner budget "
        f"{MAX_CORNERS} for every tracker.",
        "",
        format_markdown(rows, head),
        "",
        LEGEND,
        "",
        "## Sequences",
        "",
    ]
    for s in seqs:
        where = f"roi {s.roi}" if s.roi else "whole frame"
        h, w = s.frames[0].shape[:2]
        md.append(f"- **{s.name}**: {len(s.frames)} frames {w}x{h}; {s.note}; {where}")
    md += [
        "",
        "## Details",
        "",
        "Bound / unbound: tracks bound to a truth point at birth / born off the object (or "
        "without a reference point within 1.5 px). False (hidden/absent): false rows, of which "
        "the truth point was not visible. 2–5 px: scored rows neither correct nor false. "
        "Survival to end: of the tracks bound in frame 0, the share still correct (and never "
        "wrong in between) in the last frame. Gaze fixity / jitter, affine frames: the same "
        "over the frames in AFFINE mode only (without the KALMAN-mode frames and the jump at "
        "the switch). "
        "ms/frame by stage: affinetrack = Harris detection / per-frame core / Python glue; "
        "KLT = LK flow (forward + backward) / goodFeaturesToTrack.",
        "",
        format_markdown(details_rows(all_runs), DETAILS_HEAD),
        "",
    ]
    path = Path(args.markdown)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
