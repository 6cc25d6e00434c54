"""Tests of the command line (affinetrack.cli), the CSV files it writes (affinetrack.io_csv)
and the report/overlay figures (affinetrack.report)."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from affinetrack.cli import main, parse_config
from affinetrack.errors import FrameError
from affinetrack.io_csv import (
    GAZE_COLUMNS,
    STATE_WORDS,
    TRACKS_COLUMNS,
    GazeWriter,
    TracksWriter,
    read_gaze,
    read_tracks,
)
from affinetrack.synthetic import Scene

from .conftest import DATA

frames_mod = importlib.import_module("affinetrack.frames")

try:  # the Rust core when it is built, else the (slow) NumPy reference
    importlib.import_module("affinetrack._core")
    BACKEND = "rust"
except ImportError:
    BACKEND = "reference"

PEPSI = DATA / "pepsi_can" / "images"  # honours AFFINETRACK_DATA (tests/conftest.py)
N_FRAMES = 6
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene(n_frames=N_FRAMES, width=200, height=150, seed=3)


@pytest.fixture(scope="module")
def scene_frames(scene) -> list[np.ndarray]:
    return [scene.frame(k) for k in range(scene.n_frames)]


@pytest.fixture(scope="module")
def roi_arg(scene) -> str:
    return ",".join(str(v) for v in scene.object_roi(0))


@pytest.fixture
def png_dir(tmp_path, scene_frames) -> Path:
    d = tmp_path / "frames"
    d.mkdir()
    for k, f in enumerate(scene_frames):
        assert cv2.imwrite(str(d / f"f{k}.png"), f)
    return d


@pytest.fixture
def avi_path(tmp_path, scene_frames) -> Path:
    p = tmp_path / "clip.avi"
    h, w = scene_frames[0].shape
    vw = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (w, h), False)
    if not vw.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG .avi files")
    for f in scene_frames:
        vw.write(f)
    vw.release()
    return p


def run(argv, capsys) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def track_args(source, tmp_path, *extra) -> list[str]:
    return [
        "track",
        str(source),
        "--tracks",
        str(tmp_path / "tracks.csv"),
        "--gaze",
        str(tmp_path / "gaze.csv"),
        "--backend",
        BACKEND,
        *extra,
    ]


def header(path: Path) -> tuple[str, ...]:
    return tuple(path.read_text().splitlines()[0].split(","))


def check_outputs(tmp_path: Path, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """The documented headers and state words; one row per track per frame; contiguous
    frames; counts consistent between the two files."""
    tpath, gpath = tmp_path / "tracks.csv", tmp_path / "gaze.csv"
    assert header(tpath) == TRACKS_COLUMNS == ("frame", "id", "x", "y", "state", "member")
    assert header(gpath) == GAZE_COLUMNS
    assert GAZE_COLUMNS[:4] == ("frame", "x", "y", "mode")
    tracks, gaze = read_tracks(tpath), read_gaze(gpath)
    assert gaze["frame"].tolist() == list(range(n_frames))
    assert set(np.unique(tracks["frame"]).tolist()) <= set(range(n_frames))
    assert set(tracks["state"].tolist()) <= set(STATE_WORDS)
    assert set(STATE_WORDS) == {"new", "matched", "forced", "rejected", "predicted"}
    assert set(gaze["mode"].tolist()) <= {"kalman", "affine"}
    for rec in gaze:
        rows = tracks[tracks["frame"] == rec["frame"]]
        assert len(rows) == rec["n_tracks"]  # one row per track alive after the frame
        assert np.unique(rows["id"]).size == len(rows)
        for word in ("new", "matched", "forced", "predicted"):
            assert np.count_nonzero(rows["state"] == word) == rec[f"n_{word}"]
        # a rejected corner may still be recovered by a forced match: rows <= count
        assert np.count_nonzero(rows["state"] == "rejected") <= rec["n_rejected"]
        assert rec["n_total"] == rec["n_matched"] + rec["n_forced"]
        assert np.isfinite(rows["x"]).all() and np.isfinite(rows["y"]).all()
    assert (gaze["n_new"][0] == gaze["n_tracks"][0]) and gaze["n_matched"][0] == 0
    # 3 decimals for positions
    line = tpath.read_text().splitlines()[1].split(",")
    assert len(line[2].split(".")[1]) == 3 and len(line[3].split(".")[1]) == 3
    return tracks, gaze


# --------------------------------------------------------------------------- track
def test_track_png_folder(png_dir, tmp_path, roi_arg, capsys):
    code, out, err = run(track_args(png_dir, tmp_path, "--roi", roi_arg), capsys)
    assert code == 0, err
    tracks, gaze = check_outputs(tmp_path, N_FRAMES)
    assert gaze["n_matched"][1:].min() > 0
    assert f"{N_FRAMES} frames" in out and "fps" in out and "matches/frame" in out
    assert "AFFINE mode in" in out and "rejected/frame" in out


def test_track_video_and_max_frames(avi_path, tmp_path, capsys):
    code, out, err = run(track_args(avi_path, tmp_path, "--max-frames", 3, "--quiet"), capsys)
    assert code == 0, err
    check_outputs(tmp_path, 3)
    assert out == ""  # --quiet: no summary


def test_track_glob_kalman(png_dir, tmp_path, capsys):
    args = track_args(png_dir / "f*.png", tmp_path, "--method", "kalman", "--max-frames", 4)
    code, _, err = run(args, capsys)
    assert code == 0, err
    tracks, gaze = check_outputs(tmp_path, 4)
    assert (gaze["n_forced"] == 0).all() and (gaze["n_rejected"] == 0).all()
    assert set(gaze["mode"].tolist()) == {"kalman"}


def test_track_config_and_report_and_overlay(png_dir, tmp_path, roi_arg, capsys):
    report, overlay = tmp_path / "out" / "report.png", tmp_path / "overlay.png"
    args = track_args(
        png_dir,
        tmp_path,
        "--force",  # creates the missing folder out/
        "--roi",
        roi_arg,
        "--report",
        report,
        "--overlay",
        overlay,
        "--config",
        "max_corners=40",
        "min_correlation=0.85",
    )
    code, out, err = run(args, capsys)
    assert code == 0, err
    _, gaze = check_outputs(tmp_path, N_FRAMES)
    assert gaze["n_detected"].max() <= 40
    for p in (report, overlay):
        data = p.read_bytes()
        assert data[:8] == PNG_SIGNATURE and len(data) > 10_000
    img = cv2.imread(str(overlay))
    assert img is not None and img.ndim == 3


def test_track_overlay_video(png_dir, tmp_path, capsys):
    overlay = tmp_path / "overlay.mp4"
    code, out, err = run(track_args(png_dir, tmp_path, "--overlay", overlay), capsys)
    assert code == 0, err
    written = overlay if overlay.exists() else overlay.with_suffix(".png")
    assert written.stat().st_size > 1000
    if written == overlay:
        cap = cv2.VideoCapture(str(overlay))
        n = 0
        while cap.read()[0]:
            n += 1
        cap.release()
        assert n == N_FRAMES


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--roi", "1,2,3"], "roi"),
        (["--roi", "50,50,10,10"], "roi"),
        (["--roi", "a,b,c,d"], "roi"),
        (["--roi", "5000,5000,6000,6000"], "outside"),
        (["--config", "max_corners=0"], "max_corners"),
        (["--config", "patch_size=8"], "patch_size"),
        (["--config", "no_such_parameter=1"], "no_such_parameter"),
        (["--config", "max_corners"], "key=value"),
        (["--config", "method=kalman"], "--method"),
        (["--max-frames", "0"], "max-frames"),
        (["--method", "klt"], "method"),
    ],
)
def test_bad_arguments_exit_2(png_dir, tmp_path, capsys, extra, words):
    code, out, err = run(track_args(png_dir, tmp_path, *extra), capsys)
    assert code == 2
    assert "error" in err and words in err and "Traceback" not in err
    assert not (tmp_path / "tracks.csv").exists() and not (tmp_path / "gaze.csv").exists()


@pytest.mark.parametrize("source", ["missing.avi", "missing_folder", "nothing*.png"])
def test_missing_source_exit_2(tmp_path, capsys, source):
    code, out, err = run(track_args(tmp_path / source, tmp_path), capsys)
    assert code == 2
    assert "error" in err and "Traceback" not in err
    assert len(err.strip().splitlines()[-1]) > 10


def test_empty_folder_and_non_image(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    code, _, err = run(track_args(tmp_path / "empty", tmp_path), capsys)
    assert code == 2 and "no image files" in err
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video at all")
    code, _, err = run(track_args(junk, tmp_path), capsys)
    assert code == 2 and "error" in err and "Traceback" not in err


def _fake_source(frames, exc=None):
    """A stand-in for `affinetrack.frames.open_source` yielding `frames`, then raising
    `exc` (if given)."""

    def fake(source, max_frames=None, backend="opencv", colour=False):
        def gen():
            for k, f in enumerate(frames):
                yield frames_mod.Frame(k, float("nan"), f, None)
            if exc is not None:
                raise exc

        return frames_mod.FrameSource(
            "fake source", "images", "opencv", gen(), length=None, live=False, fps=None,
            messages=frames_mod.NativeMessages(),
        )  # fmt: skip

    return fake


def test_interrupted_run_keeps_finished_frames(
    monkeypatch, png_dir, tmp_path, scene_frames, capsys
):
    monkeypatch.setattr(
        frames_mod, "open_source", _fake_source(scene_frames[:3], KeyboardInterrupt())
    )
    report = tmp_path / "report.png"
    code, out, err = run(track_args(png_dir, tmp_path, "--report", report), capsys)
    assert code == 130
    assert "stopped at frame 3: interrupted" in err
    tracks, gaze = check_outputs(tmp_path, 3)
    assert set(tracks["frame"].tolist()) == {0, 1, 2}
    assert report.stat().st_size > 10_000  # drawn from the frames that finished


def test_decode_error_mid_run_exit_1(monkeypatch, png_dir, tmp_path, scene_frames, capsys):
    bad = FrameError("cannot decode image file 'f2.png': corrupt")
    monkeypatch.setattr(frames_mod, "open_source", _fake_source(scene_frames[:2], bad))
    code, out, err = run(track_args(png_dir, tmp_path), capsys)
    assert code == 1
    assert "stopped at frame 2: cannot decode image file" in err and "Traceback" not in err
    check_outputs(tmp_path, 2)


def test_corrupt_image_in_folder_exit_1(png_dir, tmp_path, capsys):
    (png_dir / "f3.png").write_bytes(b"\x89PNG garbage")
    code, out, err = run(track_args(png_dir, tmp_path), capsys)
    assert code == 1
    assert "stopped at frame 3:" in err and "f3.png" in err
    check_outputs(tmp_path, 3)


def test_frame_size_change_exit_1(monkeypatch, png_dir, tmp_path, scene_frames, capsys):
    small = np.zeros((60, 80), np.uint8)
    monkeypatch.setattr(frames_mod, "open_source", _fake_source([*scene_frames[:2], small]))
    code, out, err = run(track_args(png_dir, tmp_path), capsys)
    assert code == 1 and "stopped at frame 2" in err and "size" in err
    check_outputs(tmp_path, 2)


def test_pepsi_can(tmp_path, capsys):
    if not PEPSI.is_dir():
        pytest.skip(f"pepsi_can data not found at {PEPSI} (set AFFINETRACK_DATA)")
    n = len(list(PEPSI.glob("*.pgm")))
    code, out, err = run(track_args(PEPSI, tmp_path, "--roi", "40,40,160,160"), capsys)
    assert code == 0, err
    _, gaze = check_outputs(tmp_path, n)
    assert gaze["n_matched"][1:].mean() > 10
    code, _, err = run(track_args(PEPSI, tmp_path, "--max-frames", 5, "--force"), capsys)
    assert code == 0, err
    check_outputs(tmp_path, 5)


# --------------------------------------------------------------------------- demo
def test_demo(tmp_path, capsys):
    out_dir = tmp_path / "demo"
    code, out, err = run(
        ["demo", "--frames", 10, "--out", out_dir, "--backend", BACKEND, "--quiet"], capsys
    )
    assert code == 0, err
    tracks, gaze = read_tracks(out_dir / "tracks.csv"), read_gaze(out_dir / "gaze.csv")
    assert gaze["frame"].tolist() == list(range(10))
    assert len(tracks) == gaze["n_tracks"].sum()
    kal = read_gaze(out_dir / "gaze_kalman.csv")
    assert set(kal["mode"].tolist()) == {"kalman"}
    data = (out_dir / "report.png").read_bytes()
    assert data[:8] == PNG_SIGNATURE and len(data) > 20_000
    assert (out_dir / "overlay.mp4").exists() or (out_dir / "overlay.png").exists()
    for words in ("affine", "kalman", "matches per frame", "correct matches per frame",
                  "false-match rate", "median error", "gaze fixity", "fixity", "fps"):  # fmt: skip
        assert words in out


def test_demo_single_method(tmp_path, capsys):
    code, out, err = run(
        ["demo", "--frames", 3, "--out", tmp_path, "--method", "kalman", "--backend", BACKEND],
        capsys,
    )
    assert code == 0, err
    assert read_gaze(tmp_path / "gaze.csv")["frame"].tolist() == [0, 1, 2]
    assert "\r" not in err  # no progress-bar redraws when stderr is not a terminal
    assert not (tmp_path / "gaze_kalman.csv").exists()


def test_demo_bad_frames(tmp_path, capsys):
    code, _, err = run(["demo", "--frames", 1, "--out", tmp_path], capsys)
    assert code == 2 and "frames" in err


# --------------------------------------------------------------------------- misc
def test_no_command_and_help(capsys):
    assert main([]) == 2
    assert main(["--help"]) == 0
    assert "track" in capsys.readouterr().out
    assert main(["track", "--help"]) == 0
    assert "--roi" in capsys.readouterr().out


def test_python_dash_m(tmp_path):
    import os

    import affinetrack

    # the child runs the very package under test (installed or in place)
    env_path = str(Path(affinetrack.__file__).resolve().parents[1])

    env = dict(os.environ, PYTHONPATH=env_path + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run(
        [sys.executable, "-m", "affinetrack", "track", str(tmp_path / "nope")],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert p.returncode == 2
    assert "error" in p.stderr and "Traceback" not in p.stderr


def test_parse_config_types():
    cfg = parse_config(["max_corners=400", "min_correlation=0.85", "fovea-margin=8"])
    assert cfg == {"max_corners": 400, "min_correlation": 0.85, "fovea_margin": 8}
    assert isinstance(cfg["max_corners"], int)


def test_csv_round_trip_and_truncated_line(tmp_path, scene_frames, scene):
    from affinetrack.io_csv import gaze_array
    from affinetrack.tracker import Tracker

    tr = Tracker(roi=scene.object_roi(0), backend=BACKEND)
    results = [tr.step(f) for f in scene_frames[:3]]
    with TracksWriter(tmp_path / "t.csv") as tw, GazeWriter(tmp_path / "g.csv") as gw:
        for r in results:
            tw.write(r)
            gw.write(r)
            # streaming: each frame is on disk as soon as it is written
            assert len(read_gaze(tmp_path / "g.csv")) == r.frame_index + 1
    g = read_gaze(tmp_path / "g.csv")
    direct = gaze_array(results)
    assert g.dtype == direct.dtype
    np.testing.assert_allclose(g["x"], direct["x"], atol=1e-3)
    assert g["mode"].tolist() == [r.mode for r in results]
    t = read_tracks(tmp_path / "t.csv")
    assert len(t) == sum(len(r.ids) for r in results)
    np.testing.assert_allclose(t["x"], np.concatenate([r.xy[:, 0] for r in results]), atol=6e-4)
    # a line cut short by a killed run is dropped, not an error
    with open(tmp_path / "t.csv", "a") as fh:
        fh.write("3,17,12.5")
    assert len(read_tracks(tmp_path / "t.csv")) == len(t)
    (tmp_path / "bad.csv").write_text("a,b,c\n1,2,3\n")
    with pytest.raises(ValueError, match="header"):
        read_tracks(tmp_path / "bad.csv")


def test_report_and_overlay_from_results(tmp_path, scene_frames, scene):
    from affinetrack.report import draw_overlay, plot_report, write_overlay
    from affinetrack.tracker import Tracker

    res = {}
    for m in ("affine", "kalman"):
        tr = Tracker(method=m, roi=scene.object_roi(0), backend=BACKEND)
        res[m] = [tr.step(f) for f in scene_frames]
    out = plot_report(res["affine"], tmp_path / "r.png", kalman=res["kalman"])
    assert out.read_bytes()[:8] == PNG_SIGNATURE and out.stat().st_size > 20_000
    img = draw_overlay(scene_frames[2], res["affine"][2])
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.shape[0] >= scene_frames[2].shape[0]
    strip = write_overlay(scene_frames, res["affine"], tmp_path / "s.png")
    assert strip is not None and cv2.imread(str(strip)) is not None


@pytest.mark.parametrize("width", ["40", "80", "200"])
def test_help_never_breaks_the_docs_path(monkeypatch, capsys, width):
    # CI installs into .../lib/python3.11/site-packages/...: argparse's default wrapping broke
    # the path at the hyphen ("site-" / "packages/affinetrack/docs/cli.md"), so the path a
    # user copies from --help did not exist. Every terminal width must keep it whole.
    import affinetrack.cli as cli

    long = "/opt/some-venv/lib/python3.11/site-packages/affinetrack/docs/cli.md"
    monkeypatch.setattr(cli, "docs_path", lambda: long)
    monkeypatch.setenv("COLUMNS", width)
    for argv in (["--help"], ["track", "--help"]):
        assert main(argv) == 0
        out = capsys.readouterr().out
        assert long in out.split(), f"{argv} at COLUMNS={width}: {out[-300:]}"
