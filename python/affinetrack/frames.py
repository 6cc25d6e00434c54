"""Frame input: grey uint8 frames from a video file, an image folder or glob, a camera
(index or ``/dev/videoN``) or a network stream (``rtsp://``, ``http(s)://``, ...).

`frames(source)` yields 2-D C-contiguous uint8 arrays in order; image names sort
naturally. `open_source(source)` gives the same frames as `Frame` records with their
timestamp and, on request, the colour image, plus what is known about the source (its
length, whether it is live). Videos, cameras and streams are decoded by OpenCV (its FFmpeg
backend) or, with ``backend="pyav"``, by PyAV (``pip install affinetrack[pyav]``).
Messages the native libraries print while decoding (OpenCV ``[ WARN ]``, FFmpeg) are
captured into `FrameSource.messages` instead of reaching the terminal.
"""

from __future__ import annotations

import glob as _glob
import math
import os
import re
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NamedTuple, Union

import cv2
import numpy as np

from affinetrack.errors import FrameError

__all__ = [
    "BACKENDS",
    "IMAGE_EXTENSIONS",
    "Frame",
    "FrameSource",
    "frame_count",
    "frames",
    "list_images",
    "natural_key",
    "open_source",
]

Source = Union[str, "os.PathLike[str]", int]

#: File name suffixes (lower case) read as still images; anything else is tried as a video.
IMAGE_EXTENSIONS = frozenset(
    {".png", ".pgm", ".ppm", ".pbm", ".pnm", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}
)

#: Decoders for videos, cameras and streams (image files are always read by OpenCV).
BACKENDS = ("opencv", "pyav")
PYAV_INSTALL = "pip install 'affinetrack[pyav]'"

_GLOB_CHARS = re.compile(r"[*?\[]")
_URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")
_DEV_VIDEO = re.compile(r"^/dev/video(\d+)$")
_DIGITS = re.compile(r"(\d+)")


def natural_key(name: str) -> tuple[object, ...]:
    """Sort key that orders digit runs by value: ``a9 < a10``, ``hotel.seq9 < hotel.seq10``.

    Text runs compare case-insensitively; the exact name breaks remaining ties.
    """
    parts = _DIGITS.split(name)
    key: list[object] = []
    for i, part in enumerate(parts):
        # re.split with one capture group alternates text, digits, text, ...
        key.append((int(part), len(part)) if i % 2 else part.casefold())
    return (tuple(key), name)


def _camera_index(source: Source) -> int | None:
    """The camera index if `source` names a camera (an int or a str of digits), else None."""
    if isinstance(source, bool):
        raise TypeError("source must be a path, a glob pattern or a camera index, not a bool")
    if isinstance(source, (int, np.integer)):
        return int(source)
    if isinstance(source, str) and source.strip().isdigit():
        return int(source.strip())
    return None


def _is_image(path: Path) -> bool:
    return path.suffix.lower() in IMAGE_EXTENSIONS


def _sorted_paths(paths: list[Path]) -> list[Path]:
    return sorted(paths, key=lambda p: natural_key(p.as_posix()))


