"""Sources per minute of `affinetrack batch`: in-process, a process pool, and Ray.

    python benches/batch.py [--copies 8] [--source PATH] [--frames 100] [--repeat 5] [--docs]

The same sequence is listed --copies times, by path, in a list file (default: a synthetic
sequence of the built-in scene, --frames frames of 320x240, written as PNGs into a
temporary folder; or --source, e.g. ../shared/data/cmu_hotel/images, read in place).

1. As a user runs it: ``affinetrack batch sources.txt --out DIR`` in a fresh process
   with ``--workers 1`` (in-process), ``--workers 2`` (a pool of two worker processes)
   and ``--ray --workers 2`` (a local Ray with 2 CPUs, started and stopped by the run).
2. The pool against a Ray that is already running (2 CPUs, its workers warmed up by one
   run), through `affinetrack.batch.run` in this process, with --copies and twice as
   many sources: the difference gives each engine's cost per extra source and, what is
   left, its fixed cost per run.

All configurations run in turn in each of the --repeat rounds.

Ray's overhead per source = (Ray time - pool time) / sources, for both. Fastest of
--repeat runs (the least disturbed on a shared machine), outputs written into fresh
folders; every run's tracks.csv must equal the in-process run's byte for byte. Prints a
markdown table; with --docs also writes it between the ``<!-- BEGIN batch -->`` markers
of docs/batch.md.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2

from affinetrack import batch
from affinetrack.synthetic import Scene

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "batch.md"


def machine() -> str:
    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    try:
        import ray

        ray_version = ray.__version__
    except ImportError:
        ray_version = "not installed"
    return (
        f"{cpu}, {os.cpu_count()} cores; Python {platform.python_version()}, "
        f"OpenCV {cv2.__version__}, Ray {ray_version}"
    )


def _load() -> str:
    """The 1-minute load average (other work on a shared machine), or "?"."""
    try:
        return f"{os.getloadavg()[0]:.2f}"
    except OSError:
        return "?"


def synthetic_sequence(folder: Path, frames: int) -> Path:
    scene = Scene(n_frames=frames, width=320, height=240, seed=11)
    folder.mkdir(parents=True)
    for k in range(frames):
        cv2.imwrite(str(folder / f"f{k:04d}.png"), scene.frame(k))
    return folder


def timed(fn: Callable[[Path], None], root: Path, label: str) -> float:
    out = root / f"out-{label}-{time.monotonic_ns()}"
    t0 = time.perf_counter()
    fn(out)
    return time.perf_counter() - t0


def same_outputs(a: Path, b: Path, names: list[str]) -> bool:
    return all(
        (a / n / "tracks.csv").read_bytes() == (b / n / "tracks.csv").read_bytes() for n in names
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--copies", type=int, default=8, help="sources in the list (default 8)")
    ap.add_argument("--source", default=None, help="a sequence to list (default: synthetic)")
    ap.add_argument("--frames", type=int, default=100, help="frames of the synthetic sequence")
    ap.add_argument("--repeat", type=int, default=5, help="runs per configuration (fastest)")
    ap.add_argument("--docs", action="store_true", help="write the table into docs/batch.md")
    args = ap.parse_args(argv)
    try:
        import ray
    except ImportError:
        raise SystemExit(f"this benchmark needs Ray: {batch.RAY_INSTALL}") from None

    root = Path(tempfile.mkdtemp(prefix="affinetrack-bench-batch-"))
    try:
        if args.source:
            source = Path(args.source).resolve()
            what = f"`{args.source}`"
        else:
            source = synthetic_sequence(root / "seq", args.frames)
            what = "one synthetic sequence of the built-in scene, 320x240 PNG,"
        n = args.copies
        lists = {k: [str(source)] * k for k in (n, 2 * n)}
        names = batch.source_names(batch.expand_sources(lists[n]))
        listing = root / "sources.txt"
        listing.write_text("".join(f"{s}\n" for s in lists[n]))
        ref = root / "reference"
        batch.run(lists[n], ref, workers=1, progress=False)
        frames = sum(int(row["frames"]) for row in batch.read_summary(ref))
        outs: list[Path] = []

        def cli(*flags: str) -> Callable[[Path], None]:
            def go(out: Path) -> None:
                cmd = [sys.executable, "-m", "affinetrack", "batch", str(listing), "--out",
                       str(out), "--quiet", *flags]  # fmt: skip
                subprocess.run(cmd, check=True, env=env)
                outs.append(out)

            return go

        def api(k: int, **kw: Any) -> Callable[[Path], None]:
            def go(out: Path) -> None:
                res = batch.run(lists[k], out, progress=False, **kw)
                bad = [r for r in res if r.status != "ok"]
                if bad:
                    raise SystemExit(f"{bad[0].name} {bad[0].status}: {bad[0].error}")
                if k == n:
                    outs.append(out)

            return go

        env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
        # Every configuration once per repeat, in turn, so that whatever else runs on a
        # shared machine disturbs them alike; the fastest run of each is kept.
        # 1. as the command line runs them (a fresh process each: imports, workers, Ray);
        # 2. the pool against a Ray already running in this process, n and 2n sources.
        load_before = _load()
        t0 = time.perf_counter()
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        ray_start = time.perf_counter() - t0
        try:
            api(n, engine="ray", workers=2)(root / "warm-up")  # starts Ray's workers
            runs = {
                "w1": cli("--workers", "1"),
                "w2": cli("--workers", "2"),
                "ray_cold": cli("--ray", "--workers", "2"),
                "pool": api(n, workers=2),
                "pool_2n": api(2 * n, workers=2),
                "ray": api(n, engine="ray", workers=2),
                "ray_2n": api(2 * n, engine="ray", workers=2),
            }
            times: dict[str, list[float]] = {k: [] for k in runs}
            for rep in range(args.repeat):
                print(f"repeat {rep + 1}/{args.repeat}", file=sys.stderr)
                for key, fn in runs.items():
                    times[key].append(timed(fn, root, key))
        finally:
            ray.shutdown()
        if not all(same_outputs(ref, out, names) for out in outs):
            raise SystemExit("the engines' tracks.csv differ from the in-process run")

        med = {k: min(v) for k, v in times.items()}  # the least disturbed run
        rows = [
            ("`affinetrack batch sources.txt --workers 1` (in one process)", "w1"),
            ("`affinetrack batch sources.txt --workers 2` (process pool)", "w2"),
            ("`affinetrack batch sources.txt --ray --workers 2` (local Ray, 2 CPUs)", "ray_cold"),
            ("`batch.run(..., workers=2)` (process pool)", "pool"),
            ('`batch.run(..., engine="ray")` on a running Ray (2 CPUs, workers warm)', "ray"),
        ]
        lines = [
            "| configuration | seconds | sources/min | frames/s | vs `--workers 1` |",
            "|---|---|---|---|---|",
        ]
        for label, key in rows:
            sec = med[key]
            lines.append(
                f"| {label} | {sec:.2f} | {60 * n / sec:.0f} | {frames / sec:.0f} | "
                f"{med['w1'] / sec:.2f}x |"
            )
        cold_ms = 1000 * (med["ray_cold"] - med["w2"]) / n
        warm_ms = 1000 * (med["ray"] - med["pool"]) / n
        # the cost of one more source (n and 2n sources), and what is left: start-up
        slope = {k: (med[f"{k}_2n"] - med[k]) / n for k in ("pool", "ray")}
        fixed = {k: round(med[k] - n * slope[k], 2) + 0.0 for k in slope}
        per_source_ms = 1000 * (slope["ray"] - slope["pool"])

        busy = ""
        if load_before not in ("?",) and float(load_before) > 0.5:
            busy = (
                f" Other work was running on the machine (load average {load_before} before "
                "the runs), so the gains of the parallel rows are understated."
            )

        def seconds(v: float) -> str:
            return f"{v:.2f} s" if v >= 0 else "below what this machine resolves (< 0 s)"

        date = _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
        cmd = " ".join(["python benches/batch.py", *(sys.argv[1:] if argv is None else argv)])
        body = (
            f"<!-- generated by `{cmd}`, {date}; {machine()}; load average before the "
            f"runs {load_before} -->\n"
            f"`{cmd}`: {n} sources (`sources.txt` lists {what} {n} times, "
            f"{frames // n} frames each); fastest of {args.repeat} runs of each configuration "
            "(the machine is shared: the least disturbed run), "
            "wall time with the outputs written. The command-line rows are whole processes "
            "(Python start-up and imports included; `--ray` starts its own local Ray), the "
            "`batch.run` rows run in the benchmark's process, with its Ray already running; "
            "all configurations run in turn in each repeat. Every run's "
            "tracks.csv equals the in-process run's byte for byte."
            + busy
            + "\n\n"
            + "\n".join(lines)
            + "\n\n"
            "**Ray's overhead per source** (Ray time minus pool time, per source): "
            f"**{cold_ms:+.0f} ms** from the command line (`--ray --workers 2` against "
            "`--workers 2`; this includes starting and stopping the local Ray, "
            f"`ray.init` alone took {ray_start:.1f} s here, spread over the {n} sources), "
            f"**{warm_ms:+.0f} ms** on a Ray that is already running (as with "
            "`--ray ADDRESS`). Separating fixed from per-source cost with runs of "
            f"{n} and {2 * n} sources: one more source costs {1000 * slope['pool']:.0f} ms "
            f"on the pool and {1000 * slope['ray']:.0f} ms on the running Ray "
            f"(**{per_source_ms:+.0f} ms per source** for Ray); the fixed part of a run is "
            f"{seconds(fixed['pool'])} for the pool (starting its two worker processes) and "
            f"{seconds(fixed['ray'])} on the running Ray.\n"
        )
        print(body)
        if args.docs:
            text = DOC.read_text(encoding="utf-8")
            pat = re.compile(r"(<!-- BEGIN batch -->\n).*?(<!-- END batch -->)", re.S)
            if not pat.search(text):
                raise SystemExit(f"{DOC} has no <!-- BEGIN batch --> ... END marker pair")
            DOC.write_text(pat.sub(lambda m: m.group(1) + body + m.group(2), text))
            print(f"wrote {DOC}", file=sys.stderr)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
