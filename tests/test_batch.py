"""Tests of `affinetrack batch` (affinetrack.batch): many sources on a local process pool,
in-process, or on Ray; equal to `affinetrack track` byte for byte; failures isolated;
killed workers and Ctrl-C leave nothing that looks finished; reruns resume."""

from __future__ import annotations

import importlib
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from affinetrack import batch
from affinetrack.cli import main
from affinetrack.io_csv import read_gaze, read_tracks
from affinetrack.synthetic import Scene

from .conftest import DATA

try:
    importlib.import_module("affinetrack._core")
    BACKEND = "rust"
except ImportError:
    BACKEND = "reference"

PEPSI = DATA / "pepsi_can" / "images"  # 11 frames of 201x201 (tests/conftest.py)
SEEDS = (1, 2, 3)
N_FRAMES = 8
ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- fixtures
def _write_pngs(folder: Path, scene: Scene) -> Path:
    folder.mkdir(parents=True)
    for k in range(scene.n_frames):
        assert cv2.imwrite(str(folder / f"f{k:03d}.png"), scene.frame(k))
    return folder


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> dict[str, Path]:
    """Three synthetic PNG folders (seeds 1-3), an MJPG video, and pepsi_can when present;
    keyed by the name batch gives each."""
    root = tmp_path_factory.mktemp("sources")
    out: dict[str, Path] = {}
    for seed in SEEDS:
        scene = Scene(n_frames=N_FRAMES, width=200, height=150, seed=seed)
        out[f"scene{seed}"] = _write_pngs(root / f"scene{seed}", scene)
    scene = Scene(n_frames=N_FRAMES, width=200, height=150, seed=4)
    video = root / "clip.avi"
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (200, 150), False)
    if vw.isOpened():
        for k in range(N_FRAMES):
            vw.write(scene.frame(k))
        vw.release()
        out["clip"] = video
    if PEPSI.is_dir():
        out["images"] = PEPSI  # a real sequence, read in place
    return out


def _track(source: Path, out: Path, *extra: str) -> tuple[int, bytes, bytes]:
    """`affinetrack track` on one source: (exit code, tracks.csv bytes, gaze.csv bytes)."""
    out.mkdir(parents=True, exist_ok=True)
    code = main(
        ["track", str(source), "--tracks", str(out / "tracks.csv"), "--gaze",
         str(out / "gaze.csv"), "--backend", BACKEND, "--quiet", "--force", *extra]
    )  # fmt: skip
    return code, (out / "tracks.csv").read_bytes(), (out / "gaze.csv").read_bytes()


@pytest.fixture(scope="module")
def reference(data, tmp_path_factory) -> dict[str, tuple[bytes, bytes]]:
    """The sequential `affinetrack track` runs, one per source, default options."""
    root = tmp_path_factory.mktemp("track")
    refs = {}
    for name, source in data.items():
        code, tracks, gaze = _track(source, root / name)
        assert code == 0
        refs[name] = (tracks, gaze)
    return refs


def _batch(*argv: object) -> int:
    return main(["batch", *[str(a) for a in argv], "--backend", BACKEND])


def _rows(out: Path) -> dict[str, dict[str, str]]:
    return {row["name"]: row for row in batch.read_summary(out)}


def _assert_same_as_track(out: Path, refs: dict[str, tuple[bytes, bytes]]) -> None:
    for name, (tracks, gaze) in refs.items():
        assert (out / name / "tracks.csv").read_bytes() == tracks, name
        assert (out / name / "gaze.csv").read_bytes() == gaze, name


def _leftovers(out: Path) -> list[str]:
    return sorted(p.name for p in out.iterdir() if p.name.endswith((".partial", ".old")))


def _kill_victim(name: str, frame: int) -> None:
    """Test hook, run in the worker after each frame: the source named 'victim' kills
    its worker process outright at frame 2."""
    if name == "victim" and frame == 2:
        os.kill(os.getpid(), signal.SIGKILL)


