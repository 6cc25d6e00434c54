"""Frame input: natural order, every source kind, grey conversion, errors."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from affinetrack.errors import FrameError
from affinetrack.frames import frame_count, frames, list_images, natural_key

DATA = Path(
    os.environ.get("AFFINETRACK_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
)


def _data(sub: str) -> Path:
    path = DATA / sub
    if not path.is_dir():
        pytest.skip(f"shared data folder {path} not found (set AFFINETRACK_DATA to its location)")
    return path


def _write_png(path: Path, image: np.ndarray) -> Path:
    assert cv2.imwrite(str(path), image), f"cv2.imwrite failed for {path}"
    return path


def _grey_frames(tmp_path: Path, names: list[str]) -> list[np.ndarray]:
    out = []
    for k, name in enumerate(names):
        img = np.full((6, 7), 10 * k, dtype=np.uint8)
        _write_png(tmp_path / name, img)
        out.append(img)
    return out


def _write_video(path: Path, fourcc: str, levels: list[int], size=(80, 64)) -> bool:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 10.0, size, True)
    if not writer.isOpened():
        return False
    for v in levels:
        writer.write(np.full((size[1], size[0], 3), v, dtype=np.uint8))
    writer.release()
    return path.is_file() and path.stat().st_size > 0


# ---------------------------------------------------------------- natural order


def test_natural_key_orders_digit_runs_by_value():
    names = ["hotel.seq10", "hotel.seq9", "hotel.seq0", "pepsi10", "pepsi9", "pepsi1", "img2"]
    assert sorted(names, key=natural_key) == [
        "hotel.seq0",
        "hotel.seq9",
        "hotel.seq10",
        "img2",
        "pepsi1",
        "pepsi9",
        "pepsi10",
    ]
    assert sorted(["a10b2", "a2b10", "a2b9", "A1"], key=natural_key) == [
        "A1",
        "a2b9",
        "a2b10",
        "a10b2",
    ]


def test_list_images_natural_order_ignores_other_files(tmp_path):
    names = ["f10.png", "f9.png", "f1.png", "f100.png", "f2.PNG"]
    _grey_frames(tmp_path, names)
    (tmp_path / "notes.txt").write_text("not an image")
    (tmp_path / "f3.npy").write_bytes(b"\x93NUMPY")
    (tmp_path / "sub.png").mkdir()  # a folder named like an image is not an image
    got = [p.name for p in list_images(tmp_path)]
    assert got == ["f1.png", "f2.PNG", "f9.png", "f10.png", "f100.png"]


def test_folder_frames_come_in_natural_order(tmp_path):
    written = _grey_frames(tmp_path, ["hotel.seq10.png", "hotel.seq9.png", "hotel.seq0.png"])
    got = list(frames(tmp_path))
    # seq0 (level 20), seq9 (level 10), seq10 (level 0)
    assert [int(f[0, 0]) for f in got] == [20, 10, 0]
    assert all(f.shape == written[0].shape for f in got)


# ---------------------------------------------------------------- shared data


@pytest.mark.parametrize(
    ("sub", "count", "shape", "first", "last"),
    [
        ("cmu_hotel/images", 51, (480, 512), "hotel.seq0.png", "hotel.seq50.png"),
        ("klt_example_sequence/images", 10, (240, 320), "img0.pgm", "img9.pgm"),
        ("hamburg_taxi/images", 41, (191, 256), "taxi01.pgm", "taxi41.pgm"),
        ("pepsi_can/images", 11, (201, 201), "pepsi0.pgm", "pepsi10.pgm"),
    ],
)
def test_reads_shared_sequences(sub, count, shape, first, last):
    folder = _data(sub)
    paths = list_images(folder)
    assert [paths[0].name, paths[-1].name] == [first, last]
    assert frame_count(folder) == count
    got = list(frames(folder))
    assert len(got) == count
    for f in got:
        assert f.shape == shape and f.dtype == np.uint8 and f.flags.c_contiguous
    # Frames are the files' pixels, in list_images order.
    np.testing.assert_array_equal(got[-1], cv2.imread(str(paths[-1]), cv2.IMREAD_GRAYSCALE))


def test_hotel_order_seq9_before_seq10():
    names = [p.name for p in list_images(_data("cmu_hotel/images"))]
    assert names.index("hotel.seq9.png") + 1 == names.index("hotel.seq10.png")
    assert names == [f"hotel.seq{k}.png" for k in range(51)]


def test_reads_shared_colour_images_as_grey():
    folder = _data("oxford_merton1/images")
    got = list(frames(folder))
    assert len(got) == 3
    first = list_images(folder)[0]
    expected = cv2.cvtColor(cv2.imread(str(first), cv2.IMREAD_COLOR), cv2.COLOR_BGR2GRAY)
    np.testing.assert_array_equal(got[0], expected)
    assert got[0].shape == (768, 1024)


# ---------------------------------------------------------------- conversions


def test_colour_png_becomes_grey(tmp_path):
    bgr = np.zeros((4, 5, 3), dtype=np.uint8)
    bgr[0, 0] = (255, 0, 0)  # blue
    bgr[0, 1] = (0, 255, 0)  # green
    bgr[0, 2] = (0, 0, 255)  # red
    bgr[1, :] = (200, 200, 200)
    rng = np.random.default_rng(0)
    bgr[2:] = rng.integers(0, 256, (2, 5, 3), dtype=np.uint8)
    path = _write_png(tmp_path / "colour.png", bgr)
    (grey,) = list(frames(path))
    assert grey.shape == (4, 5) and grey.dtype == np.uint8 and grey.flags.c_contiguous
    b, g, r = (bgr[..., k].astype(float) for k in range(3))
    np.testing.assert_allclose(grey, 0.114 * b + 0.587 * g + 0.299 * r, atol=0.51)
    assert grey[0, :3].tolist() == [29, 150, 76]
    assert (grey[1] == 200).all()


def test_bgra_png_becomes_grey(tmp_path):
    bgra = np.zeros((3, 3, 4), dtype=np.uint8)
    bgra[..., :3] = (0, 0, 255)
    bgra[..., 3] = 128
    (grey,) = list(frames(_write_png(tmp_path / "alpha.png", bgra)))
    assert grey.shape == (3, 3) and (grey == 76).all()


def test_16bit_png_scaled_to_8bit_with_rounding(tmp_path):
    values = np.array(
        [[0, 128, 129, 257], [25828, 25829, 65278, 65535]], dtype=np.uint16
    )  # /257 = 0, 0.498, 0.502, 1, 100.498, 100.502, 253.999.., 255
    (grey,) = list(frames(_write_png(tmp_path / "deep.png", values)))
    assert grey.dtype == np.uint8
    assert grey.tolist() == [[0, 0, 1, 1], [100, 101, 254, 255]]
    np.testing.assert_array_equal(grey, np.rint(values / 257.0).astype(np.uint8))


def test_16bit_colour_png(tmp_path):
    bgr = np.zeros((2, 2, 3), dtype=np.uint16)
    bgr[...] = (65535, 65535, 65535)
    bgr[0, 0] = (0, 0, 0)
    (grey,) = list(frames(_write_png(tmp_path / "deep_colour.png", bgr)))
    assert grey.tolist() == [[0, 255], [255, 255]]


# ---------------------------------------------------------------- video


@pytest.mark.parametrize(("ext", "fourcc"), [("avi", "MJPG"), ("mp4", "mp4v")])
def test_video_file_round_trip(tmp_path, ext, fourcc):
    levels = [0, 40, 80, 120, 160, 200, 240]
    path = tmp_path / f"clip.{ext}"
    if not _write_video(path, fourcc, levels):
        pytest.skip(f"cv2.VideoWriter cannot write {fourcc} .{ext} here")
    assert frame_count(path) == len(levels)
    got = list(frames(path))
    assert len(got) == len(levels)
    for f, v in zip(got, levels, strict=True):
        assert f.shape == (64, 80) and f.dtype == np.uint8 and f.flags.c_contiguous
        assert abs(float(f.mean()) - v) < 6.0  # lossy codecs
    assert len(list(frames(str(path), max_frames=3))) == 3


def test_unreadable_video_raises_value_error_naming_file(tmp_path):
    bad = tmp_path / "broken.avi"
    bad.write_bytes(b"definitely not a video" * 50)
    with pytest.raises(ValueError, match="broken.avi"):
        frames(bad)
    with pytest.raises(FrameError):
        frame_count(bad)


# ---------------------------------------------------------------- glob, limits


def test_glob_pattern(tmp_path):
    _grey_frames(tmp_path, ["a10.png", "a9.png", "b1.png", "a1.pgm"])
    got = list_images(str(tmp_path / "a*.png"))
    assert [p.name for p in got] == ["a9.png", "a10.png"]
    assert len(list(frames(str(tmp_path / "*.p?m")))) == 1
    assert frame_count(str(tmp_path / "*")) == 4


def test_max_frames_respected(tmp_path):
    _grey_frames(tmp_path, [f"f{k}.png" for k in range(6)])
    assert len(list(frames(tmp_path, max_frames=4))) == 4
    assert len(list(frames(tmp_path, max_frames=100))) == 6
    for bad in (0, -1):
        with pytest.raises(ValueError, match="max_frames"):
            frames(tmp_path, max_frames=bad)
    with pytest.raises(TypeError, match="max_frames"):
        frames(tmp_path, max_frames=2.5)


# ---------------------------------------------------------------- errors


def test_missing_path_raises_file_not_found_at_call(tmp_path):
    missing = tmp_path / "nowhere" / "frames"
    with pytest.raises(FileNotFoundError, match="nowhere"):
        frames(missing)  # raised by the call, before iteration
    with pytest.raises(FileNotFoundError, match="nowhere"):
        frame_count(str(missing))


def test_glob_without_match_raises_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"\*\.png"):
        frames(str(tmp_path / "*.png"))
    (tmp_path / "x.txt").write_text("text")
    with pytest.raises(FileNotFoundError, match="no image files"):
        list_images(str(tmp_path / "*.txt"))


def test_folder_without_images_raises_file_not_found(tmp_path):
    (tmp_path / "readme.txt").write_text("nothing here")
    with pytest.raises(FileNotFoundError, match=str(tmp_path.name)):
        frames(tmp_path)


@pytest.mark.parametrize("content", [b"", b"\x89PNG\r\n\x1a\n garbage that is not a png"])
def test_corrupt_image_raises_value_error_naming_file(tmp_path, content):
    _grey_frames(tmp_path, ["f0.png"])
    (tmp_path / "f1.png").write_bytes(content)
    it = frames(tmp_path)
    assert next(it).shape == (6, 7)
    with pytest.raises(ValueError, match=r"f1\.png") as info:
        next(it)
    assert isinstance(info.value, FrameError)
    assert "empty" in str(info.value) or "corrupt" in str(info.value)


def test_camera_sources():
    assert frame_count(0) is None
    assert frame_count("3") is None
    with pytest.raises(ValueError, match="camera 97"):
        frames(97)
    with pytest.raises(ValueError, match="camera 98"):
        frames("98")


def test_bad_source_types():
    with pytest.raises(TypeError):
        frames(1.5)
    with pytest.raises(TypeError):
        frames(True)
    with pytest.raises(TypeError):
        list_images(3)
