"""Session set-up for the whole suite (``tests/`` and the doctests in ``ncpkit/``).

Tests never write into the user's cache (nor into ``../shared``): one temporary cache per
session, for this process (``ncpkit.set_cache_dir``) and for the processes it starts
(``$NCPKIT_CACHE``; joblib workers get the parent's folder from ``precompute_operators``).
"""

import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session", autouse=True)
def _tmp_cache(tmp_path_factory):
    import ncpkit

    cache = tmp_path_factory.mktemp("ncpkit-cache")
    old_env = os.environ.get("NCPKIT_CACHE")
    os.environ["NCPKIT_CACHE"] = str(cache)
    ncpkit.set_cache_dir(cache)
    yield cache
    if old_env is None:
        os.environ.pop("NCPKIT_CACHE", None)
    else:
        os.environ["NCPKIT_CACHE"] = old_env
