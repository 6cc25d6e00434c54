"""Figures of a run: the paper's plots in one PNG, and per-frame overlay images/videos.

`plot_report(run, path, kalman=None)` draws, against frame number: the matches per frame
(Kalman-matched, forced, rejected, total; the Kalman-only run's total when given), the RMS
per-pixel error of the structure prediction (affine vs Kalman-only), the gaze X and Y
(affine gaze vs centre of mass), the camera speed (gaze vs centre of mass), the average
structure variance, and the affine basis h over time (its three basis vectors' x/y
components, and its translation). Frames in KALMAN mode are shaded grey.

`draw_overlay(frame, result)` draws one frame's corners coloured by state, the fovea, the
gaze and the centre of mass on the (colour or grey) frame, with a band above the image for
the frame's numbers and the colour key; `OverlayWriter` / `write_overlay` stream those
into a video (H.264 when PyAV or OpenCV can encode it, else MPEG-4 part 2 / MJPG / VP8,
see `OverlayWriter`) or a strip of ~6 frames (``.png``/``.jpg``).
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
    "OVERLAY_IMAGE_SUFFIXES",
    "OVERLAY_VIDEO_SUFFIXES",
    "OverlayWriter",
    "check_overlay_path",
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
        missing = [n for n in GAZE_DTYPE.names if n not in run.dtype.names and n != "t"]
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
    "predicted": (150, 150, 150),  # grey, small hollow, only inside the fovea
}
_FOVEA_COLOUR = (255, 0, 255)  # magenta
_GAZE_COLOUR = (255, 0, 255)  # magenta cross
_COM_COLOUR = (0, 140, 255)  # orange circle
_BAND_COLOUR = (32, 32, 32)  # the text band above the image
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


def _rows(items: list[tuple[str, tuple[int, int, int]]], width: int, fs: float) -> list[list]:
    """Split coloured text items into rows that fit `width` px."""
    rows: list[list[tuple[str, tuple[int, int, int]]]] = [[]]
    x = 5
    for text, col in items:
        wdt = cv2.getTextSize(text + "  ", _FONT, fs, 1)[0][0]
        if rows[-1] and x + wdt > width - 5:
            rows.append([])
            x = 5
        rows[-1].append((text, col))
        x += wdt
    return rows


def _band(rows: list[list], width: int, fs: float) -> np.ndarray:
    """A dark band holding the text rows, `width` px wide."""
    h_line = cv2.getTextSize("Ag", _FONT, fs, 1)[0][1] + int(8 * fs + 4)
    band = np.full((h_line * len(rows) + 4, width, 3), _BAND_COLOUR, dtype=np.uint8)
    for i, row in enumerate(rows):
        y = (i + 1) * h_line - 2
        x = 5
        for text, col in row:
            cv2.putText(band, text, (x, y), _FONT, fs, col, 1, cv2.LINE_AA)
            x += cv2.getTextSize(text + "  ", _FONT, fs, 1)[0][0]
    return band


def _inside(xy: np.ndarray, box: Any) -> np.ndarray:
    if box is None:
        return np.ones(len(xy), dtype=bool)
    x0, y0, x1, y1 = (float(v) for v in box)
    return (xy[:, 0] >= x0) & (xy[:, 0] < x1) & (xy[:, 1] >= y0) & (xy[:, 1] < y1)


def draw_overlay(
    frame: np.ndarray, result: Any, *, scale: int | None = None, legend: bool = True
) -> np.ndarray:
    """One frame with the tracker's state drawn on it; returns a new BGR uint8 image.

    frame: the frame as read, (H, W) grey or (H, W, 3|4) BGR(A) colour -- pass the colour
    frame to get a colour overlay (`affinetrack.frames.open_source(..., colour=True)`).
    Corners by state: matched green dot, forced cyan-blue dot, rejected red x, new yellow
    dot, predicted small grey circle (only those inside the fovea: the others are not
    being looked for). The fovea (magenta rectangle), the gaze (magenta cross) and the
    centre of mass (orange circle). Above the image, never over it, a band with the frame
    number, the mode and the counts, and the colour key (legend=False leaves the key
    out). Small frames are enlarged by an integer `scale` (default: enough for ~480 px).
    The result is (band + s*H, s*W, 3).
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
    img = cv2.convertScaleAbs(img, alpha=0.8)  # a new array, dimmed so the markers stand out
    h_img, w_img = img.shape[:2]
    base = max(h_img, w_img)
    r_dot = max(2, int(round(base / 260)))
    lw = 1 if base < 900 else 2
    one = 1 << _SHIFT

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
    finite = np.isfinite(xy).all(axis=1)
    # Draw predicted first, then new, rejected, forced, matched on top.
    for code in (4, 0, 3, 2, 1):
        col = STATE_COLOURS[STATE_NAMES[code]]
        keep = (codes == code) & finite
        if code == 4:
            keep &= _inside(xy, fov)
        for x, y in xy[keep].tolist():
            p = _pt(x, y, s)
            if code == 4:
                cv2.circle(img, p, r_dot * one, col, 1, cv2.LINE_AA, _SHIFT)
            elif code == 3:
                d = (r_dot + 1) * one
                for q0, q1 in (
                    ((p[0] - d, p[1] - d), (p[0] + d, p[1] + d)),
                    ((p[0] - d, p[1] + d), (p[0] + d, p[1] - d)),
                ):
                    cv2.line(img, q0, q1, col, lw + 1, cv2.LINE_AA, _SHIFT)
            else:
                cv2.circle(img, p, r_dot * one, col, -1, cv2.LINE_AA, _SHIFT)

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

    fs = 0.45 if base < 900 else 0.7
    white = (255, 255, 255)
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
    rows = _rows([(w, white) for w in words], w_img, fs)
    if legend:
        items = [(name, STATE_COLOURS[name]) for name in STATE_NAMES[:4]]
        items += [("o predicted (in fovea)", STATE_COLOURS["predicted"])]
        items += [("+ gaze", _GAZE_COLOUR), ("o centre of mass", _COM_COLOUR)]
        rows += _rows(items, w_img, fs * 0.9)
    return np.vstack([_band(rows, w_img, fs), img])


