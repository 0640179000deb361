import os
from pathlib import Path

import numpy as np
import pytest

# Tests never write into the user's cache: one temporary cache per session.
os.environ.setdefault("MPLBACKEND", "Agg")

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session", autouse=True)
def _tmp_cache(tmp_path_factory):
    import ncpkit

    ncpkit.set_cache_dir(tmp_path_factory.mktemp("ncpkit-cache"))
    yield


@pytest.fixture(scope="session")
def shared_data():
    """Path to ../shared/data, or skip when it is absent (a user's machine)."""
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data is not available")
    return SHARED_DATA


def icosphere(subdivisions=3, radius=1.0):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices), np.asarray(m.faces)


@pytest.fixture
def sphere():
    from ncpkit import Shape

    v, f = icosphere(3)
    return Shape(v, f, name="sphere")
