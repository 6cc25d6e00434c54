"""The ``affinetrack`` command line (also ``python -m affinetrack``).

    affinetrack track SOURCE [--tracks tracks.csv] [--gaze gaze.csv] [--roi x0,y0,x1,y1]
                     [--method affine|kalman] [--max-frames N] [--report report.png]
                     [--overlay out.mp4] [--rerun out.rrd] [--decoder opencv|pyav]
                     [--force] [--config key=value ...] [--quiet]
    affinetrack batch SOURCES... --out DIR [--workers N] [--ray [ADDRESS]]
                     [--task-memory SIZE] [the tracker options of track] [--force] [--quiet]
    affinetrack demo [--out DIR] [--frames N] [--method affine|kalman|both] [--seed S]
                     [--quiet]

Exit codes: 0 done; 1 a frame could not be read or processed mid-run, or a video ended
before the length it declares (everything before it is kept; batch: a source failed, the
others are done); 2 bad arguments, missing source, bad roi or config value, an output
that cannot or may not (exists, no --force) be written -- all found before the first
frame; 130 interrupted (Ctrl-C; everything finished so far is kept). Errors are one
line on stderr, without a traceback. See docs/cli.md (installed with the package:
`affinetrack --help` prints its path).
"""

from __future__ import annotations

import argparse
import ast
import importlib
import math
import os
import signal
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from affinetrack.config import METHODS
from affinetrack.errors import AffineTrackError, ConfigError

# The module, not the lazily exported function `affinetrack.frames` of the same name.
frames_mod = importlib.import_module("affinetrack.frames")

PROG = "affinetrack"
BACKENDS = ("rust", "reference")
EXIT_OK, EXIT_RUNTIME, EXIT_USAGE, EXIT_INTERRUPT = 0, 1, 2, 130
#: --ego-motion words (track and batch); "none" is Tracker(ego_motion=None).
EGO_MOTIONS = ("none", "auto", "background")


class UsageError(Exception):
    """A problem with the command line or its inputs: exit code 2, one-line message."""


def _err(msg: str) -> None:
    print(f"{PROG}: error: {' '.join(str(msg).split())}", file=sys.stderr)


def _note(msg: str) -> None:
    print(f"{PROG}: {msg}", file=sys.stderr)


# ------------------------------------------------------------------------ argument parsing
def parse_roi(text: str) -> tuple[float, float, float, float]:
    """``"x0,y0,x1,y1"`` (px, x1/y1 exclusive) -> a 4-tuple; UsageError if malformed.
    Negative or too large corners are allowed here: the box is clipped to the frame once
    its size is known (`_fit_roi`)."""
    parts = [p.strip() for p in str(text).replace(" ", ",").split(",") if p.strip()]
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        vals = ()
    if len(vals) != 4 or not all(math.isfinite(v) for v in vals):
        raise UsageError(f"bad --roi {text!r}: expected four numbers x0,y0,x1,y1 (px)")
    x0, y0, x1, y1 = vals
    if x1 <= x0 or y1 <= y0:
        raise UsageError(f"bad --roi {text!r}: need x0 < x1 and y0 < y1")
    return vals  # type: ignore[return-value]


_BOOL_WORDS = {"true": True, "yes": True, "on": True, "false": False, "no": False, "off": False}


def _parse_value(text: str) -> Any:
    t = text.strip()
    if t.lower() in _BOOL_WORDS:
        return _BOOL_WORDS[t.lower()]
    try:
        return int(t)
    except ValueError:
        pass
    try:
        return float(t)
    except ValueError:
        pass
    try:
        return ast.literal_eval(t)
    except (ValueError, SyntaxError):
        return t


def parse_config(items: Sequence[str] | None) -> dict[str, Any]:
    """``["key=value", ...]`` -> {key: value}; values become int, float or bool when they
    read as one. Keys may use '-' for '_'. UsageError if an item has no '='."""
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, value = str(item).partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key:
            raise UsageError(f"bad --config {item!r}: expected key=value")
        if key in ("method", "roi", "backend"):
            raise UsageError(f"--config {key}=... is not allowed: use --{key}")
        out[key] = _parse_value(value)
    return out


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def _frames_arg(text: str) -> int:
    v = _positive_int(text)
    if v < 2:
        raise argparse.ArgumentTypeError(f"the demo needs at least 2 frames, got {v}")
    return v


