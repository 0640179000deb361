"""The shared in-process LRU memo."""

import pickle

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
