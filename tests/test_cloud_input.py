"""Point clouds as input: bad clouds get clear errors, and the point-cloud Laplacian
agrees with the mesh Laplacian where both exist (issue 13, tests item 6)."""

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from ncpkit import Shape
from ncpkit._errors import ShapeError
from ncpkit.estimators import DescriptorMatcher, NCPRefiner, UnsupervisedFMapMatcher
from ncpkit.geometry import compute_operators

TINY = dict(backbone="pointmlp", k=4, n_fmap=4, n_iter=1, random_state=0, n_threads=1)


def _sphere_points(n, seed=0):
    x = np.random.default_rng(seed).normal(size=(n, 3))
    return x / np.linalg.norm(x, axis=1, keepdims=True)


@pytest.mark.parametrize("n", [1, 2, 5, 10])
def test_clouds_of_a_few_points_are_refused_by_name(n):
    cloud = Shape(_sphere_points(n), name=f"tiny{n}")
    other = Shape(_sphere_points(200, seed=1), name="fine")
    match = rf"'tiny{n}'.*{n} (points|vertices)"
    with pytest.raises(ShapeError, match=match):
        UnsupervisedFMapMatcher(**TINY).fit([cloud, other])
    with pytest.raises(ShapeError, match=match):
        NCPRefiner(**TINY).fit([cloud, other], {(0, 1): np.zeros(n, dtype=int)})
    with pytest.raises(ShapeError, match=match):
        DescriptorMatcher(k=4, n_fmap=4).fit([cloud, other]).match([cloud, other], [(0, 1)])[(0, 1)]


def test_clouds_with_nan_or_duplicate_points_are_refused_by_name():
    pts = _sphere_points(100)
    bad = pts.copy()
    bad[7, 1] = np.nan
    with pytest.raises(ShapeError, match=r"'holey'.*NaN"):
        Shape(bad, name="holey")
    with pytest.raises(ShapeError, match=r"'twice'.*duplicate"):
        Shape(np.vstack([pts, pts[3:5]]), name="twice")


def test_cloud_laplacian_agrees_with_the_mesh_laplacian_on_a_dense_sphere_sampling():
    """3000 random points of the unit sphere, as a cloud and as their convex-hull mesh.

    Stated tolerance (measured: 5.7 %, mass 0.1 %): the first 15 non-zero eigenvalues of
    the cloud path lie within 8 % of the mesh path's (robust-laplacian's point-cloud
    Laplacian runs about 6 % low at this density), the total mass within 1 %, and the
    first eigenspace (l = 1, the coordinate functions) is the same (principal cosines
    above 0.99). The mesh path itself is within 1 % of the exact l(l+1).
    """
    x = _sphere_points(3000)
    f = ConvexHull(x).simplices
    normals = np.cross(x[f[:, 1]] - x[f[:, 0]], x[f[:, 2]] - x[f[:, 0]])
    inward = (normals * x[f].mean(axis=1)).sum(axis=1) < 0
    f[inward] = f[inward][:, ::-1]
    mesh = compute_operators(Shape(x, f, name="sphere mesh"), k=16)
    cloud = compute_operators(Shape(x, None, name="sphere cloud"), k=16)
    exact = np.array([l * (l + 1) for l in range(4) for _ in range(2 * l + 1)])[:16]
    assert np.abs(mesh.evals[1:] / exact[1:] - 1).max() < 0.01
    assert np.abs(cloud.evals[1:] / mesh.evals[1:] - 1).max() < 0.08
    assert cloud.mass.sum() == pytest.approx(mesh.mass.sum(), rel=0.01)
    cosines = np.linalg.svd(mesh.evecs[:, 1:4].T @ (mesh.mass[:, None] * cloud.evecs[:, 1:4]),
                            compute_uv=False)
    assert cosines.min() > 0.99