# --------------------------------------------------------------------- overlay files
#: Overlay file suffixes and what they hold.
OVERLAY_VIDEO_SUFFIXES = (".mp4", ".m4v", ".mov", ".mkv", ".avi", ".webm")
OVERLAY_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
# OpenCV fourcc codes tried in order per suffix (the first that opens is used).
_CV_CODECS = {
    ".mp4": ("avc1", "mp4v"),
    ".m4v": ("avc1", "mp4v"),
    ".mov": ("avc1", "mp4v"),
    ".mkv": ("avc1", "mp4v"),
    ".avi": ("MJPG",),
    ".webm": ("VP80",),
}
_CODEC_NAMES = {
    "avc1": "H.264",
    "libx264": "H.264",
    "mp4v": "MPEG-4 part 2 (mp4v)",
    "MJPG": "Motion JPEG",
    "VP80": "VP8",
}
_H264_SUFFIXES = (".mp4", ".m4v", ".mov", ".mkv")


def check_overlay_path(path: str | os.PathLike[str]) -> str:
    """The kind of overlay `path` asks for, "video" or "strip"; ValueError naming the
    accepted suffixes when the suffix is missing or unknown."""
    suffix = Path(path).suffix.lower()
    if suffix in OVERLAY_VIDEO_SUFFIXES:
        return "video"
    if suffix in OVERLAY_IMAGE_SUFFIXES:
        return "strip"
    what = "has no extension" if not suffix else f"has an unknown extension {suffix!r}"
    raise ValueError(
        f"overlay file {str(path)!r} {what}: use {', '.join(OVERLAY_VIDEO_SUFFIXES)} for a "
        f"video or {', '.join(OVERLAY_IMAGE_SUFFIXES)} for a strip of frames"
    )


def _pyav_h264() -> bool:
    try:
        import av
    except ImportError:
        return False
    return "libx264" in av.codecs_available


class _PyAvVideo:
    """H.264 (libx264, yuv420p, even frame size) through PyAV."""

    def __init__(self, path: Path, fps: float, size: tuple[int, int]):
        import av

        self._av = av
        w, h = size
        self.size = (w + w % 2, h + h % 2)
        self._c = av.open(str(path), mode="w")
        rate = max(1, int(round(fps)))
        self._s = self._c.add_stream("libx264", rate=rate)
        self._s.width, self._s.height = self.size
        self._s.pix_fmt = "yuv420p"
        self._s.options = {"crf": "23", "preset": "veryfast"}

    def write(self, img: np.ndarray) -> None:
        h, w = img.shape[:2]
        if (w, h) != self.size:
            img = cv2.copyMakeBorder(img, 0, self.size[1] - h, 0, self.size[0] - w,
                                     cv2.BORDER_CONSTANT, value=_BAND_COLOUR)  # fmt: skip
        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="bgr24")
        for packet in self._s.encode(frame):
            self._c.mux(packet)

    def release(self) -> None:
        for packet in self._s.encode():
            self._c.mux(packet)
        self._c.close()


