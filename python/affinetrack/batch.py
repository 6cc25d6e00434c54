"""Many streams: track a list of sources, one job per source, on a local process pool or
on Ray, into one output folder (``affinetrack batch``).

``run(sources, out)`` tracks every source the way ``affinetrack track`` does (the same
`cli._start_stream` / `cli._track_frames` machinery, so ``tracks.csv`` and ``gaze.csv``
have the same bytes) and writes, for a source named NAME::

    OUT/NAME/tracks.csv      per corner per frame (docs/cli.md)
    OUT/NAME/gaze.csv        per frame
    OUT/NAME/summary.json    frames, seconds, fps, counts, status, error, the options used
    OUT/summary.csv          one row per source: SUMMARY_COLUMNS

Each job writes into ``OUT/.NAME.partial/``, ``summary.json`` last, and renames that
folder to ``OUT/NAME`` when it is complete: a folder ``OUT/NAME`` always holds a complete
set of files with its ``summary.json``, and a job that was killed leaves only a
``.partial`` folder (removed by the next run, which redoes that source). A rerun with the
same options skips every source whose ``summary.json`` says ``ok``; failed sources are
tried again; a source finished before with other options is an error (`BatchError`)
unless ``resume=False`` (the command line's ``--force``), which redoes everything.

Engines: ``engine="local"`` runs ``workers`` worker processes (default ``os.cpu_count()``;
``workers=1`` runs the jobs one after the other in this process); ``engine="ray"`` runs
each job as a Ray task (``pip install 'affinetrack[ray]'``) in the Ray already initialised,
or a local one it starts, or the cluster at ``ray_address``. With a cluster, OUT and the
sources must be reachable under the same paths on every node (a shared file system).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import logging
import math
import multiprocessing
import multiprocessing.connection
import os
import re
import shutil
import signal
import socket
import sys
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any
from urllib.parse import urlparse

from affinetrack.errors import AffineTrackError

__all__ = [
    "DEFAULT_TASK_MEMORY",
    "ENGINES",
    "RAY_INSTALL",
    "SUMMARY_COLUMNS",
    "BatchError",
    "BatchInterrupted",
    "SourceResult",
    "expand_sources",
    "parse_size",
    "read_summary",
    "run",
    "source_names",
]

ENGINES = ("local", "ray")
#: Columns of OUT/summary.csv, in order.
SUMMARY_COLUMNS = ("name", "source", "status", "frames", "seconds", "fps", "mean_matched", "error")
#: Memory a Ray task declares by default (bytes): a tracker on a 1080p video stays well
#: under it (about 60 MB for 512x480 frames, plus the worker process itself).
DEFAULT_TASK_MEMORY = 512 * 2**20
RAY_INSTALL = "pip install 'affinetrack[ray]'"
#: Format version of summary.json.
SUMMARY_VERSION = 1

OK, FAILED, SKIPPED = "ok", "failed", "skipped"
_INTERRUPTED = "interrupted"  # a job's own status, reported as failed
_LOCK_NAME = ".affinetrack-batch.lock"
_RESERVED = {"summary.csv", _LOCK_NAME}
_GLOB_CHARS = re.compile(r"[*?\[]")
_URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")
_UNSAFE = re.compile(r"[^\w.+-]+")
_PROGRESS_EVERY = 0.5  # s between a worker's frame-count messages


class BatchError(AffineTrackError, ValueError):
    """A problem with the sources, the options or the output folder, found before any
    source is tracked (the command line's exit code 2); the message is one line."""


class BatchInterrupted(KeyboardInterrupt):
    """Ctrl-C during `run`: every source finished before it is kept (and in summary.csv);
    `results` holds one `SourceResult` per source (the unfinished ones failed,
    ``error`` starting with "interrupted")."""

    def __init__(self, results: list[SourceResult]) -> None:
        super().__init__("interrupted")
        self.results = results


@dataclass
class SourceResult:
    """What became of one source.

    name: its folder under OUT; source: the path (absolute) or URL tracked; status:
    ``ok`` (tracked to its end in this run), ``failed`` (error says why; frames before a
    mid-way failure are in its files), ``skipped`` (finished before with the same
    options; the numbers are that run's); frames, seconds (wall time of the job), fps
    (frames / seconds), mean_matched (Kalman-matched corners per frame); folder:
    OUT/NAME (None when nothing was kept); summary: the contents of its summary.json."""

    name: str
    source: str
    status: str
    frames: int = 0
    seconds: float = math.nan
    fps: float = math.nan
    mean_matched: float = math.nan
    error: str | None = None
    folder: Path | None = None
    summary: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def interrupted(self) -> bool:
        """Failed only because the batch was interrupted (Ctrl-C)."""
        return self.status == FAILED and (self.error or "").startswith(_INTERRUPTED)


@dataclass(frozen=True)
class _Job:
    """One source to track (sent to a worker process or a Ray task)."""

    index: int
    name: str
    source: str
    out: str
    options: dict[str, Any]
    engine: str
    run: str  # id of the batch run, stored in summary.json


# --------------------------------------------------------------------------- sources
def _one_line(text: Any) -> str:
    return " ".join(str(text).split())


def _is_list_file(text: str) -> bool:
    return Path(text).suffix.lower() == ".txt" and Path(text).is_file()


def _check_source(text: str, where: str) -> str:
    """One source as given (a path, glob or URL) -> what a job opens: an absolute path,
    the glob made absolute, or the URL. BatchError when it is not there or not a sequence."""
    from affinetrack.frames import list_images

    if _URL.match(text) and not text.lower().startswith("file://"):
        return text
    path = Path(os.path.expanduser(text))
    if re.fullmatch(r"\d+|/dev/video\d+", text) and not path.exists():
        raise BatchError(
            f"{where}{text!r} is a camera; batch tracks files, folders and stream URLs "
            "(track a camera with affinetrack track)"
        )
    if path.is_dir() or (_GLOB_CHARS.search(str(path)) and not path.exists()):
        try:
            list_images(path)  # has images
        except (OSError, ValueError) as exc:
            raise BatchError(f"{where}{exc}") from None
    elif path.is_file():
        if path.suffix.lower() == ".txt":
            raise BatchError(f"{where}list file {text!r} inside a list: lists do not nest")
    elif not path.exists():
        raise BatchError(f"{where}no such file or folder: {text!r}")
    return os.path.abspath(path)


def _read_list(text: str) -> list[str]:
    path = Path(text)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise BatchError(f"cannot read list file {text!r}: {exc}") from None
    folder = path.parent
    out = []
    for n, line in enumerate(lines, 1):
        item = line.strip()
        if not item or item.startswith("#"):
            continue
        if not (_URL.match(item) or os.path.isabs(os.path.expanduser(item))):
            item = str(folder / item)
        out.append(_check_source(item, f"{text} line {n}: "))
    if not out:
        raise BatchError(f"list file {text!r} names no sources (only blank lines and # comments)")
    return out


def expand_sources(sources: Sequence[str | os.PathLike[str]] | str | os.PathLike[str]) -> list[str]:
    """The sources to track, in order: each item is a video file, an image folder, a glob
    pattern of images, a stream URL, or a ``.txt`` list file naming such sources one per
    line (blank lines and lines starting with ``#`` are ignored; relative paths are
    relative to the list file's folder). Paths come back absolute. BatchError (one line,
    naming the item and, for a list, the line) for a missing path, a folder or glob
    without images, a camera, an empty list, or no sources at all."""
    if isinstance(sources, (str, os.PathLike)):
        sources = [sources]
    out: list[str] = []
    for item in sources:
        if not isinstance(item, (str, os.PathLike)):
            raise BatchError(f"a source must be a path or a URL, got {type(item).__name__}")
        text = os.fspath(item)
        if _is_list_file(text):
            out += _read_list(text)
        else:
            out.append(_check_source(text, ""))
    if not out:
        raise BatchError("no sources given")
    return out


def _clean(part: str) -> str:
    part = _UNSAFE.sub("_", part).lstrip(".")
    return part or "source"


def _candidates(source: str) -> list[str]:
    """Names for a source, least to most specific: the file stem (or folder name), then
    for a file its name with the suffix, then with more and more parent folders in front."""
    if _URL.match(source):
        url = urlparse(source)
        parts = [p for p in PurePosixPath(url.path).parts if p != "/"]
        tail = ([url.netloc] if url.netloc else []) + parts
        first = PurePosixPath(tail[-1]).stem if tail else ""
        start = 2
    else:
        p = Path(source)
        parts = list(p.parts[1:]) if p.is_absolute() else list(p.parts)
        glob_at = next((k for k, s in enumerate(parts) if _GLOB_CHARS.search(s)), None)
        tail = parts[:glob_at] if glob_at is not None else parts
        is_file = glob_at is None and p.is_file()
        first = p.stem if is_file else (tail[-1] if tail else "")
        start = 1 if is_file else 2

    def joined(k: int) -> str:
        return "-".join(_clean(s) for s in tail[len(tail) - k :])

    return [_clean(first)] + [joined(k) for k in range(start, len(tail) + 1)]


def source_names(sources: Sequence[str]) -> list[str]:
    """A folder name per source, unique (ignoring case) and the same for the same list:
    the file stem or folder name; sources whose names collide get the file suffix, then
    their parent folders in front (``pepsi_can-images``, ``cmu_hotel-images``), as many
    as it takes; a source listed twice (or two that no folder tells apart, such as
    ``seq`` and ``seq/*.png``) gets ``-2``, ``-3`` in list order."""
    cands = [_candidates(s) for s in sources]
    depth = [0] * len(sources)
    while True:
        names = [c[d] for c, d in zip(cands, depth)]
        groups: dict[str, list[int]] = {}
        for k, name in enumerate(names):
            groups.setdefault(name.lower(), []).append(k)
        grew = False
        for members in groups.values():
            if len({cands[k][-1].lower() for k in members}) < 2:
                continue  # one source (or sources no parent folder tells apart)
            for k in members:
                if depth[k] + 1 < len(cands[k]):
                    depth[k] += 1
                    grew = True
        if not grew:
            break
    taken = set(_RESERVED)
    out = []
    for name in names:
        candidate, n = name, 1
        while candidate.lower() in taken:
            n += 1
            candidate = f"{name}-{n}"
        taken.add(candidate.lower())
        out.append(candidate)
    return out


# --------------------------------------------------------------------------- options
def parse_size(text: str | int) -> int:
    """``"512M"``, ``"1.5G"``, ``"2GiB"``, ``"800MB"`` or a number of bytes -> bytes
    (K/M/G/T are powers of 1024). ValueError when malformed or not positive."""
    if isinstance(text, int) and not isinstance(text, bool):
        value = float(text)
    else:
        m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([kmgt]?)(i?b)?\s*", str(text), re.IGNORECASE)
        if not m:
            raise ValueError(f"bad size {text!r}: expected e.g. 512M, 2G or a number of bytes")
        value = float(m.group(1)) * 1024 ** " kmgt".index((m.group(2) or " ").lower())
    if not math.isfinite(value) or value < 1:
        raise ValueError(f"bad size {text!r}: must be at least 1 byte")
    return int(value)


def _options(
    method: str,
    roi: Any,
    config: dict[str, Any] | None,
    max_frames: int | None,
    decoder: str,
    backend: str,
    ego_motion: str,
) -> dict[str, Any]:
    """The options every job runs with, validated (BatchError), as stored in summary.json."""
    from affinetrack import cli
    from affinetrack.frames import BACKENDS as DECODERS
    from affinetrack.frames import _import_av

    if method not in ("affine", "kalman"):
        raise BatchError(f"unknown method {method!r}; expected affine or kalman")
    if decoder not in DECODERS:
        raise BatchError(f"unknown decoder {decoder!r}; expected one of {', '.join(DECODERS)}")
    if backend not in cli.BACKENDS:
        raise BatchError(f"unknown backend {backend!r}; expected one of {', '.join(cli.BACKENDS)}")
    if ego_motion not in cli.EGO_MOTIONS:
        raise BatchError(
            f"unknown ego_motion {ego_motion!r}; expected one of {', '.join(cli.EGO_MOTIONS)}"
        )
    if max_frames is not None and (
        isinstance(max_frames, bool) or not isinstance(max_frames, int) or max_frames < 1
    ):
        raise BatchError(f"max_frames must be a whole number >= 1 or None, got {max_frames!r}")
    box = None
    cfg: dict[str, Any] = {}
    for key, value in (config or {}).items():
        k = str(key).strip().replace("-", "_")
        if k in ("method", "roi", "backend"):
            raise BatchError(f"config key {k!r} is not a tracker parameter: pass {k}= itself")
        cfg[k] = value
    try:
        if roi is not None:
            text = roi if isinstance(roi, str) else ",".join(str(v) for v in roi)
            box = [float(v) for v in cli.parse_roi(text)]
        cli._make_tracker(method, None, backend, cfg, ego_motion)  # a bad value fails here
        if decoder == "pyav":
            _import_av()
    except (cli.UsageError, ImportError, TypeError) as exc:
        raise BatchError(str(exc)) from None
    return {
        "method": method,
        "roi": box,
        "config": dict(sorted(cfg.items())),
        "max_frames": max_frames,
        "decoder": decoder,
        "backend": backend,
        "ego_motion": ego_motion,
    }


def _as_json(value: Any) -> Any:
    return json.loads(json.dumps(value))


def _differences(stored: dict[str, Any], now: dict[str, Any]) -> list[str]:
    keys = sorted(set(stored) | set(now))
    return [
        f"{k} {json.dumps(stored.get(k))} then, {json.dumps(now.get(k))} now"
        for k in keys
        if stored.get(k) != now.get(k)
    ]


# --------------------------------------------------------------------------- one job
def _rmtree(path: Path) -> None:
    """Remove a folder tree, a file or a link, if there; errors ignored."""
    if path.is_symlink() or path.is_file():
        with contextlib.suppress(OSError):
            path.unlink()
    else:
        shutil.rmtree(path, ignore_errors=True)


def _partial(out: Path, name: str) -> Path:
    return out / f".{name}.partial"


def _write_json(path: Path, data: dict[str, Any]) -> None:
    text = json.dumps(data, indent=2, allow_nan=True) + "\n"
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())


