"""Geodesic distances against closed forms (plane, unit sphere)."""

import numpy as np
import pytest
import trimesh

from ncpkit import Shape, ShapeError
from ncpkit.geometry import GeodesicSolver, geodesic_distances

try:
    import gdist  # noqa: F401

    HAS_GDIST = True
except ImportError:
    HAS_GDIST = False


@pytest.fixture(scope="module")
def sphere4():
    m = trimesh.creation.icosphere(subdivisions=4)
    return Shape(m.vertices, m.faces, name="sphere4")


def _great_circle(shape, src):
    v = shape.vertices / np.linalg.norm(shape.vertices, axis=1)[:, None]
    return np.arccos(np.clip(v[src] @ v.T, -1, 1))


def _plane(n=25):
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    pts = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    faces = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3),
                            np.stack([a, d, c], -1).reshape(-1, 3)])
    return Shape(pts, faces, name="plane")


METHODS = [("heat", 0.015), ("dijkstra", 0.10)]
if HAS_GDIST:
    METHODS.append(("exact", 0.002))


@pytest.mark.parametrize("method,tol", METHODS)
def test_sphere_great_circle(sphere4, method, tol):
    src = np.arange(0, sphere4.n_vertices, 211)
    d = GeodesicSolver(sphere4, method).rows(src)
    gt = _great_circle(sphere4, src)
    assert d.shape == (len(src), sphere4.n_vertices)
    far = gt > 0.1
    rel = np.abs(d - gt)[far] / gt[far]
    assert np.median(rel) < tol
    np.testing.assert_array_equal(d[np.arange(len(src)), src], 0)
    if method == "dijkstra":  # zig-zag edge paths overestimate
        assert np.median((d - gt)[far]) > 0


@pytest.mark.parametrize("method", ["heat", "dijkstra"] + (["exact"] if HAS_GDIST else []))
def test_plane_euclidean(method):
    s = _plane()
    src = np.array([0, 312, 600])  # a corner, the centre, an interior point
    d = geodesic_distances(s, src, method=method)
    gt = np.linalg.norm(s.vertices[src][:, None] - s.vertices[None], axis=2)
    far = gt > 0.2
    rel = np.abs(d - gt)[far] / gt[far]
    tol = {"heat": 0.03, "dijkstra": 0.09, "exact": 1e-9}[method]
    assert np.median(rel) < tol


