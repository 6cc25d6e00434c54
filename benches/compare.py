"""affinetrack against OpenCV's pyramidal KLT, side by side, on the same preloaded frames.

    python benches/compare.py [--quick] [--out DIR] [--docs] [--repeat N] [--seeds 1-5]

Trackers: affinetrack method="affine" and method="kalman", and two KLT configurations
(`affinetrack.klt.KLT_CONFIGS`): "KLT, lk_track.py settings" and "KLT, same budget and
spacing" (at most max_corners live points, affinetrack's Harris spacing, LK and detection
on the fovea plus its margin). Every tracker gets the same preloaded frames, the same
corner budget and the same initial fovea; the timed loop includes corner detection, not
decoding.

Sequences:
- the built-in scene (`Scene()`, exact truth, roi = its object box in frame 0);
- the scene family (`affinetrack.synthetic.scene_family`: seeds 1-5, clutter sparse / old /
  dense, static and panning background, the motion varied by the seed; plus old clutter
  with a second, independently moving object in the fovea), reported as mean,
  standard deviation and worst seed per level, so that no setting rests on one sequence;
- every sequence with images under ../shared/data (or $AFFINETRACK_DATA, or --data):
  cmu_hotel (reference tracks, suspect ones ignored: scored by displacement since
  association and by the detector-independent local-motion metric), oxford_merton1 (3 views,
  VGG correspondences), the Middlebury pairs (dense flow), and klt_example_sequence,
  hamburg_taxi, pepsi_can (no truth: speed and gaze jitter only).

Metrics: `affinetrack.evaluate.score` (every track scored against the surface it was born
on; object-only figures separately) and `affinetrack.evaluate.score_local_motion`.

Writes OUT/compare.md (default OUT = compare-out/); with --docs also docs/compare.md and the
tables between the `<!-- BEGIN compare:... -->` markers of README.md (`make docs`).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import math
import os
import platform
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from affinetrack import harris
from affinetrack.config import TrackerConfig
from affinetrack.eval.klt import KLT_LABELS, klt_config, run_klt
from affinetrack.eval.metrics import (
    FlowTruth,
    ReferenceTracks,
    RunRecord,
    SceneTruth,
    load_suspect_ids,
    score,
    score_local_motion,
    track_smoothness,
)
from affinetrack.eval.synthetic import Scene
from affinetrack.frames import frames as read_frames
from affinetrack.tracker import Tracker

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("AFFINETRACK_DATA", REPO.parent / "shared" / "data"))
# The same corner budget and detection margin for every tracker: affinetrack's defaults.
MAX_CORNERS = TrackerConfig().max_corners
MARGIN = TrackerConfig().fovea_margin
QUICK_FRAMES = 20
HORIZON = 5  # frames, of the local-motion metric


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
        if name in PERTURBED and "perturbed" not in skip:
            if name == "cmu_hotel":
                csv = ref / "reference_tracks.csv"

                def truth_of(idx, csv=csv, ignore=ignore):
                    return ReferenceTracks(csv, ignore=ignore, frames=idx)
            else:

                def truth_of(idx):
                    return None

            seqs += perturbed_sequences(data, name, frs, truth_of)
    return seqs


#: The real sequences also run perturbed (the issue "Real video").
PERTURBED = ("cmu_hotel", "hamburg_taxi", "pepsi_can", "klt_example_sequence")


def perturbed_sequences(data: Path, name: str, frs: list, truth_of) -> list[Sequence]:
    """`name` perturbed (`affinetrack.eval.perturb`), scored with the same truth where it has
    one (`truth_of(kept frame indices or None)`), else by track smoothness only: a 60 px bar
    with another sequence's texture (hamburg_taxi's; cmu_hotel's for hamburg_taxi) sweeping
    across, irregular frame drops (p = 0.3, the truth follows the kept frames), a
    brightness ramp (gain 1 -> 0.6, offset 0 -> 20), JPEG at quality 30."""
    from affinetrack.eval import perturb

    out = []
    src = "cmu_hotel" if name == "hamburg_taxi" else "hamburg_taxi"
    texdir = data / src / "images"
    if texdir.is_dir():
        tex = _read(texdir, 1)[0]
        h = frs[0].shape[0]
        tex = cv2.resize(tex, (int(tex.shape[1] * h / tex.shape[0]) + 1, h))
        width = max(8, min(60, frs[0].shape[1] // 6))
        bar, _ = perturb.sweep_bar(frs, tex, width=width)
        out.append(Sequence(f"{name} + textured bar", bar, truth_of(None), None,
                            f"a {width} px bar of {src} texture sweeps across"))  # fmt: skip
    kept, idx = perturb.drop_frames(frs, p=0.3, seed=0)
    dropped = f"{len(frs) - len(kept)} of {len(frs)} frames dropped at random"
    out.append(Sequence(f"{name} + frame drops", kept, truth_of(idx.tolist()), None, dropped))
    ramp = "gain 1 -> 0.6, offset 0 -> 20"
    out.append(Sequence(f"{name} + brightness ramp", perturb.brightness(frs), truth_of(None),
                        None, ramp))  # fmt: skip
    out.append(Sequence(f"{name} + JPEG q30", perturb.jpeg(frs, quality=30), truth_of(None),
                        None, "JPEG quality 30"))  # fmt: skip
    return out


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


#: TrackerConfig overrides of affinetrack's runs (`--config KEY=VALUE`; none by default).
CONFIG: dict[str, Any] = {}


def run_affinetrack(seq: Sequence, method: str, backend: str) -> RunRecord:
    """Tracker(method, roi, backend).step over the preloaded frames, timed, with the time
    split into Harris detection, the per-frame core and the Python glue around them."""
    tracker = Tracker(
        method=method, roi=seq.roi, backend=backend, max_corners=MAX_CORNERS, **CONFIG
    )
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


#: (key, row label): the trackers of every table, the fair KLT (the baseline) last.
TRACKERS = (
    ("affine", "affinetrack affine"),
    ("kalman", "affinetrack kalman"),
    ("klt_lk", KLT_LABELS["lk_track"]),
    ("klt_fair", KLT_LABELS["fair"]),
)
BASELINE = "klt_fair"


def run_tracker(key: str, seq: Sequence, backend: str) -> RunRecord:
    if key in ("affine", "kalman"):
        return run_affinetrack(seq, key, backend)
    kind = "lk_track" if key == "klt_lk" else "fair"
    return run_klt(seq.frames, roi=seq.roi, **klt_config(kind))


def _nan(x: Any) -> float:
    return float(x) if x is not None else math.nan


def summarise(rec: RunRecord, res: dict, local: dict | None) -> dict[str, float]:
    """The flat figures of one run that the tables show."""
    obj = res.get("groups", {}).get("object", {})
    out = {
        "fps": rec.fps,
        "correct": _nan(res.get("correct_per_frame")),
        "false": _nan(res.get("false_rate")),
        "median": _nan(res.get("median_error")),
        "survival": _nan(res.get("survival")),
        "fixity": _nan(res.get("gaze_fixity")),
        "jitter": _nan(res.get("gaze_jitter")),
        "correct_obj": _nan(obj.get("correct_per_frame")),
        "false_obj": _nan(obj.get("false_rate")),
        "median_obj": _nan(obj.get("median_error")),
        "rec_ok": float(obj.get("recoveries_correct", res.get("recoveries_correct", 0))),
        "rec_false": float(obj.get("recoveries_false", res.get("recoveries_false", 0))),
        "rec_ok_all": float(res.get("recoveries_correct", 0)),
        "rec_false_all": float(res.get("recoveries_false", 0)),
        "has_states": float(bool(res.get("has_states", False))),
        "affine_pct": (
            100.0 * sum(m == "affine" for m in rec.modes) / rec.n_frames if rec.modes else math.nan
        ),
        "live": float(np.mean([ids.size for ids in rec.frame_ids])) if rec.n_frames else 0.0,
        "smooth": track_smoothness(rec),
    }
    for key in ("correct", "false", "median"):
        out[f"lm_{key}"] = math.nan
    if local is not None:
        out["lm_correct"] = _nan(local.get("correct_per_frame"))
        out["lm_false"] = _nan(local.get("false_rate"))
        out["lm_median"] = _nan(local.get("median_error"))
    return out


def run_sequence(seq: Sequence, backend: str, repeat: int) -> dict[str, dict[str, float]]:
    """All trackers on one sequence; fps from the fastest of `repeat` runs, the trackers
    taking turns (every tracker once, then again, ...), so that a slow stretch of the
    shared machine falls on all of them alike (metrics: the first run, every run gives
    the same tracks)."""
    recs = {key: run_tracker(key, seq, backend) for key, _ in TRACKERS}
    for _ in range(repeat - 1):
        for key, _ in TRACKERS:
            again = run_tracker(key, seq, backend)
            rec = recs[key]
            if again.seconds < rec.seconds:
                rec.seconds, rec.timing = again.seconds, again.timing
    out = {}
    for key, _ in TRACKERS:
        rec = recs[key]
        res = score(rec, seq.truth)
        local = None
        if isinstance(seq.truth, ReferenceTracks) and rec.n_frames > HORIZON:
            local = score_local_motion(rec, seq.truth, horizon=HORIZON)
        s = summarise(rec, res, local)
        s["ms_per_frame"] = 1e3 * rec.seconds / max(rec.n_frames, 1)
        s["timing"] = {k: 1e3 * v / max(rec.n_frames, 1) for k, v in rec.timing.items()}
        out[key] = s
    return out


# --------------------------------------------------------------------------- formatting
def fmt(val: float, spec: str) -> str:
    if val is None or (isinstance(val, float) and not math.isfinite(val)):
        return "n/a"
    if spec == "%":
        return f"{100.0 * val:.1f} %"
    return format(val, spec)


def ratio(a: float, b: float) -> str:
    if not (math.isfinite(a) and math.isfinite(b)):
        return "n/a"
    if b == 0:
        return "=" if a == 0 else "∞"
    return f"{a / b:.2f}×"


def md_table(head: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    out += ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows]
    return "\n".join(out)


def builtin_table(runs: dict[str, dict[str, float]]) -> str:
    base = runs[BASELINE]
    head = [
        "tracker",
        "fps",
        "correct/frame, all tracks",
        "object tracks",
        "false rate, all tracks",
        "object tracks",
        "median err px (object)",
        "gaze fixity px",
        "gaze jitter px/f²",
        "recoveries correct / false (object)",
        "vs fair KLT: fps, correct (object), false (object), fixity",
    ]
    rows = []
    for key, label in TRACKERS:
        r = runs[key]
        rec = f"{r['rec_ok']:.0f} / {r['rec_false']:.0f}" if r["has_states"] else "–"
        vs = "baseline"
        if key != BASELINE:
            vs = ", ".join(
                ratio(r[m], base[m]) for m in ("fps", "correct_obj", "false_obj", "fixity")
            )
        rows.append(
            [
                label,
                fmt(r["fps"], ".0f"),
                fmt(r["correct"], ".1f"),
                fmt(r["correct_obj"], ".1f"),
                fmt(r["false"], "%"),
                fmt(r["false_obj"], "%"),
                fmt(r["median_obj"], ".2f"),
                fmt(r["fixity"], ".2f"),
                fmt(r["jitter"], ".2f"),
                rec,
                vs,
            ]
        )
    return md_table(head, rows)


def family_table(fam: dict[str, dict[str, list[dict[str, float]]]]) -> str:
    """fam[level][tracker key] = list of per-seed summaries."""
    head = [
        "level",
        "tracker",
        "correct/frame, all",
        "object",
        "false rate, all",
        "object",
        "gaze fixity px",
    ]

    def cell(runs: list[dict[str, float]], key: str, spec: str, worst: str) -> str:
        v = np.array([r[key] for r in runs], dtype=np.float64)
        v = v[np.isfinite(v)]
        if v.size == 0:
            return "n/a"
        w = v.min() if worst == "min" else v.max()
        return f"{fmt(float(v.mean()), spec)} ± {fmt(float(v.std()), spec)} ({fmt(float(w), spec)})"

    rows = []
    for level, by in fam.items():
        for key, label in TRACKERS:
            if key not in by:
                continue
            rs = by[key]
            rows.append(
                [
                    level,
                    label,
                    cell(rs, "correct", ".1f", "min"),
                    cell(rs, "correct_obj", ".1f", "min"),
                    cell(rs, "false", "%", "max"),
                    cell(rs, "false_obj", "%", "max"),
                    cell(rs, "fixity", ".1f", "max"),
                ]
            )
    return md_table(head, rows)


def real_table(real: list[tuple[Sequence, dict[str, dict[str, float]]]]) -> str:
    head = [
        "sequence",
        "tracker",
        "fps",
        "correct/frame (truth)",
        "false rate (truth)",
        "median err px (truth)",
        f"correct/frame (local motion, {HORIZON} f)",
        "false rate (local motion)",
        "median err px (local motion)",
        "gaze fixity px",
        "gaze jitter px/f²",
        "track smoothness px/f²",
    ]
    rows = []
    for seq, runs in real:
        for key, label in TRACKERS:
            r = runs[key]
            rows.append(
                [
                    seq.name,
                    label,
                    fmt(r["fps"], ".0f"),
                    fmt(r["correct"], ".1f"),
                    fmt(r["false"], "%"),
                    fmt(r["median"], ".2f"),
                    fmt(r["lm_correct"], ".1f"),
                    fmt(r["lm_false"], "%"),
                    fmt(r["lm_median"], ".2f"),
                    fmt(r["fixity"], ".2f"),
                    fmt(r["jitter"], ".2f"),
                    fmt(r["smooth"], ".2f"),
                ]
            )
    return md_table(head, rows)


def details_table(named: list[tuple[str, dict[str, dict[str, float]]]]) -> str:
    head = [
        "sequence",
        "tracker",
        "ms/frame",
        "ms/frame by stage",
        "live points/frame",
        "AFFINE-mode frames",
        "survival frames",
        "recoveries correct / false (all tracks)",
    ]
    rows = []
    for name, runs in named:
        for key, label in TRACKERS:
            r = runs[key]
            split = ", ".join(f"{k} {v:.2f}" for k, v in r.get("timing", {}).items()) or "–"
            rows.append(
                [
                    name,
                    label,
                    fmt(r.get("ms_per_frame", math.nan), ".2f"),
                    split,
                    fmt(r["live"], ".0f"),
                    fmt(r["affine_pct"], ".0f") + (" %" if math.isfinite(r["affine_pct"]) else ""),
                    fmt(r["survival"], ".1f"),
                    f"{r['rec_ok_all']:.0f} / {r['rec_false_all']:.0f}" if r["has_states"] else "–",
                ]
            )
    return md_table(head, rows)


LEGEND = """\
Rules (`python/affinetrack/eval/metrics.py`, module docstring):
- correct/frame: mean number, over frames 1..F-1, of observed rows within 2 px of their
  truth point (visible there). *All tracks*: every reported track, bound at its birth to the
  surface point under it (object, background or occluder) and scored against that point's
  truth. *Object tracks*: only tracks born on the object.
