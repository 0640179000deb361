"""The shared in-process LRU memo."""

import pickle

import numpy as np

import pytest


def test_lru_cache_budgets_and_pickling():
    from ncpkit._lru import LRUCache

    c = LRUCache(max_items=2)
    for k in "abc":
        c.put(k, k.upper())
    assert list(c) == ["b", "c"] and c.get("a") is None
    c.get("b")  # now the most recent: "c" goes next
    c.put("d", "D")
    assert list(c) == ["b", "d"]
    sized = LRUCache(max_bytes=10, sizeof=len)
    sized.put("x", "123456")
    sized.put("y", "123456")  # over budget: the oldest goes
    assert list(sized) == ["y"] and sized.nbytes == 6
    sized.put("z", "x" * 50)  # alone over budget: kept, the caller decides
    assert list(sized) == ["z"]
    none = LRUCache(max_items=0)
    assert none.get_or_compute("k", lambda: 1) == 1 and len(none) == 0
    again = pickle.loads(pickle.dumps(c))
    assert len(again) == 0 and again.max_items == 2
    with pytest.raises(ValueError, match="sizeof"):
        LRUCache(max_bytes=1)


def test_owners_keep_their_budgets_settable():
    from ncpkit.datasets import make_creatures
    from ncpkit.maps import PairMaps
    from ncpkit.metrics import GeodesicCache

    cache = GeodesicCache(max_bytes=100, max_solvers=3)
    cache.max_bytes, cache.max_solvers = 200, 4
    assert cache._rows.max_bytes == 200 and cache._solvers.max_items == 4
    shapes = make_creatures(2, 200, random_state=0)
    maps = PairMaps(shapes, compute=lambda s, t: [0] * shapes[s].n_vertices, max_cached=5)
    maps.max_cached = 0
    maps[(0, 1)]
    assert len(maps._cache) == 0


def test_one_owner_clears_every_cache():
    import ncpkit
    from ncpkit import _cache
    from ncpkit.datasets import make_creatures
    from ncpkit.geometry import (clear_laplacian_cache, compute_operators, laplacian_and_mass,
                                 subsample_shape)
    from ncpkit.metrics import evaluate_maps

    s, t = make_creatures(2, 200, random_state=0)
    laplacian_and_mass(s)
    compute_operators(s, k=10, gradients=False)
    subsample_shape(s, 20)
    evaluate_maps({(0, 1): np.zeros(s.n_vertices, dtype=int)}, [s, t])
    names = ("laplacian", "operators", "subsamples", "geodesics:heat")
    caches = [_cache.held(n, lambda: None) for n in names]
    assert all(len(c._rows if n.startswith("geodesics") else c) for n, c in zip(names, caches))
    clear_laplacian_cache()
    assert len(caches[0]) == 0 and len(caches[1]) > 0
    ncpkit.clear_caches()
    assert len(caches[1]) == len(caches[2]) == 0 and caches[3].nbytes == 0