class OverlayWriter:
    """Stream overlay frames into a video, or a strip of ~`n_strip` frames as an image.

    The kind follows `path`'s suffix (`check_overlay_path`; ValueError for anything else):
    ``.mp4``/``.m4v``/``.mov``/``.mkv`` are H.264 when PyAV with libx264 is installed
    (``pip install 'affinetrack[pyav]'``) or OpenCV can encode it ('avc1'), else MPEG-4
    part 2 ('mp4v', which most browsers do not play); ``.avi`` is Motion JPEG, ``.webm``
    VP8; ``.png``/``.jpg`` a strip of frames. The codec is chosen (and the folder's
    writability tried) when the writer is made, so a bad path fails before any frame:
    `codec` names it and `codec_note` says why it is not H.264 when that was wanted. The
    file is written under a temporary name in the same folder and renamed onto `path` by
    `close()` (`discard()` drops it). If a video cannot be opened at the first frame after
    all, the writer falls back to a strip next to it (``path`` with suffix ``.png``) and
    says why in `fallback_reason`; `path` is always the file actually written.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        fps: float = 25.0,
        n_strip: int = 6,
        scale: int | None = None,
    ):
        from affinetrack.frames import NativeMessages

        self.path = Path(path)
        kind = check_overlay_path(self.path)
        self.fps = float(fps) if fps and math.isfinite(fps) and fps > 0 else 25.0
        self.n_strip = max(1, int(n_strip))
        self.scale = scale
        self.fallback_reason: str | None = None
        self.codec_note: str | None = None
        self.frames_written = 0
        self.messages = NativeMessages()
        self._video: Any = None
        self._strip = kind == "strip"
        self._kept: list[tuple[int, np.ndarray]] = []
        self._stride = 1
        self._last: tuple[int, np.ndarray] | None = None
        self._closed = False
        if not self.path.parent.is_dir():
            raise FileNotFoundError(f"folder {str(self.path.parent)!r} does not exist")
        self.codec = "PNG strip" if self._strip else self._choose_codec()
        if self._strip:
            self._probe_folder()

    @property
    def _part(self) -> Path:
        from affinetrack.io_csv import part_path

        return part_path(self.path)

    def _probe_folder(self) -> None:
        try:
            with open(self._part, "wb"):
                pass
        finally:
            self._part.unlink(missing_ok=True)

    def _choose_codec(self) -> str:
        suffix = self.path.suffix.lower()
        if suffix in _H264_SUFFIXES and _pyav_h264():
            self._probe_folder()
            return "libx264"
        from affinetrack.frames import NativeMessages

        probe = NativeMessages()  # what trying a codec prints is not worth showing
        for fourcc in _CV_CODECS[suffix]:
            try:
                with probe.capture():
                    vw = cv2.VideoWriter(
                        str(self._part), cv2.VideoWriter_fourcc(*fourcc), self.fps, (64, 64)
                    )
                    ok = vw.isOpened()
                    vw.release()
            except cv2.error:
                ok = False
            finally:
                self._part.unlink(missing_ok=True)
            if ok:
                if suffix in _H264_SUFFIXES and fourcc != "avc1":
                    self.codec_note = (
                        f"written as {_CODEC_NAMES[fourcc]}: this OpenCV cannot encode H.264 "
                        f"and PyAV is not installed (pip install 'affinetrack[pyav]' "
                        "for H.264, which browsers play)"
                    )
                return fourcc
        self._probe_folder()  # a clear OSError when the folder is the problem
        raise OSError(
            f"no codec can write {suffix} video here (tried {', '.join(_CV_CODECS[suffix])}); "
            "use .avi, or .png for a strip"
        )

    @property
    def codec_name(self) -> str:
        """A readable name of the codec, e.g. "H.264"."""
        return _CODEC_NAMES.get(self.codec, self.codec)

    def _open_video(self, shape: tuple[int, ...]) -> None:
        h, w = shape[:2]
        try:
            with self.messages.capture():
                if self.codec == "libx264":
                    self._video = _PyAvVideo(self._part, self.fps, (w, h))
                    return
                fourcc = cv2.VideoWriter_fourcc(*self.codec)
                vw = cv2.VideoWriter(str(self._part), fourcc, self.fps, (w, h), True)
            if vw.isOpened():
                self._video = vw
                return
            vw.release()
            self.fallback_reason = f"OpenCV cannot write {self.path.suffix} video here"
        except (cv2.error, OSError, ValueError) as exc:
            self.fallback_reason = f"the video writer failed: {exc}"
        self._part.unlink(missing_ok=True)
        self._strip = True
        self.path = self.path.with_suffix(".png")
        self.codec = "PNG strip"

    def write(self, frame: np.ndarray, result: Any) -> None:
        """Draw `result` on `frame` (grey or BGR colour) and append it."""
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
            with self.messages.capture():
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

    def discard(self) -> None:
        """Stop and keep nothing (the temporary file is removed, `path` untouched)."""
        if self._closed:
            return
        self._closed = True
        if self._video is not None:
            try:
                with self.messages.capture():
                    self._video.release()
            finally:
                self._video = None
        self._part.unlink(missing_ok=True)
        self._kept = []

    def close(self) -> Path | None:
        """Finish the file and rename it onto `path`; returns the path (None when no
        frame was written)."""
        if self._closed:
            return self.path if self.frames_written else None
        self._closed = True
        if self._video is not None:
            with self.messages.capture():
                self._video.release()
            self._video = None
            os.replace(self._part, self.path)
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
        ok, data = cv2.imencode(self.path.suffix.lower(), sheet)
        if not ok:
            raise OSError(f"cannot encode overlay image {str(self.path)!r}")
        data.tofile(self._part)
        os.replace(self._part, self.path)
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
