"""Time affinetrack.harris.detect_corners on 640x480 frames against OpenCV baselines.

Run: python benches/bench_harris.py [--runs 200] [--threads N]. Prints the median (and
fastest) ms per frame of detect_corners, cv2.cornerHarris alone, and
cv2.goodFeaturesToTrack(maxCorners=300, useHarrisDetector=True), with ratios.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
try:
    from affinetrack.harris import detect_corners
except ImportError:  # run from a source checkout without installing
    sys.path.insert(0, str(ROOT / "python"))
    from affinetrack.harris import detect_corners

DATA = Path(os.environ.get("AFFINETRACK_DATA", ROOT.parent / "shared" / "data"))


def test_frame() -> tuple[np.ndarray, str]:
    """A real frame resized to 640x480 if the shared data is there, else a synthetic one."""
    hotel = DATA / "cmu_hotel" / "images" / "hotel.seq0.png"
    img = cv2.imread(str(hotel), cv2.IMREAD_GRAYSCALE) if hotel.is_file() else None
    if img is not None:
        return cv2.resize(img, (640, 480), interpolation=cv2.INTER_LINEAR), "cmu_hotel seq0"
    rng = np.random.default_rng(0)
    img = np.full((480, 640), 128, dtype=np.uint8)
    for _ in range(400):
        centre = (float(rng.uniform(0, 640)), float(rng.uniform(0, 480)))
        size = (float(rng.uniform(6, 40)), float(rng.uniform(6, 40)))
        box = cv2.boxPoints((centre, size, float(rng.uniform(0, 180)))).astype(np.int32)
        cv2.fillConvexPoly(img, box, int(rng.integers(0, 256)), lineType=cv2.LINE_AA)
    return img, "synthetic rectangles"


def timed(fns: list[Callable[[], object]], runs: int) -> list[tuple[float, float]]:
    """(median, min) wall time in ms of each fn over `runs` calls, after 5 warm-up calls.

    The methods take turns within each round, so a change in machine load during the run
    affects all of them alike.
    """
    for fn in fns:
        for _ in range(5):
            fn()
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(runs):
        for fn, acc in zip(fns, times, strict=True):
            t0 = time.perf_counter()
            fn()
            acc.append(time.perf_counter() - t0)
    return [(statistics.median(t) * 1e3, min(t) * 1e3) for t in times]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200, help="timed calls per method (>= 50)")
    parser.add_argument("--threads", type=int, default=None, help="cv2.setNumThreads value")
    args = parser.parse_args()
    runs = max(50, args.runs)
    if args.threads is not None:
        cv2.setNumThreads(args.threads)
    frame, name = test_frame()
    fovea = (220, 140, 420, 340)  # a 200x200 roi, as the tracker uses with a fovea

    methods: list[tuple[str, Callable[[], object]]] = [
        ("affinetrack detect_corners (300)", lambda: detect_corners(frame, max_corners=300)),
        (
            "affinetrack detect_corners roi 200x200",
            lambda: detect_corners(frame, max_corners=300, roi=fovea),
        ),
        ("cv2.cornerHarris(3, 3, 0.04) alone", lambda: cv2.cornerHarris(frame, 3, 3, 0.04)),
        (
            "cv2.goodFeaturesToTrack Harris (300)",
            lambda: cv2.goodFeaturesToTrack(
                frame, 300, 0.01, 3, blockSize=3, useHarrisDetector=True, k=0.04
            ),
        ),
    ]
    stats = timed([fn for _, fn in methods], runs)
    rows = [
        (label, med, fastest) for (label, _), (med, fastest) in zip(methods, stats, strict=True)
    ]
    ours = rows[0][1]
    n = len(detect_corners(frame, max_corners=300))
    print(
        f"Harris corners, {frame.shape[1]}x{frame.shape[0]} uint8 ({name}), {n} corners, "
        f"median of {runs} interleaved runs, cv2 {cv2.__version__} "
        f"with {cv2.getNumThreads()} thread(s)"
    )
    print(f"{'method':<40} {'median ms':>10} {'min ms':>8} {'vs ours':>8} {'frames/s':>9}")
    for label, med, fastest in rows:
        print(f"{label:<40} {med:>10.3f} {fastest:>8.3f} {med / ours:>8.2f} {1e3 / med:>9.0f}")


if __name__ == "__main__":
    main()
