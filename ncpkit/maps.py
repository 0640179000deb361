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

import pickle
from collections.abc import Mapping, Sequence
from typing import Any, Callable, Iterator, Optional

import numpy as np

from ._lru import LRUCache
from .shape import Shape
from .validation import check_maps, check_p2p, check_pairs

__all__ = ["PairMaps", "MatchedShapes", "PairwiseCompute", "RefineCompute", "covering_pairs",
           "evenly_spread"]

Pair = tuple[int, int]


def evenly_spread(items: Sequence, k: int) -> list:
    """At most ``k`` of ``items``, evenly spread over the sequence (all of them when ``k``
    is at least their number): the pairs a check or a benchmark row reads when reading
    every pair would cost too much.

    >>> evenly_spread([(0, 1), (0, 2), (1, 2), (0, 3), (1, 3)], 3)
    [(0, 1), (1, 2), (1, 3)]
    >>> evenly_spread("abc", 5)
    ['a', 'b', 'c']
    """
    if k < 1 or not len(items):
        return []
    picks = np.unique(np.linspace(0, len(items) - 1, int(k)).round().astype(int))
    return [items[i] for i in picks]


def covering_pairs(pairs: Sequence[Pair], per_shape: int) -> list[Pair]:
    """The pairs of ``pairs``, in order, taken while one of their two shapes is in fewer
    than ``per_shape`` of those taken: every shape in a few pairs, far fewer pairs than
    all (what a shape-by-shape check reads, :func:`ncpkit.metrics.disagreeing_shapes`).

    >>> covering_pairs([(0, 1), (0, 2), (1, 2), (0, 3), (1, 3), (2, 3)], 1)
    [(0, 1), (0, 2), (0, 3)]
    """
    if int(per_shape) < 1:
        raise ValueError(f"per_shape must be >= 1, got {per_shape}")
    count: dict = {}
    out = []
    for s, t in pairs:
        if count.get(s, 0) < per_shape or count.get(t, 0) < per_shape:
            out.append((s, t))
            count[s], count[t] = count.get(s, 0) + 1, count.get(t, 0) + 1
    return out


# ---------------------------------------------------------------------- compute callables
class PairwiseCompute:
    """The ``compute`` of a matcher's :class:`PairMaps`: ``p2p_st`` from features.

    ``compute(s, t)`` returns ``matcher.match_pair(shapes[s], shapes[t], F_s, F_t)``, where
    ``F_i`` is ``features[i]`` when given, else ``matcher.predict([shapes[i]])[0]``,
    computed on first use and kept. Unlike a closure, it pickles (with the matcher and the
    shapes; features computed here are left out of the pickle and computed again).

    Parameters
    ----------
    matcher : object
        Has ``match_pair(shape_s, shape_t, feat_s, feat_t) -> p2p_st`` and, unless every
        feature is given, ``predict(shapes) -> list of (n_i, d) arrays`` (per-vertex
        features), as :class:`~ncpkit.estimators.BaseMatcher` has.
    shapes : sequence of Shape
        The collection the pair indices refer to (the same list as the PairMaps').
    features : sequence of ndarray, optional
        Per-vertex features of every shape, if already computed.

    Examples
    --------
    In ``BaseMatcher.match``: ``PairMaps(shapes, pairs, compute=PairwiseCompute(self,
    shapes), max_cached=...)``; in ``transform``: ``PairwiseCompute(self, shapes,
    features)``.
    """

    def __init__(self, matcher: Any, shapes: Sequence[Shape],
                 features: Optional[Sequence[np.ndarray]] = None) -> None:
        self.matcher = matcher
        self.shapes = list(shapes)
        if features is not None and len(features) != len(self.shapes):
            raise ValueError(f"features: {len(features)} arrays for {len(self.shapes)} shapes")
        self._features: dict[int, np.ndarray] = (
            {} if features is None else dict(enumerate(features)))
        self._embedded_here = features is None

    def feature(self, i: int) -> np.ndarray:
        """Per-vertex features of shape ``i`` (predicted on first use when not given)."""
        f = self._features.get(i)
        if f is None:
            f = self.matcher.predict([self.shapes[i]])[0]
            self._features[i] = f
        return f

    def __call__(self, s: int, t: int) -> np.ndarray:
        return self.matcher.match_pair(self.shapes[s], self.shapes[t], self.feature(s),
                                       self.feature(t))

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        if self._embedded_here:  # features computed lazily: recompute them after loading
            state["_features"] = {}
        return state

    def __repr__(self) -> str:
        return f"PairwiseCompute({type(self.matcher).__name__}, {len(self.shapes)} shapes)"


