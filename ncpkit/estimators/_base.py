"""The common layer of every ncpkit matcher.

A *matcher* is a scikit-learn estimator over collections of shapes. Subclasses implement
three small methods; the base class turns them into the public API:

========================  ===========================================================
subclass implements       ``fit(shapes, y=None)``, ``embed(shapes)`` (per-vertex
                          features), ``_map_pair(shape_s, shape_t, feat_s, feat_t)``
                          (returns ``p2p_st``)
base provides             ``match(shapes, pairs)`` (lazy :class:`~ncpkit.maps.PairMaps`),
                          ``transform(shapes)`` (:class:`~ncpkit.maps.MatchedShapes`, the
                          input of the next stage of a ``Pipeline``), ``score``
========================  ===========================================================
"""

from __future__ import annotations

from typing import Any, Optional, Sequence

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.utils.validation import check_is_fitted

from ..maps import MatchedShapes, PairMaps
from ..shape import Shape
from ..validation import check_pairs, check_shapes

__all__ = ["BaseMatcher"]


class BaseMatcher(TransformerMixin, BaseEstimator):
    """Base class of matchers: estimators that compute maps between shapes.

    Notes
    -----
    Inputs are sequences of :class:`~ncpkit.Shape`, not 2-D arrays, so scikit-learn's
    generic ``check_estimator`` suite (which feeds random arrays) cannot run on matchers;
    ``tests/test_estimator_api.py`` runs the checks that apply (parameters, cloning,
    ``get_params``/``set_params``, pickling) on every matcher.
    """

    #: Maps kept in memory by the PairMaps that :meth:`match` returns.
    max_cached_maps: int = 64

    # ------------------------------------------------------------------ to implement
    def embed(self, shapes: Sequence[Shape]) -> list[np.ndarray]:  # pragma: no cover
        """Per-vertex features of each shape, a list of ``(n_i, d)`` arrays."""
        raise NotImplementedError

    def _map_pair(self, shape_s: Shape, shape_t: Shape, feat_s: np.ndarray,
                  feat_t: np.ndarray) -> np.ndarray:  # pragma: no cover
        """The map from ``shape_s`` to ``shape_t`` (``p2p_st``, length ``n_s``)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ provided
    def match(self, shapes: Sequence[Shape], pairs: Optional[Any] = None) -> PairMaps:
        """Maps between shapes, computed lazily when a pair is read.

        Parameters
        ----------
        shapes : sequence of Shape
        pairs : iterable of (s, t), optional
            Which maps to provide; all ordered pairs ``s != t`` by default.

        Returns
        -------
        PairMaps
            ``maps[(s, t)]`` is the map from shape ``s`` to shape ``t``: an array of length
            ``shapes[s].n_vertices`` with values in ``[0, shapes[t].n_vertices)``.
        """
        check_is_fitted(self)
        shapes = check_shapes(shapes, min_shapes=1)
        pairs = check_pairs(pairs, len(shapes))
        features: dict[int, np.ndarray] = {}

        def feat(i: int) -> np.ndarray:
            if i not in features:
                features[i] = self.embed([shapes[i]])[0]
            return features[i]

        def compute(s: int, t: int) -> np.ndarray:
            return self._map_pair(shapes[s], shapes[t], feat(s), feat(t))

        return PairMaps(shapes, pairs, compute=compute, max_cached=self.max_cached_maps)

    def transform(self, shapes: Sequence[Shape]) -> MatchedShapes:
        """The shapes with their features and (lazy) maps, ready for the next stage.

        Returns
        -------
        MatchedShapes
            A sequence of the same shapes with ``.features`` (this matcher's per-vertex
            features) and ``.maps`` (all ordered pairs, computed on demand).
        """
        check_is_fitted(self)
        shapes = check_shapes(shapes, min_shapes=1)
        features = self.embed(shapes)

        def compute(s: int, t: int) -> np.ndarray:
            return self._map_pair(shapes[s], shapes[t], features[s], features[t])

        maps = PairMaps(shapes, None, compute=compute, max_cached=self.max_cached_maps)
        return MatchedShapes(shapes, features, maps, source=type(self).__name__)

    def score(self, shapes: Sequence[Shape], y: Any = None, *, max_pairs: int = 50) -> float:
        """Greater is better: minus the mean geodesic error (x100) over pairs when every
        shape has a ground-truth ``correspondence``, else minus the cycle error.

        ``max_pairs`` bounds the cost (pairs are taken in a fixed order).
        """
        from .. import metrics

        shapes = check_shapes(shapes, min_shapes=2)
        if all(s.correspondence is not None for s in shapes):
            return metrics.geodesic_error_scorer(self, shapes, max_pairs=max_pairs)
        return metrics.cycle_consistency_scorer(self, shapes, max_pairs=max_pairs)

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.requires_fit = True
        tags.non_deterministic = False
        tags.input_tags.two_d_array = False
        return tags