# --------------------------------------------------------------------------- the pool
def test_pool_equals_track_byte_for_byte(data, reference, tmp_path, capsys):
    out = tmp_path / "out"
    code = _batch(*data.values(), "--out", out, "--workers", "2")
    cap = capsys.readouterr()
    assert code == 0, cap.err
    _assert_same_as_track(out, reference)
    rows = _rows(out)
    assert list(rows) == list(data)  # one row per source, in the order given
    assert tuple(batch.read_summary(out)[0]) == batch.SUMMARY_COLUMNS
    for name, row in rows.items():
        gaze = read_gaze(out / name / "gaze.csv")
        summary = json.loads((out / name / "summary.json").read_text())
        assert row["status"] == summary["status"] == "ok"
        assert row["source"] == summary["source"] == str(data[name])
        assert int(row["frames"]) == summary["frames"] == len(gaze) == len(set(gaze["frame"]))
        assert float(row["mean_matched"]) == pytest.approx(gaze["n_matched"].mean(), abs=0.005)
        assert summary["counts"]["forced"] == int(gaze["n_forced"].sum())
        assert summary["options"]["method"] == "affine" and summary["engine"] == "pool"
        assert float(row["fps"]) == pytest.approx(summary["frames"] / summary["seconds"], 0.01)
    assert f"{len(data)} sources: {len(data)} tracked" in cap.out


def test_workers_1_in_process_with_options_equals_track(data, tmp_path, capsys):
    opts = ["--method", "kalman", "--roi", "30,20,170,130", "--max-frames", "5",
            "--ego-motion", "auto", "--config", "max_corners=120",
            "min_correlation=0.85"]  # fmt: skip
    sources = {k: data[k] for k in ("scene1", "scene2")}
    out = tmp_path / "out"
    assert _batch(*sources.values(), "--out", out, "--workers", "1", *opts) == 0
    for name, source in sources.items():
        code, tracks, gaze = _track(source, tmp_path / "track" / name, *opts)
        assert code == 0
        assert (out / name / "tracks.csv").read_bytes() == tracks
        assert (out / name / "gaze.csv").read_bytes() == gaze
        summary = json.loads((out / name / "summary.json").read_text())
        assert summary["frames"] == 5 and summary["engine"] == "in-process"
        assert summary["options"] == {
            "method": "kalman", "roi": [30.0, 20.0, 170.0, 130.0], "max_frames": 5,
            "config": {"max_corners": 120, "min_correlation": 0.85}, "decoder": "opencv",
            "backend": BACKEND, "ego_motion": "auto",
        }  # fmt: skip
    # the options really reached the tracker
    gaze = read_gaze(out / "scene1" / "gaze.csv")
    assert gaze["mode"].tolist() == ["kalman"] * 5
    assert np.isfinite(gaze["ego_conf"][1:]).all()  # estimated (nan without --ego-motion)


# --------------------------------------------------------------------------- failures
def test_corrupt_sources_fail_with_their_error_and_the_others_finish(
    data, reference, tmp_path, capsys
):
    bad = tmp_path / "bad"
    shutil.copytree(data["scene1"], bad)
    (bad / "f004.png").write_bytes((bad / "f004.png").read_bytes()[:200])  # truncated
    garbage = tmp_path / "garbage.avi"
    garbage.write_bytes(np.random.default_rng(0).integers(0, 256, 30000, np.uint8).tobytes())
    good = {k: data[k] for k in ("scene2", "scene3")}
    out = tmp_path / "out"
    code = _batch(good["scene2"], bad, garbage, good["scene3"], "--out", out, "-j", "2")
    err = capsys.readouterr().err
    assert code == 1
    rows = _rows(out)
    assert [rows[n]["status"] for n in ("scene2", "bad", "garbage", "scene3")] == [
        "ok", "failed", "failed", "ok"
    ]  # fmt: skip
    assert "stopped at frame 4" in rows["bad"]["error"] and "f004.png" in rows["bad"]["error"]
    assert "garbage.avi" in rows["garbage"]["error"]
    assert f"error: bad: {rows['bad']['error']}" in err
    assert "Traceback" not in err
    _assert_same_as_track(out, {k: reference[k] for k in good})
    # what the bad folder had before the bad frame is kept, exactly as track keeps it
    code, tracks, gaze = _track(bad, tmp_path / "track_bad")
    assert code == 1 and (out / "bad" / "tracks.csv").read_bytes() == tracks
    assert (out / "bad" / "gaze.csv").read_bytes() == gaze
    assert json.loads((out / "bad" / "summary.json").read_text())["frames"] == 4
    # a rerun skips the finished sources and tries the failed ones again
    ran: list[str] = []
    res = batch.run(
        [good["scene2"], bad, garbage, good["scene3"]], out, workers=1, backend=BACKEND,
        progress=False, _hook=lambda name, frame: ran.append(name),
    )  # fmt: skip
    assert [r.status for r in res] == ["skipped", "failed", "failed", "skipped"]
    assert set(ran) == {"bad"}


