"""The exceptions affinetrack raises, by meaning.

`AffineTrackError` is the base of every error that is affinetrack's own; bad arguments
raise the standard `TypeError` / `ValueError` (the subclasses below derive from them too,
so both ``except ValueError`` and ``except affinetrack.AffineTrackError`` work).
"""

from __future__ import annotations


class AffineTrackError(Exception):
    """Base class of affinetrack's own errors (the Rust core raises its subclasses too)."""


class ConfigError(AffineTrackError, ValueError):
    """A configuration value is out of range or of the wrong type; the message names it."""


class FrameError(AffineTrackError, ValueError):
    """A frame is not a usable grey/colour image (dtype, shape, NaN, size change, ...)."""


class DegenerateError(AffineTrackError):
    """A computation had no well-defined answer (too few points, singular design)."""
