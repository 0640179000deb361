import numpy as np
import pytest

from ncpkit import Shape
from ncpkit.io import load_map, save_map
from ncpkit.maps import MatchedShapes, PairMaps
from ncpkit.validation import check_maps, check_p2p, check_pairs, check_shapes

from conftest import icosphere


@pytest.fixture
def three():
    out = []
    for sub, name in ((1, "a"), (2, "b"), (1, "c")):
        v, f = icosphere(sub)
        out.append(Shape(v, f, name=name))
    return out


def test_pairmaps_is_lazy_and_bounded(three):
    calls = []

    def compute(s, t):
        calls.append((s, t))
        return np.zeros(three[s].n_vertices, dtype=int)

    maps = PairMaps(three, compute=compute, max_cached=2)
    assert len(maps) == 6 and calls == []  # all ordered pairs, nothing computed yet
    maps[(0, 1)], maps[(0, 1)]
    assert calls == [(0, 1)]
    maps[(1, 0)], maps[(0, 2)]
    maps[(0, 1)]  # evicted by the bound of 2: computed again
    assert calls.count((0, 1)) == 2
    with pytest.raises(KeyError, match="not in this collection"):
        maps[(1, 1)]
    assert not maps[(0, 1)].flags.writeable


def test_pairmaps_validates_computed_maps(three):
    maps = PairMaps(three, compute=lambda s, t: np.full(three[s].n_vertices, 10**6))
    with pytest.raises(ValueError, match=r"map \(0, 1\).*\[0, "):
        maps[(0, 1)]


def test_check_maps_formats_and_errors(three):
    n0, n1 = three[0].n_vertices, three[1].n_vertices
    good = np.arange(n0) % n1
    assert set(check_maps({(0, 1): good}, three)) == {(0, 1)}
    assert set(check_maps([(0, 1, good)], three)) == {(0, 1)}
    with pytest.raises(ValueError, match=r"maps\[\(0, 1\)\].*'a' -> 'b'.*entries but"):
        check_maps({(0, 1): good[:-1]}, three)
    with pytest.raises(ValueError, match="names shape 7"):
        check_maps({(0, 7): good}, three)
    with pytest.raises(ValueError, match="itself"):
        check_maps({(0, 0): np.arange(n0)}, three)
    with pytest.raises(ValueError, match="maps is None"):
        check_maps(None, three)


def test_check_shapes_and_pairs(three):
    with pytest.raises(TypeError, match="single Shape"):
        check_shapes(three[0])
    with pytest.raises(ValueError, match="empty collection"):
        check_shapes([])
    with pytest.raises(TypeError, match=r"shapes\[1\] is a ndarray"):
        check_shapes([three[0], np.zeros((3, 3))])
    assert check_pairs(None, 3, ordered=False) == [(0, 1), (0, 2), (1, 2)]
    with pytest.raises(ValueError, match="two shape indices"):
        check_pairs([(0,)], 3)
    with pytest.raises(ValueError, match="1-D"):
        check_p2p(np.zeros((2, 2), int), 2, 2)


def test_matched_shapes_is_a_sequence_of_shapes(three):
    maps = PairMaps(three, compute=lambda s, t: np.zeros(three[s].n_vertices, int))
    ms = MatchedShapes(three, [np.zeros((s.n_vertices, 2)) for s in three], maps)
    assert len(ms) == 3 and ms[1] is three[1] and list(ms) == three
    assert check_shapes(ms) == three


def test_map_file_round_trip_and_no_overwrite(tmp_path):
    p2p = np.array([3, 0, 2, 2, 1])
    path = save_map(p2p, tmp_path / "m.txt", source="A.off", target="B.off", n_target=4)
    text = path.read_text()
    assert "indexing: 0-based" in text and "from: A.off (5 vertices)" in text
    np.testing.assert_array_equal(load_map(path), p2p)
    with pytest.raises(FileExistsError, match="--force"):
        save_map(p2p, path)
    one = save_map(p2p, tmp_path / "one.txt", one_based=True)
    assert one.read_text().splitlines()[-5:] == ["4", "1", "3", "3", "2"]
    np.testing.assert_array_equal(load_map(one), p2p)
    bare = tmp_path / "bare.txt"
    bare.write_text("1\n2\n")
    np.testing.assert_array_equal(load_map(bare, one_based=True), [0, 1])
    (tmp_path / "junk.txt").write_text("a\nb\n")
    with pytest.raises(ValueError, match="one integer per line"):
        load_map(tmp_path / "junk.txt")


def test_check_maps_refuses_maps_of_another_collection():
    from ncpkit.datasets import make_creatures

    S = make_creatures(6, 200, random_state=0)
    p2p = {(0, 1): np.arange(S[2].n_vertices) % S[3].n_vertices}
    other = PairMaps.from_dict(S[2:6], p2p)  # computed on S[2:6], indices 0..3
    with pytest.raises(ValueError, match=r"shape 0 is 'creature_002' in the maps but "
                                         r"'creature_000' here"):
        check_maps(other, S[:4])
    with pytest.raises(ValueError, match="collection of 4 shapes, but 5"):
        check_maps(other, S[:5])
    with pytest.raises(ValueError, match="another collection"):
        PairMaps.from_dict(S[:4], other)
    # the same collection: the same objects, a copy (same geometry) or a MatchedShapes
    assert set(check_maps(other, S[2:6])) == {(0, 1)}
    assert set(check_maps(other, [s.copy() for s in S[2:6]])) == {(0, 1)}
    ms = MatchedShapes(S[2:6], [np.zeros((s.n_vertices, 1)) for s in S[2:6]], other)
    assert set(check_maps(ms.maps, ms)) == {(0, 1)}
    # renamed but the same geometry is the same shape; moved geometry is not
    moved = [S[2].normalized()] + list(S[3:6])
    with pytest.raises(ValueError, match="same name, other geometry"):
        check_maps(other, moved)
    # plain dicts are checked by lengths and ranges against the shapes given
    with pytest.raises(ValueError, match=r"maps\[\(0, 1\)\].*'creature_000' -> "
                                         r"'creature_001'.*entries but"):
        check_maps({(0, 1): np.zeros(S[0].n_vertices + 1, int)}, S[:4])
    with pytest.raises(ValueError, match=r"maps\[\(0, 1\)\].*\[0, "):
        check_maps({(0, 1): np.full(S[0].n_vertices, S[1].n_vertices)}, S[:4])
