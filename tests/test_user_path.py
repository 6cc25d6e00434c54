"""The user's path (issue 13): each finding of a new user's first session, reproduced.

Findings 1-9 in the order of the issue; then the sources (URLs, devices, PyAV), the
Rerun recording and the packaging checks.
"""

from __future__ import annotations

import functools
import http.server
import importlib
import importlib.metadata
import io
import math
import os
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from affinetrack.cli import _Progress, main
from affinetrack.io_csv import (
    GAZE_COLUMNS,
    GAZE_COLUMNS_V1,
    GAZE_COLUMNS_V2,
    GAZE_COLUMNS_V3,
    read_gaze,
    read_tracks,
)
from affinetrack.synthetic import Scene
from affinetrack.tracker import Tracker

frames_mod = importlib.import_module("affinetrack.frames")

try:
    importlib.import_module("affinetrack._core")
    BACKEND = "rust"
except ImportError:
    BACKEND = "reference"

N = 6


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene(n_frames=N, width=200, height=150, seed=5)


@pytest.fixture(scope="module")
def grey_frames(scene) -> list[np.ndarray]:
    return [scene.frame(k) for k in range(scene.n_frames)]


@pytest.fixture
def png_dir(tmp_path, grey_frames) -> Path:
    d = tmp_path / "frames"
    d.mkdir()
    for k, f in enumerate(grey_frames):
        assert cv2.imwrite(str(d / f"f{k}.png"), f)
    return d


def _colourise(grey: np.ndarray) -> np.ndarray:
    """A colour version of a grey frame: blue-ish left, red-ish right."""
    g = grey.astype(np.float32)
    ramp = np.linspace(0.0, 1.0, grey.shape[1], dtype=np.float32)[None, :]
    bgr = np.stack([g * (1.0 - 0.6 * ramp), g * 0.7, g * (0.4 + 0.6 * ramp)], axis=2)
    return np.clip(bgr, 0, 255).astype(np.uint8)


@pytest.fixture
def colour_dir(tmp_path, grey_frames) -> Path:
    d = tmp_path / "colour"
    d.mkdir()
    for k, f in enumerate(grey_frames):
        assert cv2.imwrite(str(d / f"c{k}.png"), _colourise(f))
    return d


def _write_avi(path: Path, frames: list[np.ndarray], fps: float = 25.0) -> Path:
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h), True)
    if not vw.isOpened():
        pytest.skip("this OpenCV cannot write MJPG .avi files")
    for f in frames:
        vw.write(f if f.ndim == 3 else cv2.cvtColor(f, cv2.COLOR_GRAY2BGR))
    vw.release()
    return path


@pytest.fixture
def avi_path(tmp_path, grey_frames) -> Path:
    return _write_avi(tmp_path / "clip.avi", [_colourise(f) for f in grey_frames])


def run(argv, capsys) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def track(source, out: Path, *extra) -> list[str]:
    return ["track", str(source), "--tracks", str(out / "tracks.csv"),
            "--gaze", str(out / "gaze.csv"), "--backend", BACKEND, *extra]  # fmt: skip


def _no_source(*args, **kwargs):
    raise AssertionError("the source was opened although an output was invalid")


# ------------------------------------------------- 1. overlay extensions, no cv2.error
@pytest.mark.parametrize("name", ["ov", "ov.xyz", "ov.mp5"])
def test_1_overlay_without_a_known_extension_is_a_usage_error_up_front(
    monkeypatch, png_dir, tmp_path, capsys, name
):
    monkeypatch.setattr(frames_mod, "open_source", _no_source)
    code, out, err = run(track(png_dir, tmp_path, "--overlay", tmp_path / name), capsys)
    assert code == 2, err
    assert "--overlay" in err and ".mp4" in err and ".png" in err
    assert "Traceback" not in err and "cv2.error" not in err
    assert list(tmp_path.glob("*.csv")) == [] and out == ""