def _nan_to_none(v: float) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def run_job(
    job: _Job,
    *,
    should_stop: Callable[[], bool] = lambda: False,
    on_frames: Callable[[int], None] = lambda n: None,
    hook: Callable[[str, int], None] | None = None,
) -> dict[str, Any]:
    """Track one source into OUT/.NAME.partial/ and, unless interrupted, rename it to
    OUT/NAME (replacing what was there). Returns the summary (what summary.json holds;
    status ``ok``, ``failed`` or ``interrupted``). `hook(name, frame)` is called after
    each frame is written (tests use it to kill the worker mid-source)."""
    from affinetrack import __version__, cli
    from affinetrack.io_csv import GazeWriter, TracksWriter

    out = Path(job.out)
    final, partial = out / job.name, _partial(out, job.name)
    _rmtree(partial)
    partial.mkdir(parents=True)
    opts = job.options
    notes: list[str] = []
    stats = cli._Stats()
    started = time.time()
    t0 = time.perf_counter()
    expected: int | None = None
    messages: list[str] = []
    error: str | None = None
    status = OK
    files: list[str] = []
    try:
        stream = cli._start_stream(
            job.source,
            max_frames=opts["max_frames"],
            decoder=opts["decoder"],
            colour=False,
            roi=tuple(opts["roi"]) if opts["roi"] is not None else None,  # type: ignore[arg-type]
            method=opts["method"],
            backend=opts["backend"],
            config=dict(opts["config"]),
            ego_motion=opts["ego_motion"],
            note=notes.append,
        )
    except cli.SourceError as exc:
        status, error, messages = FAILED, _one_line(exc), exc.messages
    else:
        expected = stream.src.length
        writers: list[Any] = []
        try:
            writers.append(TracksWriter(partial / "tracks.csv"))
            writers.append(GazeWriter(partial / "gaze.csv"))
        except OSError as exc:
            for w in writers:
                w.close()
            stream.src.close()
            status, error = FAILED, _one_line(f"cannot write output: {exc}")
        else:
            tracks_w, gaze_w = writers

            def write(frame: Any, result: Any) -> None:
                tracks_w.write(result)
                gaze_w.write(result, frame.t)
                if hook is not None:
                    hook(job.name, int(result.frame_index))

            try:
                stopped = cli._track_frames(
                    stream, write, stats, should_stop=should_stop, on_frame=lambda r: on_frames(1)
                )
            finally:
                tracks_w.close()
                gaze_w.close()
            files = ["tracks.csv", "gaze.csv"]
            messages = stream.src.messages.lines()
            if stopped is not None and stopped[0] == cli.EXIT_INTERRUPT:
                status, error = _INTERRUPTED, _INTERRUPTED
            elif stopped is not None:
                status = FAILED
                error = _one_line(f"stopped at frame {stats.frames}: {stopped[1]}")
    seconds = time.perf_counter() - t0
    n = stats.frames
    summary: dict[str, Any] = {
        "version": SUMMARY_VERSION,
        "name": job.name,
        "source": job.source,
        "status": status,
        "error": error,
        "frames": n,
        "expected_frames": expected,
        "seconds": round(seconds, 6),
        "fps": _nan_to_none(n / seconds) if seconds > 0 else None,
        "tracker_seconds": round(stats.track_seconds, 6),
        "tracker_fps": _nan_to_none(n / stats.track_seconds) if stats.track_seconds > 0 else None,
        "counts": {
            "matched": stats.matched,
            "forced": stats.forced,
            "rejected": stats.rejected,
            "affine_frames": stats.affine,
        },
        "mean_matched": stats.matched / n if n else None,
        "mean_forced": stats.forced / n if n else None,
        "mean_rejected": stats.rejected / n if n else None,
        "options": opts,
        "files": files,
        "notes": notes,
        "messages": messages,
        "affinetrack": __version__,
        "engine": job.engine,
        "run": job.run,
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)),
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    if status == _INTERRUPTED:
        _rmtree(partial)
        return summary
    _write_json(partial / "summary.json", summary)  # last: the folder is complete
    old = out / f".{job.name}.old"
    _rmtree(old)
    if final.exists():
        os.rename(final, old)
    os.rename(partial, final)
    _rmtree(old)
    return summary


