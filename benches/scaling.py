"""Frame time of the whole Python `affinetrack.Tracker.step` against the 25 Hz budget.

    PYTHONPATH=python python benches/scaling.py [--frames 40] [--repeats 3] [--quick]
        [--markdown docs/scaling.md] [--png docs/scaling.png]

Scene: `affinetrack.synthetic.Scene(width, height)` (textured box-on-box object, textured
background, occluder), frames rendered once per size before any timing. Two sweeps:

* corners: max_corners 100, 300, 1000, 3000 on the whole frame (roi=None) at 640x480 and
  1920x1080, with harris_rel_threshold=0.001 so that max_corners rather than the relative
  threshold limits n (the scene holds about 650 / 1250 Harris corners at those sizes, so
  the largest budgets are capped by the scene: the table reports the n actually detected);
* image size: 320x240, 640x480, 1280x960, 1920x1080, 3840x2160 at the default
  max_corners=300, with the fovea (roi = the object's box in frame 0, the fovea then
  follows the gaze, as `affinetrack demo` runs), on the whole frame (roi=None), and with
  roi=None and object_fovea=True (detection around the object set once it is tracked).

Per frame the time of `Tracker.step(frame)` is split into Harris (`detect_corners`,
timed by wrapping `affinetrack.harris.detect_corners`), core (`CoreTracker.step`, the Rust
step plus its binding, timed by a proxy of the tracker's private `_core`) and Python glue
(the rest: frame validation, corner checks, FrameResult). A second run feeds the corners
of the first through `Tracker.step(frame, corners=...)`: the step without detection.
Each configuration runs `--repeats` times; within a run all configurations are stepped
frame by frame in lockstep, so a burst of machine load hits all alike; the first
`--warmup` frames of a run are not counted; the tables give medians over the remaining
frames of all repeats. A Harris stage table times the OpenCV
calls `harris._response_into` and `detect_corners` make, one by one, on whole frames.

Prints the tables and writes them with the machine (CPU model, cores, load, versions,
date) to --markdown, and a plot (frame time vs corners and vs pixels, 40 ms budget line)
to --png.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
try:
    import affinetrack  # noqa: F401
except ImportError:  # a source checkout without PYTHONPATH=python
    sys.path.insert(0, str(ROOT / "python"))

import cv2  # noqa: E402

from affinetrack import harris  # noqa: E402
from affinetrack.config import TrackerConfig  # noqa: E402
from affinetrack.eval.klt import klt_config, run_klt  # noqa: E402
from affinetrack.synthetic import Scene  # noqa: E402
from affinetrack.tracker import Tracker  # noqa: E402

BUDGET_MS = 40.0  # 25 Hz
SIZES = ((320, 240), (640, 480), (1280, 960), (1920, 1080), (3840, 2160))
#: issue 14's end-to-end targets per frame in AFFINE mode with a fovea, 300 corners (ms)
TARGET_MS = {(640, 480): 1.5, (1920, 1080): 4.0, (3840, 2160): 8.0}
#: ... and the frame-rate ratio to the fair KLT it asks for
TARGET_RATIO = 3.0
CORNER_BUDGETS = (100, 300, 1000, 3000)
CORNER_SIZES = ((640, 480), (1920, 1080))
CORNER_REL_THRESHOLD = 0.001


# ----------------------------------------------------------------------- instrumenting
class _TimedCore:
    """Proxy of a tracker's per-frame core that records the time of its last step()."""

    def __init__(self, core: Any):
        self._core, self.last = core, 0.0

    def step(self, *args: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return self._core.step(*args)
        finally:
            self.last = time.perf_counter() - t0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._core, name)


class _TimedDetect:
    """Replaces harris.detect_corners while active; records the time of the last call."""

    def __init__(self) -> None:
        self.last = 0.0
        self._original: Callable[..., Any] | None = None

    def __enter__(self) -> _TimedDetect:
        original = harris.detect_corners
        self._original = original

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                self.last = time.perf_counter() - t0

        harris.detect_corners = timed  # Tracker.step imports it at each call
        return self

    def __exit__(self, *exc: object) -> None:
        assert self._original is not None
        harris.detect_corners = self._original