- false rate: rows > 5 px from their truth point, or whose point is hidden (occluded,
  back-facing, absent from the reference), over all scored rows.
- median err: median px error of the scored rows whose point is visible.
- recoveries: forced matches after >= 3 frames in which the track was not observed;
  correct when within 2 px of the truth, false otherwise (KLT has no forced matches: –).
- gaze fixity: RMS px distance of the gaze (affinetrack affine: the projected affine origin;
  kalman and KLT: the centre of mass of their points) from the best fixed object point.
  gaze jitter: RMS second difference of the gaze, px/frame².
- real sequences, truth: reference tracks compared by displacement since association
  (nearest reference point within 1.5 px at the track's birth). Local motion: each report
  predicted from the same track's report 5 frames earlier, carried by the least-squares
  affine motion of the reference points within 30 px (detector-independent; the reference
  tracks scored this way come out at 0.13 % false, tests/test_evaluate.py).
- fps: frames per second of the tracking loop on preloaded frames (detection included,
  decoding excluded), fastest of --repeat runs, the trackers taking turns; single process;
  the machine is shared, so compare ratios measured in the same run, not the digits.
- Family cells: mean ± standard deviation over the seeds (worst seed in brackets)."""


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


def replace_section(text: str, name: str, body: str) -> str:
    """Replace what lies between ``<!-- BEGIN compare:name -->`` and its END marker."""
    pat = re.compile(
        rf"(<!-- BEGIN compare:{re.escape(name)} -->\n).*?(<!-- END compare:{re.escape(name)} -->)",
        re.S,
    )
    if not pat.search(text):
        raise ValueError(f"README.md has no <!-- BEGIN compare:{name} --> ... END marker pair")
    return pat.sub(lambda m: m.group(1) + body.rstrip() + "\n" + m.group(2), text)


def parse_seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        if "-" in part:
            a, b = part.split("-", 1)
            out += list(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    return out


def run_family(seeds, n_frames, limit, backend, log) -> dict[str, dict[str, list[dict]]]:
    from affinetrack.eval.synthetic import scene_family

    fam: dict[str, dict[str, list[dict]]] = {}
    # the family, then old clutter with a second, independently moving object in the fovea
    scenes = [
        (label.rsplit("/", 1)[0], label, sc)
        for label, sc in scene_family(seeds=seeds, n_frames=n_frames)
    ]
    for label, sc in scene_family(
        seeds=seeds, clutter=(1.0,), n_frames=n_frames, second_object=True
    ):
        scenes.append((label.rsplit("/", 1)[0] + " + second object", label + "+second", sc))
    for level, label, scene in scenes:
        t0 = time.perf_counter()
        n = scene.n_frames if limit is None else min(limit, scene.n_frames)
        seq = Sequence(
            label, [scene.frame(k) for k in range(n)], SceneTruth(scene), scene.object_roi(0)
        )
        runs = run_sequence(seq, backend, 1)
        for key, s in runs.items():
            fam.setdefault(level, {}).setdefault(key, []).append(s)
        log(f"{label}: {time.perf_counter() - t0:.1f} s")
    return fam


def add_config_option(ap: argparse.ArgumentParser, help_text: str) -> None:
    """The repeatable ``--config KEY=VALUE`` option of this script and the ones beside it."""
    ap.add_argument("--config", action="append", metavar="KEY=VALUE", help=help_text)


def config_overrides(ap: argparse.ArgumentParser, values: list[str] | None, reserved) -> dict:
    """The TrackerConfig overrides of repeated ``--config KEY=VALUE`` options (the scripts
    beside this one); ``ap.error`` on a bad one or on a key in `reserved`."""
    from affinetrack.cli import UsageError, parse_config

    try:
        config = parse_config(values)
        TrackerConfig.from_kwargs(**config)
    except (UsageError, TypeError, ValueError) as exc:
        ap.error(f"--config: {exc}")
    if set(reserved) & set(config):
        ap.error(f"--config: {', '.join(sorted(reserved))} are set by the script itself")
    return config


def publish(text: str, name: str, write: bool) -> None:
    """Print `text`; with `write`, also write it to docs/`name`."""
    print(text)
    if write:
        (REPO / "docs" / name).write_text(text)
        print(f"wrote docs/{name}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=None, help="at most N frames per sequence")
    ap.add_argument("--quick", action="store_true", help=f"at most {QUICK_FRAMES} frames, seed 1")
    ap.add_argument("--out", default="compare-out", help="output folder (default compare-out)")
    ap.add_argument(
        "--docs", action="store_true", help="also write docs/compare.md and README's tables"
    )
    ap.add_argument("--backend", choices=("auto", "rust", "reference"), default="auto")
    ap.add_argument("--repeat", type=int, default=3, help="time each run N times, keep fastest")
    ap.add_argument("--synthetic-frames", type=int, default=120, help="length of the scenes")
    ap.add_argument("--seeds", default="1-5", help="seeds of the scene family (e.g. 1-5)")
    ap.add_argument("--no-family", action="store_true", help="leave out the scene family")
    ap.add_argument("--data", default=str(DATA), help="the shared data folder")
    ap.add_argument("--skip", default="", help="comma-separated sequence names to leave out")
    add_config_option(
        ap,
        "a TrackerConfig override for affinetrack's runs (repeatable; the KLT keeps its "
        "budget and spacing); not with --docs",
    )
    args = ap.parse_args(argv)
    limit = args.frames
    seeds = parse_seeds(args.seeds)
    if args.quick:
        limit = QUICK_FRAMES if limit is None else min(limit, QUICK_FRAMES)
        seeds = seeds[:1]
    if limit is not None and limit < 2:
        ap.error("--frames must be >= 2")
    if args.docs and (args.quick or limit is not None or args.config):
        ap.error("--docs writes the published tables: run it without --quick/--frames/--config")
    from affinetrack.cli import UsageError, parse_config

    try:
        CONFIG.clear()
        CONFIG.update(parse_config(args.config))
        TrackerConfig.from_kwargs(**CONFIG)
    except (UsageError, TypeError, ValueError) as exc:
        ap.error(f"--config: {exc}")
    if {"method", "max_corners"} & set(CONFIG):
        ap.error("--config: method and max_corners are set by the comparison itself")

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    backend, why = pick_backend(args.backend)
    if why:
        log(why)
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    t0 = time.perf_counter()
    seqs = load_sequences(Path(args.data), limit, args.synthetic_frames, skip, log)
    log(f"decoded {len(seqs)} sequences in {time.perf_counter() - t0:.1f} s")
    named = []
    for seq in seqs:
        t0 = time.perf_counter()
        named.append((seq, run_sequence(seq, backend, max(args.repeat, 1))))
        log(f"{seq.name}: {len(seq.frames)} frames, {time.perf_counter() - t0:.1f} s")
    fam = {}
    if not args.no_family and "family" not in skip:
        fam = run_family(seeds, args.synthetic_frames, limit, backend, log)

    builtin = [(s, r) for s, r in named if s.name == "synthetic"]
    real = [(s, r) for s, r in named if s.name != "synthetic"]
    info = machine()
    date = _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    cmd = " ".join(["python benches/compare.py", *(sys.argv[1:] if argv is None else argv)])
    stamp = (
        f"`{cmd}`, {date}; {info['cpu']}, {info['cores']} cores; Python {info['python']}, "
        f"NumPy {info['numpy']}, OpenCV {info['opencv']}; affinetrack backend {backend}; "
        f"budget {MAX_CORNERS} corners for every tracker"
    )
    sections: dict[str, str] = {}
    if builtin:
        sections["builtin"] = builtin_table(builtin[0][1])
    if fam:
        sections["family"] = family_table(fam)
    if real:
        sections["real"] = real_table(real)
    md = ["# affinetrack vs KLT", "", f"Generated by {stamp}.", ""]
    titles = {
        "builtin": "## The built-in scene (`Scene()`, 120 frames, exact truth)",
        "family": f"## The scene family (seeds {args.seeds}, 120 frames each)",
        "real": "## Real sequences (../shared/data)",
    }
    for name, body in sections.items():
        md += [titles[name], "", body, ""]
        print(titles[name].lstrip("# "))
        print(body)
        print()
    md += [LEGEND, "", "## Sequences", ""]
    for s in seqs:
        where = f"roi {s.roi}" if s.roi else "whole frame"
        h, w = s.frames[0].shape[:2]
        floor = ""
        if isinstance(s.truth, ReferenceTracks):
            f = s.truth.fixity_floor()
            if f.size:
                floor = (
                    f"; fixity floor (each of its {f.size} complete reference points "
                    "scored as a gaze against the others): median "
                    f"{np.median(f):.2f} px, 10th percentile {np.percentile(f, 10):.2f} px"
                )
        md.append(f"- **{s.name}**: {len(s.frames)} frames {w}x{h}; {s.note}; {where}{floor}")
    md += ["", "## Details", "", details_table([(s.name, r) for s, r in named]), ""]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.md").write_text("\n".join(md))
    log(f"wrote {out / 'compare.md'}")
    if args.docs:
        (REPO / "docs" / "compare.md").write_text("\n".join(md))
        readme = (REPO / "README.md").read_text()
        for name, body in sections.items():
            readme = replace_section(readme, name, f"<!-- {stamp} -->\n{body}")
        (REPO / "README.md").write_text(readme)
        log("wrote docs/compare.md and README.md's tables")
    return 0


if __name__ == "__main__":
    sys.exit(main())
