"""Ego-motion from the image: accuracy, the tracking it enables, and its cost.

    python benches/egomotion.py            # print the tables
    python benches/egomotion.py --docs     # also write docs/egomotion.md

Sequences: the scene family with a shaking camera (``Scene(camera="shake")``, seeds 1-5,
sparse and old clutter, static background; exact truth) and cmu_hotel shaken by known
whole-frame shifts (each frame cropped from the original at an offset that pans and
jumps, so the truth is exact; its reference tracks are shifted with it).

1. Tracking: affinetrack affine with no ego-motion, with the true one, and with
   ``ego_motion="auto"``, and the fair KLT (same budget and spacing; it uses no
   ego-motion), scored by `affinetrack.eval.metrics.score` (every reported track).
2. Estimation error (px) of the camera's frame-to-frame motion against the truth:
   the tracker's own estimate (the auto run, fovea excluded), ``cv2.phaseCorrelate`` on
   the whole frames, and the median of OpenCV's dense Farnebäck flow over the whole frame
   (pyr_scale 0.5, 4 levels, window 21, 3 iterations, poly_n 5, poly_sigma 1.1).
3. Cost per frame, the same frames, best of 3: `EgoMotion.estimate` against
   ``cv2.phaseCorrelate`` and Farnebäck at 640x480 and 1920x1080.
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))

from affinetrack import Tracker  # noqa: E402
from affinetrack._core import EgoMotion  # noqa: E402
from affinetrack.eval.klt import klt_config, run_klt  # noqa: E402
from affinetrack.eval.metrics import (  # noqa: E402
    ReferenceTracks,
    RunRecord,
    SceneTruth,
    load_suspect_ids,
    score,
)
from affinetrack.eval.synthetic import Scene  # noqa: E402
from affinetrack.frames import frames as read_frames  # noqa: E402

MAX_CORNERS = 300
DATA = ROOT.parent / "shared" / "data"
RUNS = (
    ("none", "affine, no ego-motion"),
    ("true", "affine, true ego-motion"),
    ("auto", 'affine, ego_motion="auto"'),
    ("klt", "KLT, same budget and spacing"),
)


class Shaken:
    """One sequence with a moving camera: frames, the true camera displacement u(k)
    (Tracker convention: the image moves by minus it), truth, roi."""

    def __init__(self, name, frames, ego, truth, roi):
        self.name, self.frames, self.ego, self.truth, self.roi = name, frames, ego, truth, roi


def shaken_scenes(seeds, clutters, n_frames, camera: str = "shake") -> list[Shaken]:
    out = []
    for c in clutters:
        for s in seeds:
            sc = Scene(seed=s, motion_seed=s, clutter=c, camera=camera, n_frames=n_frames)
            label = {None: "sparse", 1.0: "old", 2.0: "dense"}[c]
            out.append(
                Shaken(
                    f"{label}/{camera}/seed{s}",
                    [sc.frame(k) for k in range(n_frames)],
                    [sc.ego_motion(k) for k in range(n_frames)],
                    SceneTruth(sc),
                    sc.object_roi(0),
                )
            )
    return out


def crop_offsets(n: int, margin: int, seed: int) -> np.ndarray:
    """(n, 2) integer crop offsets in [0, 2 margin]: a slow pan plus jumps (with
    probability 1/2 a frame, a new jitter uniform in +-0.75 margin)."""
    rng = np.random.default_rng(seed)
    off = np.zeros((n, 2), dtype=np.int64)
    jit = np.zeros(2)
    for k in range(n):
        if k == 0 or rng.random() < 0.5:
            jit = rng.uniform(-0.75 * margin, 0.75 * margin, 2)
        pan = (
            0.25
            * margin
            * np.array([math.sin(2 * math.pi * k / 40), math.cos(2 * math.pi * k / 30)])
        )
        off[k] = np.clip(np.rint(margin + jit + pan), 0, 2 * margin)
    return off


def shaken_hotel(tmp: Path, margin: int = 40, seed: int = 7) -> Shaken | None:
    folder = DATA / "cmu_hotel"
    if not (folder / "images").is_dir():
        return None
    full = list(read_frames(folder / "images"))  # natural order: seq2 before seq10
    n = len(full)
    off = crop_offsets(n, margin, seed)
    h, w = full[0].shape
    frames = [np.ascontiguousarray(f[o[1] : o[1] + h - 2 * margin, o[0] : o[0] + w - 2 * margin])
              for f, o in zip(full, off)]  # fmt: skip
    # a crop at offset o shows point p at p - o: the camera moved by o(k) - o(k-1)
    ego = [(0.0, 0.0)] + [(float(d[0]), float(d[1])) for d in np.diff(off, axis=0)]
    ref = folder / "reference_tracks"
    data = np.loadtxt(ref / "reference_tracks.csv", delimiter=",", skiprows=1, ndmin=2)
    fr = data[:, 0].astype(np.int64)
    keep = fr < n
    data = data[keep]
    data[:, 2:4] -= off[data[:, 0].astype(np.int64)]
    csv = tmp / "hotel_shaken_reference.csv"
    np.savetxt(csv, data, delimiter=",", header="frame,point_id,x,y", comments="",
               fmt=["%d", "%d", "%.4f", "%.4f"])  # fmt: skip
    truth = ReferenceTracks(csv, ignore=load_suspect_ids(ref / "reference_tracks_quality.csv"))
    return Shaken(f"cmu_hotel shaken (±{margin} px crops)", frames, ego, truth, None)


def run(seq: Shaken, kind: str) -> tuple[RunRecord, list]:
    if kind == "klt":
        return run_klt(seq.frames, roi=seq.roi, **klt_config("fair")), []
    tr = Tracker("affine", roi=seq.roi, max_corners=MAX_CORNERS,
                 ego_motion="auto" if kind == "auto" else None)  # fmt: skip
    t0 = time.perf_counter()
    res = [tr.step(f, ego_motion=seq.ego[k] if kind == "true" else None)
           for k, f in enumerate(seq.frames)]  # fmt: skip
    return RunRecord.from_results(kind, res, time.perf_counter() - t0), res


def figures(seq: Shaken) -> dict[str, dict[str, float]]:
    out = {}
    for kind, _ in RUNS:
        rec, res = run(seq, kind)
        s = score(rec, seq.truth)
        out[kind] = {
            "correct": float(s["correct_per_frame"]),
            "false": 100.0 * float(s["false_rate"]),
            "fixity": float(s.get("gaze_fixity", math.nan) or math.nan),
        }
        if kind == "auto":
            err, invalid = [], 0
            for k, r in enumerate(res[1:], start=1):  # every frame: the u the prediction used
                du = np.subtract(r.ego_motion, seq.ego[k])
                err.append(math.hypot(du[0], du[1]))
                invalid += r.ego_confidence == 0
            out["est"] = {"ours": err, "ours_invalid": invalid}
    out["est"]["phase"] = [
        math.hypot(*np.subtract(_phase(a, b), _image_motion(seq.ego[k])))
        for k, (a, b) in enumerate(zip(seq.frames, seq.frames[1:]), start=1)
    ]
    out["est"]["farneback"] = [
        math.hypot(*np.subtract(_farneback(a, b), _image_motion(seq.ego[k])))
        for k, (a, b) in enumerate(zip(seq.frames, seq.frames[1:]), start=1)
    ]
    return out


def _image_motion(u) -> tuple[float, float]:
    return (-u[0], -u[1])


def _phase(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    (dx, dy), _ = cv2.phaseCorrelate(a.astype(np.float32), b.astype(np.float32))
    return (dx, dy)


def _farneback(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    flow = cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 4, 21, 3, 5, 1.1, 0)
    return (float(np.median(flow[..., 0])), float(np.median(flow[..., 1])))


def unshaken_hotel_note() -> str:
    """Where the blocks disagree on the unshaken cmu_hotel, and what phaseCorrelate says."""
    full = list(read_frames(DATA / "cmu_hotel" / "images"))
    e, bad = EgoMotion(), []
    for k, f in enumerate(full):
        est = e.estimate(f)
        if k and not est["valid"]:
            px, py = _phase(full[k - 1], f)
            bad.append(f"{k - 1}→{k} ({math.hypot(px, py):.1f} px)")
    if not bad:
        return "On the unshaken cmu_hotel the blocks agree on every pair."
    return (
        "On the unshaken cmu_hotel the blocks also disagree on the pairs "
        + ", ".join(bad)
        + " (cv2.phaseCorrelate's shift in brackets): frames whose own content jumps."
    )


def fmt(v: float, spec: str = ".1f") -> str:
    return "–" if not math.isfinite(v) else format(v, spec)


def tracking_table(groups: dict[str, list[dict]]) -> str:
    head = ("| sequences | run | correct/frame | false % | gaze fixity px | auto / true correct "
            "| auto / none correct |")  # fmt: skip
    lines = [head, "|---|---|---|---|---|---|---|"]
    for name, figs in groups.items():
        for kind, label in RUNS:
            c = [f[kind]["correct"] for f in figs]
            fa = [f[kind]["false"] for f in figs]
            fx = [f[kind]["fixity"] for f in figs]
            r1 = r2 = ""
            if kind == "auto":
                a = np.array(c)
                t = np.array([f["true"]["correct"] for f in figs])
                z = np.array([f["none"]["correct"] for f in figs])
                r1 = f"{np.mean(a / t):.2f} (worst {np.min(a / t):.2f})"
                r2 = f"{np.mean(a / z):.2f} (worst {np.min(a / z):.2f})"
            worst = "" if len(figs) == 1 else f" (worst {min(c):.1f})"
            fix = float(np.nanmean(fx)) if np.isfinite(fx).any() else math.nan
            lines.append(
                f"| {name} | {label} | {np.mean(c):.1f}{worst} | {np.mean(fa):.2f} "
                f"| {fmt(fix)} | {r1} | {r2} |"
            )
    return "\n".join(lines)


def error_table(groups: dict[str, list[dict]]) -> str:
    lines = ["| sequences | method | median px | 95th pct px | frames the blocks disagreed |",
             "|---|---|---|---|---|"]  # fmt: skip
    for name, figs in groups.items():
        for key, label in (("ours", "affinetrack EgoMotion (fovea excluded)"),
                           ("phase", "cv2.phaseCorrelate (whole frame)"),
                           ("farneback", "Farnebäck flow, median (whole frame)")):  # fmt: skip
            e = np.concatenate([f["est"][key] for f in figs])
            inv = sum(f["est"]["ours_invalid"] for f in figs) if key == "ours" else 0
            lines.append(
                f"| {name} | {label} | {np.median(e):.2f} | {np.percentile(e, 95):.2f} | {inv} |"
            )
    return "\n".join(lines)


def timing_table() -> str:
    head = "| frame | EgoMotion ms | cv2.phaseCorrelate ms | Farnebäck ms | phaseCorrelate / ours |"
    lines = [head, "|---|---|---|---|---|"]
    for w, h in ((640, 480), (1920, 1080)):
        sc = Scene(width=w, height=h, camera="shake", n_frames=12, seed=1, motion_seed=1)
        frames = [sc.frame(k) for k in range(sc.n_frames)]
        f32 = [f.astype(np.float32) for f in frames]
        box = sc.object_roi(0)
        t = [min(_time(fn, frames, f32, box) for _ in range(3))
             for fn in (_ours, _phases, _farnebacks)]  # fmt: skip
        per = [t[0] / len(frames), t[1] / (len(frames) - 1), t[2] / 4]
        lines.append(f"| {w}x{h} | {1e3 * per[0]:.2f} | {1e3 * per[1]:.2f} | {1e3 * per[2]:.1f} "
                     f"| {per[1] / per[0]:.1f}x |")  # fmt: skip
    return "\n".join(lines)


def _ours(frames, f32, box) -> None:
    e = EgoMotion()
    for f in frames:
        e.estimate(f, box)


def _phases(frames, f32, box) -> None:
    for a, b in zip(f32, f32[1:]):
        cv2.phaseCorrelate(a, b)


def _farnebacks(frames, f32, box) -> None:
    for a, b in zip(frames[:4], frames[1:5]):
        _farneback(a, b)


def _time(fn, *args) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--docs", action="store_true", help="write docs/egomotion.md")
    ap.add_argument("--frames", type=int, default=120, help="frames per scene (default 120)")
    ap.add_argument("--seeds", default="1-5", help="scene seeds, e.g. 1-5 or 1,3")
    args = ap.parse_args(argv)
    a, _, b = args.seeds.partition("-")
    seeds = list(range(int(a), int(b) + 1)) if b else [int(x) for x in args.seeds.split(",")]
    groups: dict[str, list[dict]] = {}
    for clutter, label, camera in (
        (None, "sparse", "shake"),
        (1.0, "old", "shake"),
        (1.0, "old", "shake-roll"),
    ):
        for seq in shaken_scenes(seeds, [clutter], args.frames, camera):
            t0 = time.perf_counter()
            groups.setdefault(f"scene family {label}/{camera}, seeds {args.seeds}", []).append(
                figures(seq)
            )
            print(f"{seq.name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    hotel_note = ""
    with tempfile.TemporaryDirectory() as tmp:
        hotel = shaken_hotel(Path(tmp))
        if hotel is not None:
            groups[hotel.name] = [figures(hotel)]
            hotel_note = unshaken_hotel_note()
    t1, t2, t3 = tracking_table(groups), error_table(groups), timing_table()
    cmd = "python benches/egomotion.py --docs"
    mach = f"{platform.machine()}, {platform.python_implementation()} {platform.python_version()}"
    text = f"""# Ego-motion from the image