# ----------------------------------------------------------------------------- configs
@dataclass
class Config:
    sweep: str  # "corners" | "size"
    size: tuple[int, int]
    max_corners: int
    fovea: bool  # roi = object box of frame 0 (else the whole frame)
    rel_threshold: float
    object_fovea: bool = False  # roi=None, object_fovea=True (with fovea False)
    # per-frame samples over all repeats (ms), after warm-up
    total: list[float] = field(default_factory=list)
    det: list[float] = field(default_factory=list)
    core: list[float] = field(default_factory=list)
    glue: list[float] = field(default_factory=list)
    nodet: list[float] = field(default_factory=list)  # step(frame, corners=...) total
    n: list[int] = field(default_factory=list)
    affine: list[bool] = field(default_factory=list)
    # per run: the mean ms per frame over all its frames (warm-up included), of the step and
    # (fovea rows of the size sweep) of the fair KLT on the same frames, run after it
    run_mean: list[float] = field(default_factory=list)
    klt: list[float] = field(default_factory=list)

    @property
    def label(self) -> str:
        w, h = self.size
        return f"{w}x{h} {self.where} max_corners={self.max_corners}"

    @property
    def where(self) -> str:
        if self.fovea:
            return "fovea"
        return "object fovea" if self.object_fovea else "whole frame"

    def kwargs(self) -> dict[str, Any]:
        kw = {"max_corners": self.max_corners, "harris_rel_threshold": self.rel_threshold}
        if self.object_fovea:
            kw["object_fovea"] = True
        return kw


def make_configs(quick: bool) -> list[Config]:
    default_rel = TrackerConfig().harris_rel_threshold
    default_n = TrackerConfig().max_corners
    out: list[Config] = []
    corner_sizes = CORNER_SIZES[:1] if quick else CORNER_SIZES
    for size in corner_sizes:
        for n in CORNER_BUDGETS:
            out.append(Config("corners", size, n, False, CORNER_REL_THRESHOLD))
    for size in SIZES:
        for fovea in (True, False):
            out.append(Config("size", size, default_n, fovea, default_rel))
        out.append(Config("size", size, default_n, False, default_rel, object_fovea=True))
    return out


def median(xs: list[float]) -> float:
    return statistics.median(xs) if xs else math.nan


# ------------------------------------------------------------------------------ timing
def run_lockstep(cfgs: list[Config], frames: dict, rois: dict, n_frames: int, warmup: int):
    """One run of every configuration, frame by frame in lockstep (frame k of every
    configuration before frame k + 1 of any), so a burst of machine load hits all alike.
    Each configuration has two trackers: one detecting its own corners, and one fed those
    corners through `Tracker.step(frame, corners=...)`."""
    runs = []
    for cfg in cfgs:
        roi = rois[cfg.size] if cfg.fovea else None
        tracker = Tracker(roi=roi, **cfg.kwargs())
        core = _TimedCore(tracker._core)  # bench-only instrumentation of a private attribute
        tracker._core = core
        runs.append((cfg, tracker, core, Tracker(roi=roi, **cfg.kwargs())))
    sums = [0.0] * len(runs)
    with _TimedDetect() as det:
        for k in range(n_frames):
            for r, (cfg, tracker, core, fed) in enumerate(runs):
                frame = frames[cfg.size][k]
                t0 = time.perf_counter()
                res = tracker.step(frame)
                total = time.perf_counter() - t0
                sums[r] += total
                t1 = time.perf_counter()
                fed.step(frame, corners=res.corners)
                nodet = time.perf_counter() - t1
                if k < warmup:
                    continue
                cfg.total.append(total * 1e3)
                cfg.det.append(det.last * 1e3)
                cfg.core.append(core.last * 1e3)
                cfg.glue.append((total - det.last - core.last) * 1e3)
                cfg.nodet.append(nodet * 1e3)
                cfg.n.append(res.n_detected)
                cfg.affine.append(res.mode == "affine")
    for (cfg, *_), sm in zip(runs, sums):
        cfg.run_mean.append(sm / n_frames * 1e3)


