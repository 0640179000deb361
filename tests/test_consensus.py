"""Map consensus over a collection (ncpkit.consensus)."""

import numpy as np
import pytest

from ncpkit.consensus import consensus_map, consensus_maps, intermediates
from ncpkit.datasets import make_creatures
from ncpkit.metrics import ground_truth_map


@pytest.fixture(scope="module")
def noisy():
    """Six creatures, exact maps between all ordered pairs, 30 % of each map's vertices
    sent to random vertices (independently per pair)."""
    shapes = make_creatures(6, 300, random_state=0)
    rng = np.random.default_rng(0)
    truth, maps = {}, {}
    for s in range(6):
        for t in range(6):
            if s != t:
                truth[(s, t)] = ground_truth_map(shapes[s], shapes[t])
                m = truth[(s, t)].copy()
                wrong = rng.random(len(m)) < 0.3
                m[wrong] = rng.integers(0, shapes[t].n_vertices, wrong.sum())
                maps[(s, t)] = m
    return shapes, truth, maps


def _error(maps, truth, shapes, pairs):
    """Mean Euclidean distance between each vertex's image and its true image."""
    return np.mean([np.linalg.norm(shapes[p[1]].vertices[maps[p]]
                                   - shapes[p[1]].vertices[truth[p]], axis=1).mean()
                    for p in pairs])


def test_consensus_outvotes_independent_errors(noisy):
    shapes, truth, maps = noisy
    pairs = [(0, 1), (2, 5), (4, 3)]
    before = _error(maps, truth, shapes, pairs)
    voted = consensus_maps(maps, shapes, pairs)
    assert sorted(voted) == sorted(pairs)
    after = _error(voted, truth, shapes, pairs)
    assert after < before / 1.5
    twice = consensus_maps(maps, shapes, pairs, n_rounds=2)
    assert _error(twice, truth, shapes, pairs) < before / 1.5


def test_self_weight_and_missing_intermediates_keep_the_direct_map(noisy):
    shapes, _, maps = noisy
    heavy = consensus_map(maps, shapes, 0, 1, self_weight=1e6)
    np.testing.assert_array_equal(heavy, maps[(0, 1)])
    alone = consensus_map({(0, 1): maps[(0, 1)]}, shapes, 0, 1)
    np.testing.assert_array_equal(alone, maps[(0, 1)])
    assert intermediates(maps, 6, 0, 1) == [2, 3, 4, 5]
    assert intermediates(maps, 6, 0, 1, max_via=2) == [2, 5]


def test_consensus_maps_refuses_what_it_cannot_do(noisy):
    shapes, _, maps = noisy
    with pytest.raises(ValueError, match="n_rounds"):
        consensus_maps(maps, shapes, n_rounds=0)
    with pytest.raises(KeyError, match="no input map"):
        consensus_maps({(0, 1): maps[(0, 1)]}, shapes, [(1, 0)])


def test_geodesic_distortion_is_zero_for_an_isometry_and_grows_with_noise(noisy):
    from ncpkit.metrics import geodesic_distortion

    shapes, truth, maps = noisy
    s = shapes[0]
    n = s.n_vertices
    assert geodesic_distortion(np.arange(n), s, s) == pytest.approx(0.0, abs=1e-6)
    # unit-area units: scaling the target changes nothing
    big = s.with_vertices(3.0 * s.vertices, name="big")
    assert geodesic_distortion(np.arange(n), s, big) == pytest.approx(0.0, abs=1e-4)
    true, bad = (geodesic_distortion(m[(0, 1)], shapes[0], shapes[1])
                 for m in (truth, maps))
    assert 0 < true < bad
    with pytest.raises(ValueError, match="n_samples"):
        geodesic_distortion(np.arange(n), s, s, n_samples=1)
    with pytest.raises(ValueError, match=s.name):
        geodesic_distortion(np.arange(n - 1), s, s)


def test_less_distorted_chooses_pair_by_pair(noisy):
    from ncpkit.consensus import less_distorted

    shapes, truth, maps = noisy
    mixed = {p: truth[p] if p[0] == 0 else maps[p] for p in maps}  # right only from 0
    pairs = [(0, 1), (1, 0), (0, 2), (2, 0)]
    out, chosen = less_distorted([mixed, maps], shapes, pairs)
    assert chosen == {(0, 1): 0, (1, 0): 0, (0, 2): 0, (2, 0): 0}  # ties: the first set
    out, chosen = less_distorted([maps, mixed], shapes, pairs)
    assert chosen == {(0, 1): 1, (1, 0): 0, (0, 2): 1, (2, 0): 0}
    assert np.array_equal(out[(0, 1)], truth[(0, 1)])
    with pytest.raises(ValueError, match="at least two"):
        less_distorted([maps], shapes)
    with pytest.raises(KeyError, match=r"candidates\[1\]"):
        less_distorted([maps, {(0, 1): truth[(0, 1)]}], shapes, [(1, 0)])


