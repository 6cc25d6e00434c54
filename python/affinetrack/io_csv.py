"""The two CSV files a run writes and others read: ``tracks.csv`` and ``gaze.csv``.

Both writers stream: the header is written when the file is opened and each frame's rows
are written and flushed as soon as that frame has been processed, so an interrupted run
keeps every finished frame. Both are context managers. With ``atomic=True`` (what the
command line uses) the rows stream into a temporary file next to the target,
``.NAME.part-PID``, which `close()` renames onto the target: an existing file is replaced
in one step, never left half written. Column names and state words are
part of the interface (SPEC "Files others read"); they are documented here and in
``docs/cli.md`` and must stay stable.

Number format: plain decimal text, ``nan`` for a value that is not defined in a frame (for
example the RMS error before an affine basis exists). Files are UTF-8 with ``\\n`` line
ends and a single header line.

``tracks.csv`` -- one row per track alive after the frame, per frame::

    frame  int    0-based frame index (contiguous: 0, 1, 2, ...)
    id     int    track id, unique over the run, never reused
    x, y   float  image position in px, 3 decimals; (0, 0) is the centre of the top-left
                  pixel, x right, y down
    state  word   new       first seen in this frame (a detected corner starting a track)
                  matched   matched by its Kalman filter (or, when the detector missed
                            it, found by its template near the prediction) and kept by
                            the structure test
                  forced    recovered through the affine structure (a forced match)
                  rejected  a Kalman match the structure rejected; x, y is where that
                            false match was
                  predicted not observed in this frame; x, y is the filter's prediction

    member word   object      in the object set (its affine structure admitted)
                  background  moved with the background over its recent frames
                  unknown     neither (yet): too new, or not told apart

Only ``new``, ``matched`` and ``forced`` rows claim the corner was seen at (x, y). The
``member`` column was added after the first release; `read_tracks` also reads files
without it (their member is ``unknown``).

``gaze.csv`` -- one row per frame::

    frame               int    0-based frame index
    x, y                float  gaze (fixation) point in px: in AFFINE mode the projection
                               of the affine origin (the translation column of h); in KALMAN
                               mode the centre of mass of the matched corners
    mode                word   kalman | affine -- the tracker's mode after this frame
    com_x, com_y        float  centre of mass of the Kalman-matched corners (px)
    n_detected          int    Harris corners detected in the fovea (plus margin)
    n_matched           int    corners matched by their Kalman filter and kept
    n_rejected          int    Kalman matches rejected by the affine structure
    n_forced            int    forced matches (recovered through the structure)
    n_new               int    new tracks started
    n_predicted         int    tracks not observed (position predicted)
    n_tracks            int    tracks alive after the frame (= rows in tracks.csv)
    n_total             int    total matches = n_matched + n_forced
    rms_error           float  RMS per-pixel error (px) of the structure prediction over
                               the matched corners; nan without a basis
    structure_variance  float  average variance of the corners' affine coordinates
                               (alpha, beta, gamma); nan while no structure is known
    gaze_speed          float  gaze displacement since the previous frame (px/frame)
    h_valid             0|1    1 when the affine basis h of this frame is defined
    h11 ... h24         float  the 2 x 4 basis h, row-major: (x, y) = h (alpha, beta,
                               gamma, 1); columns 1-3 are the basis vectors as image
                               vectors (px per affine unit), column 4 the translation (px);
                               nan when h_valid is 0
    t                   float  time of the frame in seconds (its timestamp in the video
                               or stream; arrival time since opening for a camera); nan
                               when unknown (image files). Appended last so readers that
                               go by position keep working; `read_gaze` also reads files
                               written before it existed (t = nan).
    ego_dx, ego_dy      float  the camera displacement (px) the prediction used this frame
                               (the image moves by minus it): given per frame, estimated
                               (``--ego-motion auto``), or 0
    ego_conf            float  confidence of the estimate, the fraction of the voting
                               blocks that agreed (0 when they did not agree and the coarse
                               global vector was used); nan when nothing was estimated (no
                               ``--ego-motion``, or the first frame). Appended after ``t``;
                               files without these three columns read with ego_dx = ego_dy
                               = 0, ego_conf = nan.
    basis_inliers       float  the model's health in AFFINE mode: the share of the basis
                               set (the object set's core h is fitted to) inside the
                               structure gate under the first fit; nan in KALMAN mode
    basis_residual      float  the basis set's median normalised residual d^T C^-1 d under
                               that fit (C without the fit's own variance; the median of
                               chi^2(2) is 1.39; the local fit's when a first fit above
                               robust_fit_residual was replaced); nan in KALMAN mode.
                               Both appended after ``ego_conf``; older files read with
                               nan.

`read_tracks` and `read_gaze` return NumPy structured arrays with these field names
(``state`` and ``mode`` as strings, ``h_valid`` as bool).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from affinetrack.codes import MEMBER_NAMES, MODE_NAMES, STATE_NAMES

__all__ = [
    "GAZE_COLUMNS",
    "GAZE_COLUMNS_V1",
    "GAZE_COLUMNS_V2",
    "GAZE_COLUMNS_V3",
    "GAZE_DTYPE",
    "STATE_WORDS",
    "LEGACY_TRACKS_COLUMNS",
    "MEMBER_WORDS",
    "TRACKS_COLUMNS",
    "TRACKS_DTYPE",
    "GazeWriter",
    "TracksWriter",
    "gaze_array",
    "part_path",
    "read_gaze",
    "read_tracks",
]

#: Column names of tracks.csv, in order.
TRACKS_COLUMNS = ("frame", "id", "x", "y", "state", "member")
#: tracks.csv as written before the member column (still read).
LEGACY_TRACKS_COLUMNS = TRACKS_COLUMNS[:5]
#: The member words of tracks.csv, indexed by the code of `FrameResult.member`.
MEMBER_WORDS = tuple(MEMBER_NAMES)
#: The state words of tracks.csv, indexed by the state code of `FrameResult.state`.
STATE_WORDS = tuple(STATE_NAMES)
#: Column names of gaze.csv, in order.
GAZE_COLUMNS = (
    "frame", "x", "y", "mode", "com_x", "com_y",
    "n_detected", "n_matched", "n_rejected", "n_forced", "n_new", "n_predicted",
    "n_tracks", "n_total", "rms_error", "structure_variance", "gaze_speed", "h_valid",
    "h11", "h12", "h13", "h14", "h21", "h22", "h23", "h24", "t",
    "ego_dx", "ego_dy", "ego_conf", "basis_inliers", "basis_residual",
)  # fmt: skip
#: The columns of gaze.csv files written before the model-health columns were appended.
GAZE_COLUMNS_V3 = GAZE_COLUMNS[:-2]
#: The columns of gaze.csv files written before the ego-motion columns were appended.
GAZE_COLUMNS_V2 = GAZE_COLUMNS_V3[:-3]
#: The columns of gaze.csv files written before the ``t`` column was appended.
GAZE_COLUMNS_V1 = GAZE_COLUMNS_V2[:-1]

_COUNT_COLUMNS = (
    "n_detected", "n_matched", "n_rejected", "n_forced", "n_new", "n_predicted",
    "n_tracks", "n_total",
)  # fmt: skip
_H_COLUMNS = GAZE_COLUMNS[18:26]

TRACKS_DTYPE = np.dtype(
    [("frame", np.int64), ("id", np.int64), ("x", np.float64), ("y", np.float64),
     ("state", "U9"), ("member", "U10")]
)  # fmt: skip

GAZE_DTYPE = np.dtype(
    [("frame", np.int64), ("x", np.float64), ("y", np.float64), ("mode", "U6"),
     ("com_x", np.float64), ("com_y", np.float64)]
    + [(c, np.int64) for c in _COUNT_COLUMNS]
    + [("rms_error", np.float64), ("structure_variance", np.float64),
       ("gaze_speed", np.float64), ("h_valid", np.bool_)]
    + [(c, np.float64) for c in _H_COLUMNS]
    + [("t", np.float64)]
    + [("ego_dx", np.float64), ("ego_dy", np.float64), ("ego_conf", np.float64)]
    + [("basis_inliers", np.float64), ("basis_residual", np.float64)]
)  # fmt: skip


def _fmt(value: float, spec: str) -> str:
    v = float(value)
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return format(v, spec)


def part_path(path: str | os.PathLike[str]) -> Path:
    """The temporary name a file is written under before it replaces `path`: a hidden
    ``.NAME.part-PID`` + the same suffix, in the same folder (so the rename is atomic and
    a writer that goes by the suffix, like OpenCV's, still sees it)."""
    p = Path(path)
    return p.with_name(f".{p.stem}.part-{os.getpid()}{p.suffix}")


class _CsvWriter:
    """Common part: open, header, flush per frame, close (and rename when atomic).

    path: the file to write. Its folder must exist (FileNotFoundError otherwise; the
    command line checks and explains before the first frame). atomic: stream into
    `part_path(path)` and rename it onto `path` at `close()`; `discard()` instead removes
    the temporary file and leaves `path` untouched.
    """

    columns: tuple[str, ...] = ()

    def __init__(self, path: str | os.PathLike[str], *, atomic: bool = False):
        self.path = Path(path)
        self.atomic = bool(atomic)
        self._target = part_path(self.path) if self.atomic else self.path
        self._fh: TextIO | None = open(self._target, "w", encoding="utf-8", newline="\n")
        self._fh.write(",".join(self.columns) + "\n")
        self._fh.flush()
        self.frames_written = 0

    @property
    def writing_to(self) -> Path:
        """The file the rows are going to now (the temporary file while atomic)."""
        return self._target

    def _emit(self, text: str) -> None:
        if self._fh is None:
            raise ValueError(f"{type(self).__name__} for {str(self.path)!r} is closed")
        self._fh.write(text)
        self._fh.flush()
        self.frames_written += 1

    @property
    def closed(self) -> bool:
        return self._fh is None

    def close(self) -> None:
        """Flush and close; when atomic, rename the temporary file onto `path`."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
            if self.atomic:
                os.replace(self._target, self.path)

    def discard(self) -> None:
        """Close without keeping anything: an atomic writer removes its temporary file
        (an existing `path` is untouched); a plain writer removes `path`."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        self._target.unlink(missing_ok=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            if self.atomic:
                self.discard()  # never rename a file nobody closed
            else:
                self.close()
        except Exception:
            pass


class TracksWriter(_CsvWriter):
    """Stream ``tracks.csv``: ``frame,id,x,y,state,member``, one row per track per frame.

    ``with TracksWriter("tracks.csv") as w: w.write(result)`` for each `FrameResult`
    (anything with ``frame_index``, ``ids``, ``xy``, ``state`` and ``member`` codes; without
    ``member`` the rows say ``unknown``). Each call writes
    the frame's rows and flushes them to the file.
    """

    columns = TRACKS_COLUMNS

    def write(self, result: Any) -> None:
        """Append the rows of one frame and flush."""
        member = getattr(result, "member", None)
        self.write_rows(result.frame_index, result.ids, result.xy, result.state, member)

    def write_rows(self, frame: int, ids: Any, xy: Any, state: Any, member: Any = None) -> None:
        """Append one frame given its arrays: ids (n,), xy (n, 2) px, state codes (n,),
        member codes (n,) (None: all ``unknown``)."""
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        codes = np.asarray(state).reshape(-1)
        if member is None:
            member = np.zeros(len(ids), dtype=np.int64)
        mcodes = np.asarray(member).reshape(-1)
        if not (len(ids) == len(xy) == len(codes) == len(mcodes)):
            raise ValueError(
                f"frame {frame}: ids, xy, state and member differ in length "
                f"({len(ids)}, {len(xy)}, {len(codes)}, {len(mcodes)})"
            )
        words, mwords = STATE_WORDS, MEMBER_WORDS
        f = int(frame)
        lines = [
            f"{f},{i},{_fmt(x, '.3f')},{_fmt(y, '.3f')},{words[s]},{mwords[m]}\n"
            for i, (x, y), s, m in zip(
                ids.tolist(),
                xy.tolist(),
                codes.astype(np.int64).tolist(),
                mcodes.astype(np.int64).tolist(),
            )
        ]
        self._emit("".join(lines))


class GazeWriter(_CsvWriter):
    """Stream ``gaze.csv``: one row per frame (columns in `GAZE_COLUMNS`, see the module
    docstring). ``with GazeWriter("gaze.csv") as w: w.write(result)``."""

    columns = GAZE_COLUMNS

    def write(self, result: Any, t: float = math.nan) -> None:
        """Append the row of one `FrameResult` and flush; `t` is the frame's time in
        seconds (nan when unknown)."""
        mode = result.mode if isinstance(result.mode, str) else MODE_NAMES[int(result.mode)]
        h_valid = bool(result.h_valid)
        h = np.asarray(result.h, dtype=np.float64).reshape(2, 4)
        n_total = int(result.n_matched) + int(result.n_forced)
        fields = [
            str(int(result.frame_index)),
            _fmt(result.gaze[0], ".3f"),
            _fmt(result.gaze[1], ".3f"),
            mode,
            _fmt(result.com[0], ".3f"),
            _fmt(result.com[1], ".3f"),
            str(int(result.n_detected)),
            str(int(result.n_matched)),
            str(int(result.n_rejected)),
            str(int(result.n_forced)),
            str(int(result.n_new)),
            str(int(result.n_predicted)),
            str(int(result.n_tracks)),
            str(n_total),
            _fmt(result.rms_error, ".4f"),
            _fmt(result.structure_variance, ".6g"),
            _fmt(result.gaze_speed, ".4f"),
            "1" if h_valid else "0",
        ]
        fields += [_fmt(v, ".6f") if h_valid else "nan" for v in h.reshape(-1).tolist()]
        fields.append(_fmt(t, ".6f"))
        ego = getattr(result, "ego_motion", (0.0, 0.0))
        fields += [_fmt(ego[0], ".3f"), _fmt(ego[1], ".3f")]
        fields.append(_fmt(getattr(result, "ego_confidence", math.nan), ".4f"))
        fields.append(_fmt(getattr(result, "basis_inliers", math.nan), ".4f"))
        fields.append(_fmt(getattr(result, "basis_residual", math.nan), ".6g"))
        self._emit(",".join(fields) + "\n")


# ----------------------------------------------------------------------------- reading
def _read_rows(
    path: str | os.PathLike[str], columns: tuple[str, ...], *older: tuple[str, ...]
) -> list[list[str]]:
    """Rows of a CSV written by the writers above; checks the header (`columns`, or one
    of the `older` column lists). A last line cut short by an interrupted write (no
    newline, wrong field count) is dropped."""
    p = Path(path)
    with open(p, encoding="utf-8", newline="") as fh:
        text = fh.read()
    lines = text.split("\n")
    header = lines[0].strip().split(",") if lines and lines[0].strip() else []
    got = tuple(h.strip() for h in header)
    if got != columns and got in older:
        columns = got
    if got != columns:
        raise ValueError(
            f"{str(p)!r} does not look like an affinetrack {p.name}-style file: header "
            f"{','.join(header)!r}, expected {','.join(columns)!r}"
        )
    body = lines[1:]
    complete = text.endswith("\n")
    rows = []
    for n, line in enumerate(body):
        line = line.rstrip("\r")
        if not line:
            continue
        parts = line.split(",")
        if len(parts) != len(columns):
            if n == len(body) - 1 and not complete:
                break  # truncated last line of an interrupted run
            raise ValueError(
                f"{str(p)!r} line {n + 2}: {len(parts)} fields, expected {len(columns)}"
            )
        rows.append(parts)
    return rows


def read_tracks(path: str | os.PathLike[str]) -> np.ndarray:
    """Read ``tracks.csv`` into a structured array with fields frame, id, x, y, state,
    member (dtype `TRACKS_DTYPE`; ``state`` and ``member`` hold the words; a file without
    the member column reads as ``unknown``). Raises ValueError on a wrong header or
    malformed row, FileNotFoundError if missing."""
    rows = _read_rows(path, TRACKS_COLUMNS, LEGACY_TRACKS_COLUMNS)
    out = np.empty(len(rows), dtype=TRACKS_DTYPE)
    if rows:
        cols = list(zip(*rows))
        out["frame"] = np.asarray(cols[0], dtype=np.int64)
        out["id"] = np.asarray(cols[1], dtype=np.int64)
        out["x"] = np.asarray(cols[2], dtype=np.float64)
        out["y"] = np.asarray(cols[3], dtype=np.float64)
        out["state"] = np.asarray(cols[4], dtype="U9")
        bad = sorted(set(cols[4]) - set(STATE_WORDS))
        if bad:
            raise ValueError(f"{str(path)!r}: unknown state word(s) {bad}")
        out["member"] = np.asarray(cols[5], dtype="U10") if len(cols) > 5 else "unknown"
        bad = sorted(set(out["member"].tolist()) - set(MEMBER_WORDS))
        if bad:
            raise ValueError(f"{str(path)!r}: unknown member word(s) {bad}")
    return out


def read_gaze(path: str | os.PathLike[str]) -> np.ndarray:
    """Read ``gaze.csv`` into a structured array with one record per frame (dtype
    `GAZE_DTYPE`, field names = `GAZE_COLUMNS`; ``mode`` is the word, ``h_valid`` a bool).
    A file written before the ``t`` column existed reads with ``t`` = nan, one written
    before the ego-motion columns with ego_dx = ego_dy = 0 and ego_conf = nan, one
    written before the model-health columns with basis_inliers = basis_residual = nan.
    Raises ValueError on a wrong header or malformed row, FileNotFoundError if missing."""
    rows = _read_rows(path, GAZE_COLUMNS, GAZE_COLUMNS_V3, GAZE_COLUMNS_V2, GAZE_COLUMNS_V1)
    out = np.empty(len(rows), dtype=GAZE_DTYPE)
    out["t"] = math.nan
    out["ego_dx"] = out["ego_dy"] = 0.0
    out["ego_conf"] = out["basis_inliers"] = out["basis_residual"] = math.nan
    if rows:
        cols = list(zip(*rows))
        for j, name in enumerate(GAZE_COLUMNS[: len(cols)]):
            if name == "mode":
                out[name] = np.asarray(cols[j], dtype="U6")
            elif name == "h_valid":
                out[name] = np.asarray(cols[j], dtype=np.int64) != 0
            else:
                out[name] = np.asarray(cols[j], dtype=GAZE_DTYPE[name])
    return out


def gaze_array(results: Any) -> np.ndarray:
    """The `GAZE_DTYPE` records (what `read_gaze` returns) of an iterable of FrameResults,
    without going through a file."""
    results = list(results)
    out = np.empty(len(results), dtype=GAZE_DTYPE)
    for k, r in enumerate(results):
        h_valid = bool(r.h_valid)
        h = np.asarray(r.h, dtype=np.float64).reshape(-1)
        rec = out[k]
        rec["frame"] = int(r.frame_index)
        rec["x"], rec["y"] = float(r.gaze[0]), float(r.gaze[1])
        rec["mode"] = r.mode if isinstance(r.mode, str) else MODE_NAMES[int(r.mode)]
        rec["com_x"], rec["com_y"] = float(r.com[0]), float(r.com[1])
        for c in _COUNT_COLUMNS[:-1]:
            rec[c] = int(getattr(r, c))
        rec["n_total"] = int(r.n_matched) + int(r.n_forced)
        rec["rms_error"] = float(r.rms_error)
        rec["structure_variance"] = float(r.structure_variance)
        rec["gaze_speed"] = float(r.gaze_speed)
        rec["h_valid"] = h_valid
        for c, v in zip(_H_COLUMNS, h.tolist()):
            rec[c] = v if h_valid else math.nan
        rec["t"] = float(getattr(r, "t", math.nan))
        ego = getattr(r, "ego_motion", (0.0, 0.0))
        rec["ego_dx"], rec["ego_dy"] = float(ego[0]), float(ego[1])
        rec["ego_conf"] = float(getattr(r, "ego_confidence", math.nan))
        rec["basis_inliers"] = float(getattr(r, "basis_inliers", math.nan))
        rec["basis_residual"] = float(getattr(r, "basis_residual", math.nan))
    return out