def run_klt_fovea(cfgs: list[Config], frames: dict, rois: dict) -> None:
    """One run of the fair KLT (the same budget and spacing as the tracker:
    `klt_config("fair")`) on the frames of every fovea and object-fovea row of the size
    sweep; its mean ms per frame. Fovea rows: roi = the object's box, LK and detection
    cropped to the fovea, as the tracker; object-fovea rows: roi=None (the whole frame),
    as the tracker is given no roi either."""
    for cfg in cfgs:
        if cfg.sweep == "size" and (cfg.fovea or cfg.object_fovea):
            roi = rois[cfg.size] if cfg.fovea else None
            rec = run_klt(frames[cfg.size], roi=roi, **klt_config("fair"))
            cfg.klt.append(rec.seconds / len(frames[cfg.size]) * 1e3)


def harris_stages(frame: np.ndarray, runs: int) -> list[tuple[str, float]]:
    """Median ms of each OpenCV call of harris._response_into / detect_corners (whole
    frame, default parameters), replayed one by one, plus detect_corners in full."""
    sd, si, kappa, md = 1.0, 1.5, 0.04, 3
    g, dg = harris._derivative_kernels(sd)
    k = 2 * harris._radius(si) + 1
    border = harris._BORDER
    img = frame
    h, w = img.shape
    ix = np.empty((h, w), np.float32)
    iy = np.empty_like(ix)
    sxx, syy, sxy, tmp = (np.empty_like(ix) for _ in range(4))
    dil = np.empty_like(ix)
    kernel = np.ones((2 * md + 1, 2 * md + 1), np.uint8)

    def grad() -> None:
        cv2.sepFilter2D(img, cv2.CV_32F, dg, g, dst=ix, borderType=border)
        cv2.sepFilter2D(img, cv2.CV_32F, g, dg, dst=iy, borderType=border)

    def products() -> None:
        cv2.multiply(ix, iy, dst=sxy)
        cv2.multiply(ix, ix, dst=sxx)
        cv2.multiply(iy, iy, dst=syy)

    def blur() -> None:
        for a in (sxx, syy, sxy):
            cv2.GaussianBlur(a, (k, k), si, dst=a, sigmaY=si, borderType=border)

    def response() -> None:
        cv2.add(sxx, syy, dst=tmp)
        cv2.multiply(tmp, tmp, dst=tmp, scale=kappa)
        cv2.multiply(sxx, syy, dst=dil)
        cv2.multiply(sxy, sxy, dst=ix)
        cv2.subtract(dil, ix, dst=dil)
        cv2.subtract(dil, tmp, dst=dil)

    def nms() -> None:
        cv2.dilate(dil, kernel, dst=tmp)
        m = cv2.compare(dil, tmp, cv2.CMP_GE)
        cv2.bitwise_and(m, cv2.compare(dil, 0.0, cv2.CMP_GT), dst=m)
        cv2.findNonZero(m)

    def full() -> None:
        harris.detect_corners(img, max_corners=300)

    def ref() -> None:
        cv2.cornerHarris(img, 5, 3, 0.04)

    stages = [
        ("gradients: 2 x sepFilter2D (7 taps)", grad),
        ("products: 3 x multiply", products),
        (f"structure tensor: 3 x GaussianBlur {k}x{k}", blur),
        ("response: add, 3 x multiply, 2 x subtract", response),
        ("NMS: dilate 7x7, 2 x compare, and, findNonZero", nms),
        ("detect_corners(max_corners=300), all of it", full),
        ("[reference] cv2.cornerHarris(5, 3, 0.04)", ref),
    ]
    times: list[list[float]] = [[] for _ in stages]
    for fn in (f for _, f in stages):
        fn()
    for _ in range(runs):
        for (_, fn), acc in zip(stages, times, strict=True):
            t0 = time.perf_counter()
            fn()
            acc.append((time.perf_counter() - t0) * 1e3)
    return [(name, median(t)) for (name, _), t in zip(stages, times, strict=True)]