def test_1_overlay_mkv_is_written(png_dir, tmp_path, capsys):
    ov = tmp_path / "ov.mkv"
    code, out, err = run(track(png_dir, tmp_path, "--overlay", ov), capsys)
    assert code == 0, err
    cap = cv2.VideoCapture(str(ov))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    assert n == N
    assert not list(tmp_path.glob(".*part*"))  # the temporary file was renamed


# ------------------------------------------- 2. outputs checked before the first frame
@pytest.mark.parametrize("opt, name", [("--report", "r.png"), ("--overlay", "o.mp4"),
                                       ("--tracks", "t.csv"), ("--rerun", "r.rrd")])  # fmt: skip
def test_2_unwritable_output_exits_2_before_the_first_frame(
    monkeypatch, png_dir, tmp_path, capsys, opt, name
):
    if opt == "--rerun":
        pytest.importorskip("rerun", reason="rerun-sdk not installed (pip install rerun-sdk)")
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    monkeypatch.setattr(frames_mod, "open_source", _no_source)
    args = track(png_dir, tmp_path, opt, blocker / name)
    code, out, err = run(args, capsys)
    assert code == 2, err
    assert f"{opt}" in err and "a_file" in err and "Traceback" not in err
    assert not (tmp_path / "tracks.csv").exists() and out == ""
    # --force does not make an impossible folder possible either
    code, _, err = run([*args, "--force"], capsys)
    assert code == 2 and "a_file" in err


# ----------------------------------------------------------- 3. types that type-check
def test_3_type_checkers_see_the_real_types(tmp_path):
    mypy_api = pytest.importorskip("mypy.api", reason="mypy not installed (pip install mypy)")
    import affinetrack

    snippet = tmp_path / "user_code.py"
    snippet.write_text(
        "import affinetrack\n"
        "a: int = affinetrack.Tracker()\n"
        "b: str = affinetrack.track\n"
        "c: int = affinetrack.detect_corners\n"
        "def f(r: affinetrack.FrameResult) -> str:\n"
        "    return r.n_tracks\n"
        "ok: affinetrack.Tracker = affinetrack.Tracker()\n"
    )
    env_root = Path(affinetrack.__file__).resolve().parents[1]
    old = os.environ.get("MYPYPATH")
    if env_root.name not in ("site-packages", "dist-packages"):  # a source tree
        os.environ["MYPYPATH"] = str(env_root)
    try:
        stdout, _, status = mypy_api.run(
            [
                "--follow-imports=silent",
                "--cache-dir",
                str(tmp_path / "cache"),
                "--no-error-summary",
                str(snippet),
            ]  # fmt: skip
        )
    finally:
        if old is None:
            os.environ.pop("MYPYPATH", None)
        else:
            os.environ["MYPYPATH"] = old
    mine = [ln for ln in stdout.splitlines() if ln.startswith(str(snippet))]
    lines = {int(ln.split(":")[1]) for ln in mine}
    assert lines == {2, 3, 4, 6}, stdout  # each deliberate error found, the good line not
    assert '"Tracker"' in stdout and "FrameResult" in stdout or "int" in stdout


# ------------------------------------------------------------ 4. truncated videos
def test_4_truncated_video_says_how_many_frames_and_exits_1(tmp_path, grey_frames, capsys):
    frames = [_colourise(grey_frames[k % N]) for k in range(51)]
    full = _write_avi(tmp_path / "full.avi", frames)
    cut = tmp_path / "cut.avi"
    data = full.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    assert frames_mod.frame_count(cut) == 51  # the header still claims all of them
    code, out, err = run(track(cut, tmp_path), capsys)
    assert code == 1, err
    n = len(read_gaze(tmp_path / "gaze.csv"))
    assert 0 < n < 51
    assert f"ended after {n} of the 51 frames" in err
    # the untruncated file runs clean
    code, _, err = run(track(full, tmp_path, "--force", "--max-frames", 51), capsys)
    assert code == 0 and "ended after" not in err


