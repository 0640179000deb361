"""One model per kind of shape: a collection split by its spectra, label-free.

A network trained on humans and quadrupeds together is worse on both than one trained on
each (issue 11: the mixed model doubled the error of per-category models). The kind of a
shape is read off its Laplace-Beltrami spectrum (:func:`ncpkit.geometry.shape_dna`, an
isometry invariant: poses do not move it, body plans do), the collection is clustered by
Ward's method, and each cluster gets its own clone of the estimator. New shapes go to the
cluster of the nearest centroid; a pair is matched by the model of its source's cluster.
"""

from __future__ import annotations

from numbers import Integral, Real
from typing import Any, Optional, Sequence

import numpy as np
from sklearn.base import BaseEstimator, _fit_context, clone
from sklearn.cluster import AgglomerativeClustering
from sklearn.metrics import silhouette_score
from sklearn.utils._param_validation import HasMethods, Interval, StrOptions
from sklearn.utils.validation import check_is_fitted

from ..geometry import compute_operators, shape_dna
from ..maps import PairMaps
from ..metrics.scorers import match_maps
from ..shape import Shape
from ..validation import check_pairs, check_shapes
from ._base import unit_area

__all__ = ["ClusterwiseMatcher", "cluster_signatures", "spectral_signatures"]

#: Eigenpairs the signatures are read from: the network matchers' default ``k``, so the
#: operators they cache serve both.
SIGNATURE_K = 128


def spectral_signatures(shapes: Sequence[Shape], n_eigenvalues: int = 30) -> np.ndarray:
    """ShapeDNA of each shape (unit-area copies), one row per shape.

    Parameters
    ----------
    shapes : sequence of Shape
    n_eigenvalues : int, default=30

    Returns
    -------
    ndarray of shape (n_shapes, n_eigenvalues)
    """
    out = []
    for sh in unit_area(check_shapes(shapes)):
        k = min(SIGNATURE_K, sh.n_vertices - 1)
        if k <= n_eigenvalues:
            raise ValueError(f"shape {sh.name!r} has {sh.n_vertices} vertices: too few for "
                             f"n_eigenvalues={n_eigenvalues}")
        out.append(shape_dna(compute_operators(sh, k=k, gradients=False).evals, n_eigenvalues))
    return np.array(out)


