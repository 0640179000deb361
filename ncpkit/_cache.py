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
:func:`ncpkit.get_cache_dir` (:func:`get_memory`). :func:`clear_caches` empties all of
them; :func:`clear_cache` one by name.
"""

from __future__ import annotations

import threading
from typing import Any, Callable, Optional

from ._config import get_cache_dir
from ._lru import LRUCache

__all__ = ["lru", "held", "clear_cache", "clear_caches", "get_memory"]

_HELD: dict[str, Any] = {}  # name -> object with a clear() method
_LOCK = threading.Lock()
_MEMORIES: dict[Optional[str], Any] = {}  # cache folder -> joblib.Memory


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
        Also delete the on-disk operator cache in :func:`ncpkit.get_cache_dir` (when disk
        caching is on).
    """
    with _LOCK:
        objs = list(_HELD.values())
    for obj in objs:
        obj.clear()
    if disk and get_cache_dir() is not None:
        get_memory().clear(warn=False)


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