def list_images(source: str | os.PathLike[str]) -> list[Path]:
    """The image files of a folder, glob pattern or single image file, naturally sorted.

    A folder contributes its image files (suffixes in `IMAGE_EXTENSIONS`, any case); other
    files and sub-folders are ignored. A glob pattern (``"dir/*.png"``, ``**`` allowed)
    contributes the image files it matches.

    Raises:
        FileNotFoundError: the path does not exist, the glob matches no image file, or the
            folder holds no image file (the message names the path).
        ValueError: `source` is an existing file that is not an image (e.g. a video).
        TypeError: `source` is not a str or os.PathLike.
    """
    if not isinstance(source, (str, os.PathLike)):
        raise TypeError(f"source must be a str or os.PathLike, got {type(source).__name__}")
    text = os.fspath(source)
    path = Path(text)
    if path.is_dir():
        images = [p for p in path.iterdir() if p.is_file() and _is_image(p)]
        if not images:
            exts = ", ".join(sorted(IMAGE_EXTENSIONS))
            raise FileNotFoundError(f"no image files ({exts}) in folder {text!r}")
        return _sorted_paths(images)
    if path.is_file():
        if not _is_image(path):
            raise ValueError(f"{text!r} is not an image file (suffix {path.suffix!r})")
        return [path]
    if _GLOB_CHARS.search(text):
        matches = [Path(m) for m in _glob.glob(text, recursive=True)]
        images = [p for p in matches if p.is_file() and _is_image(p)]
        if not images:
            what = "no files" if not matches else f"{len(matches)} paths but no image files"
            raise FileNotFoundError(f"glob pattern {text!r} matches {what}")
        return _sorted_paths(images)
    raise FileNotFoundError(f"no such file or folder: {text!r}")