class _Formatter(argparse.HelpFormatter):
    """argparse's wrapping, but never inside a word: a path such as
    .../site-packages/affinetrack/docs/cli.md stays one piece a user can copy."""

    def _split_lines(self, text: str, width: int) -> list[str]:
        text = " ".join(text.split())
        return textwrap.wrap(text, width, break_on_hyphens=False, break_long_words=False)

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        text = " ".join(text.split())
        return textwrap.fill(
            text, width, initial_indent=indent, subsequent_indent=indent,
            break_on_hyphens=False, break_long_words=False,
        )  # fmt: skip


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _Formatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # one line, exit code 2
        self.print_usage(sys.stderr)
        _err(message)
        raise SystemExit(EXIT_USAGE)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog=PROG,
        description="Real-time object tracking with Kalman corner filters and affine "
        "structure (Manku et al. 1997).",
        epilog=f"The file formats, flags and exit codes are described in {docs_path()} . "
        "Exit codes: 0 done, 1 stopped by a bad frame or a video that ended early (batch: "
        "a source failed), "
        "2 bad arguments or inputs (found before the first frame), 130 interrupted.",
    )
    from affinetrack import __version__

    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    t = sub.add_parser(
        "track",
        help="track an object through a video, image folder/glob or camera",
        description="Track the corners of an object through SOURCE and write one row per "
        "corner per frame (--tracks) and one row per frame (--gaze). Rows are written as "
        "each frame finishes: an interrupted run keeps every finished frame.",
        epilog=f"Flags, file formats and exit codes: {docs_path()}",
    )
    t.add_argument(
        "source",
        metavar="SOURCE",
        help="video file, folder of images, glob pattern (quote it), camera index (0) or "
        "device (/dev/video0), or stream URL (rtsp://..., http://...)",
    )
    t.add_argument(
        "--tracks",
        default="tracks.csv",
        metavar="CSV",
        help="per-corner output: frame,id,x,y,state,member (default: %(default)s)",
    )
    t.add_argument(
        "--gaze",
        default="gaze.csv",
        metavar="CSV",
        help="per-frame output: gaze, mode, counts, errors, basis h, time t (default: %(default)s)",
    )
    t.add_argument(
        "--roi",
        metavar="x0,y0,x1,y1",
        type=str,
        default=None,
        help="initial fovea in px (x1, y1 exclusive); default: the whole frame",
    )
    t.add_argument(
        "--method",
        choices=METHODS,
        default="affine",
        help="affine: Kalman matching + affine structure (default); kalman: Kalman matching only",
    )
    t.add_argument(
        "--max-frames", type=_positive_int, default=None, metavar="N", help="stop after N frames"
    )
    t.add_argument(
        "--report",
        metavar="PNG",
        default=None,
        help="also draw the run's figures (matches, gaze, errors, basis) to PNG",
    )
    t.add_argument(
        "--overlay",
        metavar="VIDEO",
        default=None,
        help="also write the frames with corners, fovea and gaze drawn on them "
        "(.mp4/.mkv/.mov/.avi/.webm video, or .png/.jpg for a strip of 6 frames)",
    )
    t.add_argument(
        "--rerun",
        metavar="RRD",
        default=None,
        help="also write a Rerun recording (frames, tracks by state, fovea, gaze); "
        "needs pip install 'affinetrack[rerun]'",
    )
    t.add_argument(
        "--decoder",
        choices=frames_mod.BACKENDS,
        default="opencv",
        help="video decoder: opencv (default) or pyav (pip install 'affinetrack[pyav]')",
    )
    t.add_argument(
        "--force",
        "-f",
        action="store_true",
        help="overwrite existing output files and create missing output folders",
    )
    t.add_argument(
        "--config",
        nargs="+",
        action="extend",
        metavar="KEY=VALUE",
        default=[],
        help="tracker parameters, e.g. max_corners=400 min_correlation=0.85 (see the docs below)",
    )
    t.add_argument(
        "--quiet",
        "-q",
        action="store_true",
        help="no progress bar and no summary (errors are still printed)",
    )
    t.add_argument(
        "--ego-motion",
        choices=EGO_MOTIONS,
        default="none",
        help="auto: estimate the camera's motion every frame from the surround of the fovea, "
        "subtract it in the prediction and use it as the background's motion (hand-held or "
        "moving cameras); background: use the estimate only as the background's motion (a "
        "still camera before a moving background); written to gaze.csv as ego_dx, ego_dy, "
        "ego_conf (default: %(default)s)",
    )
    t.add_argument("--backend", choices=BACKENDS, default="rust", help=argparse.SUPPRESS)
    t.set_defaults(func=cmd_track)

    b = sub.add_parser(
        "batch",
        help="track many videos or image folders, on a local process pool or on Ray",
        usage="%(prog)s SOURCES... --out DIR [--workers N] [--ray [ADDRESS]]\n"
        "                         [--task-memory SIZE] [--roi x0,y0,x1,y1] [--max-frames N]\n"
        "                         [--method affine|kalman] [--decoder opencv|pyav]\n"
        "                         [--config KEY=VALUE ...] [--ego-motion none|auto|background]\n"
        "                         [--force] [--quiet]",
        description="Track every SOURCE (a video file, an image folder, or a .txt file "
        "listing them one per line) into --out DIR: DIR/NAME/tracks.csv, gaze.csv and "
        "summary.json per source, and DIR/summary.csv over all of them. A rerun with the "
        "same options skips the sources finished before; a source that fails does not stop "
        "the others.",
        epilog=f"Output layout, resume rules and exit codes: {docs_path()}",
    )
    b.add_argument(
        "sources",
        nargs="*",
        metavar="SOURCES",
        help="video files, image folders, quoted glob patterns, stream URLs, or .txt files "
        "listing them one per line (# comments; paths relative to the list file)",
    )
    b.add_argument("--out", "-o", required=True, metavar="DIR", help="output folder (created)")
    b.add_argument(
        "--workers",
        "-j",
        type=_positive_int,
        default=None,
        metavar="N",
        help="sources tracked at once (default: the number of cores); 1 tracks them one "
        "after the other in this process. With --ray: the most Ray tasks in flight",
    )
    b.add_argument(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help="run each source as a Ray task: alone, on a local Ray started for the run; "
        "with ADDRESS (host:port, ray://host:port, auto), on that cluster (needs pip "
        "install 'affinetrack[ray]')",
    )
    b.add_argument(
        "--task-memory",
        default="512M",
        metavar="SIZE",
        help="memory each Ray task declares, e.g. 512M, 2G (default: %(default)s)",
    )
    b.add_argument(
        "--roi",
        metavar="x0,y0,x1,y1",
        default=None,
        help="initial fovea in px for every source (clipped to each frame); default: the "
        "whole frame",
    )
    b.add_argument(
        "--method",
        choices=METHODS,
        default="affine",
        help="affine (default) or kalman, as for track",
    )
    b.add_argument(
        "--max-frames", type=_positive_int, default=None, metavar="N", help="at most N frames each"
    )
    b.add_argument(
        "--decoder",
        choices=frames_mod.BACKENDS,
        default="opencv",
        help="video decoder: opencv (default) or pyav",
    )
    b.add_argument(
        "--config",
        "-c",
        nargs="+",
        action="extend",
        metavar="KEY=VALUE",
        default=[],
        help="tracker parameters, as for track (e.g. max_corners=400)",
    )
    b.add_argument(
        "--ego-motion",
        choices=EGO_MOTIONS,
        default="none",
        help="the camera's motion estimated (auto) or only the background's "
        "(background), as for track (default: none)",
    )
    b.add_argument(
        "--force",
        "-f",
        action="store_true",
        help="redo every source, also those finished before (with these or other options)",
    )
    b.add_argument("--quiet", "-q", action="store_true", help="no progress and no summary")
    b.add_argument("--backend", choices=BACKENDS, default="rust", help=argparse.SUPPRESS)
    b.set_defaults(func=cmd_batch)

    d = sub.add_parser(
        "demo",
        help="run on the built-in synthetic scene and compare affine with Kalman-only",
        description="Render the built-in synthetic scene (a textured box-on-box object, an "
        "occluder, a textured background, an abrupt change of motion), track it with the "
        "affine method and the Kalman-only method, print their speed and accuracy against "
        "the exact truth side by side, and write tracks.csv, gaze.csv, report.png and an "
        "overlay video into --out.",
    )
    d.add_argument(
        "--out",
        default="affinetrack-demo",
        metavar="DIR",
        help="output folder (default: ./%(default)s/)",
    )
    d.add_argument(
        "--frames",
        type=_frames_arg,
        default=120,
        metavar="N",
        help="frames of the synthetic scene (default: %(default)s)",
    )
    d.add_argument(
        "--method",
        choices=("both", "affine", "kalman"),
        default="both",
        help="run both methods (default) or just one; the files are those of "
        "the affine run when it is run",
    )
    d.add_argument("--seed", type=int, default=0, help="scene seed (default: %(default)s)")
    d.add_argument("--quiet", "-q", action="store_true", help="no progress bars")
    d.add_argument("--backend", choices=BACKENDS, default="rust", help=argparse.SUPPRESS)
    d.set_defaults(func=cmd_demo)
    return parser