@pytest.mark.skipif(not HAS_GDIST, reason="needs tvb-gdist")
def test_exact_near_is_exact_near_and_heat_far(sphere4):
    src = np.arange(0, sphere4.n_vertices, 97)
    radius = 0.1 * np.sqrt(sphere4.area)
    near = GeodesicSolver(sphere4, "exact_near").rows(src)
    exact = GeodesicSolver(sphere4, "exact").rows(src)
    heat = GeodesicSolver(sphere4, "heat").rows(src)
    inside = exact < radius * (1 - 1e-9)
    assert 0.002 < inside.mean() < 0.5  # both parts are exercised
    np.testing.assert_allclose(near[inside], exact[inside], rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(near[exact > radius * 1.01], heat[exact > radius * 1.01])
    # near the source exact_near follows the sphere where heat under-estimates
    gt = _great_circle(sphere4, src)
    close = inside & (gt > 0)
    assert np.abs(near - gt)[close].mean() < 0.5 * np.abs(heat - gt)[close].mean()
    np.testing.assert_array_equal(near[np.arange(len(src)), src], 0)


def test_exact_near_options_and_errors(sphere4):
    if HAS_GDIST:
        a = GeodesicSolver(sphere4, "exact_near").options_key()
        b = GeodesicSolver(sphere4, "exact_near", near_radius=0.2).options_key()
        assert a.startswith("exact_near-") and a != b
        # the other methods' keys (and so their disk caches) ignore near_radius
        assert (GeodesicSolver(sphere4, near_radius=0.2).options_key()
                == GeodesicSolver(sphere4).options_key())
    with pytest.raises(ValueError, match="near_radius"):
        GeodesicSolver(sphere4, "exact_near", near_radius=0.0)
    with pytest.raises((ShapeError, ImportError), match="exact_near"):
        GeodesicSolver(Shape(sphere4.vertices, None, name="cloud"), "exact_near")


def test_point_cloud_heat_on_sphere(sphere4):
    cloud = Shape(sphere4.vertices, None, name="cloud")
    src = np.array([0, 500])
    for method, tol in [("heat", 0.02), ("dijkstra", 0.05)]:
        d = GeodesicSolver(cloud, method).rows(src)
        gt = _great_circle(cloud, src)
        far = gt > 0.1
        assert np.median(np.abs(d - gt)[far] / gt[far]) < tol


@pytest.mark.parametrize("method", ["heat", "dijkstra"])
def test_matrix_symmetric_and_pairwise_consistent(method):
    m = trimesh.creation.icosphere(subdivisions=2)
    s = Shape(m.vertices, m.faces, name="s")
    solver = GeodesicSolver(s, method, chunk_size=50)
    D = solver.matrix()
    assert D.dtype == np.float32 and D.shape == (s.n_vertices,) * 2
    np.testing.assert_array_equal(D, D.T)
    np.testing.assert_array_equal(np.diag(D), 0)
    rng = np.random.default_rng(0)
    a = rng.integers(0, s.n_vertices, 300)
    b = rng.integers(0, s.n_vertices, 300)
    pw = solver.pairwise(a, b)
    rows = solver.rows(a)
    np.testing.assert_allclose(pw, rows[np.arange(300), b], rtol=1e-12)
    # few distinct targets: solved from the b side, same distances up to asymmetry
    b2 = np.repeat([3, 7], 150)
    pw2 = solver.pairwise(a, b2)
    np.testing.assert_allclose(pw2, D[a, b2], rtol=0.08, atol=1e-3)  # coarse mesh
    if method == "dijkstra":  # exactly symmetric method: exact agreement
        np.testing.assert_allclose(pw2, solver.rows(a)[np.arange(300), b2], rtol=1e-12)
    assert solver.pairwise([], []).shape == (0,)


def test_solver_errors(sphere4):
    with pytest.raises(ValueError, match="method"):
        GeodesicSolver(sphere4, "magic")
    solver = GeodesicSolver(sphere4, max_matrix_vertices=100)
    with pytest.raises(ValueError, match="max_matrix_vertices"):
        solver.matrix()
    with pytest.raises(ValueError, match="sphere4"):
        solver.rows([sphere4.n_vertices])
    with pytest.raises(ValueError, match="same length"):
        solver.pairwise([0, 1], [0])
    with pytest.raises(ValueError, match="integer"):
        solver.rows([0.5])
    cloud = Shape(sphere4.vertices, None, name="cloud")
    with pytest.raises((ShapeError, ImportError)):
        GeodesicSolver(cloud, "exact")
    assert solver.method == "heat"


# ---------------------------------------------------------------------- disk layer
from ncpkit.datasets import make_creatures  # noqa: E402
from ncpkit.geometry import GeodesicCache  # noqa: E402
from ncpkit.metrics import geodesic_errors  # noqa: E402


@pytest.fixture
def cache_dir(tmp_path):
    """A fresh cache folder for one test (the session's one is restored after)."""
    import ncpkit

    old = ncpkit.get_cache_dir()
    ncpkit.set_cache_dir(tmp_path / "cache")
    yield tmp_path / "cache"
    ncpkit.set_cache_dir(old)


@pytest.fixture(scope="module")
def creatures():
    return make_creatures(3, 400, random_state=1)


def _counting(monkeypatch):
    """Count the rows GeodesicSolver solves, in any cache."""
    calls = []
    orig = GeodesicSolver.rows

    def rows(self, sources):
        calls.append(len(np.atleast_1d(sources)))
        return orig(self, sources)

    monkeypatch.setattr(GeodesicSolver, "rows", rows)
    return calls


def _stored_rows(folder):
    return sum(len(np.load(p)) for p in folder.glob("*.src.npy"))


def test_disk_second_evaluation_reads_from_disk(cache_dir, creatures, monkeypatch):
    s, t, _ = creatures
    p2p = np.random.default_rng(0).integers(0, t.n_vertices, s.n_vertices)
    calls = _counting(monkeypatch)
    first = GeodesicCache(disk=True)
    e1 = geodesic_errors(p2p, s, t, solver=first)
    n_gt = len(np.unique(t.correspondence))
    assert sum(calls) == first.n_solves == n_gt
    folder = first.disk_path(t)
    assert folder.is_relative_to(cache_dir / "geodesics")
    assert _stored_rows(folder) == n_gt
    calls.clear()
    second = GeodesicCache(disk=True)  # a new process, in effect
    e2 = geodesic_errors(p2p, s, t, solver=second)
    assert calls == [] and second.n_solves == 0 and second.n_disk_reads == n_gt
    np.testing.assert_array_equal(e1, e2)
    # and bit-identical to the in-memory cache alone
    e3 = geodesic_errors(p2p, s, t, solver=GeodesicCache(disk=False))
    np.testing.assert_array_equal(e1, e3)


def test_disk_float32_rows_change_errors_below_1e4(cache_dir, creatures):
    s, t, _ = creatures
    p2p = np.random.default_rng(1).integers(0, t.n_vertices, s.n_vertices)
    e64 = 100 * geodesic_errors(p2p, s, t)  # float64 rows of a fresh solver
    e32 = 100 * geodesic_errors(p2p, s, t, solver=GeodesicCache(disk=True))
    np.testing.assert_allclose(e32, e64, rtol=0, atol=1e-4)


def test_disk_rows_added_incrementally(cache_dir, creatures, monkeypatch):
    _, _, t = creatures
    calls = _counting(monkeypatch)
    GeodesicCache(disk=True).rows(t, [3, 1, 2])
    c = GeodesicCache(disk=True)
    d = c.rows(t, [2, 5, 3, 9, 5])
    assert calls == [3, 2] and c.n_solves == 2 and c.n_disk_reads == 2
    assert _stored_rows(c.disk_path(t)) == 5
    calls.clear()
    again = GeodesicCache(disk=True).rows(t, [2, 5, 3, 9, 5])
    assert calls == []
    np.testing.assert_array_equal(again, d)
    np.testing.assert_array_equal(d, GeodesicCache().rows(t, [2, 5, 3, 9, 5]))


def test_disk_off_writes_nothing(tmp_path, creatures):
    import ncpkit

    s, t, _ = creatures
    old = ncpkit.get_cache_dir()
    ncpkit.set_cache_dir(tmp_path / "cache")
    try:
        GeodesicCache(disk=False).rows(t, [0, 1])  # disk layer not asked for
        assert not (tmp_path / "cache").exists()
        ncpkit.set_cache_dir(None)  # cache off
        c = GeodesicCache(disk=True)
        assert c.disk_path(t) is None
        c.rows(t, [0, 1])
        assert c.n_solves == 2
    finally:
        ncpkit.set_cache_dir(old)
    assert not (tmp_path / "cache").exists()
    assert list(tmp_path.iterdir()) == []


def test_disk_partial_files_are_ignored(cache_dir, creatures, monkeypatch):
    _, _, t = creatures
    c = GeodesicCache(disk=True)
    ref = c.rows(t, [4, 6])
    folder = c.disk_path(t)
    # a writer killed mid-way: a temporary file, and rows without their index
    (folder / ".tmp-abc.npy").write_bytes(b"\x93NUMPY half")
    np.save(folder / "deadbeef.rows.npy", np.zeros((2, t.n_vertices), np.float32))
    # an index whose rows file is truncated
    np.save(folder / "cafe.src.npy", np.array([7, 8]))
    (folder / "cafe.rows.npy").write_bytes(b"\x93NUMPY")
    calls = _counting(monkeypatch)
    c2 = GeodesicCache(disk=True)
    d = c2.rows(t, [4, 6, 7])
    assert calls == [1] and c2.n_disk_reads == 2
    np.testing.assert_array_equal(d[:2], ref)


def test_disk_write_is_atomic(cache_dir, creatures, monkeypatch):
    """A failure while writing leaves no block behind (and no temporary file)."""
    import ncpkit.geometry.geodesics as geo

    _, _, t = creatures

    def broken_save(fh, arr):
        fh.write(b"\x93NUMPY partial")
        raise OSError("disk full")

    monkeypatch.setattr(geo.np, "save", broken_save)
    c = GeodesicCache(disk=True)
    with pytest.warns(RuntimeWarning, match="cannot write"):
        d = c.rows(t, [1, 2])
    monkeypatch.undo()
    folder = c.disk_path(t)
    assert list(folder.iterdir()) == []
    c2 = GeodesicCache(disk=True)
    np.testing.assert_array_equal(c2.rows(t, [1, 2]), d)
    assert c2.n_solves == 2


def test_clear_caches_disk_removes_rows(cache_dir, creatures):
    import ncpkit

    _, _, t = creatures
    c = GeodesicCache(disk=True)
    c.rows(t, [0])
    assert (cache_dir / "geodesics").is_dir()
    ncpkit.clear_caches()
    assert (cache_dir / "geodesics").is_dir()
    ncpkit.clear_caches(disk=True)
    assert not (cache_dir / "geodesics").exists()
    c.clear()
    c.rows(t, [0])
    assert c.n_solves == 2