def test_fallback_maps_chooses_only_on_the_flagged_shape(noisy):
    from ncpkit.consensus import fallback_maps

    shapes, truth, maps = noisy
    # stage 2 "right" except on shape 3's pairs, where it is noise far beyond the input's
    rng = np.random.default_rng(1)
    second = {p: rng.permutation(shapes[p[1]].n_vertices)[:shapes[p[0]].n_vertices]
              if 3 in p else truth[p] for p in truth}
    out, flagged = fallback_maps(second, maps, shapes)
    assert list(flagged) == [3]
    for p in truth:
        assert np.array_equal(out[p], maps[p] if 3 in p else truth[p]), p
    same, none = fallback_maps(truth, truth, shapes)
    assert none == {} and all(same[p] is truth[p] for p in truth)


def test_map_tears_sees_neighbours_sent_far_apart():
    from ncpkit.metrics import map_tears
    from ncpkit.shape import Shape

    s, t = make_creatures(2, 1000, random_state=0)
    true = ground_truth_map(s, t)
    # the far end of s (a fifth of it) collapsed onto t's other far end: a seam tears
    far = s.vertices[:, 0] > np.quantile(s.vertices[:, 0], 0.8)
    torn = np.where(far, np.argmin(t.vertices[:, 0]), true)
    assert map_tears(np.arange(s.n_vertices), s, s) == 0.0
    assert map_tears(true, s, t) < map_tears(torn, s, t)
    # unit-area units: scaling the target changes nothing
    big = t.with_vertices(3.0 * t.vertices, name="big")
    assert map_tears(torn, s, big) == pytest.approx(map_tears(torn, s, t))
    # a point cloud reads its nearest neighbours
    cloud = Shape(s.vertices, None, name="cloud")
    assert map_tears(np.arange(s.n_vertices), cloud, s) == 0.0
    assert map_tears(torn, cloud, t) > map_tears(true, cloud, t)
    with pytest.raises(ValueError, match="threshold"):
        map_tears(true, s, t, threshold=0)
    with pytest.raises(ValueError, match=s.name):
        map_tears(true[:-1], s, t)


def test_torn_shapes_and_the_fallback_see_a_swap_both_sets_make():
    from ncpkit.consensus import fallback_maps
    from ncpkit.metrics import disagreeing_shapes, torn_shapes

    shapes = make_creatures(5, 300, random_state=1)
    pairs = [(s, t) for s in range(5) for t in range(5) if s != t]
    true = {p: ground_truth_map(shapes[p[0]], shapes[p[1]]) for p in pairs}
    rng = np.random.default_rng(0)
    wrong = {p: rng.permutation(m) if p[0] == 3 else m for p, m in true.items()}
    assert torn_shapes(true, shapes) == {}
    assert list(torn_shapes(wrong, shapes)) == [3]
    # both sets of maps make the same mistake: they agree, the tears still see it
    assert disagreeing_shapes(wrong, dict(wrong), shapes) == {}
    assert list(fallback_maps(wrong, dict(wrong), shapes, tears=True)[1]) == [3]
    assert fallback_maps(wrong, dict(wrong), shapes)[1] == {}  # tears=False
    # no image lies 10 (unit area) from its neighbour's: at that threshold nothing tears
    assert fallback_maps(wrong, dict(wrong), shapes, tears=True, tears_threshold=10.0)[1] == {}
    # "more": torn, and tearing more than the input does; not where both tear alike
    assert list(torn_shapes(wrong, shapes, input_maps=true)) == [3]
    assert torn_shapes(wrong, shapes, input_maps=dict(wrong)) == {}
    with pytest.raises(KeyError, match="input_maps holds no map"):
        torn_shapes(wrong, shapes, input_maps={})
    assert fallback_maps(wrong, dict(wrong), shapes, tears="more")[1] == {}
    with pytest.raises(ValueError, match="tears must be"):
        fallback_maps(wrong, true, shapes, tears="yes")
    with pytest.raises(ValueError, match="factor"):
        torn_shapes(true, shapes, factor=0)