# ------------------------------------------------------------------------------ output
def machine() -> dict[str, str]:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        load = "n/a"
    try:
        commit = subprocess.run(
            ["git", "-C", str(ROOT), "describe", "--always", "--dirty"],
            capture_output=True, text=True, timeout=10, check=True,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        commit = "unknown"
    return {
        "commit": commit,
        "cpu": cpu,
        "cores": str(os.cpu_count()),
        "load average at start (1, 5, 15 min)": load,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "opencv": f"{cv2.__version__} ({cv2.getNumThreads()} threads)",
        "platform": platform.platform(),
        "date": _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
    }


HEADER = (
    "| frame | detection | max_corners | n detected | affine | step (ms) | Harris | core "
    "| glue | step w/o Harris | per corner (us) | budget |"
)
RULE = "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"


def row(cfg: Config) -> str:
    w, h = cfg.size
    tot = median(cfg.total)
    n = statistics.fmean(cfg.n) if cfg.n else math.nan
    aff = 100.0 * statistics.fmean(cfg.affine) if cfg.affine else math.nan
    per = 1e3 * median(cfg.core) / n if n > 0 else math.nan
    return (
        f"| {w}x{h} | {cfg.where} | {cfg.max_corners} "
        f"| {n:.0f} | {aff:.0f}% | {tot:.2f} | {median(cfg.det):.2f} | {median(cfg.core):.2f} "
        f"| {median(cfg.glue):.2f} | {median(cfg.nodet):.2f} | {per:.2f} "
        f"| {100.0 * tot / BUDGET_MS:.0f}% |"
    )


def tables(cfgs: list[Config]) -> tuple[str, str, str]:
    corners = [c for c in cfgs if c.sweep == "corners"]
    sizes = [c for c in cfgs if c.sweep == "size"]
    t1 = "\n".join([HEADER, RULE, *(row(c) for c in corners)])
    t2 = "\n".join([HEADER, RULE, *(row(c) for c in sizes)])
    return t1, t2, klt_table(sizes)


def klt_table(sizes: list[Config]) -> str:
    """affinetrack vs the fair KLT per resolution (fovea and object-fovea rows): mean ms
    per frame of each run, median over the runs, and the frame-rate ratio; issue 14's
    targets beside."""
    head = (
        "| frame | affinetrack | KLT's roi | affinetrack step (ms/frame) | fair KLT (ms/frame) "
        "| affinetrack / KLT frame rate | target ms | target met | >= 3x KLT |\n"
        "|---|---|---|---:|---:|---:|---:|---|---|"
    )
    rows = [head]
    for c in sorted(sizes, key=lambda c: c.object_fovea):
        if not ((c.fovea or c.object_fovea) and c.klt):
            continue
        a, k = median(c.run_mean), median(c.klt)
        tgt = TARGET_MS.get(c.size)
        w, h = c.size
        how = "fovea (roi)" if c.fovea else "object fovea (no roi)"
        kroi = "object box" if c.fovea else "none (whole frame)"
        rows.append(
            f"| {w}x{h} | {how} | {kroi} | {a:.2f} | {k:.2f} | {k / a:.2f}x | "
            + (f"{tgt:.1f} | {'yes' if a <= tgt else 'no'}" if tgt else "- | -")
            + f" | {'yes' if k / a >= TARGET_RATIO else 'no'} |"
        )
    return "\n".join(rows)


def plot(cfgs: list[Config], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.ticker import FixedLocator, NullFormatter, NullLocator

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 5.8))
    fig.subplots_adjust(left=0.06, right=0.99, top=0.88, bottom=0.2, wspace=0.18)
    parts = (
        ("total", "Tracker.step (all)", "black", 2.2),
        ("det", "Harris detect_corners", "tab:blue", 1.4),
        ("core", "core (Rust CoreTracker.step)", "tab:red", 1.4),
        ("glue", "Python glue", "tab:gray", 1.4),
    )
    styles = (("o", "-"), ("s", "--"), ("^", ":"))

    def series(ax: Any, group: list[Config], x: list[float], style: tuple[str, str]) -> None:
        for key, _, colour, lw in parts:
            y = [median(getattr(c, key)) for c in group]
            ax.plot(x, y, marker=style[0], ls=style[1], color=colour, lw=lw, ms=5.5)

    handles = []
    for i, size in enumerate(CORNER_SIZES):
        group = [c for c in cfgs if c.sweep == "corners" and c.size == size]
        if not group:
            continue
        x = [statistics.fmean(c.n) for c in group]
        series(ax1, group, x, styles[i])
        labels: dict[int, list[str]] = {}  # which max_corners gave which n
        for k, xi in enumerate(x):
            same = next((j for j in labels if abs(x[j] - xi) <= 0.02 * xi), k)
            labels.setdefault(same, []).append(str(group[k].max_corners))
        for j, names in labels.items():
            ax1.annotate(
                ", ".join(names), (x[j], median(group[j].total)), textcoords="offset points",
                xytext=(0, 7 if i == 0 else -13), ha="center", fontsize=7.5,
            )  # fmt: skip
        handles.append(
            Line2D([], [], color="black", marker=styles[i][0], ls=styles[i][1],
                   label=f"{size[0]}x{size[1]}, whole frame")
        )  # fmt: skip
    ax1.legend(handles=handles, fontsize=8, loc="lower right", bbox_to_anchor=(1.0, 0.12),
               title="point labels: max_corners", title_fontsize=7.5)  # fmt: skip
    ax1.set_xlabel("corners detected per frame (whole frame, harris_rel_threshold=0.001)")
    ax1.set_title("frame time vs corners")
    ticks = [100, 200, 300, 500, 1000, 2000, 3000]
    ax1.xaxis.set_major_locator(FixedLocator(ticks))
    ax1.set_xticklabels([str(t) for t in ticks])

    handles = []
    names = {
        "fovea": "fovea (roi = object box)",
        "whole frame": "whole frame (roi=None)",
        "object fovea": "object fovea (roi=None, object_fovea=True)",
    }
    for i, (where, name) in enumerate(names.items()):
        group = [c for c in cfgs if c.sweep == "size" and c.where == where]
        if not group:
            continue
        x = [c.size[0] * c.size[1] / 1e6 for c in group]
        series(ax2, group, x, styles[i])
        handles.append(
            Line2D([], [], color="black", marker=styles[i][0], ls=styles[i][1], label=name)
        )
    ax2.legend(handles=handles, fontsize=8, loc="center right")
    ax2.set_xlabel("image size, max_corners=300 (log scale by pixel count)")
    ax2.set_title("frame time vs image size")
    mp = [w * h / 1e6 for w, h in SIZES]
    ax2.xaxis.set_major_locator(FixedLocator(mp))
    ax2.set_xticklabels([f"{w}x{h}\n{w * h / 1e6:.2f} MP" for w, h in SIZES], fontsize=8)

    for ax in (ax1, ax2):
        ax.set_xscale("log")
        ax.set_yscale("log")
        # set_xscale resets the locators: put the fixed ticks back
        ax.xaxis.set_major_locator(FixedLocator(ticks if ax is ax1 else mp))
        ax.xaxis.set_minor_locator(NullLocator())
        ax.xaxis.set_minor_formatter(NullFormatter())
        if ax is ax1:
            ax.set_xticklabels([str(t) for t in ticks])
        else:
            ax.set_xticklabels([f"{w}x{h}\n{w * h / 1e6:.2f} MP" for w, h in SIZES], fontsize=8)
        lo, hi = ax.get_ylim()
        ax.set_ylim(lo, max(hi, BUDGET_MS) * 2.5)
        ax.axhline(BUDGET_MS, color="tab:green", lw=2, ls=":")
        ax.annotate(
            "40 ms = 25 Hz budget", (0.01, BUDGET_MS), xycoords=("axes fraction", "data"),
            xytext=(2, 3), textcoords="offset points", color="tab:green", fontsize=9,
        )  # fmt: skip
        ax.set_ylabel("time per frame (ms, median, log scale)")
        ax.grid(True, which="both", alpha=0.3)
    fig.legend(
        handles=[Line2D([], [], color=c, lw=lw, label=lab) for _, lab, c, lw in parts],
        loc="lower center", ncol=4, fontsize=9, frameon=False,
    )  # fmt: skip
    fig.suptitle(
        "affinetrack Tracker.step on the synthetic scene: where the frame time goes "
        "(median per frame)"
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -------------------------------------------------------------------------------- main
def measure(args: argparse.Namespace, cfgs: list[Config]):
    """Render the frames, time every configuration, time the Harris stages."""
    t_start = time.perf_counter()
    sizes = sorted({c.size for c in cfgs}, key=lambda s: s[0] * s[1])
    frames: dict[tuple[int, int], list[np.ndarray]] = {}
    rois: dict[tuple[int, int], tuple[int, int, int, int]] = {}
    for w, h in sizes:
        scene = Scene(n_frames=max(args.frames, 2), width=w, height=h)
        frames[(w, h)] = [scene.frame(k) for k in range(args.frames)]
        rois[(w, h)] = scene.object_roi(0)
    print(f"rendered {len(sizes)} sizes x {args.frames} frames in "
          f"{time.perf_counter() - t_start:.1f} s", flush=True)  # fmt: skip

    for rep in range(args.repeats):
        run_lockstep(cfgs, frames, rois, args.frames, args.warmup)
        run_klt_fovea(cfgs, frames, rois)
        print(f"repeat {rep + 1}/{args.repeats} done", flush=True)

    runs = 8 if args.quick else 25
    stage_rows = {size: harris_stages(frames[size][0], runs) for size in ((640, 480), (1920, 1080))
                  if size in frames}  # fmt: skip

    return cfgs, stage_rows, runs


def _to_json(info, cfgs, stage_rows, meta) -> dict[str, Any]:
    return {
        "machine": info,
        "meta": list(meta),
        "configs": [dataclasses.asdict(c) for c in cfgs],
        "stages": [[list(size), rows] for size, rows in stage_rows.items()],
    }


def _from_json(d: dict[str, Any]):
    cfgs = []
    for c in d["configs"]:
        c["size"] = tuple(c["size"])
        cfgs.append(Config(**c))
    stages = {tuple(size): [tuple(r) for r in rows] for size, rows in d["stages"]}
    return d["machine"], cfgs, stages, tuple(d["meta"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40, help="frames per run (default 40)")
    ap.add_argument("--warmup", type=int, default=8, help="frames not timed per run")
    ap.add_argument("--repeats", type=int, default=5, help="runs per configuration")
    ap.add_argument("--quick", action="store_true", help="20 frames, 1 repeat, fewer configs")
    ap.add_argument("--markdown", type=Path, default=ROOT / "docs" / "scaling.md")
    ap.add_argument("--png", type=Path, default=ROOT / "docs" / "scaling.png")
    ap.add_argument("--no-write", action="store_true", help="print only")
    ap.add_argument("--save-json", type=Path, help="also save the raw per-frame samples")
    ap.add_argument("--load-json", type=Path, help="re-print and re-plot saved samples, no timing")
    args = ap.parse_args()
    if args.quick:
        args.frames, args.repeats, args.warmup = 20, 1, 6
    if args.frames <= args.warmup:
        ap.error("--frames must exceed --warmup")
    info = machine()
    cfgs = make_configs(args.quick)

    t_start = time.perf_counter()
    if args.load_json is not None:
        saved = json.loads(args.load_json.read_text())
        info, cfgs, stage_rows, meta = _from_json(saved)
        args.repeats, args.frames, args.warmup, runs = meta
    else:
        cfgs, stage_rows, runs = measure(args, cfgs)
    if args.save_json is not None:
        args.save_json.write_text(
            json.dumps(_to_json(info, cfgs, stage_rows, (args.repeats, args.frames,
                                                          args.warmup, runs)))
        )  # fmt: skip

    t_corners, t_sizes, t_klt = tables(cfgs)
    samples = args.repeats * (args.frames - args.warmup)
    note = (
        f"Medians over {samples} frames per row ({args.repeats} runs of {args.frames} "
        f"frames, all rows stepped in lockstep, the first {args.warmup} frames of each run "
        "not counted). 'step' is the "
        "whole `Tracker.step(frame)`; Harris + core + glue = step per frame (medians need "
        "not add up exactly); 'step w/o Harris' is `Tracker.step(frame, corners=...)` "
        "with the same corners; per corner = core / n; budget = step / 40 ms; affine = "
        "frames in AFFINE mode."
    )
    stage_md = []
    for (w, h), rows_ in stage_rows.items():
        stage_md.append(f"\n**{w}x{h}, whole frame** (median of {runs}):\n")
        stage_md.append("| stage | ms |\n|---|---:|")
        stage_md += [f"| {name} | {ms:.2f} |" for name, ms in rows_]
    text_corners = (
        "### Frame time vs corners (whole-frame detection, "
        f"harris_rel_threshold={CORNER_REL_THRESHOLD})\n\n{t_corners}"
    )
    text_sizes = f"### Frame time vs image size (max_corners=300)\n\n{t_sizes}"
    text_klt = (
        "### Against the fair KLT, side by side (fovea and object fovea, 300 corners)\n\n"
        "Each repeat steps the tracker over the preloaded frames, then runs the fair KLT "
        '(`affinetrack.eval.klt.run_klt(frames, roi=..., **klt_config("fair"))`: the same '
        "corner budget and spacing; with the tracker's roi, the same fovea, LK and "
        "detection cropped to it; for the object-fovea rows, where the tracker has no roi, "
        "roi=None: the whole frame) over the same frames; mean ms per frame of each run "
        "(the first frames included), median over "
        f"the runs. Targets: issue 14 (end to end per frame; >= {TARGET_RATIO:.0f}x the "
        f"fair KLT's frame rate).\n\n{t_klt}"
    )
    print()
    print(text_corners)
    print()
    print(text_sizes)
    print()
    print(text_klt)
    print()
    print(note)
    print("\n### Harris stages (the OpenCV calls of detect_corners, replayed one by one)")
    print("\n".join(stage_md))

    if args.no_write:
        return
    mach = "\n".join(f"- {k}: {v}" for k, v in info.items())
    most = {}
    for c in cfgs:
        if c.sweep == "corners" and c.n:
            most[c.size] = max(most.get(c.size, 0.0), statistics.fmean(c.n))
    capped = (
        "The scene holds at most "
        + " and ".join(f"{n:.0f} Harris corners at {w}x{h}" for (w, h), n in most.items())
        + " (max_corners=3000, harris_rel_threshold=0.001), so the largest budgets detect fewer."
    )
    md = f"""# Scaling of `Tracker.step` (Python front, Harris included)

Written by `benches/scaling.py` (see docs/benchmarks.md); do not edit by hand. The
machine is shared and noisy: compare ratios and orders of magnitude, not the last digit.

Machine:
{mach}

Scene: `affinetrack.synthetic.Scene(width, height)` with its defaults (occluder,
textured background, noise). "fovea": roi = the object's box in frame 0, the fovea then
follows the gaze (as `affinetrack demo`); "whole frame": roi=None; "object fovea":
roi=None with `object_fovea=True` (the whole frame until the object is tracked, then the
object set's box; docs/object_fovea.md). {capped}

{text_corners}

{text_sizes}

{text_klt}

{note}

![frame time vs corners and vs image size](scaling.png)

### Harris stages

The OpenCV calls that `harris._response_into` and `detect_corners` make, replayed one by
one on a whole frame with the default parameters (sigma_d=1, sigma_i=1.5), and OpenCV's own
`cornerHarris` for reference (box window, not the same response).
{chr(10).join(stage_md)}
"""
    args.markdown.parent.mkdir(parents=True, exist_ok=True)
    args.markdown.write_text(md)
    plot(cfgs, args.png)
    print(f"\nwrote {args.markdown} and {args.png} "
          f"({time.perf_counter() - t_start:.0f} s in all)")  # fmt: skip


if __name__ == "__main__":
    main()