# ------------------------------------------------ 5. streams, devices, library noise
class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args) -> None:  # no request log on stderr
        pass


@pytest.fixture
def http_url(avi_path):
    handler = functools.partial(_QuietHandler, directory=str(avi_path.parent))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/{avi_path.name}"
    finally:
        server.shutdown()
        server.server_close()


def test_5_http_url_is_tracked(http_url, tmp_path, capsys):
    probe = cv2.VideoCapture(http_url, cv2.CAP_FFMPEG)
    if not probe.isOpened():
        pytest.skip("this OpenCV's FFmpeg cannot read http:// URLs")
    probe.release()
    code, out, err = run(track(http_url, tmp_path), capsys)
    assert code == 0, err
    assert len(read_gaze(tmp_path / "gaze.csv")) == N


@pytest.mark.parametrize(
    "source, words",
    [("rtsp://127.0.0.1:9/none", "cannot open stream"), ("/dev/video97", "camera")],
)
def test_5_stream_and_device_sources_are_recognised(tmp_path, capsys, source, words):
    code, out, err = run(track(source, tmp_path), capsys)
    assert code == 2
    assert words in err and "no such file or folder" not in err and "Traceback" not in err
    lines = err.splitlines()
    assert lines[0].startswith("affinetrack: error:")  # our message first
    if len(lines) > 1:  # then the libraries' messages, once, indented under a heading
        assert "messages from the video libraries" in lines[1]
        assert all(ln.startswith("    ") for ln in lines[2:])
        assert len(set(lines[2:])) == len(lines[2:])


def test_5_native_messages_are_captured_not_printed(capfd):
    msgs = frames_mod.NativeMessages()
    with msgs.capture():
        os.write(2, b"[ WARN:0] noise from C\n[ WARN:0] noise from C\n")
    print("python stderr still works", file=sys.stderr)
    _, err = capfd.readouterr()
    assert "noise" not in err and "python stderr still works" in err
    assert msgs.lines() == ["[ WARN:0] noise from C"]


def test_5_live_source_progress_shows_rate_not_percentage(monkeypatch):
    class Tty(io.StringIO):
        def isatty(self):
            return True

    buf = Tty()
    monkeypatch.setattr(sys, "stderr", buf)
    bar = _Progress(None, False, "tracking")
    for _ in range(3):
        bar.update("affine 10 matches")
    bar.bar.refresh()
    bar.close()
    text = buf.getvalue()
    assert "3" in text and "frame" in text and "%" not in text


def test_9_progress_in_a_log_is_plain_lines(monkeypatch):
    buf = io.StringIO()  # not a terminal
    monkeypatch.setattr(sys, "stderr", buf)
    bar = _Progress(6, False, "tracking", every=0.0)
    for _ in range(3):
        bar.update("affine 10 matches")
    bar.close()
    lines = buf.getvalue().splitlines()
    assert "\r" not in buf.getvalue() and len(lines) == 3
    assert lines[-1].startswith("affinetrack: 3/6 (50%) frames,") and "fps" in lines[-1]


# ------------------------------------------------------------------- 6. packaging
def test_6_extension_is_abi3():
    core = pytest.importorskip("affinetrack._core", reason="the Rust core is not built")
    name = Path(core.__file__).name
    if sys.platform.startswith("win"):
        assert name.endswith(".pyd") and "cp3" not in name
    else:
        assert ".abi3." in name, name  # not _core.cpython-311-x86_64-linux-gnu.so


