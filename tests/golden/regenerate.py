"""Record the golden outputs that a behaviour-preserving change must reproduce byte for byte.

Run `python tests/golden/regenerate.py` (with the package under test installed) only when an
issue changes results on purpose; commit the rewritten files with that issue. It writes, per
case, `<case>.tracks.csv.gz` and `<case>.gaze.csv.gz` (exactly what the CLI writes) and one
line of `digests.txt`: a sha256 of every FrameResult array at full float64 precision (the
CSVs round to 3 decimals). Cases: the built-in demo scene (`affinetrack demo`, 120 frames,
seed 0) and every image sequence under AFFINETRACK_DATA (default ../shared/data), each with
the affine and the Kalman-only method.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gzip
import hashlib
import os
import sys
import tempfile
from pathlib import Path
from unittest import mock

import numpy as np

HERE = Path(__file__).resolve().parent
DATA = Path(os.environ.get("AFFINETRACK_DATA", HERE.parents[2] / "shared" / "data"))
METHODS = ("affine", "kalman")
#: image sequences the CLI can track (hopkins155_tracks and oxford_model_house have no images)
SEQUENCES = {
    "cmu_hotel": "cmu_hotel/images",
    "oxford_merton1": "oxford_merton1/images",
    "klt_example_sequence": "klt_example_sequence/images",
    "hamburg_taxi": "hamburg_taxi/images",
    "pepsi_can": "pepsi_can/images",
    "middlebury_dimetrodon": "middlebury_flow_pairs/Dimetrodon",
    "middlebury_hydrangea": "middlebury_flow_pairs/Hydrangea",
    "middlebury_rubberwhale": "middlebury_flow_pairs/RubberWhale",
    "middlebury_venus": "middlebury_flow_pairs/Venus",
}
DEMO_FRAMES = 120
DEMO_SEED = 0


def cases() -> list[str]:
    """Every case name: `demo_<method>` and `<sequence>_<method>`."""
    out = [f"demo_{m}" for m in METHODS]
    out += [f"{s}_{m}" for s in SEQUENCES for m in METHODS]
    return out


def _digest(results) -> str:
    """sha256 over every FrameResult field: arrays by their bytes, the rest by repr."""
    h = hashlib.sha256()
    for r in results:
        for f in dataclasses.fields(r):
            v = getattr(r, f.name)
            if isinstance(v, np.ndarray):
                h.update(f"{f.name}:{v.dtype}{v.shape}".encode())
                h.update(np.ascontiguousarray(v).tobytes())
            else:
                h.update(f"{f.name}={v!r};".encode())
    return h.hexdigest()


def _demo_frames() -> tuple[list[np.ndarray], tuple]:
    from affinetrack.synthetic import Scene

    scene = Scene(n_frames=DEMO_FRAMES, seed=DEMO_SEED)
    return [scene.frame(k) for k in range(scene.n_frames)], scene.object_roi(0)


class _NoOverlay:
    """Stands in for report.OverlayWriter in the demo cases: writes nothing."""

    fallback_reason = codec_note = None

    def __init__(self, path, **_kw):
        self.path = Path(path)  # never created

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def write(self, frame, result) -> None:
        pass


@contextlib.contextmanager
def _without_report_and_overlay():
    """`affinetrack demo` without its report.png and overlay.mp4: they are not golden (the
    demo writes its CSVs before them, from the same results), and drawing them is over
    half of a demo case's time (measured: 5.3 s of 9.1 s for demo_affine). tests/
    test_cli.py's demo tests check that the demo writes both."""
    from affinetrack import report

    def no_report(_results, path, **_kw):
        return Path(path)

    with (
        mock.patch.object(report, "plot_report", no_report),
        mock.patch.object(report, "OverlayWriter", _NoOverlay),
    ):
        yield


@contextlib.contextmanager
def _demo_scene_rendered(frames):
    """While the demo renders its scene, hand it `frames` (the demo scene's, rendered by
    `_demo_frames` for the digest run) instead of rendering them again: a second render is
    a fifth of a demo case's time. Only a Scene equal to the demo scene (same repr: every
    parameter) gets them; any other renders as usual."""
    from affinetrack.eval.synthetic import Scene

    key = repr(Scene(n_frames=DEMO_FRAMES, seed=DEMO_SEED))
    render = Scene.frame

    def frame(self, k):
        return frames[k] if repr(self) == key else render(self, k)

    with mock.patch.object(Scene, "frame", frame):
        yield


def run_case(case: str, demo_frames=None) -> dict[str, bytes | str]:
    """Run one case; returns {"tracks": csv bytes, "gaze": csv bytes, "digest": hex}."""
    from affinetrack import cli
    from affinetrack.tracker import Tracker, track

    name, method = case.rsplit("_", 1)
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        if name == "demo":
            argv = ["demo", "--method", method, "--out", str(t), "--quiet"]
            argv += ["--frames", str(DEMO_FRAMES), "--seed", str(DEMO_SEED)]
            frames, roi = demo_frames if demo_frames is not None else _demo_frames()
            with _without_report_and_overlay(), _demo_scene_rendered(frames):
                rc = cli.main(argv)
            tracker = Tracker(method=method, roi=roi)
            results = [tracker.step(f) for f in frames]
        else:
            src = str(DATA / SEQUENCES[name])
            argv = ["track", src, "--method", method, "--quiet"]
            argv += ["--tracks", str(t / "tracks.csv"), "--gaze", str(t / "gaze.csv")]
            rc = cli.main(argv)
            results = list(track(src, method=method))
        if rc != 0:
            raise RuntimeError(f"{case}: affinetrack {' '.join(argv)} exited with {rc}")
        return {
            "tracks": (t / "tracks.csv").read_bytes(),
            "gaze": (t / "gaze.csv").read_bytes(),
            "digest": _digest(results),
        }


def main() -> int:
    if not DATA.is_dir():
        print(f"shared data not found at {DATA} (set AFFINETRACK_DATA)", file=sys.stderr)
        return 2
    demo = _demo_frames()
    lines = []
    for case in cases():
        out = run_case(case, demo)
        for kind in ("tracks", "gaze"):
            data = out[kind]
            assert isinstance(data, bytes)
            # mtime=0: the .gz bytes depend on the content only
            with open(HERE / f"{case}.{kind}.csv.gz", "wb") as fh:
                with gzip.GzipFile(filename="", mode="wb", fileobj=fh, mtime=0) as gz:
                    gz.write(data)
        lines.append(f"{out['digest']}  {case}")
        print(f"{case}: {out['digest'][:16]}")
    (HERE / "digests.txt").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
