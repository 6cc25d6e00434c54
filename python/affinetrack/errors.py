"""The exceptions affinetrack raises, by meaning.

`AffineTrackError` is the base of affinetrack's own errors; the Rust core raises it and its
subclasses `DegenerateError` (no well-defined answer: too few points, singular design) and
`NumericalError` (a computation did not converge). `ConfigError` and `FrameError` also
derive from `ValueError`, so ``except ValueError`` catches bad arguments as usual. Bad
types raise the standard `TypeError`, missing files `FileNotFoundError`.
"""

from __future__ import annotations

try:  # one hierarchy shared with the Rust core
    from affinetrack._core import AffineTrackError, DegenerateError, NumericalError
except ImportError:  # the extension is not built: pure-Python stand-ins (reference backend)

    class AffineTrackError(Exception):  # type: ignore[no-redef]
        """Base class of affinetrack's own errors."""

    class DegenerateError(AffineTrackError):  # type: ignore[no-redef]
        """A computation had no well-defined answer (too few points, singular design)."""

    class NumericalError(AffineTrackError):  # type: ignore[no-redef]
        """A numerical computation did not converge."""


class ConfigError(AffineTrackError, ValueError):
    """A configuration value is out of range or of the wrong type; the message names it."""


class FrameError(AffineTrackError, ValueError):
    """A frame is not a usable image (shape, empty, NaN, size change, unreadable, ...)."""


__all__ = ["AffineTrackError", "ConfigError", "DegenerateError", "FrameError", "NumericalError"]
