"""Lazy collections of point-to-point maps.

A collection of ``N`` shapes has ``N (N - 1)`` ordered pairs: estimators never hold all of
their dense maps at once. :class:`PairMaps` computes a pair's map when it is asked for and
keeps only a bounded number in memory. :class:`MatchedShapes` is what a matcher's
``transform`` returns: the shapes themselves (so it can be fed to the next estimator of a
``Pipeline``), their per-vertex features, and the maps between them.

Convention (see ``DEVELOPERS.md``): ``maps[(s, t)]`` is the map *from* shape ``s`` *to*
shape ``t``, an int64 array of length ``n_s`` with values in ``[0, n_t)`` (``p2p_st`` in the
``p2p_21`` notation).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Callable, Iterator, Optional

import numpy as np

from ._lru import LRUCache
from .shape import Shape
from .validation import check_p2p, check_pairs

__all__ = ["PairMaps", "MatchedShapes"]

Pair = tuple[int, int]


class PairMaps(Mapping):
    """A read-only mapping ``{(s, t): p2p_st}`` computed on demand.

    Parameters
    ----------
    shapes : sequence of Shape
        The collection the indices refer to.
    pairs : iterable of (int, int), optional
        The pairs this mapping holds; all ordered pairs ``s != t`` by default.
    compute : callable ``(s, t) -> p2p_st``
        Computes one map; called at most once per pair while the pair stays cached.
    max_cached : int or None, default=64
        How many computed maps to keep (least recently used are dropped). ``None`` keeps
        all of them (only for small collections).

    Examples
    --------
    >>> import numpy as np
    >>> from ncpkit.datasets import make_creatures
    >>> shapes = make_creatures(3, 200, random_state=0)
    >>> maps = PairMaps.from_dict(shapes, {(0, 1): np.zeros(shapes[0].n_vertices, int)})
    >>> list(maps)
    [(0, 1)]
    """

    def __init__(self, shapes: Sequence[Shape], pairs=None,
                 compute: Optional[Callable[[int, int], np.ndarray]] = None,
                 max_cached: Optional[int] = 64) -> None:
        self.shapes = list(shapes)
        self.pairs = check_pairs(pairs, len(self.shapes))
        self._pair_set = set(self.pairs)
        self._compute = compute
        self._cache = LRUCache(max_items=max_cached)

    @property
    def max_cached(self) -> Optional[int]:
        """Most maps kept in memory (``None``: all, ``0``: none); settable."""
        return self._cache.max_items

    @max_cached.setter
    def max_cached(self, value: Optional[int]) -> None:
        self._cache.max_items = value

    @classmethod
    def from_dict(cls, shapes: Sequence[Shape], maps: Mapping) -> "PairMaps":
        """Wrap already computed maps (validated against the shapes)."""
        from .validation import check_maps

        checked = check_maps(maps, list(shapes))
        out = cls(shapes, list(checked), compute=lambda s, t: checked[(s, t)], max_cached=0)
        return out

    def __getitem__(self, pair: Pair) -> np.ndarray:
        try:
            key = (int(pair[0]), int(pair[1]))
        except (TypeError, ValueError, IndexError):
            raise KeyError(f"a pair is two shape indices (s, t), got {pair!r}") from None
        if key not in self._pair_set:
            raise KeyError(f"pair {key} is not in this collection of maps")
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        if self._compute is None:
            raise KeyError(f"no map for pair {key}")
        s, t = key
        p2p = check_p2p(self._compute(s, t), self.shapes[s].n_vertices,
                        self.shapes[t].n_vertices, name=f"map {key}")
        p2p.setflags(write=False)
        self._cache.put(key, p2p)
        return p2p

    def __iter__(self) -> Iterator[Pair]:
        return iter(self.pairs)

    def __len__(self) -> int:
        return len(self.pairs)

    def __contains__(self, pair: object) -> bool:
        try:
            return (int(pair[0]), int(pair[1])) in self._pair_set  # type: ignore[index]
        except (TypeError, ValueError, IndexError):
            return False

    def subset(self, pairs) -> "PairMaps":
        """The same maps restricted to ``pairs`` (still lazy)."""
        pairs = check_pairs(pairs, len(self.shapes))
        missing = [p for p in pairs if p not in self._pair_set]
        if missing:
            raise KeyError(f"pairs {missing[:3]} are not in this collection of maps")
        return PairMaps(self.shapes, pairs, compute=lambda s, t: self[(s, t)], max_cached=0)

    def to_dict(self) -> dict[Pair, np.ndarray]:
        """Compute every map and return them as a plain dict (beware: N^2 maps)."""
        return {p: self[p] for p in self.pairs}

    def __repr__(self) -> str:
        return (f"PairMaps({len(self.shapes)} shapes, {len(self.pairs)} pairs, "
                f"{len(self._cache)} computed)")

    def __getstate__(self) -> dict:
        # The compute closure may hold a fitted network: keep it (estimators pickle); the
        # LRUCache pickles empty.
        return dict(self.__dict__)


class MatchedShapes(Sequence):
    """Shapes together with their per-vertex features and the maps between them.

    It is a sequence of :class:`~ncpkit.Shape` (so the next estimator of a ``Pipeline``
    takes it as its ``shapes``), with two extra attributes:

    Attributes
    ----------
    features : list of ndarray of shape (n_i, d)
        The matcher's per-vertex features of each shape.
    maps : PairMaps
        Lazily computed maps between all ordered pairs (``maps[(s, t)]`` is ``p2p_st``).
    source : str
        Which estimator made them (for reports).
    """

    def __init__(self, shapes: Sequence[Shape], features: Sequence[np.ndarray],
                 maps: PairMaps, source: str = "") -> None:
        self._shapes = list(shapes)
        if len(features) != len(self._shapes):
            raise ValueError(f"features: {len(features)} arrays for {len(self._shapes)} shapes")
        self.features = list(features)
        self.maps = maps
        self.source = source

    def __getitem__(self, i):
        if isinstance(i, slice):
            return self._shapes[i]
        return self._shapes[i]

    def __len__(self) -> int:
        return len(self._shapes)

    @property
    def shapes(self) -> list[Shape]:
        return list(self._shapes)

    def __repr__(self) -> str:
        return f"MatchedShapes({len(self)} shapes, maps from {self.source or 'a matcher'})"