class RefineCompute:
    """The ``compute`` of a refiner's :class:`PairMaps`: ``p2p_st`` refined from a map.

    ``compute(s, t)`` returns ``refiner.refine(shapes[s], shapes[t], maps[(s, t)])``. It
    pickles with the refiner, the shapes and the input maps (a picklable Mapping, e.g.
    another :class:`PairMaps`).

    Parameters
    ----------
    refiner : object
        Has ``refine(shape_s, shape_t, p2p_st) -> p2p_st``.
    shapes : sequence of Shape
        The collection the pair indices refer to.
    maps : Mapping {(s, t): p2p_st}
        The maps to refine.

    Examples
    --------
    In ``ZoomOutRefiner.match``: ``PairMaps(shape_list, pairs, compute=RefineCompute(self,
    shape_list, src), max_cached=...)``.
    """

    def __init__(self, refiner: Any, shapes: Sequence[Shape], maps: Mapping) -> None:
        self.refiner = refiner
        self.shapes = list(shapes)
        self.maps = maps

    def __call__(self, s: int, t: int) -> np.ndarray:
        return self.refiner.refine(self.shapes[s], self.shapes[t], self.maps[(s, t)])

    def __repr__(self) -> str:
        return f"RefineCompute({type(self.refiner).__name__}, {len(self.shapes)} shapes)"


class _StoredMaps:
    """``compute`` of :meth:`PairMaps.from_dict`: reads already computed maps."""

    def __init__(self, maps: dict[Pair, np.ndarray]) -> None:
        self.maps = maps

    def __call__(self, s: int, t: int) -> np.ndarray:
        return self.maps[(s, t)]


class _ParentMaps:
    """``compute`` of :meth:`PairMaps.subset`: reads the parent (and its cache)."""

    def __init__(self, parent: "PairMaps") -> None:
        self.parent = parent

    def __call__(self, s: int, t: int) -> np.ndarray:
        return self.parent[(s, t)]


class PairMaps(Mapping):
    """A read-only mapping ``{(s, t): p2p_st}`` computed on demand.

    Parameters
    ----------
    shapes : sequence of Shape
        The collection the indices refer to.
    pairs : iterable of (int, int), optional
        The pairs this mapping holds; all ordered pairs ``s != t`` by default.
    compute : callable ``(s, t) -> p2p_st``
        Computes one map; called at most once per pair while the pair stays cached. To
        pickle the PairMaps it must be picklable (not a lambda or a local function): see
        :class:`PairwiseCompute` and :class:`RefineCompute`.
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
        """Wrap already computed maps (validated against the shapes).

        Parameters
        ----------
        shapes : sequence of Shape
            The collection the pair indices refer to.
        maps : Mapping {(s, t): p2p_st} or iterable of (s, t, p2p_st)
            Accepted as by :func:`ncpkit.validation.check_maps` (a :class:`PairMaps` of
            another collection is refused).

        Returns
        -------
        PairMaps
            Holding the validated maps (it pickles with them).
        """
        checked = check_maps(maps, list(shapes))
        return cls(shapes, list(checked), compute=_StoredMaps(checked), max_cached=0)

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
        return PairMaps(self.shapes, pairs, compute=_ParentMaps(self), max_cached=0)

    def to_dict(self) -> dict[Pair, np.ndarray]:
        """Compute every map and return them as a plain dict (beware: N^2 maps)."""
        return {p: self[p] for p in self.pairs}

    def __repr__(self) -> str:
        return (f"PairMaps({len(self.shapes)} shapes, {len(self.pairs)} pairs, "
                f"{len(self._cache)} computed)")

    def __getstate__(self) -> dict:
        # ``compute`` may hold a fitted network: keep it (estimators pickle); the LRUCache
        # pickles empty, so computed maps are computed again after loading.
        compute = self._compute
        qualname = getattr(compute, "__qualname__", "")
        if "<lambda>" in qualname or "<locals>" in qualname:
            raise pickle.PicklingError(
                f"cannot pickle a PairMaps whose compute is the local function {qualname!r}; "
                "build it with a top-level callable (ncpkit.maps.PairwiseCompute or "
                "RefineCompute), or pickle PairMaps.from_dict(shapes, maps.to_dict())")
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
    refiners : tuple of BaseMapRefiner
        The fitted map refiners that made ``maps`` from a matcher's maps, in order (empty
        when the maps are a matcher's own). A stage 2 given refined maps applies the same
        refiners to its own maps before comparing the two (``NCPRefiner``'s label-free
        check), so that like is compared with like.
    """

    def __init__(self, shapes: Sequence[Shape], features: Sequence[np.ndarray],
                 maps: PairMaps, source: str = "", refiners: Sequence[Any] = ()) -> None:
        self._shapes = list(shapes)
        if len(features) != len(self._shapes):
            raise ValueError(f"features: {len(features)} arrays for {len(self._shapes)} shapes")
        self.features = list(features)
        self.maps = maps
        self.source = source
        self.refiners = tuple(refiners)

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
