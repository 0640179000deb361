import pickle
import warnings

import numpy as np
import pytest

from ncpkit import Shape, ShapeError, ShapeWarning, load_shape
from ncpkit.shape import shape_problems

from conftest import icosphere


def test_arrays_are_copied_and_read_only():
    v, f = icosphere(1)
    v0, f0 = v.copy(), f.copy()
    s = Shape(v, f, name="ico")
    v[0] = 99.0
    f[0] = 0
    assert np.array_equal(s.vertices, v0) and np.array_equal(s.faces, f0)
    with pytest.raises(ValueError):
        s.vertices[0, 0] = 1.0
    n = s.normalized()
    assert np.array_equal(s.vertices, v0), "normalized() must not touch the original"
    assert n is not s


def test_repr_and_basic_facts(sphere):
    assert repr(sphere) == f"Shape('sphere', mesh, {sphere.n_vertices} vertices, {sphere.n_faces} faces)"
    assert sphere.is_mesh and sphere.n_components == 1
    # icosphere area approaches 4 pi from below
    assert 0.97 * 4 * np.pi < sphere.area < 4 * np.pi
    assert len(sphere.edges) == sphere.n_vertices + sphere.n_faces - 2  # Euler, genus 0


@pytest.mark.parametrize("kwargs, match", [
    (dict(vertices=np.zeros((0, 3))), "empty"),
    (dict(vertices=np.zeros((4, 2))), r"\(n, 3\)"),
    (dict(faces=[[0, 1, 2, 3]]), "triangles"),
    (dict(faces=[[0, 1, 7]]), "out of range"),
    (dict(faces=[[0, 1, 1], [0, 1, 2]]), "repeat a vertex"),
])
def test_bad_arrays_name_the_shape(kwargs, match):
    base = dict(vertices=[[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]],
                faces=[[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])
    base.update(kwargs)
    with pytest.raises(ShapeError, match=match) as info:
        Shape(base["vertices"], base["faces"], name="bad-one")
    assert "bad-one" in str(info.value)


def test_nan_and_degenerate_faces():
    v, f = icosphere(1)
    v = v.copy()
    v[3] = np.nan
    with pytest.raises(ShapeError, match="NaN"):
        Shape(v, f, name="nan")
    v, f = icosphere(1)
    v = np.vstack([v, v[f[0, 0]] * 1.0])  # a vertex duplicated in place
    f2 = np.vstack([f, [[f[0, 0], len(v) - 1, f[0, 1]]]])
    with pytest.raises(ShapeError, match="degenerate"):
        Shape(v, f2, name="degen")


def test_unreferenced_vertices_error_or_drop():
    v, f = icosphere(1)
    v = np.vstack([v, [[5.0, 5.0, 5.0]]])
    corr = np.array([0, 3, 5])
    with pytest.raises(ShapeError, match="unreferenced='drop'"):
        Shape(v, f, name="extra")
    s = Shape(v, f, name="extra", unreferenced="drop", correspondence=corr)
    assert s.n_vertices == len(v) - 1
    assert np.array_equal(s.correspondence, corr)  # the extra vertex was last
    kept = Shape(v, f, unreferenced="keep")
    assert kept.n_vertices == len(v)


def test_point_cloud_duplicates_and_mass_normalisation():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(300, 3))
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    with pytest.raises(ShapeError, match="duplicate"):
        Shape(np.vstack([pts, pts[:2]]), name="dups")
    pc = Shape(pts, name="cloud")
    assert not pc.is_mesh and "point cloud" in repr(pc)
    with pytest.raises(ShapeError, match="scale='mass'"):
        pc.normalized(scale="area")
    n = pc.normalized(scale="mass")
    assert n.area == pytest.approx(1.0, rel=1e-6)


def test_normalisation_inverse_and_unit_area(sphere):
    moved = sphere.with_vertices(sphere.vertices * 3.0 + [1.0, -2.0, 0.5])
    n = moved.normalized()
    assert n.area == pytest.approx(1.0, rel=1e-9)
    np.testing.assert_allclose(n.normalization.inverse(n.vertices), moved.vertices, atol=1e-12)
    np.testing.assert_allclose(n.vertices.mean(axis=0), 0.0, atol=1e-3)
    nn = n.normalized()  # idempotent, and the record composes
    np.testing.assert_allclose(nn.normalization.inverse(nn.vertices), moved.vertices, atol=1e-12)


def test_components_warning():
    v, f = icosphere(1)
    v2 = np.vstack([v, v + 5.0])
    f2 = np.vstack([f, f + len(v)])
    with pytest.warns(ShapeWarning, match="2 connected components"):
        s = Shape(v2, f2, name="two")
    assert s.n_components == 2


def test_files_round_trip_and_errors(tmp_path, sphere):
    for ext in ("off", "ply", "obj", "stl"):
        path = tmp_path / f"s.{ext}"
        sphere.save(path)
        back = load_shape(path)
        assert back.name == "s"
        assert back.n_faces == sphere.n_faces and back.n_components == 1
        if ext != "stl":  # stl stores a triangle soup: vertices come back welded, reordered
            np.testing.assert_allclose(back.vertices, sphere.vertices, atol=1e-5)
        else:
            assert back.n_vertices == sphere.n_vertices
    with pytest.raises(FileExistsError):
        sphere.save(tmp_path / "s.off")
    with pytest.raises(FileNotFoundError, match="nope.off"):
        load_shape(tmp_path / "nope.off")
    bad = tmp_path / "bad.off"
    bad.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 9\n")
    with pytest.raises(ShapeError, match="bad.off"):
        load_shape(bad)


def test_hash_equality_and_pickle(sphere):
    other = Shape(sphere.vertices, sphere.faces, name="other-name")
    assert other == sphere and other.content_hash() == sphere.content_hash()
    moved = sphere.with_vertices(sphere.vertices + 1e-9)
    assert moved.content_hash() != sphere.content_hash()
    back = pickle.loads(pickle.dumps(sphere))
    assert back == sphere and not back.vertices.flags.writeable


def test_shape_problems_lists_everything():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 2, 2.0]])
    probs = shape_problems(v, np.array([[0, 1, 2]]))
    assert any("unreferenced" in p for p in probs)
    assert shape_problems(v, np.array([[0, 1, 2], [0, 2, 3], [0, 1, 3], [1, 2, 3]])) == []
