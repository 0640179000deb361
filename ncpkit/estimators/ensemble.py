"""Several matchers read as one: their features side by side, nearest neighbours in all.

Two networks trained on the same collection make different mistakes; nearest neighbours in
their concatenated features (each model's scaled to unit RMS norm,
:func:`ncpkit.fmaps.concatenate_features`) keep the correspondences they agree on. The
cheapest ensemble is already at hand after a repeated stage 2: the rounds of one
:func:`~ncpkit.estimators.make_ncp_pipeline` (:func:`rounds_ensemble`), no training added.
On FAUST_r (issue 11, all 190 test pairs, six runs) the rounds read together beat
the last round alone by 0.04-0.09 (nearest neighbours; best run 1.615 against 1.676) and by
0.00-0.05 after the same projections (best run 1.471 against 1.514): see
``doc/estimators.md``, "Reading the rounds together".
"""

from __future__ import annotations

from typing import Any, Optional, Sequence

import numpy as np
from sklearn.base import _fit_context, clone
from sklearn.frozen import FrozenEstimator
from sklearn.pipeline import Pipeline
from sklearn.utils._param_validation import HasMethods
from sklearn.utils.validation import check_is_fitted

from ..fmaps import check_weights, concatenate_features, features_to_p2p
from ..shape import Shape
from ..validation import check_shapes
from ._base import BaseMatcher
from .ncp import NCPRefiner

__all__ = ["FeatureEnsemble", "rounds_ensemble"]


class FeatureEnsemble(BaseMatcher):
    """A matcher whose features are those of several matchers, side by side.

    ``predict`` gives, per shape, every member's features scaled to unit RMS row norm and
    concatenated (:func:`~ncpkit.fmaps.concatenate_features`); ``match`` reads maps off
    them by nearest neighbours. Put a refiner after it in a ``Pipeline`` to refine the
    maps (``iterated_projections``, ``ZoomOutRefiner``).

    Parameters
    ----------
    estimators : list of matchers
        Matchers with ``fit`` and ``predict`` (network matchers, ``DescriptorMatcher``,
        Pipelines ending with one such as :func:`make_ncp_pipeline`). ``fit`` fits a clone
        of each on the same data, independently (different seeds make different models);
        members already fitted are passed as ``sklearn.frozen.FrozenEstimator(est)``,
        which ``fit`` leaves as they are (:func:`rounds_ensemble` does so for the rounds of
        a fitted pipeline).
    weights : list of float, optional
        One positive weight per member (the share of its squared feature distances);
        default all equal.

    Attributes
    ----------
    estimators_ : list
        The fitted members.

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> from ncpkit.estimators import DescriptorMatcher
    >>> shapes = make_creatures(3, 300, random_state=0)
    >>> ens = FeatureEnsemble([DescriptorMatcher("wks", n_descr=20),
    ...                        DescriptorMatcher("hks", n_descr=16)]).fit(shapes)
    >>> [f.shape for f in ens.predict(shapes[:1])]
    [(300, 36)]
    >>> ens.match(shapes, pairs=[(0, 1)])[(0, 1)].shape
    (300,)
    """

    _parameter_constraints: dict = {
        "estimators": [list, None],
        "weights": ["array-like", None],
    }

    def __init__(self, estimators: Optional[list] = None,
                 weights: Optional[Sequence[float]] = None) -> None:
        self.estimators = estimators
        self.weights = weights

    def _check_members(self) -> list:
        if not self.estimators:
            raise ValueError("FeatureEnsemble needs estimators: a list of at least one matcher")
        has = HasMethods(["fit", "predict"])
        for i, est in enumerate(self.estimators):
            if not has.is_satisfied_by(est):
                raise ValueError(f"FeatureEnsemble: estimators[{i}] ({type(est).__name__}) "
                                 "has no fit and predict; give matchers")
        check_weights(self.weights, len(self.estimators), per="estimator",
                      who="FeatureEnsemble")
        return list(self.estimators)

    @_fit_context(prefer_skip_nested_validation=False)
    def fit(self, shapes: Sequence[Shape], y: Any = None) -> "FeatureEnsemble":
        """Fit a clone of every member on ``shapes`` (and ``y``: maps, for stage-2
        members); frozen members are kept as they are."""
        members = self._check_members()
        self.estimators_ = [clone(est).fit(shapes, y) for est in members]
        return self

    def predict(self, shapes: Sequence[Shape]) -> list[np.ndarray]:
        """Every member's features of each shape, scaled and concatenated.

        Returns
        -------
        list of ndarray of shape (n_i, sum of the members' widths), float32
        """
        check_is_fitted(self, "estimators_")
        shape_list = check_shapes(shapes, min_shapes=1)
        return concatenate_features([est.predict(shape_list) for est in self.estimators_],
                                    self.weights)

    def match_pair(self, shape_s: Shape, shape_t: Shape, feat_s: Optional[np.ndarray] = None,
                   feat_t: Optional[np.ndarray] = None) -> np.ndarray:
        """``p2p_st``: nearest neighbours of the concatenated features."""
        feat_s, feat_t = self._pair_features(shape_s, shape_t, feat_s, feat_t)
        return features_to_p2p(feat_t, feat_s)


def rounds_ensemble(pipeline: Pipeline, weights: Optional[Sequence[float]] = None
                    ) -> FeatureEnsemble:
    """The rounds of stage 2 of a fitted :func:`make_ncp_pipeline`, read together.

    Parameters
    ----------
    pipeline : Pipeline
        A fitted pipeline with at least one :class:`NCPRefiner` step (``stage2_rounds=2``
        gives two: ``"stage2"`` and ``"stage2_round2"``).
    weights : list of float, optional
        One per round; default equal.

    Returns
    -------
    FeatureEnsemble
        Fitted, its members the pipeline's stage-2 steps frozen (not copied: ``fit`` on
        it trains nothing).

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> from ncpkit.estimators import make_ncp_pipeline
    >>> shapes = make_creatures(3, 200, random_state=0)
    >>> pipe = make_ncp_pipeline(width=8, n_blocks=1, k=20, n_fmap=10, out_channels=8,
    ...                          n_iter=2, stage2_rounds=2, random_state=0).fit(shapes)
    >>> ens = rounds_ensemble(pipe)
    >>> len(ens.estimators_), ens.predict(shapes[:1])[0].shape
    (2, (200, 16))
    """
    if not isinstance(pipeline, Pipeline):
        raise TypeError("rounds_ensemble takes a fitted Pipeline (make_ncp_pipeline), got "
                        f"{type(pipeline).__name__}")
    rounds = [est for _, est in pipeline.steps if isinstance(est, NCPRefiner)]
    if not rounds:
        raise ValueError("rounds_ensemble: the pipeline has no NCPRefiner step "
                         f"(steps: {[name for name, _ in pipeline.steps]})")
    for est in rounds:
        check_is_fitted(est, "network_")
    return FeatureEnsemble([FrozenEstimator(est) for est in rounds],
                           weights=weights).fit(None)