# ------------------------------------------------------------------------------ helpers
def docs_path() -> str:
    """The installed copy of docs/cli.md (shipped inside the package as docs/cli.md)."""
    return str(Path(__file__).resolve().parent / "docs" / "cli.md")


def _roi_values_glued(argv: list[str]) -> list[str]:
    """``--roi -10,0,100,80`` -> ``--roi=-10,0,100,80``: argparse would take a value
    starting with '-' for an option."""
    out: list[str] = []
    k = 0
    while k < len(argv):
        a = argv[k]
        if a == "--roi" and k + 1 < len(argv) and argv[k + 1].startswith("-"):
            nxt = argv[k + 1]
            if len(nxt) > 1 and (nxt[1].isdigit() or nxt[1] == "."):
                out.append(f"--roi={nxt}")
                k += 2
                continue
        out.append(a)
        k += 1
    return out


def _make_tracker(
    method: str, roi: Any, backend: str, config: dict[str, Any], ego_motion: str = "none"
):
    from affinetrack.tracker import Tracker

    ego = None if ego_motion == "none" else ego_motion
    try:
        return Tracker(method=method, roi=roi, backend=backend, ego_motion=ego, **config)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    except ImportError as exc:
        raise UsageError(
            f"the Rust core (affinetrack._core) is not available ({exc}); rebuild the "
            "package with maturin, or pass --backend reference (slow pure-NumPy backend)"
        ) from None


def _progress(total: int | None, quiet: bool, desc: str):
    """A tqdm bar on stderr; disabled when quiet or when stderr is not a terminal (a log
    file would fill with carriage-return redraws)."""
    from tqdm import tqdm

    isatty = getattr(sys.stderr, "isatty", lambda: False)
    return tqdm(
        total=total,
        disable=quiet or not isatty(),
        file=sys.stderr,
        unit="frame",
        desc=desc,
        dynamic_ncols=True,
        leave=False,
    )