def test_killed_worker_leaves_nothing_finished_and_a_rerun_redoes_only_it(
    data, reference, tmp_path
):
    victim = tmp_path / "victim"
    shutil.copytree(data["scene3"], victim)
    sources = [data["scene1"], victim, data["scene2"]]
    out = tmp_path / "out"
    res = batch.run(sources, out, workers=2, backend=BACKEND, progress=False, _hook=_kill_victim)
    by = {r.name: r for r in res}
    assert by["victim"].status == "failed" and "SIGKILL" in by["victim"].error
    assert by["scene1"].status == by["scene2"].status == "ok"
    assert not (out / "victim").exists() and _leftovers(out) == []
    assert _rows(out)["victim"]["status"] == "failed"
    _assert_same_as_track(out, {k: reference[k] for k in ("scene1", "scene2")})
    before = {k: (out / k / "summary.json").read_bytes() for k in ("scene1", "scene2")}

    ran: list[str] = []
    res = batch.run(
        sources, out, workers=1, backend=BACKEND, progress=False,
        _hook=lambda name, frame: ran.append(name),
    )  # fmt: skip
    assert [r.status for r in res] == ["skipped", "ok", "skipped"]
    assert set(ran) == {"victim"}
    assert (out / "victim" / "tracks.csv").read_bytes() == reference["scene3"][0]
    assert all((out / k / "summary.json").read_bytes() == v for k, v in before.items())


def test_pool_from_a_script_on_stdin_without_a_main_guard(data, tmp_path):
    """The workers do not run the caller's __main__ again (spawn would, and fail for
    `python -` or recurse for a script without `if __name__ == "__main__"`)."""
    script = (
        "from affinetrack import batch\n"
        f"res = batch.run([{str(data['scene1'])!r}, {str(data['scene2'])!r}], "
        f"{str(tmp_path / 'out')!r}, workers=2, progress=False, backend={BACKEND!r})\n"
        "print(' '.join(r.status + ':' + r.summary.get('engine', '?') for r in res))\n"
    )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    p = subprocess.run(
        [sys.executable, "-"], input=script, capture_output=True, text=True, env=env, timeout=60
    )
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["ok:pool", "ok:pool"] and "Traceback" not in p.stderr


def test_a_killed_job_never_looks_finished(data, tmp_path):
    """What a job killed at any point leaves: a .partial folder (or a .old one), never
    an OUT/NAME without summary.json; the next run clears them and redoes the source."""
    out = tmp_path / "out"
    res = batch.run([data["scene1"]], out, workers=1, backend=BACKEND, progress=False)
    assert res[0].status == "ok"
    (out / ".scene1.partial").mkdir()
    (out / ".scene1.partial" / "tracks.csv").write_text("frame,id\n")
    (out / ".scene1.old").mkdir()
    (out / "summary.json.partial").write_text("not ours")  # not a leftover of ours
    res = batch.run([data["scene1"]], out, workers=1, backend=BACKEND, progress=False)
    assert res[0].status == "skipped" and _leftovers(out) == ["summary.json.partial"]
    # a folder without summary.json is not a result: an error, unless --force
    shutil.rmtree(out / "scene1")
    (out / "scene1").mkdir()
    (out / "scene1" / "tracks.csv").write_text("half")
    with pytest.raises(batch.BatchError, match="not a finished batch result"):
        batch.run([data["scene1"]], out, workers=1, backend=BACKEND, progress=False)
    res = batch.run([data["scene1"]], out, workers=1, backend=BACKEND, progress=False, resume=False)
    assert res[0].status == "ok" and (out / "scene1" / "summary.json").exists()