Generated by `{cmd}` ({time.strftime("%Y-%m-%d")}, {mach}, this repository's build). Do not
edit by hand: rerun the command.

`Tracker(ego_motion="auto")` / `affinetrack track --ego-motion auto` estimates the camera's
frame-to-frame image motion from the surround of the fovea by block matching in the Rust
core (`rust/core/egomotion.rs`: a four-level pyramid, a full global search on the coarsest
level refined to level 2, up to 32 textured 16x16 blocks on level 1 spread over a 4x4 grid,
each predicted from the global vector, the last frame's vector and zero, then a large and a
small diamond, a half-pixel step on bilinear samples and, below half a pixel, an
equiangular (V) fit per axis through the SADs half a pixel either side). The consensus is a
similarity (translation, rotation, scale) of the block vectors: the hypothesis most blocks
agree with within a 1 px band on level 1 (the mode of the vectors, or the similarity through
a pair of blocks), refitted by least squares on its inliers; the estimate is its value at
the fovea's centre. A rolling camera moves the surround's blocks by roll x radius, so the
mean of one band of vectors would be the motion of wherever those blocks sit. Every track's
prediction subtracts the similarity's motion at the track's own position, and its background
motion is the same (an ego-motion given to `step` still wins for the prediction). The
fovea's value is written to gaze.csv (`ego_dx`, `ego_dy`, `ego_conf`).

## Tracking with a shaking camera

Scenes: `Scene(camera="shake", seed=s, motion_seed=s, n_frames={args.frames})`: pan of 60/25 px
amplitude plus a jitter that jumps, with probability 1/2 a frame, to a new offset uniform in
±30 px (jumps of up to 60 px a frame). `camera="shake-roll"`: the same offsets, and the image
turns about its centre by 1.5 sin(2 pi k / 150) degrees plus a jitter in ±0.5 degrees that
changes with the offset's (at most 1.9 degrees); its "true ego-motion" is the image centre's
displacement, a translation like the estimate. cmu_hotel: each frame cropped at an offset in
[0, 80] px that pans and jumps (up to 60 px a frame), reference tracks shifted alike. Scored
over every reported track (correct ≤ 2 px, false > 5 px); 300 corners for every tracker.

{t1}

## Estimation error of the camera motion (px, per frame)

The error of the u the prediction used, every frame after the first (the coarse global
vector on the frames where the blocks disagreed). With roll the truth is the image centre's
displacement and the estimate the fovea centre's: their difference (roll change x the
fovea's offset from the image centre) counts as error. Farnebäck: pyr_scale 0.5, 4 levels,
window 21, 3 iterations, poly_n 5, poly_sigma 1.1 (its pyramid does not reach the largest
jumps). {hotel_note}

{t2}

## Cost per frame (best of 3, the same frames)

{t3}

The EgoMotion column includes building its pyramid from the frame; cv2.phaseCorrelate is
given float32 frames (the conversion is not timed). The machine is a shared 2-core VM: compare
the ratios, not the absolute times.
"""
    print(text)
    if args.docs:
        (ROOT / "docs" / "egomotion.md").write_text(text)
        print("wrote docs/egomotion.md", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
