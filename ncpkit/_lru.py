"""One small least-recently-used memo for every in-process cache of ncpkit.

Operators, Laplacians, farthest-point samples, geodesic solvers and rows, lazily computed
maps: each is kept by a :class:`LRUCache` bounded by a number of entries and, where the
entries are large, by their total size in bytes.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Any, Callable, Hashable, Iterator, Optional

__all__ = ["LRUCache"]

_MISSING = object()


class LRUCache:
    """A thread-safe least-recently-used mapping with entry and byte budgets.

    Parameters
    ----------
    max_items : int or None, default=None
        Most entries kept (``None``: no limit; ``0``: keep nothing).
    max_bytes : int or None, default=None
        Most total ``sizeof(value)`` kept; needs ``sizeof``. The newest entry is always
        kept, even alone over budget: the caller decides whether to store it.
    sizeof : callable, optional
        Size in bytes of a value.

    Notes
    -----
    Pickling keeps the budgets and drops the entries (and the lock): a cache is cheap to
    refill and its values are often large.
    """

    def __init__(self, max_items: Optional[int] = None, max_bytes: Optional[int] = None,
                 sizeof: Optional[Callable[[Any], int]] = None) -> None:
        if max_bytes is not None and sizeof is None:
            raise ValueError("max_bytes needs a sizeof function")
        self.max_items = max_items
        self.max_bytes = max_bytes
        self.sizeof = sizeof
        self._data: "OrderedDict[Hashable, Any]" = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: Hashable, default: Any = None) -> Any:
        """The value of ``key`` (now the most recent), or ``default``."""
        with self._lock:
            value = self._data.get(key, _MISSING)
            if value is _MISSING:
                return default
            self._data.move_to_end(key)
            return value

    def put(self, key: Hashable, value: Any) -> None:
        """Store ``value`` as the most recent entry and evict the oldest over budget."""
        if self.max_items == 0:
            return
        with self._lock:
            self._data[key] = value
            self._data.move_to_end(key)
            while len(self._data) > 1 and (
                    (self.max_items is not None and len(self._data) > self.max_items)
                    or (self.max_bytes is not None and self._nbytes() > self.max_bytes)):
                self._data.popitem(last=False)

    def get_or_compute(self, key: Hashable, compute: Callable[[], Any]) -> Any:
        """The value of ``key``, computed (outside the lock) and stored when missing."""
        value = self.get(key, _MISSING)
        if value is _MISSING:
            value = compute()
            self.put(key, value)
        return value

    def pop(self, key: Hashable, default: Any = None) -> Any:
        with self._lock:
            return self._data.pop(key, default)

    def clear(self) -> None:
        with self._lock:
            self._data.clear()

    def _nbytes(self) -> int:
        return int(sum(self.sizeof(v) for v in self._data.values()))

    @property
    def nbytes(self) -> int:
        """Total size of the entries (0 without ``sizeof``)."""
        if self.sizeof is None:
            return 0
        with self._lock:
            return self._nbytes()

    def __contains__(self, key: Hashable) -> bool:
        return key in self._data

    def __len__(self) -> int:
        return len(self._data)

    def __iter__(self) -> Iterator[Hashable]:
        return iter(list(self._data))

    def __getstate__(self) -> dict:
        return {"max_items": self.max_items, "max_bytes": self.max_bytes,
                "sizeof": self.sizeof}

    def __setstate__(self, state: dict) -> None:
        self.__init__(**state)

    def __repr__(self) -> str:
        return (f"LRUCache({len(self)} entries, max_items={self.max_items}, "
                f"max_bytes={self.max_bytes})")
