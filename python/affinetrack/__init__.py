"""affinetrack: real-time object tracking with Kalman corner filters and affine structure.

Submodules are imported lazily so that pure-Python pieces (frames, harris, synthetic,
reference) work even before the Rust extension is built.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

# `frames` is both a submodule and its main function: bind the function eagerly so that a
# later `import affinetrack.frames` (already in sys.modules) cannot shadow it.
from affinetrack.frames import frames  # noqa: E402, F401

_LAZY = {
    "detect_corners": ("affinetrack.harris", "detect_corners"),
    "Tracker": ("affinetrack.tracker", "Tracker"),
    "FrameResult": ("affinetrack.tracker", "FrameResult"),
    "track": ("affinetrack.tracker", "track"),
    "TrackerConfig": ("affinetrack.config", "TrackerConfig"),
    "AffineTrackError": ("affinetrack.errors", "AffineTrackError"),
    "FrameError": ("affinetrack.errors", "FrameError"),
    "ConfigError": ("affinetrack.errors", "ConfigError"),
    "DegenerateError": ("affinetrack.errors", "DegenerateError"),
    "NumericalError": ("affinetrack.errors", "NumericalError"),
}

if TYPE_CHECKING:  # what type checkers see; at run time `__getattr__` imports on first use
    from affinetrack.config import TrackerConfig as TrackerConfig
    from affinetrack.errors import AffineTrackError as AffineTrackError
    from affinetrack.errors import ConfigError as ConfigError
    from affinetrack.errors import DegenerateError as DegenerateError
    from affinetrack.errors import FrameError as FrameError
    from affinetrack.errors import NumericalError as NumericalError
    from affinetrack.harris import detect_corners as detect_corners
    from affinetrack.tracker import FrameResult as FrameResult
    from affinetrack.tracker import Tracker as Tracker
    from affinetrack.tracker import track as track

__all__ = sorted([*_LAZY, "frames"]) + ["__version__"]


def __getattr__(name: str) -> Any:
    try:
        module, attr = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'affinetrack' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