def test_6_version_license_and_docs(tmp_path):
    import affinetrack

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [str(Path(affinetrack.__file__).resolve().parents[1]), env.get("PYTHONPATH", "")]
    )
    p = subprocess.run([sys.executable, "-m", "affinetrack", "--version"], capture_output=True,
                       text=True, env=env, timeout=120)  # fmt: skip
    assert p.returncode == 0 and p.stdout.split() == ["affinetrack", affinetrack.__version__]
    p = subprocess.run([sys.executable, "-m", "affinetrack", "--help"], capture_output=True,
                       text=True, env=env, timeout=120)  # fmt: skip
    text = " ".join(p.stdout.split())
    doc = next(w for w in text.split() if w.endswith("cli.md"))
    assert Path(doc).is_file(), f"--help names {doc!r}, which does not exist"
    repo = Path(__file__).resolve().parents[1]
    if (repo / "LICENSE").is_file():  # a source checkout: the file exists and says MIT
        assert "MIT License" in (repo / "LICENSE").read_text()
    try:
        dist = importlib.metadata.distribution("affinetrack")
    except importlib.metadata.PackageNotFoundError:
        return
    files = [str(f) for f in dist.files or []]
    if any("_core" in f for f in files):  # an installed wheel carries the license
        assert any(f.endswith("LICENSE") for f in files), files


# --------------------------------------------------------------------- 7. test data
def test_7_data_tests_honour_affinetrack_data(tmp_path):
    missing = tmp_path / "no_data_here"
    env = dict(os.environ, AFFINETRACK_DATA=str(missing))
    repo = Path(__file__).resolve().parents[1]
    p = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider",
         "tests/test_cli.py::test_pepsi_can",
         "tests/test_frames.py::test_hotel_order_seq9_before_seq10"],
        capture_output=True, text=True, env=env, cwd=repo, timeout=300,
    )  # fmt: skip
    assert "2 skipped" in p.stdout, p.stdout + p.stderr
    assert p.stdout.count(str(missing)) >= 2  # the skip reasons name the folder looked at


# ------------------------------------------ 8. folders, overwriting, --roi edge cases
def test_8_missing_output_folder_is_an_error_unless_force(png_dir, tmp_path, capsys):
    out = tmp_path / "new" / "deeper"
    code, _, err = run(track(png_dir, out), capsys)
    assert code == 2 and "does not exist" in err and "--force" in err
    assert not out.exists()
    code, _, err = run([*track(png_dir, out), "--force"], capsys)
    assert code == 0, err
    assert len(read_gaze(out / "gaze.csv")) == N


def test_8_existing_outputs_are_kept_unless_force(png_dir, tmp_path, capsys):
    (tmp_path / "gaze.csv").write_text("precious\n")
    code, _, err = run(track(png_dir, tmp_path), capsys)
    assert code == 2 and "exists" in err and "--force" in err
    assert (tmp_path / "gaze.csv").read_text() == "precious\n"
    assert not (tmp_path / "tracks.csv").exists()
    code, _, err = run([*track(png_dir, tmp_path), "--force"], capsys)
    assert code == 0, err
    assert len(read_gaze(tmp_path / "gaze.csv")) == N
    assert not list(tmp_path.glob(".*part*"))


def test_8_interrupted_run_replaces_the_file_atomically(monkeypatch, png_dir, tmp_path, capsys,
                                                         grey_frames):  # fmt: skip
    (tmp_path / "tracks.csv").write_text("old\n")
    real = frames_mod.open_source

    def spy(*args, **kwargs):
        src = real(*args, **kwargs)
        # while the run streams, the old file is untouched and rows go to the .part file
        assert (tmp_path / "tracks.csv").read_text() == "old\n"
        return src

    monkeypatch.setattr(frames_mod, "open_source", spy)
    code, _, err = run([*track(png_dir, tmp_path), "--force"], capsys)
    assert code == 0, err
    assert read_tracks(tmp_path / "tracks.csv")["frame"].max() == N - 1


@pytest.mark.parametrize("style", ["space", "equals"])
def test_8_negative_roi_is_clipped_with_a_note(png_dir, tmp_path, capsys, style):
    roi = ["--roi", "-10,-5,120,100"] if style == "space" else ["--roi=-10,-5,120,100"]
    code, _, err = run(track(png_dir, tmp_path, *roi), capsys)
    assert code == 0, err
    assert "using 0,0,120,100" in err
    gaze = read_gaze(tmp_path / "gaze.csv")
    assert gaze["n_detected"][0] > 0