def _crash_summary(job: _Job, error: str) -> dict[str, Any]:
    return {"name": job.name, "source": job.source, "status": FAILED, "error": _one_line(error)}


def _safe_run_job(job: _Job, **kwargs: Any) -> dict[str, Any]:
    """run_job, with an unexpected exception (a bug, a full disk while renaming) turned
    into this source's failure so that the other sources go on."""
    try:
        return run_job(job, **kwargs)
    except Exception as exc:
        _rmtree(_partial(Path(job.out), job.name))
        return _crash_summary(job, f"{type(exc).__name__}: {exc}")


# --------------------------------------------------------------------------- progress
class _Display:
    """Progress over sources: a tqdm bar on a terminal (sources done, frames, frames/s,
    failures); otherwise one plain line per finished source. Nothing when disabled."""

    def __init__(self, total: int, done_before: int, enabled: bool) -> None:
        from tqdm import tqdm

        isatty = getattr(sys.stderr, "isatty", lambda: False)
        self.enabled = enabled
        self.tty = enabled and bool(isatty())
        self.total = total
        self.done = done_before
        self.frames = 0
        self.failed = 0
        self._t0 = time.perf_counter()
        self._next = 0.0
        self.bar = tqdm(
            total=total,
            initial=done_before,
            disable=not self.tty,
            file=sys.stderr,
            unit="source",
            desc="batch",
            dynamic_ncols=True,
            leave=False,
        )
        if enabled and not self.tty and done_before:
            self._line(f"{done_before} of {total} sources finished before (skipped)")

    def _line(self, text: str) -> None:
        print(f"affinetrack: {text}", file=sys.stderr, flush=True)

    def _postfix(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not self.tty or (not force and now < self._next):
            return
        self._next = now + 0.25
        rate = self.frames / (now - self._t0) if now > self._t0 else 0.0
        fail = f", {self.failed} failed" if self.failed else ""
        self.bar.set_postfix_str(f"{self.frames} frames, {rate:.0f} frames/s{fail}")

    def add_frames(self, n: int) -> None:
        self.frames += n
        self._postfix()

    def source_done(self, summary: dict[str, Any]) -> None:
        self.done += 1
        status = summary.get("status")
        self.failed += status == FAILED
        if self.tty:
            self.bar.update(1)
            self._postfix(force=True)
        elif self.enabled and status != _INTERRUPTED:
            frames, seconds = summary.get("frames", 0), summary.get("seconds") or math.nan
            what = f"ok, {frames} frames in {seconds:.1f} s"
            if status == FAILED:
                what = f"failed: {summary.get('error')}"
            self._line(f"[{self.done}/{self.total}] {summary['name']}: {what}")

    def close(self) -> None:
        self.bar.close()


# --------------------------------------------------------------------------- engines
def _in_process(
    jobs: list[_Job], display: _Display, results: dict[int, dict[str, Any]], hook: Any
) -> None:
    """workers=1: the jobs one after the other in this process. The first Ctrl-C stops
    the source being tracked after its current frame, the second at once."""
    from affinetrack.cli import _Interrupt

    with _Interrupt() as intr:
        for job in jobs:
            try:
                summary = _safe_run_job(
                    job, should_stop=lambda: intr.requested, on_frames=display.add_frames, hook=hook
                )
            except KeyboardInterrupt:
                _rmtree(_partial(Path(job.out), job.name))
                raise
            if summary["status"] == _INTERRUPTED:
                raise KeyboardInterrupt
            results[job.index] = summary
            display.source_done(summary)


def _one_core() -> None:
    """A worker process uses one core, the pool (or Ray) gives the parallelism: OpenCV on
    one thread, and the core's per-track stages too unless RAYON_NUM_THREADS is set
    (rayon reads it at their first use in the process)."""
    with contextlib.suppress(Exception):
        import cv2

        cv2.setNumThreads(1)
    os.environ.setdefault("RAYON_NUM_THREADS", "1")


def _worker_main(conn: Any, hook: Any) -> None:
    """A pool worker: jobs arrive on `conn`; frame counts and each job's summary go back.
    Ctrl-C is ignored here (the parent stops the workers); the worker ends when the
    parent sends None or goes away."""
    with contextlib.suppress(ValueError, OSError):
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    _one_core()
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        pending = [0, time.monotonic() + _PROGRESS_EVERY]

        def on_frames(n: int, pending: list[Any] = pending) -> None:
            pending[0] += n
            now = time.monotonic()
            if now >= pending[1]:
                with contextlib.suppress(OSError):
                    conn.send(("frames", pending[0]))
                pending[0], pending[1] = 0, now + _PROGRESS_EVERY

        summary = _safe_run_job(job, on_frames=on_frames, hook=hook)
        try:
            if pending[0]:
                conn.send(("frames", pending[0]))
            conn.send(("done", summary))
        except OSError:
            return


def _died(job: _Job, exitcode: int | None) -> dict[str, Any]:
    if exitcode is not None and exitcode < 0:
        try:
            how = f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            how = f"killed by signal {-exitcode}"
    else:
        how = f"exit code {exitcode}"
    return _crash_summary(
        job,
        f"the worker process died ({how}) while tracking this source; "
        "nothing of it was kept (a rerun redoes it)",
    )


@dataclass
class _Worker:
    proc: Any
    conn: Any
    job: _Job | None = None


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Children started meanwhile inherit SIGINT ignored (so a Ctrl-C at the terminal,
    sent to the whole process group, reaches only this process)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _one_thread_each() -> Iterator[None]:
    """Workers spawned meanwhile get one BLAS/OpenMP thread each (as Ray gives a 1-CPU
    task), unless the caller's environment says otherwise: the pool is the parallelism."""
    added = [k for k in _THREAD_VARS if k not in os.environ]
    for k in added:
        os.environ[k] = "1"
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


@contextlib.contextmanager
def _main_module_hidden() -> Iterator[None]:
    """While a worker is spawned, hide the ``__main__`` module's file and spec, so that the
    child does not run the caller's script again (multiprocessing's spawn re-imports it
    for pickled objects of ``__main__``; the workers need only affinetrack). Scripts
    without an ``if __name__ == "__main__"`` guard, ``python -c`` and ``python -`` then
    work as well."""
    main = sys.modules.get("__main__")
    if main is None:
        yield
        return
    saved = {k: main.__dict__[k] for k in ("__file__", "__spec__") if k in main.__dict__}
    main.__dict__.pop("__file__", None)
    main.__dict__["__spec__"] = None
    try:
        yield
    finally:
        main.__dict__.pop("__spec__", None)
        main.__dict__.update(saved)


def _pool(
    jobs: list[_Job],
    workers: int,
    display: _Display,
    results: dict[int, dict[str, Any]],
    hook: Any,
) -> None:
    """The jobs on `workers` worker processes, each told one job at a time, so that a
    worker that dies is known to have died on its job: that source fails, a new worker
    takes its place and the others go on."""
    ctx = multiprocessing.get_context("spawn")
    queue = deque(jobs)
    pool: list[_Worker] = []

    def start() -> _Worker:
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_worker_main, args=(child, hook), daemon=True)
        with _sigint_ignored(), _main_module_hidden(), _one_thread_each():
            proc.start()
        child.close()
        w = _Worker(proc, parent)
        pool.append(w)
        return w

    def give(w: _Worker) -> None:
        w.job = queue.popleft()
        try:
            w.conn.send(w.job)
        except OSError:  # it died before taking the job: noticed by its sentinel below
            pass

    def retire(w: _Worker) -> None:
        pool.remove(w)
        w.conn.close()

    try:
        for _ in range(min(workers, len(queue))):
            give(start())
        while any(w.job is not None for w in pool):
            busy = [w for w in pool if w.job is not None]
            ready = multiprocessing.connection.wait(
                [w.conn for w in busy] + [w.proc.sentinel for w in busy]
            )
            for w in busy:
                if w.conn not in ready and w.proc.sentinel not in ready:
                    continue
                eof = False
                while w.job is not None:
                    try:
                        if not w.conn.poll():
                            break
                        kind, value = w.conn.recv()
                    except (EOFError, OSError):
                        eof = True
                        break
                    if kind == "frames":
                        display.add_frames(value)
                    else:
                        results[w.job.index] = value
                        display.source_done(value)
                        w.job = None
                if w.job is not None and (eof or not w.proc.is_alive()):
                    w.proc.join(5)
                    job, w.job = w.job, None
                    _rmtree(_partial(Path(job.out), job.name))
                    results[job.index] = summary = _died(job, w.proc.exitcode)
                    display.source_done(summary)
                    retire(w)
                    if queue:
                        give(start())
                elif w.job is None and queue:
                    give(w)
        for w in pool:
            with contextlib.suppress(OSError):
                w.conn.send(None)
        for w in pool:
            w.proc.join(10)
    finally:
        for w in pool:  # Ctrl-C (or an error here): stop every worker now
            if w.proc.is_alive():
                w.proc.terminate()
        for w in pool:
            w.proc.join(10)
            if w.job is not None:
                _rmtree(_partial(Path(w.job.out), w.job.name))
            w.conn.close()


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ImportError(f"--ray needs Ray, which is not installed: {RAY_INSTALL}") from None
    return ray


