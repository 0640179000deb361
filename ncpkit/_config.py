"""Package-wide settings: where the on-disk cache lives (the caches themselves are owned
by :mod:`ncpkit._cache`)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

_UNSET = object()
_cache_dir: object = _UNSET


def get_cache_dir() -> Optional[Path]:
    """The folder of ncpkit's on-disk cache, or ``None`` when disk caching is off.

    Resolution order: :func:`set_cache_dir`, then ``$NCPKIT_CACHE`` (empty string or
    ``"none"`` turns the cache off), then ``$XDG_CACHE_HOME/ncpkit``, then
    ``~/.cache/ncpkit``. The folder is created on first use.
    """
    if _cache_dir is not _UNSET:
        return _cache_dir  # type: ignore[return-value]
    env = os.environ.get("NCPKIT_CACHE")
    if env is not None:
        if env.strip().lower() in ("", "none", "off", "0"):
            return None
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ncpkit"


def set_cache_dir(path: "Optional[str | os.PathLike[str]]") -> None:
    """Set the cache folder for this process; ``None`` turns disk caching off."""
    global _cache_dir
    _cache_dir = None if path is None else Path(path).expanduser()

