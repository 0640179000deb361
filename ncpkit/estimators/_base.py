"""The common layers of ncpkit's estimators: matchers and map refiners.

One meaning per verb, for every estimator of the package:

==============  ===============================================================
``predict``     per-vertex features of each shape (a list of ``(n_i, d)`` arrays)
``match``       maps between shapes (a lazy :class:`~ncpkit.maps.PairMaps`)
``transform``   :class:`~ncpkit.maps.MatchedShapes`: shapes + features + maps, the
                input of the next step of a ``Pipeline``
``score``       minus the mean geodesic error (ground truth), else minus the cycle error
==============  ===============================================================

A *matcher* (:class:`BaseMatcher`) implements ``fit``, ``predict`` and ``match_pair``; a
*map refiner* (:class:`BaseMapRefiner`) has no features and implements ``refine`` (one
map in, one better map out).
"""

from __future__ import annotations

import warnings
from typing import Any, Optional, Sequence

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.utils.validation import check_is_fitted

from .. import metrics
from ..fmaps import check_sizes
from ..maps import MatchedShapes, PairMaps, PairwiseCompute, RefineCompute
from ..shape import Shape
from ..validation import check_p2p, check_pairs, check_shapes

__all__ = ["BaseMatcher", "BaseMapRefiner", "unit_area"]

#: Maps kept in memory by the PairMaps that ``match`` and ``transform`` return.
MAX_CACHED_MAPS = 64

#: Relative tolerance on a shape's area (and centroid, in units of sqrt(area)) within which
#: it counts as normalised: the loaders and ``make_creatures`` give exactly unit-area,
#: centred shapes, so this only catches user data in other units (millimetres, ...).
UNIT_AREA_RTOL = 1e-2


def zoomout_schedule(zoomout: Any) -> tuple[Optional[list[int]], int]:
    """A matcher's ``zoomout`` (one size, or the size of every projection) as
    ``(sizes, largest)``: ``sizes`` is ``None`` for one size, else the validated schedule.

    Examples
    --------
    >>> zoomout_schedule(128), zoomout_schedule([128, 128, 256])
    ((None, 128), ([128, 128, 256], 256))
    """
    if isinstance(zoomout, (list, tuple)):
        sizes = check_sizes(zoomout, "zoomout")
        return sizes, max(sizes)
    return None, int(zoomout)


def unit_area(shapes: Sequence[Shape]) -> list[Shape]:
    """The shapes centred and scaled to unit area (unit mass for point clouds), where needed.

    ncpkit's defaults (the regulariser weights, augmentation ranges, xyz input) assume
    unit-area, centred shapes, as the paper's errors "x100 on unit-area shapes" do. Shapes
    already normalised are returned as they are (the same objects, so caches keyed by
    content still hit); others are replaced by :meth:`Shape.normalized` copies. Maps are
    vertex indices, so nothing has to be mapped back.

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> s = make_creatures(1, 200, random_state=0)[0]
    >>> mm = s.with_vertices(s.vertices * 1000.0)      # the same shape in millimetres
    >>> round(unit_area([mm])[0].area, 6), unit_area([s])[0] is s
    (1.0, True)
    """
    out = []
    for s in shapes:
        weights = s.vertex_areas  # the weights Shape.normalized centres with
        area = max(float(weights.sum()), np.finfo(float).tiny)
        off_centre = np.linalg.norm(weights @ s.vertices / area) / np.sqrt(area)
        if abs(area - 1.0) > UNIT_AREA_RTOL or off_centre > UNIT_AREA_RTOL:
            s = s.normalized(center=True, scale="area" if s.is_mesh else "mass")
        out.append(s)
    return out


class _ShapeInputTags:
    """scikit-learn tags of the estimators that take collections of shapes (not 2-D
    arrays) and must be fitted: matchers, refiners and the transfer estimators."""

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.requires_fit = True
        tags.non_deterministic = False
        tags.input_tags.two_d_array = False
        return tags


class _MatcherMixin(_ShapeInputTags):
    """What matchers and refiners share: Pipeline tags and the geodesic / cycle score."""

    def score(self, shapes: Sequence[Shape], y: Any = None, *, max_pairs: int = 50) -> float:
        """Greater is better: minus the mean geodesic error (x100) over pairs when every
        shape has a ground-truth ``correspondence``, else minus the cycle error.

        ``max_pairs`` bounds the cost (an evenly spread, deterministic subset of pairs).
        """
        shapes_list = check_shapes(shapes, min_shapes=2)
        if all(s.correspondence is not None for s in shapes_list):
            return metrics.geodesic_error_scorer(self, shapes, max_pairs=max_pairs)
        return metrics.cycle_consistency_scorer(self, shapes, max_pairs=max_pairs)


