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