def _ray_task(job: _Job, hook: Any) -> dict[str, Any]:
    """The body of a Ray task: one job, one core."""
    _one_core()
    return _safe_run_job(job, hook=hook)


def _ray(
    jobs: list[_Job],
    workers: int | None,
    address: str | None,
    task_memory: int,
    display: _Display,
    results: dict[int, dict[str, Any]],
    hook: Any,
) -> None:
    """The jobs as Ray tasks (num_cpus=1, memory=task_memory, no retries: a task that
    dies fails its source, which a rerun redoes). At most `workers` in flight when given.
    Uses the Ray this process has initialised, else starts a local one (num_cpus=workers)
    or joins `address`, and shuts down what it started."""
    ray = _import_ray()
    started = False
    if not ray.is_initialized():
        try:
            if address:
                ray.init(address=address, logging_level=logging.WARNING)
            else:
                ray.init(
                    address="local",
                    num_cpus=workers,
                    include_dashboard=False,
                    logging_level=logging.WARNING,
                )
        except Exception as exc:
            where = f"join the Ray cluster at {address!r}" if address else "start a local Ray"
            raise BatchError(f"cannot {where}: {_one_line(exc)}") from None
        started = True
    task = ray.remote(_ray_task).options(num_cpus=1, memory=task_memory, max_retries=0)
    queue = deque(jobs)
    refs: dict[Any, _Job] = {}
    limit = workers or len(jobs)

    def submit() -> None:
        job = queue.popleft()
        refs[task.remote(job, hook)] = job

    try:
        while queue and len(refs) < limit:
            submit()
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)
            for ref in done:
                job = refs.pop(ref)
                try:
                    summary = ray.get(ref)
                except ray.exceptions.RayError as exc:
                    _rmtree(_partial(Path(job.out), job.name))
                    first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
                    summary = _crash_summary(
                        job,
                        f"the Ray task failed ({type(exc).__name__}: {first}); "
                        "nothing of it was kept (a rerun redoes it)",
                    )
                results[job.index] = summary
                display.add_frames(int(summary.get("frames") or 0))
                display.source_done(summary)
                if queue:
                    submit()
    finally:
        for ref, job in refs.items():  # Ctrl-C: cancel what is still running
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
            _rmtree(_partial(Path(job.out), job.name))
        if started:
            ray.shutdown()