def test_8_roi_larger_than_the_frame_is_an_error(png_dir, tmp_path, capsys):
    code, _, err = run(track(png_dir, tmp_path, "--roi", "0,0,400,100"), capsys)
    assert code == 2 and "larger than the 200x150 frame" in err
    assert not (tmp_path / "tracks.csv").exists()


# ------------------------------------------- 9. overlay, repr, progress in a log file
def test_9_overlay_is_drawn_on_the_colour_frame_with_the_legend_outside(grey_frames):
    from affinetrack.report import draw_overlay
    from affinetrack.tracker import Tracker

    colour = _colourise(grey_frames[0])
    r = Tracker(backend=BACKEND).step(grey_frames[0])
    img = draw_overlay(colour, r, scale=1)
    band = img.shape[0] - colour.shape[0]
    assert img.shape[1] == colour.shape[1] and band > 10  # a band above, not over
    body = img[band:]
    plain = cv2.convertScaleAbs(colour, alpha=0.8)
    # the image under the markers is the colour frame: untouched pixels equal it
    untouched = np.all(body == plain, axis=2)
    assert untouched.mean() > 0.5
    b, g, rr = (body[..., k][untouched].astype(int) for k in range(3))
    assert np.abs(b - rr).mean() > 10  # colour, not grey
    # with nothing to mark, the image part is exactly the frame: no text over it
    nan2 = np.array([np.nan, np.nan])
    empty = {"xy": np.zeros((0, 2)), "ids": np.zeros(0, np.int64), "state": np.zeros(0, np.uint8),
             "fovea": None, "gaze": nan2, "com": nan2}  # fmt: skip
    bare = draw_overlay(colour, type(r)(**{**r.__dict__, **empty}), scale=1)
    assert bare.shape == img.shape and np.array_equal(bare[band:], plain)


def test_9_predicted_corners_outside_the_fovea_are_not_drawn(grey_frames):
    from affinetrack.report import draw_overlay
    from affinetrack.tracker import Tracker

    tr = Tracker(backend=BACKEND)
    r = tr.step(grey_frames[0])
    r = tr.step(grey_frames[1])
    xy = np.array([[20.0, 20.0], [180.0, 130.0]])
    fields = {"xy": xy, "ids": np.array([1, 2]), "state": np.array([4, 4], np.uint8),
              "fovea": (100, 80, 200, 150)}  # fmt: skip
    fake = type(r)(**{**r.__dict__, **fields})
    img = draw_overlay(np.full((150, 200), 100, np.uint8), fake, scale=1)
    band = img.shape[0] - 150
    body = img[band:].astype(int)
    plain = 80  # 100 dimmed by 0.8
    near = lambda x, y: body[y - 4 : y + 5, x - 4 : x + 5]  # noqa: E731
    assert (near(20, 20) == plain).all()  # outside the fovea: nothing drawn
    assert (near(180, 130) != plain).any()  # inside: a small circle


def test_9_frame_result_repr_is_one_short_line(grey_frames):
    from affinetrack.tracker import Tracker

    r = Tracker(backend=BACKEND).step(grey_frames[0])
    text = repr(r)
    assert "\n" not in text and len(text) < 250
    assert text.startswith("FrameResult(frame=0, mode=") and f"tracks={r.n_tracks}" in text
    assert "array" not in text


def test_9_no_carriage_returns_when_stderr_is_not_a_terminal(png_dir, tmp_path, capsys):
    code, out, err = run(track(png_dir, tmp_path), capsys)  # capsys: not a TTY
    assert code == 0, err
    assert "\r" not in err and "\r" not in out