def _to_grey_uint8(image: np.ndarray, what: str) -> np.ndarray:
    """Convert a decoded image to a 2-D C-contiguous uint8 grey array.

    Accepts (h, w), (h, w, 1), BGR (h, w, 3) and BGRA (h, w, 4) arrays of uint8, uint16
    (scaled by 1/257 with rounding, so 65535 -> 255) or float32/float64 in [0, 1] (scaled
    by 255, rounded and clipped). `what` names the image in error messages.

    Raises:
        FrameError: the shape, channel count or dtype is not one of the above (a ValueError).
    """
    if image.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        raise FrameError(
            f"{what}: unsupported pixel type {image.dtype}; expected uint8, uint16 or float"
        )
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3:
        channels = image.shape[2]
        if channels not in (3, 4):
            raise FrameError(f"{what}: expected 1, 3 or 4 channels, got {channels}")
        if image.dtype == np.float64:
            image = image.astype(np.float32)
        code = cv2.COLOR_BGR2GRAY if channels == 3 else cv2.COLOR_BGRA2GRAY
        image = cv2.cvtColor(np.ascontiguousarray(image), code)
    elif image.ndim != 2:
        raise FrameError(f"{what}: expected a 2-D grey or 3-D colour image, got {image.shape}")
    if image.size == 0:
        raise FrameError(f"{what}: image is empty (shape {image.shape})")
    if image.dtype == np.uint16:
        # round(v / 257): 257 is odd, so (v + 128) // 257 never meets a tie.
        image = ((image.astype(np.uint32) + 128) // 257).astype(np.uint8)
    elif image.dtype != np.uint8:
        if not np.isfinite(image).all():
            raise FrameError(f"{what}: floating-point image contains NaN or infinity")
        image = np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(image)


def _to_colour_uint8(image: np.ndarray) -> np.ndarray | None:
    """A decoded colour image as BGR uint8 (h, w, 3) for display; None for a grey image."""
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        return None
    if image.shape[2] == 4:
        image = image[:, :, :3]
    if image.dtype == np.uint16:
        image = ((image.astype(np.uint32) + 128) // 257).astype(np.uint8)
    elif image.dtype != np.uint8:
        image = np.clip(np.rint(np.nan_to_num(image) * 255.0), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(image)


def _read_image_file(path: Path) -> np.ndarray:
    """Decode one image file as stored (any depth, 1/3/4 channels); FrameError if not."""
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise FrameError(f"cannot read image file {str(path)!r}: {exc}") from exc
    if data.size == 0:
        raise FrameError(f"cannot decode image file {str(path)!r}: the file is empty")
    try:
        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:
        raise FrameError(f"cannot decode image file {str(path)!r}: {exc}") from exc
    if image is None:
        raise FrameError(
            f"cannot decode image file {str(path)!r}: corrupt or not a supported image format"
        )
    return image


def _read_image(path: Path) -> np.ndarray:
    """Decode one image file to grey uint8; FrameError naming the file if it cannot be."""
    return _to_grey_uint8(_read_image_file(path), what=f"image file {str(path)!r}")


def _check_max_frames(max_frames: int | None) -> None:
    if max_frames is None:
        return
    if isinstance(max_frames, bool) or not isinstance(max_frames, (int, np.integer)):
        raise TypeError(f"max_frames must be an int or None, got {type(max_frames).__name__}")
    if max_frames < 1:
        raise ValueError(f"max_frames must be >= 1 or None, got {max_frames}")


def _frame_error(msg: str, messages: NativeMessages) -> FrameError:
    """A FrameError carrying the native libraries' messages as `.messages` (a list)."""
    exc = FrameError(msg)
    exc.messages = messages.lines()  # type: ignore[attr-defined]
    return exc


# --------------------------------------------------------------- native library messages
class NativeMessages:
    """Collects what native code (OpenCV, FFmpeg) writes to file descriptor 2.

    ``with messages.capture(): cap.read()`` sends fd 2 to a temporary file for the
    duration; `lines()` returns the distinct lines captured so far, in order. Python's own
    ``sys.stderr`` is flushed before and is back in place after, so a progress bar or an
    error message is never swallowed. If fd 2 cannot be redirected (no such fd, e.g. some
    embedded interpreters) capturing is a no-op.
    """

    def __init__(self) -> None:
        self._tmp: Any = None
        self._seen: dict[str, None] = {}

    @contextmanager
    def capture(self) -> Iterator[None]:
        try:
            sys.stderr.flush()
        except (AttributeError, ValueError, OSError):
            pass
        try:
            if self._tmp is None:
                self._tmp = tempfile.TemporaryFile()
            saved = os.dup(2)
        except OSError:
            yield
            return
        try:
            os.dup2(self._tmp.fileno(), 2)
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)

    def lines(self) -> list[str]:
        """The distinct non-empty lines captured so far (each once, in order)."""
        if self._tmp is not None:
            self._tmp.seek(0)
            text = self._tmp.read().decode("utf-8", "replace")
            self._tmp.seek(0)
            self._tmp.truncate()
            for line in text.splitlines():
                line = line.strip()
                if line:
                    self._seen.setdefault(line, None)
        return list(self._seen)

    def close(self) -> None:
        if self._tmp is not None:
            self.lines()
            self._tmp.close()
            self._tmp = None


# ------------------------------------------------------------------------ the sources
class Frame(NamedTuple):
    """One frame of a source.

    index: 0-based frame number. t: time of the frame in seconds since the first frame
    of a video file or stream (its presentation timestamp), since the source was opened
    for a camera (arrival time), NaN for image files. image: grey (h, w) C-contiguous
    uint8, what the tracker takes. colour: the BGR uint8 (h, w, 3) image when the source
    is in colour and ``colour=True`` was asked for, else None.
    """

    index: int
    t: float
    image: np.ndarray
    colour: np.ndarray | None


class FrameSource:
    """An opened source: iterate over it for `Frame` records; close it when done.

    Attributes: `description` (e.g. ``"video file 'a.avi'"``), `kind` ("video",
    "images", "camera", "stream"), `backend` ("opencv" or "pyav"), `length` (the number
    of frames it should yield, ``max_frames`` applied; None for live sources and when the
    container does not say), `live` (a camera or a stream without a known length),
    `fps` (frames per second if known, else None), `frames_read`, and `messages` (a
    `NativeMessages`; `messages.lines()` are the native libraries' warnings).
    """

    def __init__(
        self,
        description: str,
        kind: str,
        backend: str,
        frames_iter: Iterator[Frame],
        *,
        length: int | None,
        live: bool,
        fps: float | None,
        messages: NativeMessages,
        closer: Any = None,
    ) -> None:
        self.description = description
        self.kind = kind
        self.backend = backend
        self.length = length
        self.live = live
        self.fps = fps
        self.messages = messages
        self.frames_read = 0
        self._it = frames_iter
        self._closer = closer
        self._closed = False

    def __iter__(self) -> Iterator[Frame]:
        return self

    def __next__(self) -> Frame:
        if self._closed:
            raise StopIteration
        try:
            frame = next(self._it)
        except StopIteration:
            self.close()
            raise
        self.frames_read += 1
        return frame

    def close(self) -> None:
        """Release the capture/container (idempotent). Captured messages stay readable."""
        if self._closed:
            return
        self._closed = True
        close_it = getattr(self._it, "close", None)
        if callable(close_it):
            close_it()
        if self._closer is not None:
            try:
                with self.messages.capture():
                    self._closer()
            except Exception:
                pass

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        n = "live" if self.live else (f"{self.length} frames" if self.length else "length ?")
        return f"<FrameSource {self.description} via {self.backend}, {n}>"


def _classify(source: Source) -> tuple[str, Any]:
    """(kind, target): ("camera", int index or '/dev/videoN'), ("stream", url), ("video",
    Path), ("images", None)."""
    index = _camera_index(source)
    if index is not None:
        return "camera", index
    if not isinstance(source, (str, os.PathLike)):
        raise TypeError(
            "source must be a path, a glob pattern, a URL or a camera index, "
            f"got {type(source).__name__}"
        )
    text = os.fspath(source)
    if isinstance(source, str) and _URL.match(text) and not text.lower().startswith("file://"):
        return "stream", text
    if _DEV_VIDEO.match(text):
        return "camera", text
    path = Path(text)
    if path.is_file() and not _is_image(path):
        return "video", path
    if path.exists() and not path.is_dir() and not path.is_file():  # a device node, a fifo
        return "camera" if text.startswith("/dev/") else "video", path
    return "images", None


def _cv_fps(cap: cv2.VideoCapture) -> float | None:
    fps = float(cap.get(cv2.CAP_PROP_FPS))
    return fps if math.isfinite(fps) and 1.0 <= fps <= 1000.0 else None


def _opencv_source(
    kind: str, target: Any, what: str, colour: bool, limit: int | None
) -> FrameSource:
    messages = NativeMessages()
    with messages.capture():
        if kind == "stream":
            cap = cv2.VideoCapture(target, cv2.CAP_FFMPEG)
        else:
            cap = cv2.VideoCapture(str(target) if isinstance(target, Path) else target)
        opened = cap.isOpened()
    if not opened:
        cap.release()
        raise _frame_error(f"cannot open {what}", messages)
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if kind in ("video", "stream") else 0
    length = n if n > 0 else None
    live = kind == "camera" or (kind == "stream" and length is None)
    fps = _cv_fps(cap)
    t_open = time.monotonic()

    def read() -> tuple[bool, Any]:
        with messages.capture():
            ok, img = cap.read()
            t = float(cap.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0 if not live else math.nan
        if live:
            t = time.monotonic() - t_open
        return ok and img is not None, (img, t)

    ok, (first, t0) = read()
    if not ok:
        cap.release()
        raise _frame_error(f"{what} yields no frames", messages)
    if limit is not None and length is not None:
        length = min(length, limit)

    def gen() -> Iterator[Frame]:
        img, t = first, t0
        k = 0
        while True:
            grey = _to_grey_uint8(img, what=what if k == 0 else f"{what}, frame {k}")
            yield Frame(k, t, grey, _to_colour_uint8(img) if colour else None)
            k += 1
            if limit is not None and k >= limit:
                return
            ok, (img, t) = read()
            if not ok:
                return

    return FrameSource(
        what, kind, "opencv", gen(), length=length, live=live, fps=fps, messages=messages,
        closer=cap.release,
    )  # fmt: skip


def _import_av() -> Any:
    try:
        import av
    except ImportError:
        raise ImportError(
            f"backend='pyav' needs PyAV, which is not installed: {PYAV_INSTALL}"
        ) from None
    return av


def _pyav_source(kind: str, target: Any, what: str, colour: bool, limit: int | None) -> FrameSource:
    av = _import_av()
    messages = NativeMessages()
    options: dict[str, Any] = {}
    if kind == "camera":
        dev = f"/dev/video{target}" if isinstance(target, int) else str(target)
        options = {"format": "v4l2"}
        target = dev
    try:
        with messages.capture():
            container = av.open(str(target), mode="r", **options)
    except (av.error.FFmpegError, OSError, ValueError) as exc:
        raise _frame_error(f"cannot open {what}: {exc}", messages) from None
    if not container.streams.video:
        container.close()
        raise FrameError(f"{what} has no video stream")
    stream = container.streams.video[0]
    stream.thread_type = "AUTO"
    length = int(stream.frames) if stream.frames and kind != "camera" else None
    live = kind == "camera" or (kind == "stream" and length is None)
    rate = stream.average_rate or stream.guessed_rate
    fps = float(rate) if rate and 1.0 <= float(rate) <= 1000.0 else None
    start = stream.start_time if stream.start_time is not None else None
    tb = float(stream.time_base) if stream.time_base else None
    if limit is not None and length is not None:
        length = min(length, limit)
    decoded = container.decode(stream)
    t_open = time.monotonic()

    def next_image() -> tuple[np.ndarray, float] | None:
        try:
            with messages.capture():
                fr = next(decoded)
        except StopIteration:
            return None
        except (av.error.FFmpegError, OSError) as exc:
            raise FrameError(f"{what}: decode error: {exc}") from None
        img = fr.to_ndarray(format="bgr24")
        if live:
            t = time.monotonic() - t_open
        elif fr.pts is not None and tb is not None:
            t = (fr.pts - (start or 0)) * tb
        else:
            t = math.nan
        return img, float(t)

    try:
        first = next_image()
    except FrameError:
        container.close()
        raise
    if first is None:
        container.close()
        raise _frame_error(f"{what} yields no frames", messages)

    def gen() -> Iterator[Frame]:
        item: tuple[np.ndarray, float] | None = first
        k = 0
        while item is not None:
            img, t = item
            grey = _to_grey_uint8(img, what=f"{what}, frame {k}")
            yield Frame(k, t, grey, _to_colour_uint8(img) if colour else None)
            k += 1
            if limit is not None and k >= limit:
                return
            item = next_image()

    return FrameSource(
        what, kind, "pyav", gen(), length=length, live=live, fps=fps, messages=messages,
        closer=container.close,
    )  # fmt: skip


def _image_source(source: Source, colour: bool, limit: int | None) -> FrameSource:
    paths = list_images(source)  # type: ignore[arg-type]
    if limit is not None:
        paths = paths[:limit]

    def gen() -> Iterator[Frame]:
        for k, path in enumerate(paths):
            raw = _read_image_file(path)
            grey = _to_grey_uint8(raw, what=f"image file {str(path)!r}")
            yield Frame(k, math.nan, grey, _to_colour_uint8(raw) if colour else None)

    what = f"images {os.fspath(source)!r}"  # type: ignore[arg-type]
    return FrameSource(
        what, "images", "opencv", gen(), length=len(paths), live=False, fps=None,
        messages=NativeMessages(),
    )  # fmt: skip


def _describe(kind: str, target: Any) -> str:
    if kind == "camera":
        return f"camera {target}" if isinstance(target, int) else f"camera {str(target)!r}"
    if kind == "stream":
        return f"stream {target!r}"
    return f"video file {str(target)!r}"


def open_source(
    source: Source,
    *,
    max_frames: int | None = None,
    backend: str = "opencv",
    colour: bool = False,
) -> FrameSource:
    """Open `source` and return a `FrameSource` yielding `Frame` records in order.

    source: a video file; a folder of images, a glob pattern or one image file (natural
    order); a camera index (an int or a str of digits such as ``"0"``; ``Path("0")`` is
    the file) or a V4L2 device ``/dev/videoN``; a stream URL (``rtsp://``, ``http://``,
    ``https://``, ``udp://``, ... whatever the FFmpeg of the backend can open).
    backend: "opencv" (default; OpenCV's FFmpeg backend) or "pyav" (PyAV: ``pip install
    'affinetrack[pyav]'``); image files are always read by OpenCV. colour: also give the
    BGR uint8 image of colour frames (`Frame.colour`). max_frames: stop after this many.

    Raises at the call (the source is opened and its first frame decoded here):
        FileNotFoundError: a path that does not exist, a glob/folder without images.
        FrameError (a ValueError): a video, camera or stream cannot be opened or yields no
            frame; its `messages` holds what the native library printed. An image file
            that cannot be decoded raises it when the iterator reaches it.
        ImportError: backend="pyav" without PyAV installed (the message says how).
        ValueError: an unknown backend, max_frames < 1. TypeError: wrong argument types.
    """
    _check_max_frames(max_frames)
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; expected one of {', '.join(BACKENDS)}")
    limit = None if max_frames is None else int(max_frames)
    kind, target = _classify(source)
    if kind == "images":
        return _image_source(source, colour, limit)
    what = _describe(kind, target)
    if backend == "pyav":
        return _pyav_source(kind, target, what, colour, limit)
    return _opencv_source(kind, target, what, colour, limit)


def frames(
    source: Source, *, max_frames: int | None = None, backend: str = "opencv"
) -> Iterator[np.ndarray]:
    """Yield the frames of `source` in order as grey 2-D C-contiguous uint8 arrays (h, w).

    source: as for `open_source` -- a video file (mp4, avi, mov, mkv, ... anything the
    backend can decode); a folder of images or a glob pattern (see `list_images`), in
    natural order; a single image file (one frame); a camera index (an int, or a str of
    digits such as ``"0"``; pass ``Path("0")`` to read a file called ``0`` instead) or
    ``/dev/videoN``; a stream URL (``rtsp://...``, ``http://...``).
    Colour (BGR/BGRA) becomes grey by cv2.cvtColor; 16-bit images are scaled by 1/257.
    max_frames: stop after this many frames (None: all). backend: "opencv" or "pyav"
    (videos, cameras and streams; `open_source` also gives timestamps).

    The source is checked and opened when `frames` is called, so these errors are raised
    at the call, not at the first ``next()``:

    Raises:
        FileNotFoundError: the path does not exist, or a glob/folder has no image files.
        FrameError (a ValueError): a video, camera or stream cannot be opened or yields no
            frame. An image file that cannot be decoded raises it when the iterator
            reaches it, naming the file and the problem.
        ImportError: backend="pyav" and PyAV is not installed.
        ValueError: max_frames < 1, an unknown backend.
        TypeError: source or max_frames has the wrong type.
    """
    src = open_source(source, max_frames=max_frames, backend=backend)

    def gen() -> Iterator[np.ndarray]:
        try:
            for f in src:
                yield f.image
        finally:
            src.close()

    return gen()


def frame_count(source: Source) -> int | None:
    """The number of frames `frames(source)` will yield, if it is known cheaply.

    Image folders/globs: the number of image files. Videos: CAP_PROP_FRAME_COUNT (None if
    the container does not say; it can be approximate for some codecs). Cameras and
    streams: None.

    Raises:
        FileNotFoundError: as for `frames`.
        FrameError (a ValueError): a video file cannot be opened.
        TypeError: source has the wrong type.
    """
    kind, target = _classify(source)
    if kind in ("camera", "stream"):
        return None
    if kind == "video":
        messages = NativeMessages()
        with messages.capture():
            cap = cv2.VideoCapture(str(target))
        try:
            if not cap.isOpened():
                raise _frame_error(f"cannot open video file {str(target)!r}", messages)
            n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        finally:
            cap.release()
            messages.close()
        return n if n > 0 else None
    return len(list_images(source))  # type: ignore[arg-type]
