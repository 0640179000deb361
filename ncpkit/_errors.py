"""The exceptions and warnings of ncpkit's shape handling (re-exported by
:mod:`ncpkit.shape` and :mod:`ncpkit`); a leaf module that every other module may import."""

from __future__ import annotations

__all__ = ["ShapeError", "ShapeWarning"]


class ShapeError(ValueError):
    """Raised when a shape's arrays or file are not usable; the message names the shape."""


class ShapeWarning(UserWarning):
    """Warned for shapes that are usable but need care (e.g. several components)."""
