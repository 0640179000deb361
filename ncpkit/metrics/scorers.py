"""scikit-learn scorers of matchers (and of Pipelines ending with a matcher).

Both scorers follow the ``scorer(estimator, X, y=None)`` protocol, so they can be passed
as ``scoring=`` to ``cross_val_score`` or ``GridSearchCV``; greater is better.
"""

from __future__ import annotations

from typing import Any, Iterable, Optional, Sequence

import numpy as np
from sklearn.pipeline import Pipeline

from ..geometry.geodesics import GeodesicCache
from ..shape import Shape
from ..validation import check_pairs, check_shapes
from .errors import evaluate_maps
from .quality import cycle_error

__all__ = ["geodesic_error_scorer", "cycle_consistency_scorer", "match_maps"]


def match_maps(estimator: Any, shapes: Sequence[Shape], pairs: list[tuple[int, int]]) -> Any:
    """The maps ``{(s, t): p2p_st}`` of a fitted matcher, or of a Pipeline ending with one.

    A matcher is called as ``estimator.match(shapes, pairs)``. For a
    :class:`sklearn.pipeline.Pipeline` whose last step has ``match``, the shapes first
    go through the earlier steps (``pipe[:-1].transform(shapes)``, e.g. a matcher whose
    :class:`~ncpkit.maps.MatchedShapes` a refiner takes its maps from) and the last step's
    ``match(transformed, pairs)`` gives the maps.

    Raises
    ------
    TypeError
        ``estimator`` has no ``match`` and is not a Pipeline whose last step has one.
    """
    if hasattr(estimator, "match"):
        return estimator.match(shapes, pairs)
    if isinstance(estimator, Pipeline) and hasattr(estimator.steps[-1][1], "match"):
        X = estimator[:-1].transform(shapes) if len(estimator.steps) > 1 else shapes
        return estimator.steps[-1][1].match(X, pairs)
    raise TypeError(f"cannot score a {type(estimator).__name__}: it needs a "
                    "match(shapes, pairs) method, or must be a Pipeline whose last step "
                    "has one")


def _scoring_pairs(shapes: Sequence[Shape], pairs: Optional[Iterable], ordered: bool,
                   max_pairs: Optional[int], require_gt: bool) -> list[tuple[int, int]]:
    shapes = check_shapes(shapes, min_shapes=2)
    if pairs is None:
        idx = range(len(shapes))
        if require_gt:
            missing = [s.name for s in shapes if s.correspondence is None]
            idx = [i for i in idx if shapes[i].correspondence is not None]
            if len(idx) < 2:
                raise ValueError("geodesic_error_scorer needs at least two shapes with a "
                                 "ground-truth correspondence; shapes without one: "
                                 f"{missing[:5]}")
        idx = list(idx)
        pairs = [(s, t) for s in idx for t in idx if s != t and (ordered or s < t)]
    else:
        pairs = check_pairs(pairs, len(shapes))
        if require_gt:
            for s, t in pairs:
                for i in (s, t):
                    if shapes[i].correspondence is None:
                        raise ValueError(f"pair {(s, t)}: shape {shapes[i].name!r} has no "
                                         "ground-truth correspondence")
    if not pairs:
        raise ValueError("no pairs to score")
    if max_pairs is not None and len(pairs) > max_pairs:
        if max_pairs < 1:
            raise ValueError(f"max_pairs must be >= 1, got {max_pairs}")
        # evenly spread, deterministic subset (covers more shapes than the first ones)
        keep = np.unique(np.linspace(0, len(pairs) - 1, int(max_pairs)).round().astype(int))
        pairs = [pairs[i] for i in keep]
    return pairs


def geodesic_error_scorer(estimator: Any, X: Sequence[Shape], y: Any = None, *,
                          pairs: Optional[Iterable] = None, ordered: bool = False,
                          max_pairs: Optional[int] = None, method: str = "heat",
                          cache: Optional[GeodesicCache] = None) -> float:
    """scikit-learn scorer: minus the mean geodesic error (x100) of ``estimator``'s maps.

    Parameters
    ----------
    estimator : fitted matcher, or fitted Pipeline ending with one
        Anything with ``match(shapes, pairs) -> Mapping {(s, t): p2p_st}``; see
        :func:`match_maps` for pipelines.
    X : sequence of Shape
        Shapes; pairs between shapes with a ground-truth ``correspondence`` are scored.
    y : ignored
    pairs : iterable of (s, t), optional
        Default: all pairs ``s < t`` (all ordered pairs with ``ordered=True``) of the
        shapes with ground truth.
    ordered : bool, default=False
    max_pairs : int, optional
        Score an evenly spread, deterministic subset of at most this many pairs.
    method : str, default="heat"
        Geodesic method.
    cache : GeodesicCache, optional
        Default: a process-wide cache per method, so repeated scoring (cross-validation,
        grid search) solves each target's geodesics once.

    Returns
    -------
    float
        ``-mean`` over pairs of :func:`mean_geodesic_error` (greater is better).
    """
    shapes = list(X)
    pairs = _scoring_pairs(shapes, pairs, ordered, max_pairs, require_gt=True)
    maps = match_maps(estimator, X, pairs)  # X itself: a MatchedShapes keeps its maps
    return -evaluate_maps(maps, shapes, pairs=pairs, method=method, cache=cache)


def cycle_consistency_scorer(estimator: Any, X: Sequence[Shape], y: Any = None, *,
                             pairs: Optional[Iterable] = None,
                             max_pairs: Optional[int] = None,
                             metric: str = "euclidean") -> float:
    """scikit-learn scorer needing no ground truth: minus the mean cycle error (x100).

    For each pair ``(s, t)`` (default all ``s < t``), the maps ``s -> t`` and ``t -> s``
    are composed and :func:`cycle_error` on ``s`` is averaged.

    Parameters
    ----------
    estimator : fitted matcher with ``match(shapes, pairs)``, or a Pipeline ending with one
    X : sequence of Shape
    y : ignored
    pairs : iterable of (s, t), optional
    max_pairs : int, optional
        Evenly spread subset of at most this many pairs.
    metric : {"euclidean", "geodesic"}, default="euclidean"

    Returns
    -------
    float
        Greater is better (0 for perfectly cycle-consistent maps).
    """
    shapes = list(X)
    pairs = _scoring_pairs(shapes, pairs, False, max_pairs, require_gt=False)
    both = list(dict.fromkeys([p for s, t in pairs for p in ((s, t), (t, s))]))
    maps = match_maps(estimator, X, both)
    errs = [cycle_error(maps[(s, t)], maps[(t, s)], shapes[s], metric=metric)
            for s, t in pairs]
    return -float(np.mean(errs))