def cluster_signatures(signatures: np.ndarray, n_clusters: Any = "auto", *,
                       max_clusters: int = 4, min_cluster_size: int = 5,
                       min_silhouette: float = 0.5) -> tuple[np.ndarray, dict]:
    """Ward clusters of spectral signatures.

    Parameters
    ----------
    signatures : ndarray of shape (n_shapes, d)
    n_clusters : int or "auto", default="auto"
        ``"auto"``: among 2 .. ``max_clusters`` clusters, those whose every cluster has at
        least ``min_cluster_size`` shapes, the number with the best silhouette, if that is
        at least ``min_silhouette``; else one cluster.
    max_clusters, min_cluster_size, min_silhouette
        The ``"auto"`` rule.

    Returns
    -------
    labels : ndarray of shape (n_shapes,), int
    silhouettes : dict
        ``{n_clusters: silhouette}`` of the numbers tried (``"auto"``), else empty.

    Examples
    --------
    >>> X = np.r_[np.zeros((6, 2)), np.ones((6, 2))] + 0.01 * np.arange(12)[:, None]
    >>> labels, _ = cluster_signatures(X)
    >>> labels.tolist()
    [0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1]
    """
    X = np.asarray(signatures, dtype=float)
    n = len(X)

    def ward(k: int) -> np.ndarray:
        labels = AgglomerativeClustering(k, linkage="ward").fit_predict(X)
        # number clusters by their first shape, so that labels do not depend on sklearn
        _, first = np.unique(labels, return_index=True)
        order = np.argsort(np.argsort(first))
        return order[labels]

    if n_clusters != "auto":
        k = int(n_clusters)
        if k > n:
            raise ValueError(f"n_clusters={k} is more than the {n} shapes")
        return (ward(k) if k > 1 else np.zeros(n, dtype=int)), {}
    scores: dict = {}
    best, best_labels = None, np.zeros(n, dtype=int)
    for k in range(2, min(max_clusters, n // max(min_cluster_size, 1)) + 1):
        labels = ward(k)
        if np.bincount(labels).min() < min_cluster_size:
            continue
        scores[k] = float(silhouette_score(X, labels))
        if scores[k] >= min_silhouette and (best is None or scores[k] > scores[best]):
            best, best_labels = k, labels
    return best_labels, scores


class _ClusterwiseCompute:
    """``(s, t) -> p2p_st`` through the maps of the source's cluster (picklable)."""

    def __init__(self, labels: np.ndarray, groups: dict) -> None:
        self.labels = labels  # the cluster of each shape
        self.groups = groups  # cluster -> (global -> local index, that cluster's PairMaps)

    def __call__(self, s: int, t: int) -> np.ndarray:
        local, maps = self.groups[int(self.labels[s])]
        return maps[(local[s], local[t])]


class ClusterwiseMatcher(BaseEstimator):
    """One clone of a matcher per cluster of shapes of a kind (spectra, no labels).

    Parameters
    ----------
    estimator : matcher or Pipeline ending with one, optional
        What each cluster gets a clone of: anything with ``fit(shapes)`` that
        :func:`ncpkit.metrics.match_maps` can match with (a matcher, or e.g.
        ``make_ncp_pipeline(...)``). Default :func:`~ncpkit.estimators.make_ncp_pipeline`
        with its defaults.
    n_clusters : int or "auto", default=2
        Clusters of the fitted collection (Ward on :func:`spectral_signatures`).
        ``"auto"`` chooses by silhouette (:func:`cluster_signatures`: at least
        ``min_cluster_size`` shapes per cluster, silhouette at least ``min_silhouette``,
        else one cluster). The rule is a heuristic with a thin margin on the staged data:
        a humans + quadrupeds collection (FAUST_r, SCAPE_r, SMAL_r, 8 each) scores 0.544
        with two clusters (exactly the humans and the animals), FAUST_r alone 0.495 (2 of
        its 8 training subjects against the other 6), SCAPE_r 0.13, SMAL_r none (its
        2-split leaves 4 hippos). Give the number of kinds where it is known.
    n_eigenvalues : int, default=30
        Length of the signatures.
    max_clusters : int, default=4
    min_cluster_size : int, default=5
        ``"auto"`` only considers splits whose every cluster has this many shapes (a
        network trained on 4 shapes is a poor one).
    min_silhouette : float, default=0.5

    Attributes
    ----------
    clusters_ : ndarray of shape (n_shapes,)
        The cluster of each fitted shape.
    n_clusters_ : int
    estimators_ : list
        The fitted clone of each cluster.
    centroids_ : ndarray of shape (n_clusters_, n_eigenvalues)
        Mean signature of each cluster; new shapes go to the nearest.
    silhouettes_ : dict
        ``{n_clusters: silhouette}`` of the splits ``"auto"`` scored.

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> from ncpkit.estimators import DescriptorMatcher
    >>> shapes = make_creatures(4, 300, random_state=0)
    >>> m = ClusterwiseMatcher(DescriptorMatcher("wks", n_fmap=10, k=40), n_clusters=2,
    ...                        n_eigenvalues=10).fit(shapes)
    >>> m.n_clusters_, len(m.estimators_), m.assign(shapes).tolist() == m.clusters_.tolist()
    (2, 2, True)
    >>> maps = m.match(shapes)            # the pairs within each cluster
    >>> all(m.clusters_[s] == m.clusters_[t] for s, t in maps)
    True
    """

    _parameter_constraints: dict = {
        "estimator": [HasMethods(["fit"]), None],
        "n_clusters": [Interval(Integral, 1, None, closed="left"), StrOptions({"auto"})],
        "n_eigenvalues": [Interval(Integral, 1, None, closed="left")],
        "max_clusters": [Interval(Integral, 2, None, closed="left")],
        "min_cluster_size": [Interval(Integral, 1, None, closed="left")],
        "min_silhouette": [Interval(Real, -1, 1, closed="both")],
    }

    def __init__(self, estimator: Any = None, n_clusters: Any = 2, n_eigenvalues: int = 30,
                 max_clusters: int = 4, min_cluster_size: int = 5,
                 min_silhouette: float = 0.5) -> None:
        self.estimator = estimator
        self.n_clusters = n_clusters
        self.n_eigenvalues = n_eigenvalues
        self.max_clusters = max_clusters
        self.min_cluster_size = min_cluster_size
        self.min_silhouette = min_silhouette

    @_fit_context(prefer_skip_nested_validation=False)
    def fit(self, shapes: Sequence[Shape], y: Any = None) -> "ClusterwiseMatcher":
        """Cluster the shapes by their spectra and fit one clone per cluster.

        Raises
        ------
        ValueError
            A cluster has a single shape (nothing to train a matcher on): the message
            names it; lower ``n_clusters``.
        """
        from .ncp import make_ncp_pipeline

        shape_list = check_shapes(shapes, min_shapes=2)
        X = spectral_signatures(shape_list, self.n_eigenvalues)
        labels, scores = cluster_signatures(
            X, self.n_clusters, max_clusters=self.max_clusters,
            min_cluster_size=self.min_cluster_size, min_silhouette=self.min_silhouette)
        sizes = np.bincount(labels)
        if sizes.min() < 2:
            lone = [shape_list[i].name for i in np.flatnonzero(sizes[labels] < 2)]
            raise ValueError(f"n_clusters={self.n_clusters} leaves shapes {lone} alone in "
                             "their clusters: too few to fit a matcher on; use fewer clusters")
        template = make_ncp_pipeline() if self.estimator is None else self.estimator
        self.estimators_ = [clone(template).fit([shape_list[i] for i in
                                                 np.flatnonzero(labels == c)], None)
                            for c in range(len(sizes))]
        self.clusters_ = labels
        self.n_clusters_ = len(sizes)
        self.centroids_ = np.array([X[labels == c].mean(0) for c in range(len(sizes))])
        self.silhouettes_ = scores
        return self

    def assign(self, shapes: Sequence[Shape]) -> np.ndarray:
        """The cluster of each shape: that of the nearest centroid of the signatures.

        Returns
        -------
        ndarray of shape (n_shapes,), int
        """
        check_is_fitted(self)
        X = spectral_signatures(check_shapes(shapes), self.n_eigenvalues)
        return np.argmin(((X[:, None] - self.centroids_[None]) ** 2).sum(-1), axis=1)

    def match(self, shapes: Sequence[Shape], pairs: Optional[Any] = None) -> PairMaps:
        """Maps, each from the model of its source shape's cluster.

        Parameters
        ----------
        shapes : sequence of Shape
        pairs : iterable of (s, t), optional
            Default: all ordered pairs within each cluster (:meth:`assign`). A pair across
            clusters is matched by the source's model (a map between kinds of shapes the
            model never saw together: read it with care).

        Returns
        -------
        PairMaps
        """
        check_is_fitted(self)
        shape_list = check_shapes(shapes, min_shapes=1)
        labels = self.assign(shape_list)
        if pairs is None:
            pairs = [(s, t) for s in range(len(shape_list)) for t in range(len(shape_list))
                     if s != t and labels[s] == labels[t]]
        pairs = check_pairs(pairs, len(shape_list))
        groups = {}
        for c in np.unique([labels[s] for s, _ in pairs]):
            mine = [(s, t) for s, t in pairs if labels[s] == c]
            members = sorted({i for p in mine for i in p})
            local = {g: i for i, g in enumerate(members)}
            maps = match_maps(self.estimators_[c], [shape_list[i] for i in members],
                              [(local[s], local[t]) for s, t in mine])
            groups[int(c)] = (local, maps)
        return PairMaps(shape_list, pairs, compute=_ClusterwiseCompute(labels, groups))