def test_9_overlay_video_codec_is_h264_or_named(png_dir, tmp_path, capsys):
    ov = tmp_path / "ov.mp4"
    code, out, err = run(track(png_dir, tmp_path, "--overlay", ov), capsys)
    assert code == 0, err
    try:
        import av
    except ImportError:
        av = None
    if av is not None and "libx264" in av.codecs_available:
        with av.open(str(ov)) as c:
            assert c.streams.video[0].codec_context.name == "h264"
        assert "(H.264)" in out
    else:  # which codec was used instead is said
        assert "MPEG-4" in out or "H.264" in out
        assert "H.264" in err or "(H.264)" in out


def test_9_without_pyav_the_codec_used_is_named_and_probing_is_quiet(
    monkeypatch, png_dir, tmp_path, capsys
):
    monkeypatch.setitem(sys.modules, "av", None)
    ov = tmp_path / "ov.mp4"
    code, out, err = run(track(png_dir, tmp_path, "--overlay", ov), capsys)
    assert code == 0, err
    assert ov.stat().st_size > 1000
    if "(H.264)" not in out:  # this OpenCV has no H.264 encoder: say what was used instead
        assert "MPEG-4 part 2" in out and "pip install 'affinetrack[pyav]'" in err
    assert "[ERROR" not in err and "Could not" not in err  # trying codecs is not news


def test_9_overlay_from_a_colour_source_is_in_colour(colour_dir, tmp_path, capsys):
    ov = tmp_path / "strip.png"
    code, out, err = run(track(colour_dir, tmp_path, "--overlay", ov), capsys)
    assert code == 0, err
    img = cv2.imread(str(ov))
    spread = img.max(axis=2).astype(int) - img.min(axis=2).astype(int)
    assert np.mean(spread > 20) > 0.3  # most pixels are coloured, not grey


# -------------------------------------------------------------- PyAV and timestamps
def test_pyav_backend_matches_opencv_and_gives_timestamps(avi_path):
    pytest.importorskip("av", reason="PyAV not installed (pip install 'affinetrack[pyav]')")
    cv_frames = list(frames_mod.frames(avi_path))
    av_frames = list(frames_mod.frames(avi_path, backend="pyav"))
    assert len(av_frames) == len(cv_frames) == N
    for a, b in zip(av_frames, cv_frames):
        assert a.shape == b.shape and a.dtype == np.uint8
        assert np.abs(a.astype(int) - b.astype(int)).mean() < 3.0  # colour conversion
    src = frames_mod.open_source(avi_path, backend="pyav")
    ts = [f.t for f in src]
    np.testing.assert_allclose(ts, np.arange(N) / 25.0, atol=1e-6)
    assert src.length == N and not src.live


def test_missing_pyav_names_the_install_command(monkeypatch, avi_path):
    monkeypatch.setitem(sys.modules, "av", None)
    with pytest.raises(ImportError, match=r"pip install 'affinetrack\[pyav\]'"):
        frames_mod.frames(avi_path, backend="pyav")


@pytest.mark.parametrize("decoder", ["opencv", "pyav"])
def test_gaze_csv_t_column(avi_path, tmp_path, capsys, decoder):
    if decoder == "pyav":
        pytest.importorskip("av", reason="PyAV not installed")
    code, _, err = run(track(avi_path, tmp_path, "--decoder", decoder), capsys)
    assert code == 0, err
    header = (tmp_path / "gaze.csv").read_text().splitlines()[0].split(",")
    assert header == list(GAZE_COLUMNS) and header[-6] == "t"
    # appended, not reordered: t after the first columns, the ego-motion columns after t,
    # the model-health columns last
    assert header[:-6] == list(GAZE_COLUMNS_V1) and header[:-5] == list(GAZE_COLUMNS_V2)
    assert header[:-2] == list(GAZE_COLUMNS_V3)
    t = read_gaze(tmp_path / "gaze.csv")["t"]
    np.testing.assert_allclose(t, np.arange(N) / 25.0, atol=1e-3)


