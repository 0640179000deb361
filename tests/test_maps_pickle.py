"""PairMaps and MatchedShapes pickle (pickle and joblib), with their lazy maps."""

import pickle

import joblib
import numpy as np
import pytest

from ncpkit.datasets import make_creatures
from ncpkit.maps import MatchedShapes, PairMaps, PairwiseCompute, RefineCompute


class CyclicCompute:
    """A top-level (picklable) compute: vertex i of s goes to vertex i mod n_t of t."""

    def __init__(self, shapes):
        self.shapes = list(shapes)
        self.calls = 0

    def __call__(self, s, t):
        self.calls += 1
        return np.arange(self.shapes[s].n_vertices) % self.shapes[t].n_vertices


class CoordinateMatcher:
    """A stand-in matcher: features are the coordinates, maps are nearest neighbours."""

    def __init__(self):
        self.n_embedded = 0

    def predict(self, shapes):
        self.n_embedded += len(shapes)
        return [np.asarray(s.vertices) for s in shapes]

    def match_pair(self, shape_s, shape_t, feat_s, feat_t):
        d = ((feat_s[:, None, :] - feat_t[None, :, :]) ** 2).sum(-1)
        return d.argmin(axis=1)


class ReverseRefiner:
    """A stand-in refiner: reverses the input map."""

    def refine(self, shape_s, shape_t, p2p_st):
        return np.asarray(p2p_st)[::-1].copy()


@pytest.fixture(scope="module")
def shapes():
    return make_creatures(4, 200, random_state=0)


def _round_trips(obj, tmp_path):
    yield pickle.loads(pickle.dumps(obj))
    path = tmp_path / "obj.joblib"
    joblib.dump(obj, path)
    yield joblib.load(path)


def test_pairmaps_with_a_picklable_compute_round_trip(shapes, tmp_path):
    maps = PairMaps(shapes, compute=CyclicCompute(shapes), max_cached=4)
    first = maps[(0, 1)]
    for again in _round_trips(maps, tmp_path):
        assert list(again) == list(maps) and len(again.shapes) == 4
        np.testing.assert_array_equal(again[(0, 1)], first)
        # a pair never computed before the round trip is still computable
        np.testing.assert_array_equal(again[(3, 2)], maps[(3, 2)])
        assert again.max_cached == 4


def test_from_dict_and_subset_round_trip(shapes, tmp_path):
    given = {(0, 1): np.arange(shapes[0].n_vertices) % shapes[1].n_vertices,
             (2, 3): np.zeros(shapes[2].n_vertices, dtype=int)}
    maps = PairMaps.from_dict(shapes, given)
    sub = maps.subset([(2, 3)])
    for again in _round_trips(maps, tmp_path):
        assert set(again) == set(given)
        for p, p2p in given.items():
            np.testing.assert_array_equal(again[p], p2p)
    for again in _round_trips(sub, tmp_path):
        assert list(again) == [(2, 3)]
        np.testing.assert_array_equal(again[(2, 3)], given[(2, 3)])


def test_pairwise_compute_pickles_and_embeds_lazily(shapes, tmp_path):
    matcher = CoordinateMatcher()
    maps = PairMaps(shapes, [(0, 1), (2, 3)], compute=PairwiseCompute(matcher, shapes))
    ref = maps[(0, 1)]
    assert matcher.n_embedded == 2  # only the two shapes of the pair were embedded
    for again in _round_trips(maps, tmp_path):
        np.testing.assert_array_equal(again[(0, 1)], ref)
        np.testing.assert_array_equal(again[(2, 3)], maps[(2, 3)])
    feats = [np.asarray(s.vertices) for s in shapes]
    given = PairwiseCompute(CoordinateMatcher(), shapes, feats)
    np.testing.assert_array_equal(given(0, 1), ref)
    assert given.matcher.n_embedded == 0  # given features are used as they are
    with pytest.raises(ValueError, match="3 arrays for 4 shapes"):
        PairwiseCompute(matcher, shapes, feats[:3])


def test_refine_compute_and_matched_shapes_round_trip(shapes, tmp_path):
    base = PairMaps(shapes, compute=CyclicCompute(shapes))
    refined = PairMaps(shapes, compute=RefineCompute(ReverseRefiner(), shapes, base))
    feats = [np.zeros((s.n_vertices, 2)) for s in shapes]
    ms = MatchedShapes(shapes, feats, refined, source="test")
    for again in _round_trips(ms, tmp_path):
        assert isinstance(again, MatchedShapes) and len(again) == 4
        assert again.source == "test"
        assert [s.content_hash() for s in again] == [s.content_hash() for s in shapes]
        np.testing.assert_array_equal(again.maps[(1, 0)], base[(1, 0)][::-1])
        np.testing.assert_array_equal(again.features[2], feats[2])
        assert again.maps.shapes[0] is again[0]  # one copy of the shapes, shared


def test_a_local_compute_is_refused_with_a_clear_message(shapes):
    maps = PairMaps(shapes, compute=lambda s, t: np.zeros(shapes[s].n_vertices, int))
    with pytest.raises(pickle.PicklingError, match="PairwiseCompute"):
        pickle.dumps(maps)
