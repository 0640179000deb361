"""The one owner of ncpkit's caches: the named in-process memos and the disk cache.

In memory, every module that memoises asks this module for its cache by name
(:func:`lru` for a :class:`~ncpkit._lru.LRUCache`, :func:`held` for any object with a
``clear()`` method, e.g. the default :class:`~ncpkit.geometry.GeodesicCache` of each
method). The caches in use:

==========================  ============================================  =================
name                        what                                          budget
==========================  ============================================  =================
``"laplacian"``             ``(L, mass)`` by shape content and options    16 entries
``"operators"``             :class:`~ncpkit.geometry.ShapeOperators`      32 entries, 1 GiB
``"subsamples"``            farthest-point samples of shapes              256 entries
``"geodesics:<m>"``         default geodesic rows of method ``m``         512 MiB each
``"descriptor_operators"``  fmap-energy operators of ``DescriptorMatcher``  256 entries
==========================  ============================================  =================

On disk, per-shape operators go through one :class:`joblib.Memory` on
:func:`ncpkit.get_cache_dir` (:func:`get_memory`); other disk caches own a subfolder of
it, registered with :func:`register_disk_folder` and located by :func:`disk_folder`:

==============  =========================================================================
subfolder       what
==============  =========================================================================
``joblib``      :class:`~ncpkit.geometry.ShapeOperators` (through :func:`get_memory`)
``geodesics``   ground-truth geodesic rows of a ``GeodesicCache(disk=True)``
==============  =========================================================================

:func:`clear_caches` empties all of them (``disk=True`` also the folders);
:func:`clear_cache` one in-process cache by name.
"""

from __future__ import annotations

import shutil
import threading
from pathlib import Path
from typing import Any, Callable, Optional

from ._config import get_cache_dir
from ._lru import LRUCache

__all__ = ["lru", "held", "clear_cache", "clear_caches", "get_memory", "register_disk_folder",
           "disk_folder"]

_HELD: dict[str, Any] = {}  # name -> object with a clear() method
_LOCK = threading.Lock()
_MEMORIES: dict[Optional[str], Any] = {}  # cache folder -> joblib.Memory
_DISK_FOLDERS: set[str] = set()  # subfolders of the cache folder owned by a disk cache


def register_disk_folder(name: str) -> None:
    """Declare the subfolder ``name`` of the cache folder as a disk cache, deleted by
    ``clear_caches(disk=True)`` (call it at import of the module that writes there)."""
    if not name or "/" in name or name in (".", "..", "joblib"):
        raise ValueError(f"invalid disk cache folder name {name!r}")
    with _LOCK:
        _DISK_FOLDERS.add(name)


def disk_folder(name: str) -> Optional[Path]:
    """The registered subfolder ``name`` of :func:`ncpkit.get_cache_dir`, or ``None`` when
    disk caching is off (the folder is not created here).

    Examples
    --------
    >>> import ncpkit.geometry  # registers "geodesics"
    >>> from ncpkit import _cache
    >>> _cache.disk_folder("geodesics").name
    'geodesics'
    """
    with _LOCK:
        if name not in _DISK_FOLDERS:
            raise KeyError(f"disk cache folder {name!r} is not registered")
    d = get_cache_dir()
    return None if d is None else Path(d) / name


def held(name: str, factory: Callable[[], Any]) -> Any:
    """The cache registered as ``name``, made by ``factory()`` on first use.

    Parameters
    ----------
    name : str
        Unique name (see the module docstring).
    factory : callable
        Builds the cache: an object with a ``clear()`` method.
    """
    with _LOCK:
        obj = _HELD.get(name)
        if obj is None:
            obj = _HELD[name] = factory()
        return obj


def lru(name: str, *, max_items: Optional[int] = None, max_bytes: Optional[int] = None,
        sizeof: Optional[Callable[[Any], int]] = None) -> LRUCache:
    """The named in-process :class:`~ncpkit._lru.LRUCache`, created with these budgets on
    first use (later calls return the same cache)."""
    return held(name, lambda: LRUCache(max_items=max_items, max_bytes=max_bytes,
                                       sizeof=sizeof))


def clear_cache(name: str) -> None:
    """Empty the in-process cache registered as ``name`` (no-op if never created)."""
    with _LOCK:
        obj = _HELD.get(name)
    if obj is not None:
        obj.clear()


def clear_caches(disk: bool = False) -> None:
    """Empty every in-process cache of ncpkit (operators, Laplacians, samples, geodesics).

    Parameters
    ----------
    disk : bool, default=False
        Also delete the on-disk caches in :func:`ncpkit.get_cache_dir` (when disk caching
        is on): the operators and every registered folder (geodesic rows).
    """
    with _LOCK:
        objs = list(_HELD.values())
        folders = sorted(_DISK_FOLDERS)
    for obj in objs:
        obj.clear()
    d = get_cache_dir()
    if disk and d is not None:
        get_memory().clear(warn=False)
        for name in folders:
            # readers treat a vanished file as a miss, so deleting under them is safe
            shutil.rmtree(Path(d) / name, ignore_errors=True)


def get_memory() -> Any:
    """The :class:`joblib.Memory` on the cache folder (a no-op Memory when caching is off);
    one per folder, reused."""
    from joblib import Memory

    d = get_cache_dir()
    key = None if d is None else str(d)
    with _LOCK:
        mem = _MEMORIES.get(key)
        if mem is None:
            mem = _MEMORIES[key] = Memory(key, verbose=0)
        return mem
