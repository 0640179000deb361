"""Decimation and subsampling: validity, vertex budget, maps to and from the original."""

import numpy as np
import pytest
import trimesh

from ncpkit import Shape
from ncpkit.shape import shape_problems
from ncpkit.geometry import laplacian_and_mass
from ncpkit.geometry.simplify import farthest_point_sampling, simplify


@pytest.fixture(scope="module")
def sphere5():
    m = trimesh.creation.icosphere(subdivisions=4)  # 2562 vertices
    v = np.asarray(m.vertices) * [1.0, 0.8, 1.3]
    return Shape(v, m.faces, name="ellipsoid", correspondence=np.arange(0, 2562, 7))


def test_mesh_decimation(sphere5):
    small, to_orig, from_orig = simplify(sphere5, 600, return_from_original=True)
    assert abs(small.n_vertices - 600) <= 0.05 * 600
    assert small.name == "ellipsoid" and small.is_mesh
    assert shape_problems(small.vertices, small.faces) == []
    assert small.n_components == 1
    assert to_orig.shape == (small.n_vertices,) and from_orig.shape == (sphere5.n_vertices,)
    assert to_orig.min() >= 0 and to_orig.max() < sphere5.n_vertices
    assert from_orig.min() >= 0 and from_orig.max() < small.n_vertices
    # nearest vertices: brute-force check on the maps
    d = np.linalg.norm(small.vertices[:, None] - sphere5.vertices[None], axis=2)
    np.testing.assert_array_equal(to_orig, d.argmin(axis=1))
    np.testing.assert_array_equal(from_orig, d.argmin(axis=0))
    # the coarse copy is close to the surface and keeps the area
    assert d.min(axis=1).max() < 0.1  # original edges are ~0.08 long
    assert small.area == pytest.approx(sphere5.area, rel=0.02)
    # ground truth follows the nearest simplified vertex
    np.testing.assert_array_equal(small.correspondence, from_orig[sphere5.correspondence])
    # usable for spectra (no zero-mass vertices)
    assert np.all(laplacian_and_mass(small)[1] > 0)


def test_point_cloud_fps(sphere5):
    cloud = Shape(sphere5.vertices, None, name="cloud")
    small, to_orig = simplify(cloud, 300, random_state=0)
    assert small.n_vertices == 300 and not small.is_mesh
    np.testing.assert_array_equal(small.vertices, cloud.vertices[to_orig])
    again, to2 = simplify(cloud, 300, random_state=0)
    np.testing.assert_array_equal(to_orig, to2)
    # farthest point sampling covers the shape: every point is near a sample
    d = np.linalg.norm(cloud.vertices[:, None] - small.vertices[None], axis=2).min(axis=1)
    assert d.max() < 0.2
    # and spreads better than a random subset of the same size
    rnd = np.random.default_rng(0).choice(cloud.n_vertices, 300, replace=False)
    d_rnd = np.linalg.norm(cloud.vertices[:, None] - cloud.vertices[rnd][None],
                           axis=2).min(axis=1)
    assert d.max() < d_rnd.max()


def test_fps_first_sample_and_errors():
    pts = np.array([[0, 0, 0], [1, 0, 0], [10, 0, 0], [5, 0, 0.0]])
    idx = farthest_point_sampling(pts, 3, random_state=np.random.default_rng(1))
    assert len(set(idx)) == 3
    with pytest.raises(ValueError):
        farthest_point_sampling(pts, 5)


def test_no_op_and_bad_target(sphere5):
    same, ident = simplify(sphere5, 10 ** 6)
    assert same == sphere5
    np.testing.assert_array_equal(ident, np.arange(sphere5.n_vertices))
    with pytest.raises(ValueError, match="ellipsoid"):
        simplify(sphere5, 2)
