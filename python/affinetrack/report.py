"""Figures of a run: the paper's plots in one PNG, and per-frame overlay images/videos.

`plot_report(run, path, kalman=None)` draws, against frame number: the matches per frame
(Kalman-matched, forced, rejected, total; the Kalman-only run's total when given), the RMS
per-pixel error of the structure prediction (affine vs Kalman-only), the gaze X and Y
(affine gaze vs centre of mass), the camera speed (gaze vs centre of mass), the average
structure variance, and the affine basis h over time (its three basis vectors' x/y
components, and its translation). Frames in KALMAN mode are shaded grey.

`draw_overlay(frame, result)` draws one frame's corners coloured by state, the fovea, the
gaze and the centre of mass; `OverlayWriter` / `write_overlay` stream those into a video
(``.mp4``/``.avi``) or, when no video can be written, a strip of ~6 frames (``.png``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from affinetrack.codes import STATE_NAMES
from affinetrack.io_csv import GAZE_DTYPE, gaze_array, read_gaze

__all__ = [
    "STATE_COLOURS",
    "OverlayWriter",
    "draw_overlay",
    "load_run",
    "plot_report",
    "write_overlay",
]

# ------------------------------------------------------------------------------ run data


def load_run(run: Any) -> np.ndarray:
    """A run's per-frame records (`affinetrack.io_csv.GAZE_DTYPE`) from a gaze.csv path,
    an array `read_gaze` returned, or an iterable of `FrameResult`."""
    if isinstance(run, (str, os.PathLike)):
        return read_gaze(run)
    if isinstance(run, np.ndarray) and run.dtype.names is not None:
        missing = [n for n in GAZE_DTYPE.names if n not in run.dtype.names]
        if missing:
            raise ValueError(f"run records lack field(s) {missing}")
        return run
    return gaze_array(run)


def _speed(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """|p(k) - p(k-1)| in px/frame; nan at frame 0 and wherever either point is undefined."""
    out = np.full(len(x), np.nan)
    if len(x) > 1:
        out[1:] = np.hypot(np.diff(x), np.diff(y))
    return out


def _kalman_spans(frames: np.ndarray, mode: np.ndarray) -> list[tuple[float, float]]:
    """(start, end) frame spans, half a frame either side, of consecutive KALMAN frames."""
    spans = []
    start = None
    for f, m in zip(frames.tolist(), mode.tolist()):
        if m != "affine" and start is None:
            start = f
        elif m == "affine" and start is not None:
            spans.append((start - 0.5, f - 0.5))
            start = None
    if start is not None:
        spans.append((start - 0.5, frames[-1] + 0.5))
    return spans


def plot_report(
    gaze_csv_or_results: Any,
    path: str | os.PathLike[str],
    *,
    kalman: Any = None,
    title: str | None = None,
    dpi: int = 110,
) -> Path:
    """Draw the paper's figures for one run into a PNG at `path`; returns the path.

    gaze_csv_or_results: a gaze.csv path, `read_gaze` records, or a list of FrameResults
    (normally of an ``method="affine"`` run). kalman: the same for a Kalman-only
    (``method="kalman"``) run on the same frames, drawn for comparison (total matches,
    RMS error). title: headline (default: a summary of the run).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    run = load_run(gaze_csv_or_results)
    kal = load_run(kalman) if kalman is not None else None
    if len(run) == 0:
        raise ValueError("the run has no frames to plot")
    f = run["frame"].astype(float)
    spans = _kalman_spans(run["frame"], run["mode"])
    n_aff = int(np.count_nonzero(run["mode"] == "affine"))

    fig, axes = plt.subplots(4, 2, figsize=(14, 15.5), sharex=True)
    (ax_m, ax_e), (ax_gx, ax_gy), (ax_s, ax_v), (ax_b, ax_t) = axes

    def shade(ax) -> None:
        for a, b in spans:
            ax.axvspan(a, b, color="0.88", lw=0, zorder=0)

    def kalman_patch():
        from matplotlib.patches import Patch

        return Patch(facecolor="0.88", label="KALMAN mode (no basis applied)")

    def note_empty(ax, arrays, text) -> None:
        if all(np.all(~np.isfinite(a)) for a in arrays):
            ax.text(
                0.5,
                0.5,
                text,
                transform=ax.transAxes,
                ha="center",
                va="center",
                color="0.4",
                fontsize=10,
            )

    # 1. Matches per frame.
    shade(ax_m)
    ax_m.plot(f, run["n_total"], color="black", lw=1.8, label="total (matched + forced)")
    ax_m.plot(f, run["n_matched"], color="tab:green", lw=1.2, label="Kalman-matched (kept)")
    ax_m.plot(f, run["n_forced"], color="tab:cyan", lw=1.2, label="forced (affine structure)")
    ax_m.plot(f, run["n_rejected"], color="tab:red", lw=1.2, label="rejected by structure")
    if kal is not None:
        ax_m.plot(
            kal["frame"],
            kal["n_total"],
            color="tab:purple",
            lw=1.4,
            ls="--",
            label="total, Kalman-only run",
        )
    handles, _ = ax_m.get_legend_handles_labels()
    if spans:
        handles.append(kalman_patch())
    top = max(
        float(np.max(run["n_total"])),
        float(np.max(kal["n_total"])) if kal is not None and len(kal) else 0.0,
        1.0,
    )
    ax_m.set_ylim(0, 1.45 * top)  # room for the legend above the curves
    ax_m.legend(handles=handles, fontsize=8, loc="upper center", ncol=2)
    ax_m.set_title("Matches per frame")
    ax_m.set_ylabel("corners per frame")

    # 2. RMS error of the structure prediction.
    shade(ax_e)
    name = "affine run" if n_aff else "this run"
    ax_e.plot(f, run["rms_error"], color="tab:blue", lw=1.4, label=name)
    arrays = [run["rms_error"]]
    if kal is not None:
        ax_e.plot(
            kal["frame"],
            kal["rms_error"],
            color="tab:purple",
            lw=1.2,
            ls="--",
            label="Kalman-only run",
        )
        arrays.append(kal["rms_error"])
        ax_e.legend(fontsize=8)
    note_empty(ax_e, arrays, "no affine basis in this run")
    ax_e.set_title("RMS per-pixel error of the structure prediction")
    ax_e.set_ylabel("RMS error (px)")
    ax_e.set_ylim(bottom=0)

    # 3-4. Gaze X and Y.
    for ax, key, ckey, name in ((ax_gx, "x", "com_x", "X"), (ax_gy, "y", "com_y", "Y")):
        shade(ax)
        ax.plot(f, run[ckey], color="tab:orange", lw=1.0, label="centre of mass")
        ax.plot(f, run[key], color="tab:blue", lw=1.6, label="gaze (affine origin)")
        ax.set_title(f"Gaze {name}")
        ax.set_ylabel(f"image {name.lower()} (px)")
        ax.legend(fontsize=8)

    # 5. Camera speed.
    shade(ax_s)
    ax_s.plot(
        f, _speed(run["com_x"], run["com_y"]), color="tab:orange", lw=1.0, label="centre of mass"
    )
    ax_s.plot(f, run["gaze_speed"], color="tab:blue", lw=1.6, label="gaze")
    ax_s.set_title("Camera speed (gaze demand change)")
    ax_s.set_ylabel("speed (px/frame)")
    ax_s.set_ylim(bottom=0)
    ax_s.legend(fontsize=8)

    # 6. Average structure variance.
    shade(ax_v)
    sv = run["structure_variance"]
    ok = np.isfinite(sv) & (sv > 0)
    ax_v.plot(f, np.where(ok, sv, np.nan), color="tab:brown", lw=1.4)
    if ok.any():
        ax_v.set_yscale("log")
    note_empty(ax_v, [np.where(ok, sv, np.nan)], "no affine structure in this run")
    ax_v.set_title("Average structure variance")
    ax_v.set_ylabel("variance of (α, β, γ) (affine units²)")

    # 7. Basis vectors.
    shade(ax_b)
    colours = ("tab:red", "tab:green", "tab:blue")
    for j, (name, c) in enumerate(zip(("α", "β", "γ"), colours)):
        ax_b.plot(f, run[f"h1{j + 1}"], color=c, lw=1.4, label=f"{name} basis vector, x")
        ax_b.plot(f, run[f"h2{j + 1}"], color=c, lw=1.2, ls="--", label=f"{name} basis vector, y")
    note_empty(ax_b, [run["h11"]], "no affine basis in this run")
    ax_b.set_title("Affine basis vectors (columns 1-3 of h)")
    ax_b.set_ylabel("component (px per affine unit)")
    ax_b.legend(fontsize=8, ncol=3)

    # 8. Translation of the basis.
    shade(ax_t)
    ax_t.plot(f, run["h14"], color="tab:blue", lw=1.4, label="x")
    ax_t.plot(f, run["h24"], color="tab:blue", lw=1.2, ls="--", label="y")
    note_empty(ax_t, [run["h14"]], "no affine basis in this run")
    ax_t.set_title("Basis translation (column 4 of h: the affine origin)")
    ax_t.set_ylabel("image position (px)")
    ax_t.legend(fontsize=8)

    for ax in axes.ravel():
        ax.grid(True, color="0.8", lw=0.5)
        ax.set_xlim(f[0] - 0.5, f[-1] + 0.5)
    for ax in axes[-1]:
        ax.set_xlabel("frame")
        ax.tick_params(labelbottom=True)

    if title is None:
        title = (
            f"affinetrack run: {len(run)} frames, AFFINE mode in {100.0 * n_aff / len(run):.0f}%"
            f" of frames, {np.mean(run['n_total']):.1f} matches/frame "
            f"({np.mean(run['n_forced']):.1f} forced, {np.mean(run['n_rejected']):.1f} rejected)"
        )
        if kal is not None and len(kal):
            title += f"; Kalman-only {np.mean(kal['n_total']):.1f} matches/frame"
    fig.suptitle(title, fontsize=12)
    fig.tight_layout(rect=(0, 0, 1, 0.975))
    out = Path(path)
    if not out.parent.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


