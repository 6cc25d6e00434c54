"""Built-in synthetic test scene with exact ground truth.

A textured rigid 3-D object (a box with a smaller box on top) moves in front of a textured
background plane (static or panning) and is seen by a perspective pinhole camera; a flat
vertical bar nearer the camera sweeps across it. Frames are rendered by per-pixel ray
casting of the planar faces (2x2 supersampling, bilinear texture lookup), and the same
geometry answers the truth queries: which object surface point lies under an image point
(:meth:`Scene.backproject`) and where an object point appears, and whether it is visible,
in any frame (:meth:`Scene.project`); the same for every surface (object, background,
occluder) with :meth:`Scene.surface_at` and :meth:`Scene.locate`. :func:`scene_family`
builds the benchmarks' family of scenes (seeds x clutter levels x static/panning
background). See ``docs/synthetic.md``.

Conventions: image coordinates are ``(x, y)`` in pixels with ``(0, 0)`` the centre of the
top-left pixel, x to the right and y down. The camera frame has x right, y down and z along
the optical axis; the object frame is fixed to the object and its origin is the centre of
the lower (large) box. Poses map object to camera coordinates: ``p_cam = R @ p_obj + t``.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterator

import cv2
import numpy as np

__all__ = [
    "SURFACE_BACKGROUND",
    "SURFACE_NAMES",
    "SURFACE_NONE",
    "SURFACE_OBJECT",
    "SURFACE_OCCLUDER",
    "SURFACE_SECOND",
    "Scene",
    "scene_family",
]

#: Surface codes of :meth:`Scene.surface_at` and :meth:`Scene.locate`.
SURFACE_NONE, SURFACE_OBJECT, SURFACE_BACKGROUND, SURFACE_OCCLUDER = -1, 0, 1, 2
#: The second, independently moving object (``Scene(second_object=True)``).
SURFACE_SECOND = 3
SURFACE_NAMES = {
    SURFACE_OBJECT: "object",
    SURFACE_BACKGROUND: "background",
    SURFACE_OCCLUDER: "occluder",
    SURFACE_SECOND: "second object",
    SURFACE_NONE: "none",
}

# --------------------------------------------------------------------------------------
# Fixed scene geometry, in object units (the large box is 1.2 units wide).
# --------------------------------------------------------------------------------------

#: Boxes of the object: (centre, half sizes, faces left out as (axis, sign)). The small box
#: stands on the large one (its bottom, +y, face lies inside the large box and is dropped).
_BOXES: tuple[tuple[tuple[float, float, float], tuple[float, float, float], tuple], ...] = (
    ((0.0, 0.0, 0.0), (0.6, 0.45, 0.45), ()),
    ((0.15, -0.65, -0.05), (0.3, 0.2, 0.25), ((1, 1),)),
)
#: In-face axes (u, v) for the faces normal to each axis: side faces keep y as v.
_FACE_AXES = {0: (2, 1), 1: (0, 2), 2: (0, 1)}

_REF_WIDTH, _REF_HEIGHT, _REF_FOCAL = 640, 480, 1200.0  # focal length in px at 640x480
_DISTANCE = 8.0  # mean object distance (object units): ~6x the object's size
_Z_OCCLUDER = 5.0  # depth of the occluder plane
_Z_BACKGROUND = 14.0  # depth of the background plane
_OCCLUDER_WIDTH = 0.3  # bar width in units at _Z_OCCLUDER (about 72 px at 640x480)
_SUPERSAMPLE = 2  # samples per pixel along each axis
_TEXEL_PER_PX = 1.4  # texture resolution relative to the image resolution of the surface
_TEXTURE_BLUR = 0.8  # Gaussian blur of every texture, in texels (anti-aliasing, optics)

# Motion (angles in degrees, periods in frames).
_BASE_NOD, _BASE_SHAKE = 25.0, 35.0  # fixed tilt showing the top and two side faces
_NOD = (10.0, 97.0)  # rotation about the camera x axis: amplitude, period
_SHAKE = (18.0, 131.0)  # about the camera y axis
_CURL = (8.0, 83.0)  # about the optical axis
_TX = (0.35, 120.0)  # translation x (units), period
_TY = (0.20, 150.0)
_TZ = (0.60, 170.0)
_TY_OFFSET = 0.15  # moves the object down so that object + top box are centred

# Occluder sweep, as fractions of n_frames, and the slow-down of the bar over the middle
# of its sweep (speed ~ 1 + a*cos(2*pi*u), u in [0, 1]).
_OCCLUDER_START, _OCCLUDER_END, _OCCLUDER_EASE = 0.05, 0.45, 0.6

# Background clutter, per unit^2 of the background plane: (rectangles, checker patches).
_CLUTTER_BUILTIN = (5.0, 0.25)  # clutter=None: the built-in (sparse) density
_CLUTTER_OLD = (14.0, 0.6)  # clutter=c: c times this (the density before commit cd90001)
_CLUTTER_MAX = 4.0

# Panning background: image shift (px at 640x480, scaled with the focal length) and period
# (frames) of the x and y offsets, offset = A * sin(2*pi*k/T + phase).
_PAN_X = (50.0, 140.0)
_PAN_Y = (20.0, 90.0)
# camera="shake": the image-plane offset of frame k is a slow pan plus a hand-held jitter
_CAM_PAN_X = (60.0, 160.0)  # amplitude (px at 640x480), period (frames)
_CAM_PAN_Y = (25.0, 110.0)
_CAM_JITTER = 30.0  # jitter offset uniform in [-30, 30] px per axis: jumps up to +-60 px
_CAM_JITTER_P = 0.5  # chance per frame that the jitter takes a new value
# camera="shake-roll": the same offsets, and the image also turns about its centre by a slow
# roll (amplitude in degrees, period in frames) plus a roll jitter, a new uniform value in
# [-0.5, 0.5] degrees in the frames where the offset jitter takes a new value.
_CAM_ROLL = (1.5, 150.0)
_CAM_ROLL_JITTER = 0.5

# second_object=True: a flat textured card (a second object) at depth _Z_SECOND, between the
# object and the background, facing the camera; it moves on its own: its centre's image
# position is the object's mean image position plus (side * _SECOND_DX + A_x sin(...),
# _SECOND_DY + A_y sin(...)) px at 640x480 (scaled with the focal length), and it turns in
# its plane by _SECOND_ROLL degrees.
_Z_SECOND = 11.0
_SECOND_SIZE = 1.0  # side of the card (units at _Z_SECOND, about 109 px at 640x480)
_SECOND_DX, _SECOND_DY = 160.0, 10.0  # mean offset of its centre from the object's (px)
_SECOND_X = (70.0, 70.0)  # amplitude (px), period (frames) of its x motion
_SECOND_Y = (40.0, 55.0)
_SECOND_ROLL = (12.0, 90.0)  # in-plane rotation: amplitude (degrees), period (frames)

# motion_seed: each rotation and translation amplitude is today's times U(0.6, 1.4) and each
# period today's times U(0.7, 1.3).
_AMP_RANGE = (0.6, 1.4)
_PERIOD_RANGE = (0.7, 1.3)


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------------------
# Textures: greyscale rasters (float32, 0..255) defined on each plane's own coordinates;
# texel (i, j) covers [j, j+1] x [i, i+1] in texel units.
# --------------------------------------------------------------------------------------


def _paint_rect(tex: np.ndarray, x0: float, y0: float, x1: float, y1: float, level: float):
    """Paint an axis-aligned rectangle (texel units) with exact box-filter coverage."""
    h, w = tex.shape
    j0, j1 = max(int(math.floor(x0)), 0), min(int(math.ceil(x1)), w)
    i0, i1 = max(int(math.floor(y0)), 0), min(int(math.ceil(y1)), h)
    if j1 <= j0 or i1 <= i0:
        return
    js = np.arange(j0, j1, dtype=np.float64)
    is_ = np.arange(i0, i1, dtype=np.float64)
    cov_x = np.clip(np.minimum(js + 1.0, x1) - np.maximum(js, x0), 0.0, 1.0)
    cov_y = np.clip(np.minimum(is_ + 1.0, y1) - np.maximum(is_, y0), 0.0, 1.0)
    cov = (cov_y[:, None] * cov_x[None, :]).astype(np.float32)
    sub = tex[i0:i1, j0:j1]
    sub += cov * (np.float32(level) - sub)


def _contrasting_level(rng: np.random.Generator, other: float, min_diff: float = 50.0) -> float:
    while True:
        level = float(rng.uniform(15.0, 240.0))
        if abs(level - other) >= min_diff:
            return level


def _coverage(n_texels: int, edges: np.ndarray):
    """Texel range [t0, t1) touching [edges[0], edges[-1]] and the (t1 - t0, len(edges) - 1)
    overlap lengths of each texel [j, j + 1] with each interval [edges[c], edges[c + 1]]."""
    t0, t1 = max(int(math.floor(edges[0])), 0), min(int(math.ceil(edges[-1])), n_texels)
    js = np.arange(t0, t1, dtype=np.float64)[:, None]
    cov = np.minimum(js + 1.0, edges[None, 1:]) - np.maximum(js, edges[None, :-1])
    return t0, t1, np.clip(cov, 0.0, 1.0)


def _paint_checker(tex, x0, y0, cell, nx, ny, lo, hi):
    """Paint an nx x ny checker (texel units) with exact box-filter coverage of every cell.

    Painting the cells one by one as rectangles would blend each shared edge with the
    colour underneath and bias the X-junctions, so all cells are composited at once.
    """
    h, w = tex.shape
    j0, j1, cx = _coverage(w, x0 + cell * np.arange(nx + 1))
    i0, i1, cy = _coverage(h, y0 + cell * np.arange(ny + 1))
    if j1 <= j0 or i1 <= i0:
        return
    parity = (np.arange(ny)[:, None] + np.arange(nx)[None, :]) % 2
    levels = np.where(parity == 0, hi, lo)
    painted = cy @ levels @ cx.T
    covered = cy.sum(axis=1)[:, None] * cx.sum(axis=1)[None, :]
    sub = tex[i0:i1, j0:j1]
    sub[...] = (sub * (1.0 - covered) + painted).astype(np.float32)


def _finish(tex: np.ndarray) -> np.ndarray:
    out = cv2.GaussianBlur(tex, (0, 0), _TEXTURE_BLUR, borderType=cv2.BORDER_REPLICATE)
    return np.ascontiguousarray(out, dtype=np.float32)


def _object_face_texture(rng: np.random.Generator, la: float, lb: float, rho: float):
    """Rectangles and a checker patch of contrasting grey levels on a face la x lb units.

    Returns the texture and the (m, 2) face coordinates of the checker's inner corners.
    """
    w, h = int(math.ceil(la * rho)) + 1, int(math.ceil(lb * rho)) + 1
    base = float(rng.uniform(70.0, 190.0))
    tex = np.full((h, w), base, dtype=np.float32)
    margin = 0.04
    cell = float(rng.uniform(0.06, 0.09))
    n = 3
    cx0 = float(rng.uniform(margin, la - margin - n * cell))
    cy0 = float(rng.uniform(margin, lb - margin - n * cell))
    n_rect = max(6, int(round(24.0 * la * lb)))
    for _ in range(n_rect):
        rw = min(float(rng.uniform(0.06, 0.24)), la - 2 * margin)
        rh = min(float(rng.uniform(0.06, 0.24)), lb - 2 * margin)
        x0 = float(rng.uniform(margin, la - margin - rw))
        y0 = float(rng.uniform(margin, lb - margin - rh))
        level = _contrasting_level(rng, base)
        # keep a one-cell ring around the checker clear, so its junctions stay clean
        if (
            x0 < cx0 + (n + 1) * cell
            and x0 + rw > cx0 - cell
            and y0 < cy0 + (n + 1) * cell
            and y0 + rh > cy0 - cell
        ):
            continue
        _paint_rect(tex, x0 * rho, y0 * rho, (x0 + rw) * rho, (y0 + rh) * rho, level)
    x0, y0 = cx0, cy0
    lo, hi = float(rng.uniform(20.0, 60.0)), float(rng.uniform(195.0, 235.0))
    _paint_checker(tex, x0 * rho, y0 * rho, cell * rho, n, n, lo, hi)
    inner = [(x0 + i * cell, y0 + j * cell) for j in range(1, n) for i in range(1, n)]
    return _finish(tex), np.array(inner)


def _background_texture(
    rng: np.random.Generator,
    lx: float,
    ly: float,
    rho: float,
    density: tuple[float, float] = _CLUTTER_BUILTIN,
) -> tuple[np.ndarray, np.ndarray]:
    """Clutter of small rectangles, thin bars and checker patches (lx x ly units).

    ``density`` = (rectangles, checker patches) per unit^2. At the built-in density the
    clutter is corner-rich enough to lure a tracker into false matches, but (seen from the
    camera) not denser in corners than the object, so a fovea on the object is mostly object.
    Returns the texture and the (m, 2) texture-unit positions of the inner corners of the
    checker patches that no later patch overlaps (clean X-junctions).
    """
    w, h = int(math.ceil(lx * rho)) + 1, int(math.ceil(ly * rho)) + 1
    tex = np.full((h, w), 110.0, dtype=np.float32)
    area = lx * ly
    for _ in range(int(round(density[0] * area))):
        rw, rh = float(rng.uniform(0.08, 0.40)), float(rng.uniform(0.08, 0.40))
        if rng.random() < 0.25:  # thin bar, horizontal or vertical
            if rng.random() < 0.5:
                rh = float(rng.uniform(0.02, 0.04))
            else:
                rw = float(rng.uniform(0.02, 0.04))
        x0, y0 = float(rng.uniform(-rw, lx)), float(rng.uniform(-rh, ly))
        dark = rng.random() < 0.5  # dark or light on the mid-grey ground, never mid-grey
        level = float(rng.uniform(10.0, 80.0) if dark else rng.uniform(150.0, 245.0))
        _paint_rect(tex, x0 * rho, y0 * rho, (x0 + rw) * rho, (y0 + rh) * rho, level)
    patches = []
    for _ in range(int(round(density[1] * area))):
        cell = float(rng.uniform(0.05, 0.10))
        nx, ny = int(rng.integers(2, 5)), int(rng.integers(2, 5))
        x0, y0 = float(rng.uniform(0.0, lx - nx * cell)), float(rng.uniform(0.0, ly - ny * cell))
        _paint_checker(tex, x0 * rho, y0 * rho, cell * rho, nx, ny, 30.0, 225.0)
        patches.append((x0, y0, x0 + nx * cell, y0 + ny * cell, cell, nx, ny))
    inner = []
    for i, (x0, y0, x1, y1, cell, nx, ny) in enumerate(patches):
        if any(
            a0 < x1 + cell and a1 > x0 - cell and b0 < y1 + cell and b1 > y0 - cell
            for a0, b0, a1, b1, *_ in patches[i + 1 :]
        ):
            continue
        inner += [(x0 + a * cell, y0 + b * cell) for b in range(1, ny) for a in range(1, nx)]
    return _finish(tex), np.array(inner).reshape(-1, 2)


def _occluder_texture(rng: np.random.Generator, lx: float, ly: float, rho: float) -> np.ndarray:
    """Dark bar with light horizontal stripes and a light rim (lx x ly units)."""
    w, h = int(math.ceil(lx * rho)) + 1, int(math.ceil(ly * rho)) + 1
    tex = np.full((h, w), 45.0, dtype=np.float32)
    y = float(rng.uniform(0.0, 0.1))
    while y < ly:
        sh = float(rng.uniform(0.03, 0.10))
        _paint_rect(tex, 0.0, y * rho, lx * rho, (y + sh) * rho, float(rng.uniform(165.0, 225.0)))
        y += sh + float(rng.uniform(0.05, 0.15))
    rim = 0.03 * lx
    _paint_rect(tex, 0.0, 0.0, rim * rho, ly * rho, 140.0)
    _paint_rect(tex, (lx - rim) * rho, 0.0, lx * rho, ly * rho, 140.0)
    return _finish(tex)


# --------------------------------------------------------------------------------------
# Parameter validation.
# --------------------------------------------------------------------------------------


def _check_int(name: str, value, lo: int, hi: int | None = None) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    value = int(value)
    if value < lo or (hi is not None and value > hi):
        rng = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
        raise ValueError(f"{name} must be {rng}, got {value}")
    return value


def _check_bool(name: str, value) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be a bool, got {value!r}")
    return bool(value)


def _check_clutter(value) -> float | None:
    """None, a level name of Scene.CLUTTER_LEVELS, or a real number in [0, _CLUTTER_MAX]."""
    if value is None:
        return None
    if isinstance(value, str):
        if value not in Scene.CLUTTER_LEVELS:
            names = ", ".join(repr(n) for n in Scene.CLUTTER_LEVELS)
            raise ValueError(f"clutter must be None, a number or one of {names}, got {value!r}")
        return Scene.CLUTTER_LEVELS[value]
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValueError(f"clutter must be None, a level name or a number, got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and 0.0 <= value <= _CLUTTER_MAX):
        raise ValueError(f"clutter must be in [0, {_CLUTTER_MAX:g}], got {value}")
    return value


def _check_surface(value, n: int) -> np.ndarray:
    """A surface code or an (n,) integer array of codes -> (n,) int64."""
    arr = np.asarray(value)
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"surface must be an integer surface code or array of them, got {value!r}")
    if arr.ndim == 0:
        arr = np.full(n, int(arr), dtype=np.int64)
    if arr.shape != (n,):
        raise ValueError(f"surface must be a scalar or have shape ({n},), got {arr.shape}")
    arr = arr.astype(np.int64)
    bad = ~np.isin(arr, list(SURFACE_NAMES))
    if bad.any():
        raise ValueError(f"surface codes must be in {sorted(SURFACE_NAMES)}, got {arr[bad][0]}")
    return arr


def _check_points(name: str, value, ncols: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array of shape (n, {ncols})") from exc
    if arr.ndim == 1 and arr.shape[0] == ncols:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != ncols:
        raise ValueError(f"{name} must have shape (n, {ncols}), got {arr.shape}")
    return arr


# --------------------------------------------------------------------------------------
# The scene.
# --------------------------------------------------------------------------------------


class _Face:
    """One planar rectangular face of the object, in object coordinates."""

    __slots__ = ("normal", "origin", "eu", "ev", "la", "lb", "texture", "rho")

    def __init__(self, normal, origin, eu, ev, la, lb, texture, rho):
        self.normal, self.origin, self.eu, self.ev = normal, origin, eu, ev
        self.la, self.lb, self.texture, self.rho = la, lb, texture, rho


def _face_hit(fp: tuple, dx, dy):
    """Intersect rays (dx, dy, 1) with a face given in camera coordinates.

    ``fp = (n0, n1, n2, c, ea0, ea1, ea2, eaq, eb0, eb1, eb2, ebq, la, lb)`` (Python floats so
    the arrays keep their dtype). Returns (z depth, a, b face coordinates, inside mask); the
    same function serves the renderer (float32 grids) and the truth queries (float64).
    """
    n0, n1, n2, c, ea0, ea1, ea2, eaq, eb0, eb1, eb2, ebq, la, lb = fp
    with np.errstate(divide="ignore", invalid="ignore"):
        z = c / (n0 * dx + n1 * dy + n2)
        a = z * (ea0 * dx + ea1 * dy + ea2) - eaq
        b = z * (eb0 * dx + eb1 * dy + eb2) - ebq
        inside = (z > 0) & (a >= 0) & (a <= la) & (b >= 0) & (b <= lb)
    return z, a, b, inside


class Scene:
    """Rendered synthetic sequence of a textured box-on-box object, with exact truth.

    All parameters are keyword-only and validated (``ValueError`` naming the parameter).

    Parameters
    ----------
    n_frames : number of frames (>= 2).
    width, height : image size in pixels (64..4096 and 48..4096). The focal length scales
        with the image so the object covers the same fraction of it (about half the height).
    seed : non-negative integer; fixes the textures, the rotation phases and the noise.
    occluder : a textured vertical bar in front of the object sweeps across it between
        ``0.05 * n_frames`` and ``0.45 * n_frames``.
    distractors : textured, corner-rich static background plane; otherwise flat grey 128.
    noise_sigma : standard deviation of the Gaussian pixel noise (grey levels, 0..100).
    abrupt_change : at frame ``n_frames // 2`` the translation reverses direction
        (``change_frames``); otherwise the motion is smooth throughout.
    clutter : density of the background clutter. None (or ``"sparse"``): the built-in
        density, 5 rectangles and 0.25 checker patches per unit^2 of the background plane.
        A number c in [0, 4]: c times the old density (14 rectangles, 0.6 checker patches per
        unit^2), so 1.0 (``"old"``) is the density before it was lowered and 2.0
        (``"dense"``) twice that; 0.0 leaves the plane blank (grey 110). See CLUTTER_LEVELS.
    background : ``"static"`` or ``"pan"``. With ``"pan"`` the background plane translates
        parallel to the image (it stays at its depth): in frame k its image is shifted by
        ``background_offset(k)`` = (ox, oy) px, ``ox = 50 s sin(2 pi k / 140 + phx)``,
        ``oy = 20 s sin(2 pi k / 90 + phy)``, s = focal / 1200 (1 at 640x480); phases from
        ``motion_seed`` when given, else from ``seed``. Its texture covers the image plus
        the pan range, so the frames never show a replicated border.
    camera : ``"still"`` or ``"shake"``. With ``"shake"`` the camera moves: every image
        point of frame k is displaced by ``camera_offset(k)`` = pan + jitter (px), the pan
        ``60 s sin(2 pi k / 160 + phx)``, ``25 s sin(2 pi k / 110 + phy)`` and the jitter,
        with probability 1/2 per frame, a new uniform value in [-30, 30]^2 s (else the
        last one): frame-to-frame jumps of up to 60 s px per axis (s = focal / 1200). An
        image-plane motion (a sensor shift; for a distant scene the same as small pan and
        tilt rotations), so the truth stays exact and the camera's own displacement of
        frame k is ``ego_motion(k)`` (the image moves by minus it). ``"shake-roll"``: the
        same offsets, and the image also turns about its centre by ``camera_roll(k)`` =
        1.5 sin(2 pi k / 150 + phr) degrees plus a roll jitter, a new uniform value in
        [-0.5, 0.5] degrees in the frames where the offset jitter takes a new value (a
        stream of its own, so the offsets are those of ``"shake"``); ``to_still`` maps
        image points back to the still camera, ``ego_motion(k)`` is the image centre's.
    second_object : a second, independently moving object in the fovea: a flat textured
        card (1 unit square, about 109 px at 640x480) facing the camera at depth 11, between
        the object (which hides it where they overlap) and the background. Its centre's
        image position is the object's mean image position plus (side 160 + 70 sin(2 pi k /
        70 + p1), 10 + 40 sin(2 pi k / 55 + p2)) px (scaled with the focal length; side = +1
        or -1), and it turns in its plane by 12 sin(2 pi k / 90 + p3) degrees; side and
        phases from ``motion_seed`` when given, else from ``seed``, on a stream of their own
        (so the other draws are those of second_object=False). Its points are
        SURFACE_SECOND, with card coordinates (a, b, 0), a, b in [0, 1].
    motion_seed : None: the object motion of ``seed`` (rotation phases from the seed, fixed
        amplitudes, periods and translation phases). A non-negative integer: the phases of
        all three rotations and three translations are uniform in [0, 2 pi), every
        amplitude is the built-in one times U(0.6, 1.4) and every period the built-in one
        times U(0.7, 1.3), all drawn from this seed alone (textures and noise still come
        from ``seed``).
    """

    #: Named clutter levels (the ``clutter`` argument): name -> value.
    CLUTTER_LEVELS: dict[str, float | None] = {"sparse": None, "old": 1.0, "dense": 2.0}
    #: Values of the ``background`` argument.
    BACKGROUNDS = ("static", "pan")
    #: Values of the ``camera`` argument.
    CAMERAS = ("still", "shake", "shake-roll")

    def __init__(
        self,
        *,
        n_frames: int = 120,
        width: int = 640,
        height: int = 480,
        seed: int = 0,
        occluder: bool = True,
        distractors: bool = True,
        noise_sigma: float = 2.0,
        abrupt_change: bool = True,
        clutter: float | str | None = None,
        background: str = "static",
        motion_seed: int | None = None,
        camera: str = "still",
        second_object: bool = False,
    ) -> None:
        self.n_frames = _check_int("n_frames", n_frames, 2, 1_000_000)
        self.width = _check_int("width", width, 64, 4096)
        self.height = _check_int("height", height, 48, 4096)
        self.seed = _check_int("seed", seed, 0)
        self.occluder = _check_bool("occluder", occluder)
        self.distractors = _check_bool("distractors", distractors)
        self.abrupt_change = _check_bool("abrupt_change", abrupt_change)
        if isinstance(noise_sigma, (bool, np.bool_)) or not isinstance(noise_sigma, numbers.Real):
            raise ValueError(f"noise_sigma must be a real number, got {noise_sigma!r}")
        noise_sigma = float(noise_sigma)
        if not (math.isfinite(noise_sigma) and 0.0 <= noise_sigma <= 100.0):
            raise ValueError(f"noise_sigma must be in [0, 100], got {noise_sigma}")
        self.noise_sigma = noise_sigma
        #: None (built-in density) or the multiple of the old density.
        self.clutter = _check_clutter(clutter)
        if not isinstance(background, str) or background not in self.BACKGROUNDS:
            raise ValueError(f"background must be 'static' or 'pan', got {background!r}")
        self.background = background
        if not isinstance(camera, str) or camera not in self.CAMERAS:
            raise ValueError(f"camera must be 'still', 'shake' or 'shake-roll', got {camera!r}")
        self.camera = camera
        self.second_object = _check_bool("second_object", second_object)
        self.motion_seed = (
            None if motion_seed is None else _check_int("motion_seed", motion_seed, 0)
        )

        w, h = self.width, self.height
        self.focal = _REF_FOCAL * min(w / _REF_WIDTH, h / _REF_HEIGHT)
        self.cx, self.cy = (w - 1) / 2.0, (h - 1) / 2.0
        #: 3x3 intrinsic matrix (pixel coordinates with (0, 0) at the top-left pixel centre).
        self.K = np.array([[self.focal, 0.0, self.cx], [0.0, self.focal, self.cy], [0, 0, 1.0]])

        n = self.n_frames
        kc = n // 2
        #: frames k at which the velocity changes abruptly: the translation of frame k + 1
        #: retraces that of frame k - 1.
        self.change_frames: tuple[int, ...] = (kc,) if self.abrupt_change and n >= 4 else ()
        self._kc = kc
        ka = int(round(_OCCLUDER_START * n))
        kb = max(int(round(_OCCLUDER_END * n)), ka + 1)
        self._occ_frames = (ka, kb)
        #: frames of the occluder's sweep (it is just off the image at both ends; empty
        #: when occluder=False). Outside them the bar is parked off the image.
        self.occluder_frames = range(ka, kb + 1) if self.occluder else range(0)

        # Independent random streams, so that e.g. occluder=False keeps the same textures.
        streams = np.random.SeedSequence([self.seed, 0x5CE7E]).spawn(4)
        rng_motion, rng_obj, rng_bg, rng_occ = (np.random.default_rng(s) for s in streams)
        # Rotation phases are seeded; translation phases put the fastest translation at the
        # change frame so that its reversal is as abrupt as possible.
        self._phases = tuple(float(p) for p in rng_motion.uniform(0.0, 2.0 * math.pi, 3))
        self._tphase = (
            -2.0 * math.pi * kc / _TX[1],
            -2.0 * math.pi * kc / _TY[1] + math.pi / 4.0,
            float(rng_motion.uniform(0.0, 2.0 * math.pi)),
        )
        self._base_rot = _rot_x(math.radians(_BASE_NOD)) @ _rot_y(math.radians(_BASE_SHAKE))
        # (amplitude, period) of nod, shake, curl, tx, ty, tz.
        self._motion = (_NOD, _SHAKE, _CURL, _TX, _TY, _TZ)
        pan_phase = rng_motion.uniform(0.0, 2.0 * math.pi, 2)  # drawn after the above
        if self.motion_seed is not None:
            rng_m = np.random.default_rng(np.random.SeedSequence([self.motion_seed, 0x307105]))
            self._phases = tuple(float(p) for p in rng_m.uniform(0.0, 2.0 * math.pi, 3))
            self._tphase = tuple(float(p) for p in rng_m.uniform(0.0, 2.0 * math.pi, 3))
            amp = rng_m.uniform(*_AMP_RANGE, 6)
            per = rng_m.uniform(*_PERIOD_RANGE, 6)
            self._motion = tuple(
                (base[0] * float(a), base[1] * float(p))
                for base, a, p in zip(self._motion, amp, per)
            )
            pan_phase = rng_m.uniform(0.0, 2.0 * math.pi, 2)
        self._pan_phase = (float(pan_phase[0]), float(pan_phase[1]))
        self._pan_scale = self.focal / _REF_FOCAL
        self._cam = np.zeros((n, 2))
        #: roll (radians) of every frame; None without roll (camera "still" or "shake")
        self._roll: np.ndarray | None = None
        self._render_margin = 0  # px rendered beyond each image edge before the roll
        cam_margin = 0.0
        if camera != "still":  # its own stream: the other draws are those of camera="still"
            rng_c = np.random.default_rng(
                np.random.SeedSequence([self.seed if motion_seed is None else motion_seed, 0xCA3])
            )
            ph = rng_c.uniform(0.0, 2.0 * math.pi, 2)
            sc = self._pan_scale
            jit = np.zeros(2)
            jumps = np.zeros(n, dtype=bool)
            for k in range(n):
                if k == 0 or rng_c.random() < _CAM_JITTER_P:
                    jit = rng_c.uniform(-_CAM_JITTER, _CAM_JITTER, 2) * sc
                    jumps[k] = True
                self._cam[k, 0] = (
                    sc * _CAM_PAN_X[0] * math.sin(2 * math.pi * k / _CAM_PAN_X[1] + ph[0])
                )
                self._cam[k, 1] = (
                    sc * _CAM_PAN_Y[0] * math.sin(2 * math.pi * k / _CAM_PAN_Y[1] + ph[1])
                )
                self._cam[k] += jit
            cam_margin = float(np.abs(self._cam).max()) + 2.0
            if camera == "shake-roll":  # a stream of its own: the offsets are those of "shake"
                rng_r = np.random.default_rng(
                    np.random.SeedSequence(
                        [self.seed if motion_seed is None else motion_seed, 0x7011]
                    )
                )
                ph_r = float(rng_r.uniform(0.0, 2.0 * math.pi))
                roll = np.zeros(n)
                rj = 0.0
                for k in range(n):
                    if jumps[k]:
                        rj = float(rng_r.uniform(-_CAM_ROLL_JITTER, _CAM_ROLL_JITTER))
                    roll[k] = rj + _CAM_ROLL[0] * math.sin(2 * math.pi * k / _CAM_ROLL[1] + ph_r)
                self._roll = np.radians(roll)
                # an image point p comes from the unrolled image within |roll| * |p - centre
                # - offset| of p: rendered on a canvas that much larger, then turned
                reach = math.hypot(w / 2.0, h / 2.0) + float(np.abs(self._cam).max()) * 2**0.5
                self._render_margin = int(math.ceil(float(np.abs(self._roll).max()) * reach)) + 2
                cam_margin += self._render_margin

        # Object faces and their textures.
        obj_rho = _TEXEL_PER_PX * self.focal / _DISTANCE
        faces: list[_Face] = []
        checker: list[np.ndarray] = []
        verts: list[tuple[float, float, float]] = []
        for centre, half, dropped in _BOXES:
            c, hs = np.array(centre), np.array(half)
            for sx in (-1, 1):
                for sy in (-1, 1):
                    for sz in (-1, 1):
                        verts.append(tuple(c + hs * np.array([sx, sy, sz])))
            for axis in range(3):
                for sign in (-1, 1):
                    if (axis, sign) in dropped:
                        continue
                    u, v = _FACE_AXES[axis]
                    normal = np.zeros(3)
                    normal[axis] = sign
                    eu, ev = np.eye(3)[u], np.eye(3)[v]
                    origin = c - hs[u] * eu - hs[v] * ev
                    origin[axis] = c[axis] + sign * hs[axis]
                    la, lb = 2.0 * hs[u], 2.0 * hs[v]
                    tex, inner = _object_face_texture(rng_obj, la, lb, obj_rho)
                    checker.append(origin + inner[:, :1] * eu + inner[:, 1:] * ev)
                    faces.append(_Face(normal, origin, eu, ev, la, lb, tex, obj_rho))
        self._faces = faces
        #: (m, 3) object-frame positions of the inner corners (X-junctions) of the checker
        #: patch on every object face: surface points whose image is a sharp, unbiased
        #: corner (a painted checker may be partly covered by the small box).
        self.checker_points = np.concatenate(checker)
        self._verts = np.array(verts)

        # Background plane (camera frame z = _Z_BACKGROUND), covering the image plus margin
        # (plus the pan range when it pans). Plane coordinates (X, Y) sit at camera
        # (X + bx(k), Y + by(k), _Z_BACKGROUND), (bx, by) = 0 when static; the texture spans
        # [_bg_x0, -_bg_x0] x [_bg_y0, -_bg_y0] of the plane.
        self._bg_tex = None
        self.background_checker_points = np.zeros((0, 3))
        if self.distractors:
            bg_rho = _TEXEL_PER_PX * self.focal / _Z_BACKGROUND
            mx, my = 8.0 + cam_margin, 8.0 + cam_margin
            if self.background == "pan":
                mx += _PAN_X[0] * self._pan_scale
                my += _PAN_Y[0] * self._pan_scale
            self._bg_x0 = -(self.cx + mx) * _Z_BACKGROUND / self.focal
            self._bg_y0 = -(self.cy + my) * _Z_BACKGROUND / self.focal
            lx, ly = -2.0 * self._bg_x0, -2.0 * self._bg_y0
            self._bg_rho = bg_rho
            density = _CLUTTER_BUILTIN
            if self.clutter is not None:
                density = (self.clutter * _CLUTTER_OLD[0], self.clutter * _CLUTTER_OLD[1])
            self._bg_tex, inner = _background_texture(rng_bg, lx, ly, bg_rho, density)
            #: (m, 3) background-plane coordinates (X, Y, 0) of the inner corners of the
            #: background's checker patches (for :meth:`locate` with SURFACE_BACKGROUND);
            #: empty with distractors=False.
            self.background_checker_points = np.column_stack(
                (inner[:, 0] + self._bg_x0, inner[:, 1] + self._bg_y0, np.zeros(len(inner)))
            )

        # Occluder: a bar of width _OCCLUDER_WIDTH at z = _Z_OCCLUDER spanning the image height.
        occ_rho = _TEXEL_PER_PX * self.focal / _Z_OCCLUDER
        self._occ_rho = occ_rho
        self._occ_y0 = -(self.cy + 8.0 + cam_margin) * _Z_OCCLUDER / self.focal
        self._occ_tex = _occluder_texture(rng_occ, _OCCLUDER_WIDTH, -2.0 * self._occ_y0, occ_rho)
        half_px = 0.5 * _OCCLUDER_WIDTH * self.focal / _Z_OCCLUDER
        self._occ_xa = (-0.5 - half_px - 2.0 - cam_margin - self.cx) * _Z_OCCLUDER / self.focal
        self._occ_xb = (w - 0.5 + half_px + 2.0 + cam_margin - self.cx) * _Z_OCCLUDER / self.focal

        # Second object: a textured card on the plane z = _Z_SECOND (its own stream).
        self._second_tex = None
        self.second_checker_points = np.zeros((0, 3))
        if self.second_object:
            rng_s = np.random.default_rng(
                np.random.SeedSequence([self.seed if motion_seed is None else motion_seed, 0x5EC0])
            )
            self._second_phase = tuple(float(p) for p in rng_s.uniform(0.0, 2.0 * math.pi, 3))
            self._second_side = 1.0 if rng_s.random() < 0.5 else -1.0
            self._second_rho = _TEXEL_PER_PX * self.focal / _Z_SECOND
            tex, inner = _object_face_texture(rng_s, _SECOND_SIZE, _SECOND_SIZE, self._second_rho)
            # a rim contrasting with the card's base level, so that its outline has corners
            rim, n_in = 0.04 * self._second_rho, _SECOND_SIZE * self._second_rho
            level = 40.0 if float(np.median(tex)) > 128.0 else 215.0
            for x0, y0, x1, y1 in (
                (0, 0, n_in, rim), (0, n_in - rim, n_in, n_in),
                (0, 0, rim, n_in), (n_in - rim, 0, n_in, n_in),
            ):  # fmt: skip
                _paint_rect(tex, x0, y0, x1, y1, level)
            self._second_tex = _finish(tex)
            # coverage: 1 on the card's texels [0, size * rho], padded by one texel of 0
            th, tw = self._second_tex.shape
            n_cover = int(round(_SECOND_SIZE * self._second_rho))
            self._second_cover = np.zeros((th + 2, tw + 2), dtype=np.float32)
            self._second_cover[1 : 1 + n_cover, 1 : 1 + n_cover] = 1.0
            #: (m, 3) card coordinates (a, b, 0) of the inner corners of its checker patch.
            self.second_checker_points = np.column_stack((inner, np.zeros(len(inner))))

        # The renderer paints background, second object, object, occluder in this order: the
        # constants keep occluder < object < second object < background in depth for every
        # pose (tests/test_synthetic.py).

    # ---------------------------------------------------------------- motion and geometry

    def __repr__(self) -> str:
        return (
            f"Scene(n_frames={self.n_frames}, width={self.width}, height={self.height}, "
            f"seed={self.seed}, occluder={self.occluder}, distractors={self.distractors}, "
            f"noise_sigma={self.noise_sigma}, abrupt_change={self.abrupt_change}, "
            f"clutter={self.clutter}, background={self.background!r}, "
            f"motion_seed={self.motion_seed}, camera={self.camera!r}, "
            f"second_object={self.second_object})"
        )

    def _check_k(self, k) -> int:
        return _check_int("k", k, 0, self.n_frames - 1)

    def _translation_time(self, k: int) -> float:
        """Time argument of the translation: reflected after the change frame."""
        if self.change_frames and k > self._kc:
            return float(2 * self._kc - k)
        return float(k)

    def camera_offset(self, k: int) -> np.ndarray:
        """(2,) px: the image-plane displacement of frame k by the camera's motion (zero
        with camera="still"); every image point of frame k is its still-camera image plus
        this (with camera="shake-roll", turned first by :meth:`camera_roll` about the image
        centre: see :meth:`to_still`)."""
        k = self._check_k(k)
        return self._cam[k].copy()

    def camera_roll(self, k: int) -> float:
        """The camera's roll in frame k (radians, positive turns the image from +x towards
        +y about its centre); 0.0 unless camera="shake-roll"."""
        k = self._check_k(k)
        return 0.0 if self._roll is None else float(self._roll[k])

    def to_still(self, k: int, xy) -> np.ndarray:
        """(n, 2) still-camera image points of the image points xy (n, 2) of frame k.

        Image point = centre + R(roll) (still point - centre) + camera_offset(k), centre =
        (cx, cy), R(roll) the rotation by :meth:`camera_roll`; with camera="still" the
        points themselves.
        """
        k = self._check_k(k)
        xy = _check_points("xy", xy, 2)
        xs, ys = self._to_still(k, xy[:, 0], xy[:, 1])
        return np.column_stack((xs, ys))

    def _to_still(self, k: int, x, y):
        ox, oy = self._cam[k]
        if self._roll is None:
            return x - ox, y - oy
        c, s = math.cos(self._roll[k]), math.sin(self._roll[k])
        u, v = x - ox - self.cx, y - oy - self.cy
        return self.cx + c * u + s * v, self.cy - s * u + c * v

    def _to_image(self, k: int, x, y, unrolled: bool = False):
        """Image point of frame k of still-camera image points (x, y); unrolled: without
        the roll (the renderer's canvas before it is turned)."""
        ox, oy = self._cam[k]
        if self._roll is None or unrolled:
            return x + ox, y + oy
        c, s = math.cos(self._roll[k]), math.sin(self._roll[k])
        u, v = x - self.cx, y - self.cy
        return self.cx + c * u - s * v + ox, self.cy + s * u + c * v + oy

    def ego_motion(self, k: int) -> tuple[float, float]:
        """The camera's displacement (dx, dy) px from frame k - 1 to frame k, in the
        convention of ``Tracker.step(frame, ego_motion=...)`` (the image moves by minus
        it); (0, 0) for frame 0. With camera="shake-roll" that of the image centre (a point
        off the centre moves also by the change of roll)."""
        k = self._check_k(k)
        if k == 0:
            return (0.0, 0.0)
        d = self._cam[k] - self._cam[k - 1]
        return (-float(d[0]), -float(d[1]))

    def pose(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Object-to-camera pose of frame k: (R (3, 3), t (3,)), ``p_cam = R @ p_obj + t``."""
        k = self._check_k(k)
        return self._pose(k)

    def _pose(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        p1, p2, p3 = self._phases
        mnod, mshake, mcurl, mtx, mty, mtz = self._motion
        nod = math.radians(mnod[0]) * math.sin(2.0 * math.pi * k / mnod[1] + p1)
        shake = math.radians(mshake[0]) * math.sin(2.0 * math.pi * k / mshake[1] + p2)
        curl = math.radians(mcurl[0]) * math.sin(2.0 * math.pi * k / mcurl[1] + p3)
        rot = _rot_z(curl) @ _rot_y(shake) @ _rot_x(nod) @ self._base_rot
        s = self._translation_time(k)
        q1, q2, q3 = self._tphase
        t = np.array(
            [
                mtx[0] * math.sin(2.0 * math.pi * s / mtx[1] + q1),
                mty[0] * math.sin(2.0 * math.pi * s / mty[1] + q2) + _TY_OFFSET,
                _DISTANCE + mtz[0] * math.sin(2.0 * math.pi * s / mtz[1] + q3),
            ]
        )
        return rot, t

    def background_offset(self, k: int) -> np.ndarray:
        """(2,) image shift (ox, oy) in px of the background plane in frame k (0 if static).

        A background point with plane coordinates (X, Y, 0) appears at
        ``(focal * X / 14 + cx + ox, focal * Y / 14 + cy + oy)``.
        """
        k = self._check_k(k)
        return self._pan_px(k)

    def _pan_px(self, k: int) -> np.ndarray:
        if self.background != "pan":
            return np.zeros(2)
        s = self._pan_scale
        return np.array(
            [
                s * _PAN_X[0] * math.sin(2.0 * math.pi * k / _PAN_X[1] + self._pan_phase[0]),
                s * _PAN_Y[0] * math.sin(2.0 * math.pi * k / _PAN_Y[1] + self._pan_phase[1]),
            ]
        )

    def _pan(self, k: int) -> tuple[float, float]:
        """(bx, by): translation of the background plane in frame k, in plane units."""
        o = self._pan_px(k) * (_Z_BACKGROUND / self.focal)
        return float(o[0]), float(o[1])

    def second_pose(self, k: int) -> tuple[np.ndarray, float]:
        """The second object's pose in frame k: (centre (2,) px, the still-camera image
        position of the card's centre, roll in radians). Raises ValueError without
        second_object."""
        k = self._check_k(k)
        if not self.second_object:
            raise ValueError("the scene has no second object (second_object=False)")
        return self._second_pose(k)

    def _second_pose(self, k: int) -> tuple[np.ndarray, float]:
        s = self._pan_scale
        p1, p2, p3 = self._second_phase
        cx = self.cx + s * (
            self._second_side * _SECOND_DX
            + _SECOND_X[0] * math.sin(2 * math.pi * k / _SECOND_X[1] + p1)
        )
        cy = (
            self.cy
            + self.focal * _TY_OFFSET / _DISTANCE
            + s * (_SECOND_DY + _SECOND_Y[0] * math.sin(2 * math.pi * k / _SECOND_Y[1] + p2))
        )
        roll = math.radians(_SECOND_ROLL[0]) * math.sin(2 * math.pi * k / _SECOND_ROLL[1] + p3)
        return np.array([cx, cy]), roll

    def _second_card(self, k: int, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
        """Card coordinates (a, b) of image points of frame k and whether they lie on it."""
        c, roll = self._second_pose(k)
        m = _Z_SECOND / self.focal  # px -> units on the card's plane
        xs, ys = self._to_still(k, x, y)
        u = (xs - c[0]) * m
        v = (ys - c[1]) * m
        cr, sr = math.cos(roll), math.sin(roll)
        a = cr * u + sr * v + 0.5 * _SECOND_SIZE
        b = -sr * u + cr * v + 0.5 * _SECOND_SIZE
        with np.errstate(invalid="ignore"):
            on = (a >= 0.0) & (a <= _SECOND_SIZE) & (b >= 0.0) & (b <= _SECOND_SIZE)
        return a, b, on

    def _second_image(self, k: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(n, 2) image positions in frame k of card points (a, b)."""
        c, roll = self._second_pose(k)
        cr, sr = math.cos(roll), math.sin(roll)
        u, v = a - 0.5 * _SECOND_SIZE, b - 0.5 * _SECOND_SIZE
        px = self.focal / _Z_SECOND
        return np.column_stack(
            self._to_image(k, (cr * u - sr * v) * px + c[0], (sr * u + cr * v) * px + c[1])
        )

    def _occluder_span(self, k: int) -> tuple[float, float] | None:
        """(left, right) X extent of the bar on the plane z = _Z_OCCLUDER, or None."""
        if not self.occluder:
            return None
        ka, kb = self._occ_frames
        u = min(max((k - ka) / (kb - ka), 0.0), 1.0)
        g = u + _OCCLUDER_EASE / (2.0 * math.pi) * math.sin(2.0 * math.pi * u)
        xc = self._occ_xa + (self._occ_xb - self._occ_xa) * g
        return xc - 0.5 * _OCCLUDER_WIDTH, xc + 0.5 * _OCCLUDER_WIDTH

    def _front_faces(self, rot: np.ndarray, t: np.ndarray) -> list[tuple[int, tuple]]:
        """Front-facing faces in camera coordinates: [(face index, _face_hit params)]."""
        out = []
        for i, face in enumerate(self._faces):
            n = rot @ face.normal
            p0 = rot @ face.origin + t
            c = float(n @ p0)
            if c >= 0.0:  # camera behind the face plane: back face
                continue
            ea, eb = rot @ face.eu, rot @ face.ev
            fp = (
                float(n[0]), float(n[1]), float(n[2]), c,
                float(ea[0]), float(ea[1]), float(ea[2]), float(ea @ p0),
                float(eb[0]), float(eb[1]), float(eb[2]), float(eb @ p0),
                float(face.la), float(face.lb),
            )  # fmt: skip
            out.append((i, fp))
        return out

    def _cast(self, k: int, x: np.ndarray, y: np.ndarray):
        """Cast rays through image points (float64, shape (n,)) of frame k.

        Returns (z_obj first object depth or inf, face index or -1, a, b face coordinates,
        occluded: the ray hits the occluder, which is always nearer than the object).
        """
        rot, t = self._pose(k)
        xs, ys = self._to_still(k, x, y)
        dx = (xs - self.cx) / self.focal
        dy = (ys - self.cy) / self.focal
        z_obj = np.full(x.shape, np.inf)
        face_id = np.full(x.shape, -1, dtype=np.int64)
        fa = np.full(x.shape, np.nan)
        fb = np.full(x.shape, np.nan)
        for i, fp in self._front_faces(rot, t):
            z, a, b, inside = _face_hit(fp, dx, dy)
            better = inside & (z < z_obj)
            z_obj[better] = z[better]
            face_id[better] = i
            fa[better] = a[better]
            fb[better] = b[better]
        occluded = np.zeros(x.shape, dtype=bool)
        span = self._occluder_span(k)
        if span is not None:
            xo = dx * _Z_OCCLUDER
            occluded = (xo >= span[0]) & (xo <= span[1])
        return z_obj, face_id, fa, fb, occluded

    def _in_image(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            return (x >= -0.5) & (x < self.width - 0.5) & (y >= -0.5) & (y < self.height - 0.5)

    # ------------------------------------------------------------------------ truth API

    def backproject(self, k: int, xy) -> tuple[np.ndarray, np.ndarray]:
        """Object surface point under each image point of frame k.

        xy: (n, 2) image points (x, y) in pixels. Returns ``(surf, on_object)``: surf (n, 3)
        float64 object-frame coordinates of the visible object surface point under each
        point, NaN rows where the point shows background, the occluder or lies outside the
        image; on_object (n,) bool.
        """
        k = self._check_k(k)
        xy = _check_points("xy", xy, 2)
        x, y = xy[:, 0], xy[:, 1]
        finite = np.isfinite(x) & np.isfinite(y)
        xs, ys = np.where(finite, x, 0.0), np.where(finite, y, 0.0)
        z_obj, face_id, fa, fb, occluded = self._cast(k, xs, ys)
        on = finite & self._in_image(x, y) & np.isfinite(z_obj) & ~occluded
        surf = np.full((xy.shape[0], 3), np.nan)
        for i in np.unique(face_id[on]):
            sel = on & (face_id == i)
            face = self._faces[int(i)]
            surf[sel] = face.origin + fa[sel, None] * face.eu + fb[sel, None] * face.ev
        return surf, on

    def project(self, k: int, surf) -> tuple[np.ndarray, np.ndarray]:
        """True image position and visibility of object-frame points in frame k.

        surf: (n, 3) object-frame points. Returns ``(xy, visible)``: xy (n, 2) float64 image
        positions (NaN for NaN input or points behind the camera); visible (n,) bool — in
        front of the camera, inside the image and not hidden by the object itself (back
        faces, the other box) or by the occluder.
        """
        k = self._check_k(k)
        surf = _check_points("surf", surf, 3)
        return self._project(k, surf)

    def _project(self, k: int, surf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rot, t = self._pose(k)
        p = surf @ rot.T + t
        z = p[:, 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            front = z > 1e-9
            zs = np.where(front, z, 1.0)
            xy = np.column_stack(
                self._to_image(
                    k, self.focal * p[:, 0] / zs + self.cx, self.focal * p[:, 1] / zs + self.cy
                )
            )
        xy[~front] = np.nan
        ok = front & self._in_image(xy[:, 0], xy[:, 1])
        vis = np.zeros(surf.shape[0], dtype=bool)
        if np.any(ok):
            z_obj, _, _, _, occluded = self._cast(k, xy[ok, 0], xy[ok, 1])
            zk = z[ok]
            vis[ok] = (zk <= z_obj * (1.0 + 1e-9) + 1e-12) & ~(occluded & (zk > _Z_OCCLUDER))
        return xy, vis

    def surface_at(self, k: int, xy) -> tuple[np.ndarray, np.ndarray]:
        """Front-most surface seen at each image point of frame k, and the point on it.

        xy: (n, 2) image points. Returns ``(surface, coords)``: surface (n,) int64, one of
        SURFACE_OBJECT, SURFACE_BACKGROUND, SURFACE_OCCLUDER, or SURFACE_NONE for NaN input
        and points outside the image; coords (n, 3) float64 surface coordinates, NaN rows
        for SURFACE_NONE:

        - object: object-frame xyz, exactly as :meth:`backproject`;
        - background: (X, Y, 0) on the background plane in its own frame, fixed to its
          texture, so a background point keeps its coordinates while the plane pans (camera
          point (X + bx, Y + by, 14), (bx, by) = background_offset(k) * 14 / focal). The
          plane exists also with distractors=False (then flat grey, textureless);
        - occluder: (X, Y, 0) in the bar's own frame: X across the bar from its centre line
          (|X| <= 0.15), Y the camera y at the bar's depth 5; it moves with the bar.
        """
        k = self._check_k(k)
        xy = _check_points("xy", xy, 2)
        x, y = xy[:, 0], xy[:, 1]
        finite = np.isfinite(x) & np.isfinite(y)
        xs, ys = np.where(finite, x, 0.0), np.where(finite, y, 0.0)
        z_obj, face_id, fa, fb, occluded = self._cast(k, xs, ys)
        inside = finite & self._in_image(x, y)
        on_obj = inside & np.isfinite(z_obj) & ~occluded
        on_occ = inside & occluded
        on_bg = inside & ~np.isfinite(z_obj) & ~occluded
        on_second = np.zeros_like(on_bg)
        if self.second_object:
            ca, cb, on_card = self._second_card(k, xs, ys)
            on_second = on_bg & on_card
            on_bg = on_bg & ~on_card
        n = xy.shape[0]
        surface = np.full(n, SURFACE_NONE, dtype=np.int64)
        coords = np.full((n, 3), np.nan)
        for i in np.unique(face_id[on_obj]):
            sel = on_obj & (face_id == i)
            face = self._faces[int(i)]
            coords[sel] = face.origin + fa[sel, None] * face.eu + fb[sel, None] * face.ev
        surface[on_obj] = SURFACE_OBJECT
        xs, ys = self._to_still(k, xs, ys)
        dx = (xs - self.cx) / self.focal
        dy = (ys - self.cy) / self.focal
        bx, by = self._pan(k)
        coords[on_bg, 0] = dx[on_bg] * _Z_BACKGROUND - bx
        coords[on_bg, 1] = dy[on_bg] * _Z_BACKGROUND - by
        coords[on_bg, 2] = 0.0
        surface[on_bg] = SURFACE_BACKGROUND
        span = self._occluder_span(k)
        if span is not None:
            xc = 0.5 * (span[0] + span[1])
            coords[on_occ, 0] = dx[on_occ] * _Z_OCCLUDER - xc
            coords[on_occ, 1] = dy[on_occ] * _Z_OCCLUDER
            coords[on_occ, 2] = 0.0
            surface[on_occ] = SURFACE_OCCLUDER
        if self.second_object:
            coords[on_second, 0] = ca[on_second]
            coords[on_second, 1] = cb[on_second]
            coords[on_second, 2] = 0.0
            surface[on_second] = SURFACE_SECOND
        return surface, coords

    def locate(self, k: int, surface, coords) -> tuple[np.ndarray, np.ndarray]:
        """Where surface points appear in frame k, and whether they are visible there.

        surface: a surface code or an (n,) array of them (may mix surfaces); coords: (n, 3)
        surface coordinates as returned by :meth:`surface_at`. Returns ``(xy, visible)``:
        xy (n, 2) float64 image positions, visible (n,) bool: inside the image and not
        hidden by a nearer surface (the occluder hides object and background, the object
        hides the background, the object hides itself as in :meth:`project`). For
        SURFACE_OBJECT it is :meth:`project`. The occluder parked off the image outside its
        sweep gives positions off the image, not visible. NaN rows, not visible: SURFACE_NONE
        rows, NaN coords, a plane point with z != 0 or an occluder point off the bar
        (|X| > 0.15), and occluder points when occluder=False (there is no bar).
        """
        k = self._check_k(k)
        coords = _check_points("coords", coords, 3)
        n = coords.shape[0]
        surface = _check_surface(surface, n)
        xy = np.full((n, 2), np.nan)
        vis = np.zeros(n, dtype=bool)
        sel = surface == SURFACE_OBJECT
        if sel.any():
            xy[sel], vis[sel] = self._project(k, coords[sel])
        sel = surface == SURFACE_BACKGROUND
        if sel.any():
            p = coords[sel]
            bx, by = self._pan(k)
            with np.errstate(invalid="ignore"):
                on = p[:, 2] == 0.0
            q = np.column_stack(
                self._to_image(
                    k,
                    self.focal * (p[:, 0] + bx) / _Z_BACKGROUND + self.cx,
                    self.focal * (p[:, 1] + by) / _Z_BACKGROUND + self.cy,
                )
            )
            q[~on] = np.nan
            xy[sel] = q
            vis[sel] = self._sees_background(k, q)
        sel = surface == SURFACE_OCCLUDER
        span = self._occluder_span(k)
        if sel.any() and span is not None:
            p = coords[sel]
            xc = 0.5 * (span[0] + span[1])
            with np.errstate(invalid="ignore"):
                on = (p[:, 2] == 0.0) & (np.abs(p[:, 0]) <= 0.5 * _OCCLUDER_WIDTH)
            q = np.column_stack(
                self._to_image(
                    k,
                    self.focal * (p[:, 0] + xc) / _Z_OCCLUDER + self.cx,
                    self.focal * p[:, 1] / _Z_OCCLUDER + self.cy,
                )
            )
            q[~on] = np.nan
            xy[sel] = q
            ok = np.isfinite(q[:, 0]) & np.isfinite(q[:, 1]) & self._in_image(q[:, 0], q[:, 1])
            vis[sel] = ok  # the bar is nearer than everything else
        sel = surface == SURFACE_SECOND
        if sel.any() and self.second_object:
            p = coords[sel]
            with np.errstate(invalid="ignore"):
                on = (
                    (p[:, 2] == 0.0)
                    & (p[:, 0] >= 0.0)
                    & (p[:, 0] <= _SECOND_SIZE)
                    & (p[:, 1] >= 0.0)
                    & (p[:, 1] <= _SECOND_SIZE)
                )
            q = self._second_image(k, p[:, 0], p[:, 1])
            q[~on] = np.nan
            xy[sel] = q
            ok = np.isfinite(q[:, 0]) & np.isfinite(q[:, 1]) & self._in_image(q[:, 0], q[:, 1])
            v = np.zeros(q.shape[0], dtype=bool)
            if ok.any():
                z_obj, _, _, _, occluded = self._cast(k, q[ok, 0], q[ok, 1])
                v[ok] = ~occluded & ~np.isfinite(z_obj)
            vis[sel] = v
        return xy, vis

    def _sees_background(self, k: int, q: np.ndarray) -> np.ndarray:
        """(n,) bool: image points q (n, 2) inside the image that see neither the occluder
        nor the object."""
        ok = np.isfinite(q[:, 0]) & np.isfinite(q[:, 1]) & self._in_image(q[:, 0], q[:, 1])
        out = np.zeros(q.shape[0], dtype=bool)
        if ok.any():
            z_obj, _, _, _, occluded = self._cast(k, q[ok, 0], q[ok, 1])
            out[ok] = ~occluded & ~np.isfinite(z_obj)
            if self.second_object:
                out[ok] &= ~self._second_card(k, q[ok, 0], q[ok, 1])[2]
        return out

    def object_origin_xy(self, k: int) -> np.ndarray:
        """(2,) image position of the object-frame origin (centre of the large box)."""
        k = self._check_k(k)
        _, t = self._pose(k)
        x, y = self._to_image(
            k, self.focal * t[0] / t[2] + self.cx, self.focal * t[1] / t[2] + self.cy
        )
        return np.array([x, y])

    def object_mask(self, k: int) -> np.ndarray:
        """(H, W) bool: pixels whose centre sees the object (not background or occluder)."""
        k = self._check_k(k)
        mask = np.zeros((self.height, self.width), dtype=bool)
        box = self._vertex_box(k, 1)
        if box is None:
            return mask
        x0, y0, x1, y1 = box
        gx, gy = np.meshgrid(
            np.arange(x0, x1, dtype=np.float64), np.arange(y0, y1, dtype=np.float64)
        )
        z_obj, _, _, _, occluded = self._cast(k, gx.ravel(), gy.ravel())
        sub = np.isfinite(z_obj) & ~occluded
        mask[y0:y1, x0:x1] = sub.reshape(gx.shape)
        return mask

    def object_roi(self, k: int = 0) -> tuple[int, int, int, int]:
        """(x0, y0, x1, y1) box of the object's visible pixels in frame k, padded by 3 px.

        x1, y1 are exclusive and the box is clipped to the image; (0, 0, 0, 0) when no
        object pixel is visible.
        """
        mask = self.object_mask(k)
        rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
        if rows.size == 0:
            return (0, 0, 0, 0)
        pad = 3
        return (
            max(int(cols[0]) - pad, 0),
            max(int(rows[0]) - pad, 0),
            min(int(cols[-1]) + 1 + pad, self.width),
            min(int(rows[-1]) + 1 + pad, self.height),
        )

    def _vertex_box(
        self, k: int, scale: int, pts: np.ndarray | None = None, margin: int | None = None
    ):
        """Integer sample box (x0, y0, x1, y1) on a grid `scale` times finer that contains
        the projections of `pts` (camera frame; default: all object vertices), or None.
        None margin: on the image; a margin: on the renderer's canvas, unrolled and `margin`
        px larger on each side (the image itself when it is 0 and the camera does not
        roll)."""
        if pts is None:
            rot, t = self._pose(k)
            pts = self._verts @ rot.T + t
        m = 0 if margin is None else margin
        x, y = self._to_image(
            k,
            self.focal * pts[:, 0] / pts[:, 2] + self.cx,
            self.focal * pts[:, 1] / pts[:, 2] + self.cy,
            unrolled=margin is not None,
        )
        x = (x + m + 0.5) * scale - 0.5
        y = (y + m + 0.5) * scale - 0.5
        x0 = max(int(math.floor(x.min())), 0)
        y0 = max(int(math.floor(y.min())), 0)
        x1 = min(int(math.ceil(x.max())) + 1, (self.width + 2 * m) * scale)
        y1 = min(int(math.ceil(y.max())) + 1, (self.height + 2 * m) * scale)
        if x1 <= x0 or y1 <= y0:
            return None
        return x0, y0, x1, y1

    # ------------------------------------------------------------------------ rendering

    def frame(self, k: int) -> np.ndarray:
        """Frame k as a C-contiguous uint8 (height, width) array; deterministic."""
        k = self._check_k(k)
        s = _SUPERSAMPLE
        mg = self._render_margin  # 0 without roll: the canvas is the image
        hs, ws = (self.height + 2 * mg) * s, (self.width + 2 * mg) * s
        f32 = np.float32
        # Sample (I, J) of the fine grid sits at unrolled image point (J + 0.5) / s - 0.5 - mg.
        inv = 1.0 / (s * self.focal)
        # (still-camera image point = unrolled image point - camera_offset(k))
        off_x = (0.5 / s - 0.5 - mg - self.cx - self._cam[k, 0]) / self.focal
        off_y = (0.5 / s - 0.5 - mg - self.cy - self._cam[k, 1]) / self.focal

        # 1. Background plane: an affine map of its texture (fronto-parallel; static or
        #    translated by the pan).
        if self._bg_tex is not None:
            zr = _Z_BACKGROUND * self._bg_rho
            ox, oy = self._bg_x0, self._bg_y0
            if self.background == "pan":  # plane X = camera X - bx
                bx, by = self._pan(k)
                ox, oy = ox + bx, oy + by
            m = np.array(
                [
                    [inv * zr, 0.0, off_x * zr - ox * self._bg_rho - 0.5],
                    [0.0, inv * zr, off_y * zr - oy * self._bg_rho - 0.5],
                ]
            )
            canvas = cv2.warpAffine(
                self._bg_tex,
                m,
                (ws, hs),
                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                borderMode=cv2.BORDER_REPLICATE,
            )
        else:
            canvas = np.full((hs, ws), 128.0, dtype=f32)

        # 1b. Second object: a card facing the camera, a similarity map of its texture,
        #     blended by its warped coverage (anti-aliased edges).
        if self._second_tex is not None:
            c, roll = self._second_pose(k)
            cr, sr = math.cos(roll), math.sin(roll)
            r = self._second_rho
            m_px = _Z_SECOND / self.focal  # image px -> card units
            # fine sample (J, I) -> image (J + 0.5) / s - 0.5 -> card (a, b) -> texel
            x0 = 0.5 / s - 0.5 - mg - self._cam[k, 0] - c[0]
            y0 = 0.5 / s - 0.5 - mg - self._cam[k, 1] - c[1]
            g = m_px * r / s
            half = 0.5 * _SECOND_SIZE * r - 0.5
            m = np.array(
                [
                    [cr * g, sr * g, (cr * x0 + sr * y0) * m_px * r + half],
                    [-sr * g, cr * g, (-sr * x0 + cr * y0) * m_px * r + half],
                ]
            )
            flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
            val = cv2.warpAffine(
                self._second_tex, m, (ws, hs), flags=flags, borderMode=cv2.BORDER_REPLICATE
            )
            m1 = m.copy()
            m1[:, 2] += 1.0  # the coverage raster is padded by one texel
            cover = cv2.warpAffine(
                self._second_cover,
                m1,
                (ws, hs),
                flags=flags,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=0.0,
            )
            canvas = canvas + cover * (val - canvas)

        # 2. Object: ray cast every front face over its bounding box with a z-buffer.
        rot, t = self._pose(k)
        box = self._vertex_box(k, s, margin=mg)
        if box is not None:
            bx0, by0, bx1, by1 = box
            zbuf = np.full((by1 - by0, bx1 - bx0), np.inf, dtype=f32)
            for i, fp in self._front_faces(rot, t):
                face = self._faces[i]
                la, lb = face.la, face.lb
                corners = np.array([[0, 0], [la, 0], [0, lb], [la, lb]])
                pc = (face.origin + corners[:, :1] * face.eu + corners[:, 1:] * face.ev) @ rot.T + t
                fbox = self._vertex_box(k, s, pc, margin=mg)
                if fbox is None:
                    continue
                x0, y0, x1, y1 = fbox
                dx = ((np.arange(x0, x1) * inv + off_x).astype(f32))[None, :]
                dy = ((np.arange(y0, y1) * inv + off_y).astype(f32))[:, None]
                z, a, b, inside = _face_hit(fp, dx, dy)
                zb = zbuf[y0 - by0 : y1 - by0, x0 - bx0 : x1 - bx0]
                upd = inside & (z < zb)
                if not upd.any():
                    continue
                rho = face.rho
                mx = a * f32(rho) - f32(0.5)
                my = b * f32(rho) - f32(0.5)
                np.copyto(mx, f32(-1.0), where=~upd)
                np.copyto(my, f32(-1.0), where=~upd)
                val = cv2.remap(
                    face.texture, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
                )
                np.copyto(zb, z, where=upd)
                np.copyto(canvas[y0:y1, x0:x1], val, where=upd)

        # 3. Occluder: a fronto-parallel bar in front of everything.
        span = self._occluder_span(k)
        if span is not None:
            xo = (np.arange(ws) * inv + off_x) * _Z_OCCLUDER
            cols = np.flatnonzero((xo >= span[0]) & (xo <= span[1]))
            if cols.size:
                j0, j1 = int(cols[0]), int(cols[-1]) + 1
                r = self._occ_rho
                u = ((xo[j0:j1] - span[0]) * r - 0.5).astype(f32)
                v = (((np.arange(hs) * inv + off_y) * _Z_OCCLUDER - self._occ_y0) * r - 0.5).astype(
                    f32
                )
                mx = np.ascontiguousarray(np.broadcast_to(u[None, :], (hs, j1 - j0)))
                my = np.ascontiguousarray(np.broadcast_to(v[:, None], (hs, j1 - j0)))
                canvas[:, j0:j1] = cv2.remap(
                    self._occ_tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
                )

        # 3b. Roll: the image turns about its centre (the unrolled canvas about the centre
        #     plus the camera offset). Fine sample J of the image sits at p = J / s + a0;
        #     it shows unrolled point u = c + o + R(-roll) (p - c - o), canvas sample
        #     (u + 0.5 + mg) s - 0.5.
        if self._roll is not None:
            cr, sr = math.cos(self._roll[k]), math.sin(self._roll[k])
            a0 = 0.5 / s - 0.5
            px_ = a0 - self.cx - self._cam[k, 0]
            py_ = a0 - self.cy - self._cam[k, 1]
            tx = s * (cr * px_ + sr * py_ + self.cx + self._cam[k, 0]) + (0.5 + mg) * s - 0.5
            ty = s * (-sr * px_ + cr * py_ + self.cy + self._cam[k, 1]) + (0.5 + mg) * s - 0.5
            canvas = cv2.warpAffine(
                canvas,
                np.array([[cr, sr, tx], [-sr, cr, ty]]),
                (self.width * s, self.height * s),
                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                borderMode=cv2.BORDER_REPLICATE,
            )

        # 4. Box-filter the supersamples to pixels, add noise, quantise.
        img = cv2.resize(canvas, (self.width, self.height), interpolation=cv2.INTER_AREA)
        if self.noise_sigma > 0.0:
            rng = np.random.default_rng([self.seed, k, 0x9015E])
            noise = rng.standard_normal((self.height, self.width), dtype=np.float32)
            img += noise * f32(self.noise_sigma)
        np.rint(img, out=img)
        np.clip(img, 0.0, 255.0, out=img)
        return np.ascontiguousarray(img.astype(np.uint8))

    def frames(self) -> Iterator[np.ndarray]:
        """Iterate over all frames in order (rendered one at a time)."""
        for k in range(self.n_frames):
            yield self.frame(k)


def _clutter_label(clutter: float | None) -> str:
    for name, value in Scene.CLUTTER_LEVELS.items():
        if value == clutter:
            return name
    return f"clutter{clutter:g}"


def scene_family(
    seeds=range(1, 6),
    clutter=(None, 1.0, 2.0),
    background=("static", "pan"),
    **kw,
) -> list[tuple[str, Scene]]:
    """The scene family of the benchmarks: one Scene per (clutter, background, seed).

    Every scene has ``seed=s`` and ``motion_seed=s`` (textures, noise and motion all vary
    with s); ``kw`` are further Scene arguments (e.g. n_frames). Returns a list of
    ``(label, scene)`` in a stable order, clutter outermost, then background, then seed,
    labelled ``"<clutter>/<background>/seed<s>"`` with the clutter's level name
    (``"sparse"``, ``"old"``, ``"dense"``) or ``"clutter<c>"``, e.g. ``"dense/pan/seed3"``.
    Each scene holds its textures (about 7 MB at 640x480); frames are rendered on demand.
    """
    for name in ("seed", "motion_seed", "clutter", "background"):
        if name in kw:
            raise ValueError(f"scene_family sets {name} itself; got {name}={kw[name]!r}")
    seeds = [_check_int("seeds", s, 0) for s in seeds]
    levels = [_check_clutter(c) for c in clutter]
    if isinstance(background, str):
        background = (background,)
    out = []
    for c in levels:
        for bg in background:
            for s in seeds:
                sc = Scene(seed=s, motion_seed=s, clutter=c, background=bg, **kw)
                out.append((f"{_clutter_label(c)}/{bg}/seed{s}", sc))
    return out