# --------------------------------------------------------------------------- the folder
@contextlib.contextmanager
def _locked(out: Path) -> Iterator[None]:
    """One batch at a time per output folder (an advisory lock; a no-op where fcntl is
    missing)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        yield
        return
    try:
        fh = open(out / _LOCK_NAME, "a+")
    except OSError as exc:
        raise BatchError(f"cannot write in --out folder {str(out)!r}: {exc}") from None
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise BatchError(
                f"another affinetrack batch is writing into {str(out)!r}; wait for it to end"
            ) from None
        yield
    finally:
        fh.close()


def _prepare_out(out: str | os.PathLike[str]) -> Path:
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise BatchError(f"--out {str(out)!r} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BatchError(f"cannot create --out folder {str(out)!r}: {exc}") from None
    try:
        probe = path / f".probe-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise BatchError(
            f"cannot write in --out folder {str(out)!r}: {exc.strerror or exc}"
        ) from None
    return path.resolve()


def _clear_leftovers(out: Path) -> None:
    """Remove what killed jobs left behind: .NAME.partial and .NAME.old folders."""
    for p in out.iterdir():
        if p.name.startswith(".") and p.name.endswith((".partial", ".old")) and p.is_dir():
            _rmtree(p)


def _read_summary_json(folder: Path) -> dict[str, Any] | None:
    try:
        data = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _result(summary: dict[str, Any], out: Path, status: str | None = None) -> SourceResult:
    st = summary.get("status", FAILED)
    error = summary.get("error")
    if st == _INTERRUPTED:
        st, error = FAILED, "interrupted before it finished"
    # A job that ran to its end (ok or failed) left OUT/NAME; a crashed one nothing.
    kept = "version" in summary and summary.get("status") != _INTERRUPTED
    folder = out / summary["name"]

    def num(key: str) -> float:
        v = summary.get(key)
        return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan

    return SourceResult(
        name=summary["name"],
        source=summary["source"],
        status=status or st,
        frames=int(summary.get("frames") or 0),
        seconds=num("seconds"),
        fps=num("fps"),
        mean_matched=num("mean_matched"),
        error=error,
        folder=folder if kept else None,
        summary=summary,
    )


def _fmt(v: float, spec: str) -> str:
    return "" if not math.isfinite(v) else format(v, spec)


def write_summary_csv(path: Path, results: Sequence[SourceResult]) -> None:
    """OUT/summary.csv (`SUMMARY_COLUMNS`), written under a temporary name and renamed."""
    tmp = path.with_name(f".{path.stem}.part-{os.getpid()}{path.suffix}")
    with open(tmp, "w", encoding="utf-8", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(SUMMARY_COLUMNS)
        for r in results:
            w.writerow(
                [
                    r.name,
                    r.source,
                    r.status,
                    r.frames,
                    _fmt(r.seconds, ".3f"),
                    _fmt(r.fps, ".1f"),
                    _fmt(r.mean_matched, ".2f"),
                    _one_line(r.error) if r.error else "",
                ]
            )
    os.replace(tmp, path)


def read_summary(out: str | os.PathLike[str]) -> list[dict[str, str]]:
    """The rows of OUT/summary.csv as dicts keyed by `SUMMARY_COLUMNS` (strings)."""
    with open(Path(out) / "summary.csv", encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))


# --------------------------------------------------------------------------- run
def run(
    sources: Sequence[str | os.PathLike[str]] | str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    engine: str = "local",
    workers: int | None = None,
    method: str = "affine",
    roi: Any = None,
    config: dict[str, Any] | None = None,
    max_frames: int | None = None,
    decoder: str = "opencv",
    backend: str = "rust",
    ego_motion: str = "none",
    resume: bool = True,
    progress: bool = True,
    ray_address: str | None = None,
    task_memory: int | str = DEFAULT_TASK_MEMORY,
    _hook: Callable[[str, int], None] | None = None,
) -> list[SourceResult]:
    """Track every source into OUT/NAME/ and write OUT/summary.csv; one `SourceResult`
    per source, in order.

    sources: paths, globs, URLs or ``.txt`` list files (`expand_sources`); names as in
    `source_names`. engine: ``"local"`` (a process pool of `workers`, default
    ``os.cpu_count()``; ``workers=1``: in this process, one after the other) or
    ``"ray"`` (Ray tasks; `workers` caps the tasks in flight and is the local Ray's
    num_cpus; `ray_address` joins a cluster; each task declares `task_memory` bytes,
    or a size such as ``"1G"``). method, roi (x0, y0, x1, y1 px, or ``"x0,y0,x1,y1"``),
    config (TrackerConfig fields), max_frames, decoder (``opencv``/``pyav``), backend,
    ego_motion (``none``/``auto``/``background``): as for ``affinetrack track``, the
    same for every source. resume: skip the sources finished before with the same
    options (False: redo every source). progress: a progress bar on stderr (plain lines
    when stderr is not a terminal).

    A source that cannot be opened or fails mid-way is a failed result (its error says
    why) and the others go on. Raises BatchError before anything is tracked for bad
    sources or options, an --out that is a file, a source finished before with other
    options (when resuming) or a folder in OUT that is not a batch result;
    ImportError for engine="ray" without Ray; BatchInterrupted (a KeyboardInterrupt,
    with the results) on Ctrl-C, after writing summary.csv for what is finished.
    """
    if engine not in ENGINES:
        raise BatchError(f"unknown engine {engine!r}; expected local or ray")
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
    ):
        raise BatchError(f"workers must be a whole number >= 1, got {workers!r}")
    try:
        memory = parse_size(task_memory)
    except ValueError as exc:
        raise BatchError(f"task memory: {exc}") from None
    if engine == "ray":
        _import_ray()
    options = _options(method, roi, config, max_frames, decoder, backend, ego_motion)
    paths = expand_sources(sources)
    names = source_names(paths)
    outdir = _prepare_out(out)
    results: list[SourceResult | None] = [None] * len(paths)
    run_id = uuid.uuid4().hex
    with _locked(outdir):
        _clear_leftovers(outdir)
        jobs = []
        clashes = []
        stored_now = _as_json(options)
        for k, (path, name) in enumerate(zip(paths, names)):
            folder = outdir / name
            if folder.exists() or folder.is_symlink():
                stored = _read_summary_json(folder) if folder.is_dir() else None
                if stored is None and resume:
                    raise BatchError(
                        f"{str(folder)!r} exists and is not a finished batch result (no "
                        "summary.json); remove it, or pass --force to replace it"
                    )
                if resume and stored is not None and stored.get("status") == OK:
                    diff = _differences(stored.get("options", {}), stored_now)
                    if stored.get("source") != path:
                        diff.insert(0, f"source {stored.get('source')!r} then, {path!r} now")
                    if not diff:
                        results[k] = _result(stored, outdir, SKIPPED)
                        continue
                    clashes.append((name, diff))
            jobs.append(_Job(k, name, path, str(outdir), options, "", run_id))
        if clashes:
            name, diff = clashes[0]
            n_more = len(clashes) - 1
            more = f" (and {n_more} more source{'s' if n_more > 1 else ''})" if n_more else ""
            raise BatchError(
                f"{str(outdir / name)!r} was made with other options ({'; '.join(diff)})"
                f"{more}; pass --force to redo, or choose another --out"
            )
        n_workers = min(workers or os.cpu_count() or 1, max(len(jobs), 1))
        kind = "ray" if engine == "ray" else ("pool" if n_workers > 1 else "in-process")
        jobs = [dataclasses.replace(j, engine=kind) for j in jobs]
        done: dict[int, dict[str, Any]] = {}
        display = _Display(len(paths), len(paths) - len(jobs), progress)
        interrupted = False
        try:
            if jobs and kind == "ray":
                _ray(jobs, workers, ray_address, memory, display, done, _hook)
            elif jobs and kind == "pool":
                _pool(jobs, n_workers, display, done, _hook)
            elif jobs:
                _in_process(jobs, display, done, _hook)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            display.close()
        for job in jobs:
            if job.index not in done:  # finished just before Ctrl-C, or before its worker died
                stored = _read_summary_json(outdir / job.name)
                if stored is not None and stored.get("run") == run_id:
                    done[job.index] = stored
            if job.index in done:
                results[job.index] = _result(done[job.index], outdir)
            else:
                why = "interrupted before it finished" if interrupted else "not run"
                results[job.index] = SourceResult(job.name, job.source, FAILED, error=why)
        final = [r for r in results if r is not None]
        write_summary_csv(outdir / "summary.csv", final)
    if interrupted:
        raise BatchInterrupted(final)
    return final