class _Interrupt:
    """First Ctrl-C: finish the current frame, then stop (the flag is checked between
    frames). A second Ctrl-C raises KeyboardInterrupt at once. Only in the main thread."""

    def __init__(self) -> None:
        self.requested = False
        self._old: Any = None
        self._installed = False

    def _handler(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            try:
                self._old = signal.signal(signal.SIGINT, self._handler)
                self._installed = True
            except (ValueError, OSError):  # pragma: no cover
                pass
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._installed:
            signal.signal(
                signal.SIGINT, self._old if self._old is not None else signal.default_int_handler
            )
            self._installed = False


class _Stats:
    """Running totals for the summary line."""

    def __init__(self) -> None:
        self.frames = 0
        self.matched = self.forced = self.rejected = self.affine = 0
        self.track_seconds = 0.0

    def add(self, r: Any, seconds: float) -> None:
        self.frames += 1
        self.matched += int(r.n_matched)
        self.forced += int(r.n_forced)
        self.rejected += int(r.n_rejected)
        self.affine += r.mode == "affine"
        self.track_seconds += seconds

    def summary(self, wall: float) -> str:
        n = self.frames
        if n == 0:
            return "0 frames"
        fps = n / wall if wall > 0 else math.nan
        tfps = n / self.track_seconds if self.track_seconds > 0 else math.nan
        return (
            f"{n} frames in {wall:.1f} s ({fps:.1f} fps; tracker alone {tfps:.1f} fps); "
            f"{(self.matched + self.forced) / n:.1f} matches/frame "
            f"({self.matched / n:.1f} Kalman-matched + {self.forced / n:.1f} forced), "
            f"{self.rejected / n:.1f} rejected/frame; "
            f"AFFINE mode in {100.0 * self.affine / n:.0f}% of frames"
        )


# ------------------------------------------------------------------------------ outputs
def check_outputs(paths: dict[str, str | None], force: bool) -> None:
    """Validate the output files before any frame is read: distinct names, not folders,
    a folder that exists (``--force`` creates it) and can be written to, and no existing
    file unless ``--force``. UsageError (exit 2) with the reason otherwise."""
    import tempfile

    seen: dict[str, str] = {}
    for opt, p in paths.items():
        if p is None:
            continue
        key = os.path.abspath(p)
        if key in seen:
            raise UsageError(f"--{seen[key]} and --{opt} name the same file {p!r}")
        seen[key] = opt
        path = Path(p)
        if path.is_dir():
            raise UsageError(f"--{opt} {p!r} is a folder; give a file name")
        folder = path.parent
        if not folder.exists():
            if not force:
                raise UsageError(
                    f"--{opt} {p!r}: folder {str(folder)!r} does not exist "
                    "(create it, or pass --force to create it)"
                )
            try:
                folder.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise UsageError(f"--{opt} {p!r}: cannot create its folder: {exc}") from None
        elif not folder.is_dir():
            raise UsageError(f"--{opt} {p!r}: {str(folder)!r} is not a folder")
        if path.exists() and not force:
            raise UsageError(f"--{opt} {p!r} exists; pass --force to overwrite it")
        try:
            fd, probe = tempfile.mkstemp(prefix=".affinetrack-probe-", dir=folder)
            os.close(fd)
            os.unlink(probe)
        except OSError as exc:
            reason = exc.strerror or str(exc)
            raise UsageError(f"--{opt} {p!r}: cannot write in {str(folder)!r}: {reason}") from None


def _check_report_path(p: str) -> None:
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    kinds = Figure().canvas.get_supported_filetypes()
    suffix = Path(p).suffix.lower().lstrip(".")
    if suffix not in kinds:
        what = "has no extension" if not suffix else f"has an unknown extension .{suffix}"
        raise UsageError(f"--report {p!r} {what}: use .png (or .{', .'.join(sorted(kinds))})")


def _native_notes(lines: list[str], limit: int = 12) -> None:
    """Show the video libraries' captured messages, each once, after our own message."""
    if not lines:
        return
    _note("messages from the video libraries (OpenCV/FFmpeg), each shown once:")
    for line in lines[:limit]:
        print(f"    {line}", file=sys.stderr)
    if len(lines) > limit:
        print(f"    ... and {len(lines) - limit} more", file=sys.stderr)


def _fit_roi(
    roi: tuple[float, float, float, float],
    shape: tuple[int, ...],
    note: Callable[[str], None] = _note,
) -> tuple[int, int, int, int]:
    """The --roi box clipped to the frame (a note when clipped); UsageError when it is
    outside the frame or larger than it."""
    h, w = int(shape[0]), int(shape[1])
    x0, y0, x1, y1 = (int(round(v)) for v in roi)
    text = ",".join(str(int(round(v))) for v in roi)
    if x0 >= w or y0 >= h or x1 <= 0 or y1 <= 0:
        raise UsageError(f"--roi {text} lies outside the {w}x{h} frame")
    if x1 - x0 > w or y1 - y0 > h:
        raise UsageError(
            f"--roi {text} ({x1 - x0}x{y1 - y0} px) is larger than the {w}x{h} frame; "
            f"give a box inside 0,0,{w},{h}"
        )
    box = (max(x0, 0), max(y0, 0), min(x1, w), min(y1, h))
    if box != (x0, y0, x1, y1):
        note(f"--roi {text} reaches past the {w}x{h} frame; using {','.join(map(str, box))}")
    return box


class _Progress:
    """A progress bar on a terminal (percentage when the length is known, the rate for a
    live source); when stderr is not a terminal, one plain line every `every` seconds
    instead of a bar redrawn with carriage returns."""

    def __init__(self, total: int | None, quiet: bool, desc: str, every: float = 30.0):
        self.quiet = quiet
        self.total = total
        self.n = 0
        self.every = every
        self._t0 = time.perf_counter()
        self._next = self._t0 + every
        isatty = getattr(sys.stderr, "isatty", lambda: False)
        self.tty = bool(isatty())
        self.bar = _progress(total, quiet or not self.tty, desc)

    def update(self, postfix: str) -> None:
        self.n += 1
        if self.tty and not self.quiet:
            self.bar.set_postfix_str(postfix, refresh=False)
            self.bar.update(1)
            return
        now = time.perf_counter()
        if self.quiet or now < self._next:
            return
        self._next = now + self.every
        rate = self.n / (now - self._t0)
        of = f"/{self.total} ({100.0 * self.n / self.total:.0f}%)" if self.total else ""
        print(f"{PROG}: {self.n}{of} frames, {rate:.1f} fps", file=sys.stderr, flush=True)

    def close(self) -> None:
        self.bar.close()


# ------------------------------------------------------------------------ one stream
class SourceError(UsageError):
    """The source cannot be opened, yields no frame, or its frame 0 cannot be used (a roi
    outside it, a bad frame): exit 2 for `track`, a failed source for `batch`.
    `messages`: what the video libraries printed meanwhile (a list of lines)."""

    def __init__(self, msg: str, messages: Sequence[str] = ()) -> None:
        super().__init__(msg)
        self.messages = list(messages)


@dataclass
class _Stream:
    """An opened source with its tracker and frame 0 already tracked (`_start_stream`)."""

    src: Any  # frames.FrameSource
    tracker: Any
    first: Any  # frames.Frame
    first_result: Any
    first_seconds: float
    t_opened: float  # time.perf_counter() when the source had been opened


def _start_stream(
    source: Any,
    *,
    max_frames: int | None,
    decoder: str,
    colour: bool,
    roi: tuple[float, float, float, float] | None,
    method: str,
    backend: str,
    config: dict[str, Any],
    ego_motion: str = "none",
    note: Callable[[str], None] = _note,
) -> _Stream:
    """Open `source`, fit the roi to its frame 0, make the tracker and track frame 0.

    Raises SourceError (with the libraries' messages) when the source cannot be opened,
    yields no frame or frame 0 cannot be used; the source is closed then."""
    import cv2

    try:
        src = frames_mod.open_source(source, max_frames=max_frames, backend=decoder, colour=colour)
    except (OSError, ValueError, TypeError, ImportError) as exc:
        raise SourceError(str(exc), getattr(exc, "messages", [])) from None
    t_opened = time.perf_counter()
    try:
        try:
            first = next(src)
        except StopIteration:
            raise UsageError(f"{source!r} yields no frames") from None
        except (AffineTrackError, ValueError, OSError, cv2.error) as exc:
            raise UsageError(str(exc)) from None
        box = _fit_roi(roi, first.image.shape, note) if roi is not None else None
        tracker = _make_tracker(method, box, backend, config, ego_motion)
        t0 = time.perf_counter()
        try:
            result = tracker.step(first.image)
        except (AffineTrackError, ValueError, TypeError) as exc:
            raise UsageError(f"frame 0: {exc}") from None
        seconds = time.perf_counter() - t0
    except UsageError as exc:
        src.close()
        raise SourceError(str(exc), src.messages.lines()) from None
    except BaseException:
        src.close()
        raise
    return _Stream(src, tracker, first, result, seconds, t_opened)


def _track_frames(
    stream: _Stream,
    write: Callable[[Any, Any], None],
    stats: _Stats,
    *,
    should_stop: Callable[[], bool] = lambda: False,
    on_frame: Callable[[Any], None] = lambda result: None,
) -> tuple[int, str] | None:
    """Track every frame of an opened stream (frame 0 first, already tracked): per frame
    `write(frame, result)`, `stats.add`, `on_frame(result)`. `should_stop()` is asked
    between frames. Closes the source. Returns None when the source ended as it should,
    else (exit code, reason): EXIT_INTERRUPT when stopped or on KeyboardInterrupt,
    EXIT_RUNTIME for a frame that could not be read or processed, or a video that ended
    before the length it declares."""
    import cv2

    src, tracker = stream.src, stream.tracker
    pending: tuple[Any, Any, float] | None = (
        stream.first, stream.first_result, stream.first_seconds
    )  # fmt: skip
    stopped: tuple[int, str] | None = None
    try:
        while True:
            if pending is not None:
                frame, result, dt = pending
                pending = None
            else:
                if should_stop():
                    raise KeyboardInterrupt
                try:
                    frame = next(src)
                except StopIteration:
                    break
                t0 = time.perf_counter()
                result = tracker.step(frame.image)
                dt = time.perf_counter() - t0
            write(frame, result)
            stats.add(result, dt)
            on_frame(result)
    except KeyboardInterrupt:
        stopped = (EXIT_INTERRUPT, "interrupted")
    except (AffineTrackError, ValueError, TypeError, OSError, cv2.error) as exc:
        stopped = (EXIT_RUNTIME, str(exc) or type(exc).__name__)
    finally:
        src.close()
    expected = src.length
    if stopped is None and expected is not None and not src.live and stats.frames < expected:
        stopped = (
            EXIT_RUNTIME,
            f"the {src.kind} ended after {stats.frames} of the {expected} frames it declares "
            "(truncated or damaged?)",
        )
    return stopped


# ------------------------------------------------------------------------------ track
def cmd_track(args: argparse.Namespace) -> int:
    from affinetrack.io_csv import GazeWriter, TracksWriter

    roi = parse_roi(args.roi) if args.roi is not None else None
    config = parse_config(args.config)
    outputs = {
        "tracks": args.tracks,
        "gaze": args.gaze,
        "report": args.report,
        "overlay": args.overlay,
        "rerun": args.rerun,
    }
    if args.overlay is not None:
        from affinetrack.report import check_overlay_path

        try:
            check_overlay_path(args.overlay)
        except ValueError as exc:
            raise UsageError(f"--overlay: {exc}") from None
    if args.report is not None:
        _check_report_path(args.report)
    if args.rerun is not None:
        from affinetrack.rerun_log import import_rerun

        try:
            import_rerun()
        except ImportError as exc:
            raise UsageError(str(exc)) from None
        if Path(args.rerun).suffix.lower() != ".rrd":
            raise UsageError(f"--rerun {args.rerun!r}: a Rerun recording ends in .rrd")
    _make_tracker(args.method, None, args.backend, config)  # a bad --config fails here
    check_outputs(outputs, args.force)

    want_colour = args.overlay is not None or args.rerun is not None
    stats = _Stats()
    writers: list[Any] = []
    overlay_w = rerun_w = None

    # Frame 0 is processed before any output file is opened: a source whose first frame
    # cannot be used, or a roi outside the frame, is a usage error and leaves no files.
    try:
        stream = _start_stream(
            args.source, max_frames=args.max_frames, decoder=args.decoder,
            colour=want_colour, roi=roi, method=args.method, backend=args.backend,
            config=config, ego_motion=args.ego_motion,
        )  # fmt: skip
    except SourceError as exc:
        _err(str(exc))
        _native_notes(exc.messages)
        return EXIT_USAGE
    src = stream.src
    try:
        tracks_w = TracksWriter(args.tracks, atomic=True)
        writers.append(tracks_w)
        gaze_w = GazeWriter(args.gaze, atomic=True)
        writers.append(gaze_w)
        if args.overlay is not None:
            from affinetrack.report import OverlayWriter

            overlay_w = OverlayWriter(args.overlay, fps=src.fps or 25.0)
            writers.append(overlay_w)
        if args.rerun is not None:
            from affinetrack.rerun_log import RerunRecorder

            rerun_w = RerunRecorder(args.rerun)
            writers.append(rerun_w)
    except BaseException as exc:
        for w in writers:  # leave no half set of files behind
            w.discard()
        src.close()
        if isinstance(exc, (OSError, ValueError, RuntimeError)):
            _err(f"cannot write output: {exc}")
            _native_notes(src.messages.lines())
            return EXIT_USAGE
        raise

    def write(frame: Any, result: Any) -> None:
        tracks_w.write(result)
        gaze_w.write(result, frame.t)
        shown = frame.colour if frame.colour is not None else frame.image
        if overlay_w is not None:
            overlay_w.write(shown, result)
        if rerun_w is not None:
            rerun_w.log(shown, result, frame.t)

    bar = _Progress(None if src.live else src.length, args.quiet, "tracking")
    try:
        with _Interrupt() as intr:
            stopped = _track_frames(
                stream,
                write,
                stats,
                should_stop=lambda: intr.requested,
                on_frame=lambda r: bar.update(f"{r.mode} {r.n_matched + r.n_forced} matches"),
            )
    finally:
        bar.close()
    wall = time.perf_counter() - stream.t_opened

    code = EXIT_OK
    if stopped is not None:
        code = stopped[0]
        print(
            f"{PROG}: stopped at frame {stats.frames}: {' '.join(stopped[1].split())}",
            file=sys.stderr,
        )
    written: list[str] = []
    try:
        for w in (tracks_w, gaze_w):
            w.close()
            written.append(str(w.path))
        if overlay_w is not None:
            out = overlay_w.close()
            if out is not None:
                written.append(f"{out} ({overlay_w.codec_name})")
                if overlay_w.fallback_reason:
                    _note(f"overlay: {overlay_w.fallback_reason}; wrote a strip {out} instead")
                elif overlay_w.codec_note:
                    _note(f"overlay: {overlay_w.codec_note}")
        if rerun_w is not None:
            out = rerun_w.close()
            if out is not None:
                written.append(str(out))
        if args.report is not None and stats.frames > 0:
            from affinetrack.io_csv import part_path
            from affinetrack.report import plot_report

            part = part_path(args.report)
            try:
                plot_report(args.gaze, part)
                os.replace(part, args.report)
            finally:
                part.unlink(missing_ok=True)
            written.append(args.report)
    except KeyboardInterrupt:
        return EXIT_INTERRUPT
    except (OSError, ValueError) as exc:
        _err(f"cannot write the report/overlay: {exc}")
        code = code or EXIT_RUNTIME
    native = src.messages.lines()
    if overlay_w is not None:
        native += [ln for ln in overlay_w.messages.lines() if ln not in native]
    _native_notes(native)
    if not args.quiet:
        print(f"{PROG}: {stats.summary(wall)}")
        print(f"{PROG}: wrote {', '.join(written)}")
    return code


# ------------------------------------------------------------------------------ batch
def _ray_values_glued(argv: list[str]) -> list[str]:
    """``--ray videos.txt`` -> ``--ray= videos.txt``: a value after --ray that is an
    existing path (or does not look like an address) is a source, not the address."""
    out: list[str] = []
    for k, a in enumerate(argv):
        if a == "--ray" and k + 1 < len(argv):
            nxt = argv[k + 1]
            address = nxt in ("auto", "local") or (":" in nxt and not os.path.exists(nxt))
            if not nxt.startswith("-") and not address:
                out.append("--ray=")
                continue
        out.append(a)
    return out


def cmd_batch(args: argparse.Namespace) -> int:
    from affinetrack import batch

    if not args.sources:
        raise UsageError(
            "batch needs at least one SOURCE (a video, an image folder or a .txt list)"
        )
    roi = parse_roi(args.roi) if args.roi is not None else None
    config = parse_config(args.config)
    try:
        memory = batch.parse_size(args.task_memory)
    except ValueError as exc:
        raise UsageError(f"--task-memory: {exc}") from None
    interrupted = False
    t0 = time.perf_counter()
    try:
        results = batch.run(
            args.sources,
            args.out,
            engine="ray" if args.ray is not None else "local",
            workers=args.workers,
            method=args.method,
            roi=roi,
            config=config,
            max_frames=args.max_frames,
            decoder=args.decoder,
            backend=args.backend,
            ego_motion=args.ego_motion,
            resume=not args.force,
            progress=not args.quiet,
            ray_address=args.ray or None,
            task_memory=memory,
        )
    except (batch.BatchError, ImportError) as exc:
        raise UsageError(str(exc)) from None
    except batch.BatchInterrupted as exc:
        results, interrupted = exc.results, True
    except OSError as exc:  # e.g. the disk filled up while writing summary.csv
        _err(f"batch into {args.out!r} stopped: {exc}")
        return EXIT_RUNTIME
    wall = time.perf_counter() - t0
    failed = [r for r in results if r.status == "failed" and not r.interrupted]
    for r in failed:
        _err(f"{r.name}: {r.error}")
    summary_csv = Path(args.out) / "summary.csv"
    if interrupted:
        kept = sum(r.status in ("ok", "skipped") for r in results)
        _note(
            f"interrupted: {kept} of {len(results)} sources are finished and kept; "
            f"a rerun with the same options does the rest (see {summary_csv})"
        )
        return EXIT_INTERRUPT
    if not args.quiet:
        ok = sum(r.status == "ok" for r in results)
        skipped = sum(r.status == "skipped" for r in results)
        frames = sum(r.frames for r in results if r.status == "ok")
        rate = f" ({frames / wall:.1f} frames/s)" if wall > 0 and frames else ""
        print(
            f"{PROG}: {len(results)} sources: {ok} tracked, {skipped} finished before "
            f"(skipped), {len(failed)} failed; {frames} frames in {wall:.1f} s{rate}"
        )
        print(f"{PROG}: wrote {summary_csv}")
    return EXIT_RUNTIME if failed else EXIT_OK


# ------------------------------------------------------------------------------ demo
_DEMO_ROWS = (
    # (label, key, format, unit)
    ("tracker speed", "fps", "{:.1f}", "fps"),
    ("matches per frame", "matches", "{:.1f}", ""),
    ("  of which forced", "forced", "{:.1f}", ""),
    ("rejected per frame", "rejected", "{:.1f}", ""),
    ("AFFINE mode", "affine_pct", "{:.0f}", "% of frames"),
    ("correct matches per frame, all tracks", "correct_per_frame", "{:.1f}", ""),
    ("  tracks born on the object", "obj_correct_per_frame", "{:.1f}", ""),
    ("false-match rate, all tracks", "false_rate_pct", "{:.1f}", "%"),
    ("  tracks born on the object", "obj_false_rate_pct", "{:.1f}", "%"),
    ("median error, all tracks", "median_error", "{:.2f}", "px"),
    ("recoveries, correct (object tracks)", "recoveries_correct", "{:.0f}", ""),
    ("recoveries, false (object tracks)", "recoveries_false", "{:.0f}", ""),
    ("gaze fixity (RMS)", "gaze_fixity", "{:.2f}", "px"),
    ("centre-of-mass fixity (RMS)", "com_fixity", "{:.2f}", "px"),
    ("gaze jitter (RMS)", "gaze_jitter", "{:.2f}", "px/frame^2"),
    ("centre-of-mass jitter (RMS)", "com_jitter", "{:.2f}", "px/frame^2"),
    ("track survival", "survival", "{:.1f}", "frames"),
)


def _run_demo_method(scene, frames, method, backend, quiet) -> tuple[list[Any], float]:
    tracker = _make_tracker(method, scene.object_roi(0), backend, {})
    results = []
    seconds = 0.0
    bar = _progress(len(frames), quiet, f"tracking ({method})")
    try:
        for frame in frames:
            t0 = time.perf_counter()
            results.append(tracker.step(frame))
            seconds += time.perf_counter() - t0
            bar.update(1)
    finally:
        bar.close()
    return results, seconds


def _demo_metrics(results, seconds, scene) -> dict[str, Any]:
    n = len(results)
    m: dict[str, Any] = {
        "fps": n / seconds if seconds > 0 else math.nan,
        "matches": float(np.mean([r.n_matched + r.n_forced for r in results])),
        "forced": float(np.mean([r.n_forced for r in results])),
        "rejected": float(np.mean([r.n_rejected for r in results])),
        "affine_pct": 100.0 * sum(r.mode == "affine" for r in results) / n,
    }
    try:
        from affinetrack.eval.metrics import RunRecord, SceneTruth, score
    except ImportError as exc:
        m["_note"] = f"accuracy not available ({exc})"
        return m
    name = str(results[0].mode) if results else "run"
    sc = score(RunRecord.from_results(name, results, seconds), SceneTruth(scene))
    for key in (
        "correct_per_frame",
        "median_error",
        "gaze_fixity",
        "com_fixity",
        "gaze_jitter",
        "com_jitter",
        "survival",
    ):
        m[key] = sc.get(key, math.nan)
    fr = sc.get("false_rate", math.nan)
    m["false_rate_pct"] = 100.0 * fr if fr is not None else math.nan
    obj = sc.get("groups", {}).get("object", {})
    m["obj_correct_per_frame"] = obj.get("correct_per_frame", math.nan)
    m["obj_false_rate_pct"] = 100.0 * obj.get("false_rate", math.nan)
    m["recoveries_correct"] = obj.get("recoveries_correct", math.nan)
    m["recoveries_false"] = obj.get("recoveries_false", math.nan)
    return m


def _demo_table(metrics: dict[str, dict[str, Any]]) -> str:
    names = list(metrics)
    width = max(len(r[0]) for r in _DEMO_ROWS) + 2
    head = " " * width + "".join(f"{n:>10}" for n in names) + "   unit"
    lines = [head]
    for label, key, fmt, unit in _DEMO_ROWS:
        cells = []
        for n in names:
            v = metrics[n].get(key, math.nan)
            if v is None or (isinstance(v, float) and not math.isfinite(v)):
                cells.append(f"{'-':>10}")
            else:
                cells.append(f"{fmt.format(v):>10}")
        lines.append(f"{label:<{width}}" + "".join(cells) + f"   {unit}".rstrip())
    return "\n".join(lines)


def cmd_demo(args: argparse.Namespace) -> int:
    from affinetrack.eval.synthetic import Scene
    from affinetrack.io_csv import GazeWriter, TracksWriter
    from affinetrack.report import OverlayWriter, plot_report

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {str(out)!r} exists and is not a folder")
    methods = ("affine", "kalman") if args.method == "both" else (args.method,)
    # Fail early (before rendering) if the backend is missing.
    _make_tracker(methods[0], None, args.backend, {})
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot create --out folder: {exc}") from None

    t_all = time.perf_counter()
    scene = Scene(n_frames=args.frames, seed=args.seed)
    bar = _progress(scene.n_frames, args.quiet, "rendering")
    frames = []
    for k in range(scene.n_frames):
        frames.append(scene.frame(k))
        bar.update(1)
    bar.close()

    runs: dict[str, tuple[list[Any], float]] = {}
    for method in methods:
        runs[method] = _run_demo_method(scene, frames, method, args.backend, args.quiet)
    metrics = {m: _demo_metrics(res, sec, scene) for m, (res, sec) in runs.items()}

    primary = methods[0]
    written = []
    for method, (results, _sec) in runs.items():
        suffix = "" if method == primary else f"_{method}"
        tpath, gpath = out / f"tracks{suffix}.csv", out / f"gaze{suffix}.csv"
        with TracksWriter(tpath) as tw, GazeWriter(gpath) as gw:
            for r in results:
                tw.write(r)
                gw.write(r)
        written += [str(tpath), str(gpath)]
    res_p = runs[primary][0]
    kal = runs["kalman"][0] if primary == "affine" and "kalman" in runs else None
    report = plot_report(
        res_p,
        out / "report.png",
        kalman=kal,
        title=f"affinetrack demo: synthetic scene, {scene.n_frames} frames, "
        f"{scene.width}x{scene.height}, method {primary}"
        + (" (dashed: Kalman-only run)" if kal is not None else ""),
    )
    written.append(str(report))
    ow = OverlayWriter(out / "overlay.mp4", fps=25.0)
    with ow:
        for frame, r in zip(frames, res_p):
            ow.write(frame, r)
    if ow.path.exists():
        written.append(str(ow.path))
    if ow.fallback_reason:
        _note(f"overlay: {ow.fallback_reason}; wrote {ow.path} instead")
    elif ow.codec_note:
        _note(f"overlay: {ow.codec_note}")

    wall = time.perf_counter() - t_all
    change = f", abrupt change at frame {scene.change_frames[0]}" if scene.change_frames else ""
    occl = (
        f", occluder over frames {scene.occluder_frames.start}-{scene.occluder_frames.stop - 1}"
        if len(scene.occluder_frames)
        else ""
    )
    print(
        f"{PROG} demo: synthetic scene, {scene.n_frames} frames {scene.width}x{scene.height}"
        f"{occl}{change}; backend {args.backend}"
    )
    print(_demo_table(metrics))
    for m, vals in metrics.items():
        if "_note" in vals:
            print(f"{m}: {vals['_note']}")
    print(
        "correct: within 2 px of the true point; false: over 5 px off or not visible; "
        "fixity: RMS distance from the best fixed object point (lower is steadier)"
    )
    print(f"{PROG} demo: done in {wall:.1f} s; wrote {', '.join(written)}")
    return EXIT_OK


# ------------------------------------------------------------------------------ main
def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (0, 1, 2 or 130)."""
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = parser.parse_args(_ray_values_glued(_roi_values_glued([str(a) for a in argv])))
    except SystemExit as exc:  # --help, --version, or a usage error
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    if getattr(args, "func", None) is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        return int(args.func(args))
    except UsageError as exc:
        _err(str(exc))
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPT
