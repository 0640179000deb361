"""ZoomOut as a map refiner: a function and an estimator that can end a ``Pipeline``.

>>> from sklearn.pipeline import make_pipeline
>>> from ncpkit.datasets import make_creatures
>>> from ncpkit.estimators.baselines import DescriptorMatcher
>>> from ncpkit.estimators.refine import ZoomOutRefiner
>>> shapes = make_creatures(2, 300, random_state=0)
>>> pipe = make_pipeline(DescriptorMatcher("wks", k=40, n_fmap=20),
...                      ZoomOutRefiner(k_init=20, k_final=40, k=40))
>>> refined = pipe.fit(shapes).transform(shapes)   # MatchedShapes, maps refined lazily
>>> refined.maps[(0, 1)].shape
(300,)
"""

from __future__ import annotations

from typing import Any, Optional, Sequence

import numpy as np

from ..maps import MatchedShapes, PairMaps
from ..shape import Shape
from ..validation import check_p2p, check_pairs, check_shapes
from ._base import BaseMatcher

__all__ = ["ZoomOutRefiner", "zoomout_refine"]


def zoomout_refine(shape_s: Shape, shape_t: Shape, p2p_st: Any, *, k_init: int = 20,
                   k_final: int = 100, step: int = 1, n_subsample: Optional[int] = None,
                   random_state: Any = 0, k: Optional[int] = None) -> np.ndarray:
    """Refine a map from ``shape_s`` to ``shape_t`` with ZoomOut.

    Parameters
    ----------
    shape_s, shape_t : Shape
    p2p_st : array-like of int, shape (n_s,)
        The map to refine (values in ``[0, n_t)``).
    k_init : int, default=20
        Size of the functional map the map is first converted to.
    k_final : int, default=100
        Final spectral size.
    step : int, default=1
        Basis functions added per iteration.
    n_subsample : int, optional
        Iterate on this many farthest-point samples of each shape (cached per shape
        content when ``random_state`` is an int, so a collection's pairs share them).
    random_state : int or None, default=0
        Seed of the subsampling.
    k : int, optional
        Eigenpairs to compute (default ``k_final``; a larger ``k`` reuses operators that
        another estimator cached with that ``k``).

    Returns
    -------
    p2p_st : ndarray of shape (n_s,), int64
    """
    from ..fmaps import zoomout
    from ..geometry import compute_operators
    from ..geometry.simplify import subsample_shape

    p2p = check_p2p(p2p_st, shape_s.n_vertices, shape_t.n_vertices,
                    name=f"map {shape_s.name!r} -> {shape_t.name!r}")
    if not 1 <= k_init <= k_final:
        raise ValueError(f"need 1 <= k_init <= k_final, got k_init={k_init}, k_final={k_final}")
    kk = int(k_final if k is None else k)
    if kk < k_final:
        raise ValueError(f"k={kk} eigenpairs cannot support k_final={k_final}")
    ops_s = compute_operators(shape_s, k=min(kk, shape_s.n_vertices - 1), gradients=False)
    ops_t = compute_operators(shape_t, k=min(kk, shape_t.n_vertices - 1), gradients=False)
    if min(ops_s.k, ops_t.k) < k_final:
        raise ValueError(f"k_final={k_final} is more than the shapes' eigenpairs "
                         f"({shape_s.name!r}: {ops_s.k}, {shape_t.name!r}: {ops_t.k})")
    if n_subsample is not None and isinstance(random_state, (int, np.integer)):
        n_subsample = (subsample_shape(shape_t, n_subsample, random_state),
                       subsample_shape(shape_s, n_subsample, random_state))
    # p2p_st plays p2p_21 with 1 = t, 2 = s
    _, out = zoomout(p2p, ops_t.evecs, ops_s.evecs, k_init=int(k_init), k_final=int(k_final),
                     step=int(step), mass2=ops_s.mass, n_subsample=n_subsample,
                     points1=shape_t.vertices, points2=shape_s.vertices,
                     random_state=random_state)
    return out


class ZoomOutRefiner(BaseMatcher):
    """Refine the maps of a previous matcher with ZoomOut (no training).

    Use it after a matcher in a ``Pipeline``: ``transform`` takes the
    :class:`~ncpkit.maps.MatchedShapes` of the previous step and returns the same shapes
    with every map refined lazily (on first access).

    Parameters
    ----------
    k_init : int, default=20
    k_final : int, default=100
    step : int, default=1
    n_subsample : int, optional
        Farthest-point samples per shape for the iterations (the last conversion is dense).
    k : int, optional
        Eigenpairs to compute (default ``k_final``).
    random_state : int or None, default=0

    Attributes
    ----------
    n_shapes_fit_ : int
        Nothing is learned; :meth:`fit` validates its input.
    """

    def __init__(self, k_init: int = 20, k_final: int = 100, step: int = 1,
                 n_subsample: Optional[int] = None, k: Optional[int] = None,
                 random_state: Any = 0) -> None:
        self.k_init = k_init
        self.k_final = k_final
        self.step = step
        self.n_subsample = n_subsample
        self.k = k
        self.random_state = random_state

    def _check_params(self) -> None:
        for name in ("k_init", "k_final", "step"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if self.k_init > self.k_final:
            raise ValueError(f"k_init={self.k_init} must be <= k_final={self.k_final}")
        if self.k is not None and self.k < self.k_final:
            raise ValueError(f"k={self.k} must be >= k_final={self.k_final}")

    def fit(self, shapes: Sequence[Shape], y: Any = None) -> "ZoomOutRefiner":
        """Validate parameters and shapes (``MatchedShapes`` or a list); learns nothing."""
        self._check_params()
        self.n_shapes_fit_ = len(check_shapes(shapes, min_shapes=1))
        return self

    def refine(self, shape_s: Shape, shape_t: Shape, p2p_st: Any) -> np.ndarray:
        """One refined map ``p2p_st`` (see :func:`zoomout_refine`)."""
        self._check_params()
        return zoomout_refine(shape_s, shape_t, p2p_st, k_init=self.k_init,
                              k_final=self.k_final, step=self.step,
                              n_subsample=self.n_subsample, random_state=self.random_state,
                              k=self.k)

    def embed(self, shapes: Sequence[Shape]) -> list[np.ndarray]:
        """The input features when given ``MatchedShapes`` (ZoomOut makes none)."""
        if isinstance(shapes, MatchedShapes):
            return list(shapes.features)
        return [np.zeros((s.n_vertices, 0)) for s in check_shapes(shapes)]

    def _input_maps(self, shapes: Any, maps: Any) -> PairMaps:
        if maps is None:
            if not isinstance(shapes, MatchedShapes):
                raise ValueError("ZoomOutRefiner needs maps to refine: pass the MatchedShapes "
                                 "a matcher's transform() returns (e.g. put it after a "
                                 "matcher in a Pipeline), or maps={(s, t): p2p_st}")
            return shapes.maps
        if isinstance(maps, PairMaps):
            return maps
        return PairMaps.from_dict(check_shapes(shapes), maps)

    def match(self, shapes: Sequence[Shape], pairs: Optional[Any] = None, *,
              maps: Any = None) -> PairMaps:
        """Refined maps, computed lazily.

        Parameters
        ----------
        shapes : MatchedShapes or sequence of Shape
            With a plain sequence, give ``maps``.
        pairs : iterable of (s, t), optional
            Default: every pair of the input maps.
        maps : Mapping {(s, t): p2p_st}, optional
            The maps to refine (default: ``shapes.maps``).
        """
        from sklearn.utils.validation import check_is_fitted

        check_is_fitted(self)
        src = self._input_maps(shapes, maps)
        shape_list = check_shapes(shapes, min_shapes=1)
        pairs = list(src) if pairs is None else check_pairs(pairs, len(shape_list))
        missing = [p for p in pairs if p not in src]
        if missing:
            raise KeyError(f"no input map for pairs {missing[:3]}")

        def compute(s: int, t: int) -> np.ndarray:
            return self.refine(shape_list[s], shape_list[t], src[(s, t)])

        return PairMaps(shape_list, pairs, compute=compute, max_cached=self.max_cached_maps)

    def transform(self, shapes: Sequence[Shape]) -> MatchedShapes:
        """The same shapes and features with every map refined (lazily)."""
        maps = self.match(shapes)
        return MatchedShapes(check_shapes(shapes), self.embed(shapes), maps,
                             source=f"{getattr(shapes, 'source', '')}+ZoomOut".lstrip("+"))

    def predict(self, shapes: Sequence[Shape], pairs: Any = None):
        """Same as :meth:`match`."""
        return self.match(shapes, pairs)

    def score(self, shapes: Sequence[Shape], y: Any = None, *, max_pairs: int = 50) -> float:
        """Minus the mean geodesic error (x100) of the refined maps of ``shapes``
        (a ``MatchedShapes`` whose shapes all have ground truth)."""
        from .. import metrics

        refiner = self

        class _Bound:  # the scorer calls match(list_of_shapes, pairs): keep the maps
            def match(self, _shapes, pairs=None):
                return refiner.match(shapes, pairs)

        return metrics.geodesic_error_scorer(_Bound(), list(shapes), max_pairs=max_pairs)