# --------------------------------------------------------------------------- resume
def test_interrupt_in_process_keeps_finished_and_resume_does_only_the_missing(
    data, reference, tmp_path
):
    names = ["scene1", "scene2", "scene3"]
    out = tmp_path / "out"

    def ctrl_c(name: str, frame: int) -> None:
        if name == "scene2" and frame == 3:
            raise KeyboardInterrupt

    with pytest.raises(batch.BatchInterrupted) as info:
        batch.run([data[n] for n in names], out, workers=1, backend=BACKEND,
                  progress=False, _hook=ctrl_c)  # fmt: skip
    assert [(r.name, r.status, r.interrupted) for r in info.value.results] == [
        ("scene1", "ok", False), ("scene2", "failed", True), ("scene3", "failed", True)
    ]  # fmt: skip
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == [
        "scene1", "summary.csv"
    ]  # fmt: skip
    ran: list[str] = []
    res = batch.run([data[n] for n in names], out, workers=1, backend=BACKEND,
                    progress=False, _hook=lambda name, frame: ran.append(name))  # fmt: skip
    assert [r.status for r in res] == ["skipped", "ok", "ok"]
    assert sorted(set(ran)) == ["scene2", "scene3"]
    _assert_same_as_track(out, {n: reference[n] for n in names})


