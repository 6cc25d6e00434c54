"""Soak test: a long run must not grow memory or the track store.

Tracks a moving texture (a 96 x 96 window sliding over a larger blurred-noise texture along
a smooth closed path, with a scene cut every `--cut-every` frames) for `--frames` frames,
re-detecting Harris corners in every frame, and samples the process RSS (psutil) and the
track count every `--every` frames. Prints the samples, then start / max / end RSS, the
growth after warm-up, and the largest track count against the bound that follows from the
config (each frame's corners feed at most one track each, and a track lives at most
max(max_missed, max_missed_structured) + 1 frames after it was last seen, so
n_tracks <= max_corners * (that + 1)). Exits 1 if the store exceeds the bound or RSS grows
by more than `--max-growth-mib` after warm-up.

    python benches/soak.py                  # 100 000 frames, about two minutes
    python benches/soak.py --frames 3000    # the size of the test in tests/test_reliability.py
"""

from __future__ import annotations

import argparse
import gc
import math
import sys
import time

import cv2
import numpy as np
import psutil

from affinetrack.tracker import Tracker


def texture(h: int, w: int, seed: int) -> np.ndarray:
    t = np.random.default_rng(seed).random((h, w)).astype(np.float32) * 255
    t = cv2.GaussianBlur(t, (0, 0), 1.5)
    t = (t - t.min()) / (t.max() - t.min()) * 255
    return np.rint(t).astype(np.uint8)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--size", type=int, default=96, help="frame side, px")
    ap.add_argument("--every", type=int, default=5_000, help="sample RSS every N frames")
    ap.add_argument("--cut-every", type=int, default=20_000, help="new texture every N frames")
    ap.add_argument("--max-corners", type=int, default=100)
    ap.add_argument("--backend", default="rust", choices=("rust", "reference"))
    ap.add_argument("--max-growth-mib", type=float, default=16.0)
    args = ap.parse_args(argv)

    proc = psutil.Process()
    size, margin = args.size, 48
    tr = Tracker(backend=args.backend, max_corners=args.max_corners)
    cfg = tr.config
    lifetime = max(cfg.max_missed, cfg.max_missed_structured) + 1
    bound = cfg.max_corners * lifetime
    tex = texture(size + 2 * margin, size + 2 * margin, 0)
    samples: list[tuple[int, float, int, int, float]] = []
    max_tracks = 0
    affine = 0
    t0 = t_last = time.perf_counter()
    k_last = -1
    print(f"soak: {args.frames} frames of {size}x{size}, backend {args.backend}, bound {bound}")
    print(f"{'frame':>8} {'RSS MiB':>9} {'tracks':>7} {'max':>6} {'ms/frame':>9}")
    for k in range(args.frames):
        if k and k % args.cut_every == 0:
            tex = texture(size + 2 * margin, size + 2 * margin, k)
        x = int(round(margin + (margin - 2) * math.sin(2 * math.pi * k / 397)))
        y = int(round(margin + (margin - 2) * math.cos(2 * math.pi * k / 541)))
        r = tr.step(np.ascontiguousarray(tex[y : y + size, x : x + size]))
        max_tracks = max(max_tracks, r.n_tracks)
        affine += r.mode == "affine"
        if k % args.every == 0 or k == args.frames - 1:
            gc.collect()
            rss = proc.memory_info().rss / 2**20
            now = time.perf_counter()
            ms = 1e3 * (now - t_last) / (k - k_last)  # over the last interval
            t_last, k_last = now, k
            samples.append((k, rss, r.n_tracks, max_tracks, ms))
            print(f"{k:>8} {rss:>9.1f} {r.n_tracks:>7} {max_tracks:>6} {ms:>9.3f}", flush=True)
    rss = [s[1] for s in samples]
    warm = rss[1] if len(rss) > 2 else rss[0]
    growth = rss[-1] - warm
    print(
        f"RSS MiB: start {rss[0]:.1f}, after warm-up {warm:.1f}, max {max(rss):.1f}, "
        f"end {rss[-1]:.1f} (growth after warm-up {growth:+.1f})"
    )
    print(
        f"tracks: max {max_tracks} (bound {bound}), end {samples[-1][2]}; "
        f"AFFINE in {100 * affine / args.frames:.0f} % of frames; "
        f"{1e3 * (time.perf_counter() - t0) / args.frames:.3f} ms/frame overall"
    )
    ok = max_tracks <= bound and growth <= args.max_growth_mib
    if not ok:
        print("FAIL: the track store or the memory grew without bound", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