class BaseMatcher(_MatcherMixin, TransformerMixin, BaseEstimator):
    """Base class of matchers: estimators that give per-vertex features and maps.

    Subclasses implement ``fit(shapes, y=None)``, :meth:`predict` and :meth:`match_pair`;
    this class turns them into :meth:`match`, :meth:`transform` and :meth:`score`.

    Notes
    -----
    Inputs are sequences of :class:`~ncpkit.Shape`, not 2-D arrays, so scikit-learn's
    generic ``check_estimator`` suite (which feeds random arrays) cannot run on matchers;
    ``tests/test_estimator_api.py`` runs the checks that apply (parameters, cloning,
    ``get_params``/``set_params``, pickling) on every estimator.
    """

    # ------------------------------------------------------------------ to implement
    def predict(self, shapes: Sequence[Shape]) -> list[np.ndarray]:  # pragma: no cover
        """Per-vertex features of each shape, a list of ``(n_i, d)`` arrays."""
        raise NotImplementedError

    def match_pair(self, shape_s: Shape, shape_t: Shape, feat_s: Optional[np.ndarray] = None,
                   feat_t: Optional[np.ndarray] = None) -> np.ndarray:  # pragma: no cover
        """The map from ``shape_s`` to ``shape_t`` (``p2p_st``, length ``n_s``).

        ``feat_s`` and ``feat_t`` are the shapes' features (from :meth:`predict`);
        computed when not given.
        """
        raise NotImplementedError

    # ------------------------------------------------------------------ provided
    def _shapes_and_features(self, shapes: list[Shape]) -> tuple[list[Shape], list]:
        """The shapes :meth:`transform` passes on (a subclass may turn them, as the
        network matchers' heading check does) and their features."""
        return shapes, self.predict(shapes)

    def _pair_features(self, shape_s: Shape, shape_t: Shape, feat_s: Optional[np.ndarray],
                       feat_t: Optional[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Fill in features the caller of :meth:`match_pair` did not give."""
        if feat_s is None or feat_t is None:
            fs, ft = self.predict([shape_s, shape_t])
            feat_s = fs if feat_s is None else feat_s
            feat_t = ft if feat_t is None else feat_t
        return feat_s, feat_t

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
        shape_list = check_shapes(shapes, min_shapes=1)
        pairs = check_pairs(pairs, len(shape_list))
        return PairMaps(shape_list, pairs, compute=PairwiseCompute(self, shape_list),
                        max_cached=MAX_CACHED_MAPS)

    def transform(self, shapes: Sequence[Shape]) -> MatchedShapes:
        """The shapes with their features and (lazy) maps, ready for the next stage.

        Returns
        -------
        MatchedShapes
            A sequence of the same shapes with ``.features`` (:meth:`predict`) and
            ``.maps`` (all ordered pairs, computed on demand). A network matcher with
            ``heading_check=True`` passes on the turned copies of the shapes it reads
            turned (same vertices, so the maps hold for the shapes as given).
        """
        check_is_fitted(self)
        shape_list, features = self._shapes_and_features(check_shapes(shapes, min_shapes=1))
        maps = PairMaps(shape_list, None, compute=PairwiseCompute(self, shape_list, features),
                        max_cached=MAX_CACHED_MAPS)
        return MatchedShapes(shape_list, features, maps, source=type(self).__name__)


class BaseMapRefiner(_MatcherMixin, TransformerMixin, BaseEstimator):
    """Base class of map refiners: estimators that improve given maps (no features).

    Subclasses implement :meth:`refine` and may override :meth:`fit` (which validates).
    Put one after a matcher in a ``Pipeline``: :meth:`transform` takes the
    :class:`~ncpkit.maps.MatchedShapes` of the previous step and returns the same shapes
    and features with every map refined lazily.
    """

    def refine(self, shape_s: Shape, shape_t: Shape, p2p_st: Any) -> np.ndarray:
        """One refined map ``p2p_st`` (length ``n_s``)."""  # pragma: no cover
        raise NotImplementedError

    def fit(self, shapes: Sequence[Shape], y: Any = None) -> "BaseMapRefiner":
        """Validate the shapes (a ``MatchedShapes`` or a list); nothing is learned."""
        self.n_shapes_fit_ = len(check_shapes(shapes, min_shapes=1))
        return self

    @staticmethod
    def _input_maps(shapes: Any, maps: Any) -> Any:
        if maps is None:
            if not isinstance(shapes, MatchedShapes):
                raise ValueError("a map refiner needs maps to refine: pass the MatchedShapes "
                                 "a matcher's transform() returns (e.g. put it after a "
                                 "matcher in a Pipeline), or maps={(s, t): p2p_st}")
            return shapes.maps
        return maps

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
        check_is_fitted(self)
        src = self._input_maps(shapes, maps)
        shape_list = check_shapes(shapes, min_shapes=1)
        pairs = list(src) if pairs is None else check_pairs(pairs, len(shape_list))
        missing = [p for p in pairs if p not in src]
        if missing:
            raise KeyError(f"no input map for pairs {missing[:3]}")
        if pairs:  # a wrong-collection map fails here, not on first read
            s, t = pairs[0]
            check_p2p(src[(s, t)], shape_list[s].n_vertices, shape_list[t].n_vertices,
                      name=f"input map {(s, t)}")
        return PairMaps(shape_list, pairs, compute=RefineCompute(self, shape_list, src),
                        max_cached=MAX_CACHED_MAPS)

    def transform(self, shapes: Sequence[Shape]) -> MatchedShapes:
        """The same shapes and features with every map refined (lazily)."""
        maps = self.match(shapes)
        shape_list = check_shapes(shapes, min_shapes=1)
        features = (list(shapes.features) if isinstance(shapes, MatchedShapes)
                    else [np.zeros((s.n_vertices, 0)) for s in shape_list])
        source = f"{getattr(shapes, 'source', '')}+{type(self).__name__}".lstrip("+")
        return MatchedShapes(shape_list, features, maps, source=source,
                             refiners=(*getattr(shapes, "refiners", ()), self))


def warn_if_degenerate(features: np.ndarray, shape: Shape, who: str) -> None:
    """Refuse non-finite features; warn when they are constant (every vertex would match
    one vertex): both mean the network is broken, and a map from them would look valid."""
    if not np.all(np.isfinite(features)):
        raise ValueError(f"{who}: the features of shape {shape.name!r} are not finite "
                         "(NaN or inf): the network's weights are broken (did training "
                         "diverge? see the warnings of fit)")
    if features.shape[0] > 1 and float(np.ptp(features, axis=0).max(initial=0.0)) == 0.0:
        warnings.warn(f"{who}: the features of shape {shape.name!r} are the same at every "
                      "vertex: every map from them sends all vertices to one vertex",
                      RuntimeWarning, stacklevel=3)