def test_ctrl_c_at_the_terminal_stops_the_pool_and_a_rerun_does_the_rest(tmp_path):
    """SIGINT to the whole process group (what Ctrl-C in a terminal does) while a pool
    runs: exit 130, one line, no traceback from the workers; finished sources kept. The
    child starts with SIGINT at its default, as a terminal's foreground job has it: run as
    a background job (`cmd &` in a script) the suite inherits SIGINT ignored, Python then
    leaves it ignored, and the batch would run to the end and exit 0."""
    scene = Scene(n_frames=60, width=200, height=150, seed=7)
    long = _write_pngs(tmp_path / "long0", scene)
    for k in range(1, 5):
        shutil.copytree(long, tmp_path / f"long{k}")
    listing = tmp_path / "list.txt"
    listing.write_text("".join(f"long{k}\n" for k in range(5)))
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    p = subprocess.Popen(
        [sys.executable, "-m", "affinetrack", "batch", str(listing), "--out", str(out),
         "--workers", "2", "--backend", BACKEND],
        stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while not list(out.glob("long*/summary.json")) and time.monotonic() < deadline:
        time.sleep(0.005)
    os.killpg(p.pid, signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert "interrupted:" in err.splitlines()[-1]
    finished = sorted(d.name for d in out.glob("long*") if (d / "summary.json").exists())
    assert 1 <= len(finished) < 5
    assert sorted(d.name for d in out.glob("long*")) == finished and _leftovers(out) == []
    rows = _rows(out)
    assert {n for n, r in rows.items() if r["status"] == "ok"} == set(finished)
    ran: list[str] = []
    res = batch.run(listing, out, workers=1, backend=BACKEND, progress=False,
                    _hook=lambda name, frame: ran.append(name))  # fmt: skip
    assert {r.name for r in res if r.status == "skipped"} == set(finished)
    assert sorted(set(ran)) == sorted({f"long{k}" for k in range(5)} - set(finished))
    assert all(r.status in ("ok", "skipped") for r in res)


def test_other_options_on_a_rerun_are_an_error_unless_force(data, tmp_path, capsys):
    out = tmp_path / "out"
    assert _batch(data["scene1"], "--out", out, "-j", "1", "-q") == 0
    capsys.readouterr()
    assert _batch(data["scene1"], "--out", out, "-j", "1", "--method", "kalman") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "other options" in err and "--force" in err
    assert 'method "affine" then, "kalman" now' in err
    assert _batch(data["scene1"], "--out", out, "-j", "1", "--method", "kalman", "-f") == 0
    code, tracks, _ = _track(data["scene1"], tmp_path / "track", "--method", "kalman")
    assert code == 0 and (out / "scene1" / "tracks.csv").read_bytes() == tracks
    assert _rows(out)["scene1"]["status"] == "ok"


# --------------------------------------------------------------------------- sources
def test_list_file_comments_relative_paths_and_unique_names(data, tmp_path, monkeypatch):
    for parent in ("a", "b"):
        shutil.copytree(data["scene1"], tmp_path / "lists" / parent / "images")
    listing = tmp_path / "lists" / "videos.txt"
    listing.write_text(
        f"# my sequences\n\n  a/images  \nb/images\n# b/images again:\nb/images\n{data['scene2']}\n"
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # relative to the list file, not to the cwd
    paths = batch.expand_sources([listing])
    lists = tmp_path / "lists"
    assert paths == [str(lists / "a/images"), str(lists / "b/images"), str(lists / "b/images"),
                     str(data["scene2"])]  # fmt: skip
    names = batch.source_names(paths)
    assert names == ["a-images", "b-images", "b-images-2", "scene2"]
    assert batch.source_names(list(paths)) == names  # stable
    assert batch.source_names([paths[1], paths[0]]) == ["b-images", "a-images"]
    res = batch.run(listing, tmp_path / "out", workers=1, backend=BACKEND, progress=False)
    assert [r.name for r in res] == names and all(r.status == "ok" for r in res)
    assert [r.folder for r in res] == [tmp_path / "out" / n for n in names]


def test_names_of_files_with_one_stem(tmp_path):
    for sub in ("x", "y"):
        (tmp_path / sub).mkdir()
        (tmp_path / sub / "clip.avi").write_bytes(b"")
    (tmp_path / "x" / "clip.mp4").write_bytes(b"")
    paths = [str(tmp_path / "x/clip.avi"), str(tmp_path / "x/clip.mp4"),
             str(tmp_path / "y/clip.avi"), str(tmp_path / "summary.csv")]  # fmt: skip
    (tmp_path / "summary.csv").mkdir()
    assert batch.source_names(paths) == ["x-clip.avi", "clip.mp4", "y-clip.avi", "summary.csv-2"]


@pytest.mark.parametrize(
    "argv, words",
    [
        (["nothere", "--out", "{out}"], "no such file or folder: 'nothere'"),
        (["{empty}", "--out", "{out}"], "names no sources"),
        (["{src}", "--out", "{file}"], "exists and is not a folder"),
        (["{src}", "--out", "{out}", "--workers", "0"], "--workers/-j: must be >= 1"),
        (["0", "--out", "{out}"], "is a camera"),
        (["--out", "{out}"], "at least one SOURCE"),
        (["{src}", "--out", "{out}", "-c", "max_corners=-3"], "max_corners"),
        (["{src}", "--out", "{out}", "--roi", "1,2,3"], "bad --roi"),
        (["{src}", "--out", "{out}", "--ray", "--task-memory", "lots"], "--task-memory"),
        (["{nested}", "--out", "{out}"], "lists do not nest"),
        (["{noimages}", "--out", "{out}"], "no image files"),
    ],
)
def test_bad_input_is_one_line_exit_2(data, tmp_path, capsys, argv, words):
    (tmp_path / "empty.txt").write_text("# nothing here\n\n")
    (tmp_path / "nested.txt").write_text("empty.txt\n")
    (tmp_path / "afile").write_text("")
    (tmp_path / "noimages").mkdir()
    fill = {"out": tmp_path / "out", "empty": tmp_path / "empty.txt", "src": data["scene1"],
            "file": tmp_path / "afile", "nested": tmp_path / "nested.txt",
            "noimages": tmp_path / "noimages"}  # fmt: skip
    assert _batch(*[a.format(**fill) for a in argv]) == 2
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    assert last.startswith("affinetrack: error: ") and words in last, err
    assert "Traceback" not in err
    assert not (tmp_path / "out").exists()  # nothing written


def test_progress_bar_on_a_terminal_and_quiet(data, tmp_path, capsys, monkeypatch):
    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    buf = Tty()
    monkeypatch.setattr(sys, "stderr", buf)
    assert _batch(data["scene1"], data["scene2"], "--out", tmp_path / "o1", "-j", "1") == 0
    text = buf.getvalue()
    assert "2/2" in text and "frames/s" in text and "source" in text
    assert "2 sources: 2 tracked" in capsys.readouterr().out
    buf.seek(0)
    buf.truncate()
    assert _batch(data["scene1"], "--out", tmp_path / "o2", "-j", "1", "-q") == 0
    assert capsys.readouterr().out == "" and buf.getvalue() == ""


# --------------------------------------------------------------------------- Ray
def test_missing_ray_is_a_clear_usage_error(data, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    assert _batch(data["scene1"], "--out", tmp_path / "out", "--ray") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'affinetrack[ray]'" in err
    assert not (tmp_path / "out").exists()
    with pytest.raises(ImportError, match=r"affinetrack\[ray\]"):
        batch.run([data["scene1"]], tmp_path / "out", engine="ray")


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray with 2 CPUs for this module. Ray is in CI's extras (.ci/run): there a
    missing Ray is a failure, elsewhere a skip naming the install command."""
    try:
        ray = importlib.import_module("ray")
    except ImportError:
        if os.environ.get("CI"):
            pytest.fail(f"CI is set but Ray is not installed ({batch.RAY_INSTALL})")
        pytest.skip(f"Ray is not installed: {batch.RAY_INSTALL}")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_ray_equals_track_and_isolates_failures(local_ray, data, reference, tmp_path):
    garbage = tmp_path / "garbage.avi"
    garbage.write_bytes(b"\x00not a video" * 1000)
    victim = tmp_path / "victim"
    shutil.copytree(data["scene1"], victim)

    def kill_victim(name: str, frame: int) -> None:  # pickled by value into the task
        if name == "victim" and frame == 2:
            os.kill(os.getpid(), signal.SIGKILL)

    out = tmp_path / "out"
    res = batch.run(
        [*data.values(), garbage, victim], out, engine="ray", backend=BACKEND,
        progress=False, _hook=kill_victim,
    )  # fmt: skip
    by = {r.name: r for r in res}
    assert all(by[n].status == "ok" for n in data)
    assert by["garbage"].status == "failed" and "garbage.avi" in by["garbage"].error
    assert by["victim"].status == "failed" and "Ray task failed" in by["victim"].error
    assert not (out / "victim").exists() and _leftovers(out) == []
    _assert_same_as_track(out, reference)
    assert json.loads((out / "scene1" / "summary.json").read_text())["engine"] == "ray"
    assert local_ray.is_initialized()  # a Ray it did not start is left running
    # the CLI on the same Ray: the victim is redone, the rest skipped
    # (`--ray` before a source: the source is not taken for an address)
    code = _batch("--ray", *data.values(), garbage, victim, "--out", out, "-q")
    assert code == 1
    rows = _rows(out)
    assert rows["victim"]["status"] == "ok" and rows["garbage"]["status"] == "failed"
    assert all(rows[n]["status"] == "skipped" for n in data)
    assert (out / "victim" / "tracks.csv").read_bytes() == reference["scene1"][0]
    assert len(read_tracks(out / "victim" / "tracks.csv")) > 0


def test_docs_name_every_summary_column_and_flag():
    text = (ROOT / "python" / "affinetrack" / "docs" / "cli.md").read_text(encoding="utf-8")
    section = text[text.index("## `affinetrack batch`") :]
    for column in batch.SUMMARY_COLUMNS:
        assert f"`{column}`" in section
    parser_flags = ["--out", "--workers", "--ray", "--task-memory", "--roi", "--method",
                    "--max-frames", "--decoder", "--config", "--ego-motion", "--force",
                    "--quiet"]  # fmt: skip
    for flag in parser_flags:
        assert f"`{flag}" in section, flag


def test_summary_csv_quotes_errors_with_commas(tmp_path):
    r = batch.SourceResult("a", "/x/a", "failed", error='bad, "quoted"\nframe')
    batch.write_summary_csv(tmp_path / "summary.csv", [r])
    assert batch.read_summary(tmp_path) == [
        {"name": "a", "source": "/x/a", "status": "failed", "frames": "0", "seconds": "",
         "fps": "", "mean_matched": "", "error": 'bad, "quoted" frame'}
    ]  # fmt: skip