# ------------------------------------------------------------------------------ overlays

#: BGR colours of the corner states in overlays.
STATE_COLOURS = {
    "new": (0, 230, 255),  # yellow
    "matched": (0, 210, 0),  # green
    "forced": (255, 200, 0),  # cyan-blue
    "rejected": (40, 40, 255),  # red
    "predicted": (170, 170, 170),  # grey, hollow
}
_FOVEA_COLOUR = (255, 0, 255)  # magenta
_GAZE_COLOUR = (255, 0, 255)  # magenta cross
_COM_COLOUR = (0, 140, 255)  # orange circle
_SHIFT = 4  # sub-pixel drawing: coordinates in 1/16 px
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _auto_scale(shape: tuple[int, ...]) -> int:
    """Integer upscale that makes small frames (pepsi_can is 201x201) legible."""
    return max(1, int(480 // max(shape[0], shape[1])))


def _pt(x: float, y: float, scale: int) -> tuple[int, int]:
    # (0, 0) is the centre of the top-left pixel; scaled pixel centres move accordingly.
    return (
        int(round(((x + 0.5) * scale - 0.5) * (1 << _SHIFT))),
        int(round(((y + 0.5) * scale - 0.5) * (1 << _SHIFT))),
    )


def _text_lines(words: list[str], width: int, font_scale: float, thick: int) -> list[str]:
    lines: list[str] = []
    cur = ""
    for w in words:
        trial = w if not cur else cur + "  " + w
        if cur and cv2.getTextSize(trial, _FONT, font_scale, thick)[0][0] > width - 8:
            lines.append(cur)
            cur = w
        else:
            cur = trial
    if cur:
        lines.append(cur)
    return lines


def _put_block(img, lines, origin_y, font_scale, thick, colours=None, bottom=False) -> None:
    """Text lines on a dark band at the top (or bottom) of the image."""
    h_line = cv2.getTextSize("Ag", _FONT, font_scale, thick)[0][1] + int(8 * font_scale + 4)
    band = h_line * len(lines) + 4
    y0 = img.shape[0] - band if bottom else origin_y
    roi = img[y0 : y0 + band]
    roi[:] = (roi * 0.35).astype(np.uint8)
    for i, line in enumerate(lines):
        y = y0 + (i + 1) * h_line - 2
        if colours is None:
            cv2.putText(img, line, (5, y), _FONT, font_scale, (255, 255, 255), thick, cv2.LINE_AA)
        else:
            x = 5
            for text, col in line:
                cv2.putText(img, text, (x, y), _FONT, font_scale, col, thick, cv2.LINE_AA)
                x += cv2.getTextSize(text + "  ", _FONT, font_scale, thick)[0][0]


def draw_overlay(
    frame: np.ndarray, result: Any, *, scale: int | None = None, legend: bool = True
) -> np.ndarray:
    """One frame with the tracker's state drawn on it; returns a new BGR uint8 image.

    Corners by state: matched green dot, forced cyan-blue dot, rejected red x, new yellow
    dot, predicted grey hollow circle. The fovea (magenta rectangle), the gaze (magenta
    cross) and the centre of mass (orange circle); a text line with frame, mode and counts
    at the top and a colour key at the bottom (legend=False leaves it out). Small frames
    are enlarged by an integer `scale` (default: enough for ~480 px).
    """
    img = np.asarray(frame)
    if img.dtype != np.uint8:
        img = np.clip(img.astype(np.float64), 0, 255).astype(np.uint8)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    elif img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    elif not (img.ndim == 3 and img.shape[2] == 3):
        raise ValueError(f"frame must be (H, W) grey or (H, W, 3|4) colour; got {img.shape}")
    s = _auto_scale(img.shape) if scale is None else max(1, int(scale))
    if s > 1:
        img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_NEAREST)
    else:
        img = img.copy()
    img = cv2.convertScaleAbs(img, alpha=0.8)  # dim a little so the markers stand out
    h_img, w_img = img.shape[:2]
    base = max(h_img, w_img)
    r_dot = max(2, int(round(base / 260)))
    lw = 1 if base < 900 else 2
    one = 1 << _SHIFT

    # Fovea.
    fov = getattr(result, "fovea", None)
    if fov is not None:
        x0, y0, x1, y1 = (float(v) for v in fov)
        cv2.rectangle(
            img,
            _pt(x0 - 0.5, y0 - 0.5, s),
            _pt(x1 - 0.5, y1 - 0.5, s),
            _FOVEA_COLOUR,
            lw,
            cv2.LINE_AA,
            _SHIFT,
        )

    xy = np.asarray(result.xy, dtype=np.float64).reshape(-1, 2)
    codes = np.asarray(result.state).reshape(-1).astype(np.int64)
    # Draw predicted first, then new, rejected, forced, matched on top.
    order = {4: 0, 0: 1, 3: 2, 2: 3, 1: 4}
    for code in sorted(order, key=order.get):
        col = STATE_COLOURS[STATE_NAMES[code]]
        for x, y in xy[codes == code].tolist():
            if not (math.isfinite(x) and math.isfinite(y)):
                continue
            p = _pt(x, y, s)
            if code == 4:
                cv2.circle(img, p, (r_dot + 1) * one, col, 1, cv2.LINE_AA, _SHIFT)
            elif code == 3:
                d = (r_dot + 1) * one
                cv2.line(
                    img,
                    (p[0] - d, p[1] - d),
                    (p[0] + d, p[1] + d),
                    col,
                    lw + 1,
                    cv2.LINE_AA,
                    _SHIFT,
                )
                cv2.line(
                    img,
                    (p[0] - d, p[1] + d),
                    (p[0] + d, p[1] - d),
                    col,
                    lw + 1,
                    cv2.LINE_AA,
                    _SHIFT,
                )
            else:
                cv2.circle(img, p, r_dot * one, col, -1, cv2.LINE_AA, _SHIFT)

    # Centre of mass and gaze.
    com = np.asarray(result.com, dtype=np.float64).reshape(-1)
    if com.size == 2 and np.isfinite(com).all():
        cv2.circle(
            img,
            _pt(com[0], com[1], s),
            (2 * r_dot + 3) * one,
            _COM_COLOUR,
            lw + 1,
            cv2.LINE_AA,
            _SHIFT,
        )
    gaze = np.asarray(result.gaze, dtype=np.float64).reshape(-1)
    if gaze.size == 2 and np.isfinite(gaze).all():
        p = _pt(gaze[0], gaze[1], s)
        d = (5 * r_dot + 6) * one
        for q0, q1 in (((p[0] - d, p[1]), (p[0] + d, p[1])), ((p[0], p[1] - d), (p[0], p[1] + d))):
            cv2.line(img, q0, q1, (0, 0, 0), lw + 3, cv2.LINE_AA, _SHIFT)
            cv2.line(img, q0, q1, _GAZE_COLOUR, lw + 1, cv2.LINE_AA, _SHIFT)

    # Text: frame, mode, counts.
    fs = 0.45 if base < 900 else 0.7
    thick = 1
    n_total = int(result.n_matched) + int(result.n_forced)
    words = [
        f"frame {int(result.frame_index)}",
        str(result.mode).upper(),
        f"total {n_total}",
        f"matched {int(result.n_matched)}",
        f"forced {int(result.n_forced)}",
        f"rejected {int(result.n_rejected)}",
        f"new {int(result.n_new)}",
        f"predicted {int(result.n_predicted)}",
    ]
    _put_block(img, _text_lines(words, w_img, fs, thick), 0, fs, thick)
    if legend:
        fs_l = fs * 0.9
        items = [(name, STATE_COLOURS[name]) for name in STATE_NAMES]
        items += [("+ gaze", _GAZE_COLOUR), ("o centre of mass", _COM_COLOUR)]
        rows: list[list[tuple[str, tuple[int, int, int]]]] = [[]]
        x = 5
        for text, col in items:
            wdt = cv2.getTextSize(text + "  ", _FONT, fs_l, thick)[0][0]
            if rows[-1] and x + wdt > w_img - 5:
                rows.append([])
                x = 5
            rows[-1].append((text, col))
            x += wdt
        _put_block(img, rows, 0, fs_l, thick, colours=True, bottom=True)
    return img


class OverlayWriter:
    """Stream overlay frames into a video, or a strip of ~`n_strip` frames as an image.

    The kind follows `path`'s suffix: ``.mp4``/``.m4v``/``.mov`` (codec 'mp4v'), ``.avi``
    ('MJPG'), or an image suffix (``.png``, ``.jpg``) for the strip. The video is opened at
    the first frame; if OpenCV cannot write it, the writer falls back to a strip next to it
    (``path`` with suffix ``.png``) and says why in `fallback_reason`. `path` is always the
    file actually written. Use as a context manager or call `close()`.
    """

    _VIDEO = {".mp4": "mp4v", ".m4v": "mp4v", ".mov": "mp4v", ".avi": "MJPG"}

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        fps: float = 25.0,
        n_strip: int = 6,
        scale: int | None = None,
    ):
        self.path = Path(path)
        self.fps = float(fps) if fps and math.isfinite(fps) and fps > 0 else 25.0
        self.n_strip = max(1, int(n_strip))
        self.scale = scale
        self.fallback_reason: str | None = None
        self.frames_written = 0
        self._video: cv2.VideoWriter | None = None
        self._strip = self.path.suffix.lower() not in self._VIDEO
        self._kept: list[tuple[int, np.ndarray]] = []
        self._stride = 1
        self._last: tuple[int, np.ndarray] | None = None
        self._closed = False
        if not self.path.parent.exists():
            self.path.parent.mkdir(parents=True, exist_ok=True)

    def _open_video(self, shape: tuple[int, ...]) -> None:
        fourcc = cv2.VideoWriter_fourcc(*self._VIDEO[self.path.suffix.lower()])
        h, w = shape[:2]
        try:
            vw = cv2.VideoWriter(str(self.path), fourcc, self.fps, (w, h), True)
            ok = vw.isOpened()
        except cv2.error as exc:  # pragma: no cover - depends on the OpenCV build
            vw, ok = None, False
            self.fallback_reason = f"cv2.VideoWriter failed: {exc}"
        if ok:
            self._video = vw
            return
        if vw is not None:
            vw.release()
        self.fallback_reason = self.fallback_reason or (
            f"OpenCV cannot write {self.path.suffix} video here"
        )
        self._strip = True
        self.path = self.path.with_suffix(".png")

    def write(self, frame: np.ndarray, result: Any) -> None:
        """Draw `result` on `frame` and append it."""
        self.write_image(draw_overlay(frame, result, scale=self.scale))

    def write_image(self, img: np.ndarray) -> None:
        """Append an already drawn BGR overlay image."""
        if self._closed:
            raise ValueError("OverlayWriter is closed")
        if not self._strip and self._video is None:
            self._open_video(img.shape)
        k = self.frames_written
        self.frames_written += 1
        if not self._strip:
            self._video.write(img)
            return
        if img.shape[1] > 640:  # keep strip tiles small
            f = 640.0 / img.shape[1]
            img = cv2.resize(img, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
        self._last = (k, img)
        if k % self._stride == 0:
            self._kept.append((k, img))
            if len(self._kept) > 4 * self.n_strip:
                self._stride *= 2
                self._kept = [(i, im) for i, im in self._kept if i % self._stride == 0]

    def close(self) -> Path | None:
        """Finish the file; returns its path (None when no frame was written)."""
        if self._closed:
            return self.path if self.frames_written else None
        self._closed = True
        if self._video is not None:
            self._video.release()
            self._video = None
            return self.path
        if not self.frames_written:
            return None
        kept = list(self._kept)
        if self._last is not None and kept[-1][0] != self._last[0]:
            kept.append(self._last)
        n = min(self.n_strip, len(kept))
        pick = np.unique(np.round(np.linspace(0, len(kept) - 1, n)).astype(int))
        tiles = [kept[i][1] for i in pick]
        th, tw = tiles[0].shape[:2]
        tiles = [t if t.shape[:2] == (th, tw) else cv2.resize(t, (tw, th)) for t in tiles]
        cols = min(3, len(tiles))
        rows = int(math.ceil(len(tiles) / cols))
        gap = 4
        sheet = np.full(
            (rows * th + (rows - 1) * gap, cols * tw + (cols - 1) * gap, 3), 255, dtype=np.uint8
        )
        for i, t in enumerate(tiles):
            r, c = divmod(i, cols)
            sheet[r * (th + gap) : r * (th + gap) + th, c * (tw + gap) : c * (tw + gap) + tw] = t
        if not cv2.imwrite(str(self.path), sheet):
            raise OSError(f"cannot write overlay image {str(self.path)!r}")
        self._kept = []
        return self.path

    def __enter__(self):
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def write_overlay(
    frames: Iterable[np.ndarray],
    results: Iterable[Any],
    path: str | os.PathLike[str],
    *,
    fps: float = 25.0,
    n_strip: int = 6,
) -> Path | None:
    """Draw every (frame, result) pair and write them to `path` (see `OverlayWriter` for
    the file kinds and the fallback). Returns the path written (None if no frames)."""
    writer = OverlayWriter(path, fps=fps, n_strip=n_strip)
    try:
        for frame, result in zip(frames, results):
            writer.write(frame, result)
    finally:
        out = writer.close()
    return out
