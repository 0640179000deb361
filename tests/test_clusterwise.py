"""ClusterwiseMatcher: one model per kind of shape, found from the spectra."""

import pickle

import numpy as np
import pytest
from sklearn.base import clone

from ncpkit.datasets import make_creatures
from ncpkit.estimators import ClusterwiseMatcher, DescriptorMatcher
from ncpkit.estimators.clusterwise import cluster_signatures, spectral_signatures


@pytest.fixture(scope="module")
def two_kinds():
    """Four five-limbed and four two-limbed creatures, interleaved; ``kind`` per shape."""
    five = make_creatures(5, 300, n_limbs=5, random_state=0)
    two = make_creatures(5, 300, n_limbs=2, random_state=1)
    shapes = [five[0], two[0], five[1], two[1], five[2], two[2], five[3], two[3]]
    return shapes, np.array([0, 1] * 4), [five[4], two[4]]


def _matcher():
    return DescriptorMatcher("wks", n_fmap=10, k=40)


def test_signatures_separate_body_plans(two_kinds):
    shapes, kind, _ = two_kinds
    X = spectral_signatures(shapes, n_eigenvalues=10)
    assert X.shape == (8, 10)
    labels, scores = cluster_signatures(X, "auto", min_cluster_size=3, min_silhouette=0.3)
    assert set(scores) == {2}                    # 3 or 4 clusters leave one below 3 shapes
    assert labels.tolist() == kind.tolist()
    assert cluster_signatures(X, "auto", min_cluster_size=3)[0].max() == 0  # 0.34 < 0.5
    # one kind only: "auto" keeps one cluster when no split is clear (or none is allowed)
    labels, _ = cluster_signatures(X[kind == 0], "auto", min_cluster_size=3)
    assert labels.tolist() == [0, 0, 0, 0]


def test_fits_one_model_per_kind_and_routes_pairs(two_kinds):
    shapes, kind, new = two_kinds
    m = ClusterwiseMatcher(_matcher(), n_clusters="auto", n_eigenvalues=10,
                           min_cluster_size=3, min_silhouette=0.3).fit(shapes)
    assert m.n_clusters_ == 2 and m.clusters_.tolist() == kind.tolist()
    assert m.assign(new).tolist() == [0, 1]
    maps = m.match(shapes)
    assert len(maps) == 2 * 4 * 3                # ordered pairs within each kind
    assert all(kind[s] == kind[t] for s, t in maps)
    # a pair is the map of its cluster's own model
    sub = [shapes[i] for i in np.flatnonzero(kind == 1)]
    expected = m.estimators_[1].match(sub, [(0, 1)])[(0, 1)]
    np.testing.assert_array_equal(maps[(1, 3)], expected)
    # a pair across kinds, asked for explicitly, comes from the source's model
    across = m.match(shapes, [(0, 1)])[(0, 1)]
    assert across.shape == (shapes[0].n_vertices,) and across.max() < shapes[1].n_vertices


def test_sklearn_contract_and_errors(two_kinds):
    shapes, _, _ = two_kinds
    m = ClusterwiseMatcher(_matcher(), n_clusters=2, n_eigenvalues=10)
    assert clone(m).get_params()["n_clusters"] == 2
    m.fit(shapes)
    again = pickle.loads(pickle.dumps(m))
    np.testing.assert_array_equal(again.match(shapes, [(0, 2)])[(0, 2)],
                                  m.match(shapes, [(0, 2)])[(0, 2)])
    with pytest.raises(ValueError, match="n_clusters"):
        ClusterwiseMatcher(_matcher(), n_clusters=0).fit(shapes)
    with pytest.raises(ValueError, match="alone in their clusters"):
        ClusterwiseMatcher(_matcher(), n_clusters=7, n_eigenvalues=10).fit(shapes)
    with pytest.raises(ValueError, match="more than the 8 shapes"):
        ClusterwiseMatcher(_matcher(), n_clusters=9, n_eigenvalues=10).fit(shapes)