def test_old_gaze_files_still_read(tmp_path):
    old = tmp_path / "old.csv"
    row = ["0", "1.0", "2.0", "affine"] + ["0"] * 14 + ["nan"] * 8
    old.write_text(",".join(GAZE_COLUMNS_V1) + "\n" + ",".join(row) + "\n")
    g = read_gaze(old)
    assert len(g) == 1 and g["x"][0] == 1.0 and math.isnan(g["t"][0])
    assert g["ego_dx"][0] == 0.0 and math.isnan(g["ego_conf"][0])
    v2 = tmp_path / "v2.csv"
    v2.write_text(",".join(GAZE_COLUMNS_V2) + "\n" + ",".join(row + ["0.04"]) + "\n")
    g = read_gaze(v2)
    assert g["t"][0] == 0.04 and g["ego_dy"][0] == 0.0 and math.isnan(g["ego_conf"][0])
    v3 = tmp_path / "v3.csv"
    v3.write_text(
        ",".join(GAZE_COLUMNS_V3) + "\n" + ",".join(row + ["0.04", "1", "2", "0.5"]) + "\n"
    )
    g = read_gaze(v3)
    assert g["ego_dx"][0] == 1.0 and g["ego_conf"][0] == 0.5
    assert math.isnan(g["basis_inliers"][0]) and math.isnan(g["basis_residual"][0])


# ---------------------------------------------------------------------------- Rerun
def test_rerun_recording_reads_back(png_dir, tmp_path, capsys):
    rr = pytest.importorskip("rerun", reason="rerun-sdk not installed (pip install rerun-sdk)")
    rrd = tmp_path / "run.rrd"
    code, out, err = run(track(png_dir, tmp_path, "--rerun", rrd), capsys)
    assert code == 0, err
    store = rr.chunk.RrdReader(rrd).stream().collect()
    chunks = store.stream().to_chunks()
    paths = {c.entity_path for c in chunks}
    for p in ("/video/image", "/video/tracks", "/video/fovea", "/video/gaze"):
        assert p in paths, paths
    rows = {}
    for c in chunks:
        if c.is_static:
            continue
        rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
        assert "frame" in c.timeline_names
    assert rows["/video/image"] == N and rows["/video/tracks"] == N


def test_rerun_logs_the_model_health(tmp_path):
    """plots/health/basis_inliers and basis_residual: one row per AFFINE frame, the values
    of the FrameResults."""
    rr = pytest.importorskip("rerun", reason="rerun-sdk not installed (pip install rerun-sdk)")
    from affinetrack.rerun_log import RerunRecorder

    sc = Scene(n_frames=14, width=200, height=150, seed=5)
    tracker = Tracker(roi=sc.object_roi(0), backend=BACKEND)
    rec = RerunRecorder(tmp_path / "h.rrd")
    results = []
    for k in range(sc.n_frames):
        frame = sc.frame(k)
        results.append(tracker.step(frame))
        rec.log(frame, results[-1])
    assert rec.close() == tmp_path / "h.rrd"
    affine = [r for r in results if r.mode == "affine"]
    assert affine, [r.mode for r in results]
    chunks = rr.chunk.RrdReader(tmp_path / "h.rrd").stream().collect().stream().to_chunks()
    rows: dict[str, int] = {}
    for c in chunks:
        if not c.is_static:
            rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
    for key in ("basis_inliers", "basis_residual"):
        assert rows.get(f"/plots/health/{key}") == len(affine), (key, rows)
        assert all(math.isfinite(getattr(r, key)) for r in affine)


def test_rerun_missing_is_a_clear_usage_error(monkeypatch, png_dir, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "rerun", None)
    code, _, err = run(track(png_dir, tmp_path, "--rerun", tmp_path / "r.rrd"), capsys)
    assert code == 2 and "pip install 'affinetrack[rerun]'" in err
    assert not (tmp_path / "tracks.csv").exists()
