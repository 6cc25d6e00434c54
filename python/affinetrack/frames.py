"""Frame input: grey uint8 frames from a video file, an image folder or glob, or a camera.

Every source yields 2-D C-contiguous uint8 arrays in order; image names sort naturally.
"""

from __future__ import annotations

import glob as _glob
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Union

import cv2
import numpy as np

from affinetrack.errors import FrameError

__all__ = ["IMAGE_EXTENSIONS", "frame_count", "frames", "list_images", "natural_key"]

Source = Union[str, "os.PathLike[str]", int]

#: File name suffixes (lower case) read as still images; anything else is tried as a video.
IMAGE_EXTENSIONS = frozenset(
    {".png", ".pgm", ".ppm", ".pbm", ".pnm", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}
)

_GLOB_CHARS = re.compile(r"[*?\[]")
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


def _read_image(path: Path) -> np.ndarray:
    """Decode one image file to grey uint8; FrameError naming the file if it cannot be."""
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
    return _to_grey_uint8(image, what=f"image file {str(path)!r}")


def _check_max_frames(max_frames: int | None) -> None:
    if max_frames is None:
        return
    if isinstance(max_frames, bool) or not isinstance(max_frames, (int, np.integer)):
        raise TypeError(f"max_frames must be an int or None, got {type(max_frames).__name__}")
    if max_frames < 1:
        raise ValueError(f"max_frames must be >= 1 or None, got {max_frames}")


def _open_capture(target: str | int, what: str) -> cv2.VideoCapture:
    cap = cv2.VideoCapture(target)
    if not cap.isOpened():
        cap.release()
        raise FrameError(f"cannot open {what}")
    return cap


def _first_frame(cap: cv2.VideoCapture, what: str) -> np.ndarray:
    ok, image = cap.read()
    if not ok or image is None:
        cap.release()
        raise FrameError(f"{what} yields no frames")
    return _to_grey_uint8(image, what=what)


def _capture_frames(
    cap: cv2.VideoCapture, first: np.ndarray, what: str, limit: int | None
) -> Iterator[np.ndarray]:
    try:
        yield first
        n = 1
        while limit is None or n < limit:
            ok, image = cap.read()
            if not ok or image is None:
                return
            yield _to_grey_uint8(image, what=f"{what}, frame {n}")
            n += 1
    finally:
        cap.release()


def _image_frames(paths: list[Path]) -> Iterator[np.ndarray]:
    for path in paths:
        yield _read_image(path)


def frames(source: Source, *, max_frames: int | None = None) -> Iterator[np.ndarray]:
    """Yield the frames of `source` in order as grey 2-D C-contiguous uint8 arrays (h, w).

    source:
        - a video file (mp4, avi, mov, mkv, ... anything cv2.VideoCapture can decode);
        - a folder of images or a glob pattern (see `list_images`), in natural order;
        - a single image file (one frame);
        - a camera index: an int, or a str of digits such as ``"0"`` (pass
          ``Path("0")`` to read a file called ``0`` instead).
    Colour (BGR/BGRA) becomes grey by cv2.cvtColor; 16-bit images are scaled by 1/257.
    max_frames: stop after this many frames (None: all).

    The source is checked and opened when `frames` is called, so these errors are raised
    at the call, not at the first ``next()``:

    Raises:
        FileNotFoundError: the path does not exist, or a glob/folder has no image files.
        FrameError (a ValueError): a video or camera cannot be opened or yields no frame.
            An image file that cannot be decoded raises it when the iterator reaches it,
            naming the file and the problem.
        ValueError: max_frames < 1.
        TypeError: source or max_frames has the wrong type.
    """
    _check_max_frames(max_frames)
    limit = None if max_frames is None else int(max_frames)
    index = _camera_index(source)
    if index is not None:
        what = f"camera {index}"
        cap = _open_capture(index, what)
        return _capture_frames(cap, _first_frame(cap, what), what, limit)
    if not isinstance(source, (str, os.PathLike)):
        raise TypeError(
            f"source must be a path, a glob pattern or a camera index, got {type(source).__name__}"
        )
    path = Path(os.fspath(source))
    if path.is_file() and not _is_image(path):
        what = f"video file {str(path)!r}"
        cap = _open_capture(str(path), what)
        return _capture_frames(cap, _first_frame(cap, what), what, limit)
    paths = list_images(source)
    if limit is not None:
        paths = paths[:limit]
    return _image_frames(paths)


def frame_count(source: Source) -> int | None:
    """The number of frames `frames(source)` will yield, if it is known cheaply.

    Image folders/globs: the number of image files. Videos: CAP_PROP_FRAME_COUNT (None if
    the container does not say; it can be approximate for some codecs). Cameras: None.

    Raises:
        FileNotFoundError: as for `frames`.
        FrameError (a ValueError): a video file cannot be opened.
        TypeError: source has the wrong type.
    """
    if _camera_index(source) is not None:
        return None
    if not isinstance(source, (str, os.PathLike)):
        raise TypeError(
            f"source must be a path, a glob pattern or a camera index, got {type(source).__name__}"
        )
    path = Path(os.fspath(source))
    if path.is_file() and not _is_image(path):
        cap = _open_capture(str(path), f"video file {str(path)!r}")
        try:
            n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        finally:
            cap.release()
        return n if n > 0 else None
    return len(list_images(source))
