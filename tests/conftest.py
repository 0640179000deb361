import os
from pathlib import Path

import numpy as np
import pytest

# The session's temporary cache (never the user's, never ../shared) is set up by the
# conftest.py at the repository root, which also covers the doctests in ncpkit/.
os.environ.setdefault("MPLBACKEND", "Agg")

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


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


def pytest_collection_modifyitems(config, items):
    """Every test that reads ../shared/data is ``slow`` (the quick loop is ``-m "not slow"``),
    also when a new one forgets the marker."""
    slow = pytest.mark.slow
    for item in items:
        if "shared_data" in getattr(item, "fixturenames", ()):
            item.add_marker(slow)
