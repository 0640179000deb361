import numpy as np
import pytest

from ncpkit import Shape, ShapeError
from ncpkit.datasets import (
    as_point_clouds,
    load_cat_lion,
    load_faust_r,
    load_mixed,
    load_scape_a,
    load_scape_r,
    load_shrec19,
    load_smal_r,
    load_vts_collection,
    make_creature_pair,
    make_creatures,
    read_off,
    read_vts,
)


# ---------------------------------------------------------------------- generator
@pytest.fixture(scope="module")
def creatures():
    return make_creatures(4, 600, random_state=0, return_sphere=True)


def test_generator_deterministic():
    a = make_creatures(3, 300, random_state=7)
    b = make_creatures(3, 300, random_state=np.random.RandomState(7))
    c = make_creatures(3, 300, random_state=8)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.vertices, y.vertices)
        np.testing.assert_array_equal(x.faces, y.faces)
        np.testing.assert_array_equal(x.correspondence, y.correspondence)
    assert not np.allclose(a[0].vertices, c[0].vertices)


def test_generator_counts_and_names(creatures):
    shapes, _ = creatures
    assert [s.name for s in shapes] == [f"creature_{i:03d}" for i in range(4)]
    for s in shapes:
        assert s.n_vertices == 600
        assert s.n_faces == 2 * 600 - 4  # closed genus-0 triangulation (Euler)
        assert len(s.correspondence) == 300
        assert len(np.unique(s.correspondence)) == 300
        assert abs(s.area - 1.0) < 1e-9
        # area-weighted centroid at the origin
        w = np.zeros(s.n_vertices)
        np.add.at(w, s.faces.ravel(), np.repeat(s.face_areas / 3, 3))
        np.testing.assert_allclose(w @ s.vertices, 0, atol=1e-9)


def test_generator_mesh_validity(creatures):
    shapes, _ = creatures
    for s in shapes:
        f = s.faces
        assert s.n_components == 1
        assert s.face_areas.min() > 1e-8
        # manifold and consistently oriented: every directed edge appears exactly once
        # and its reverse exists
        d = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        keys = d[:, 0] * s.n_vertices + d[:, 1]
        assert len(np.unique(keys)) == len(keys)
        rev = d[:, 1] * s.n_vertices + d[:, 0]
        assert np.isin(rev, keys).all()
        # outward: positive signed volume
        v = s.vertices[f]
        vol = np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6
        assert vol > 0


def test_generator_exact_ground_truth(creatures):
    shapes, spheres = creatures
    u0 = spheres[0][shapes[0].correspondence]
    for s, u in zip(shapes[1:], spheres[1:]):
        # template points sit at the same parameter-domain position on every shape
        np.testing.assert_allclose(u[s.correspondence], u0, atol=1e-12)
        # ... but at different vertex indices, and the connectivity differs
        assert not np.array_equal(s.correspondence, shapes[0].correspondence)
        assert not np.array_equal(np.sort(s.faces, axis=1), np.sort(shapes[0].faces, axis=1))
        np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0)


def test_generator_shapes_are_not_isometric(creatures):
    shapes, _ = creatures
    # distances between the same template points differ clearly between shapes
    k = shapes[0].correspondence[:50]
    d0 = np.linalg.norm(shapes[0].vertices[k][:, None] - shapes[0].vertices[k][None], axis=-1)
    k1 = shapes[1].correspondence[:50]
    d1 = np.linalg.norm(shapes[1].vertices[k1][:, None] - shapes[1].vertices[k1][None], axis=-1)
    assert np.abs(d0 - d1).mean() > 0.02


def test_generator_options():
    s = make_creatures(1, 200, n_limbs=0, n_template=200, random_state=0, normalize=False)[0]
    assert len(s.correspondence) == 200
    noisy = make_creatures(1, 200, noise=0.1, random_state=0)[0]
    clean = make_creatures(1, 200, noise=0.0, random_state=0)[0]
    np.testing.assert_array_equal(noisy.faces, clean.faces)
    assert not np.allclose(noisy.vertices, clean.vertices)
    a, b = make_creature_pair(300, random_state=3)
    assert a.n_vertices == b.n_vertices == 300 and a.name != b.name
    pc = as_point_clouds([a, b])
    assert not pc[0].is_mesh and np.array_equal(pc[0].correspondence, a.correspondence)
    for bad in (dict(n_shapes=0), dict(n_vertices=10), dict(n_limbs=9),
                dict(noise=-1.0), dict(n_template=10_000), dict(n_shapes=1.5)):
        with pytest.raises(ValueError):
            make_creatures(**{"n_shapes": 1, "n_vertices": 100, **bad})


# ---------------------------------------------------------------------- file readers
def _write_tet(path):
    path.write_text("OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n"
                    "3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n")


def test_read_off_and_vts(tmp_path):
    _write_tet(tmp_path / "a.off")
    s = read_off(tmp_path / "a.off")
    assert s.name == "a" and s.n_vertices == 4 and s.n_faces == 4
    (tmp_path / "a.vts").write_text("1\n4\n2\n")
    np.testing.assert_array_equal(read_vts(tmp_path / "a.vts", 4), [0, 3, 1])
    b = load_vts_collection([tmp_path / "a.off"] * 2, [tmp_path / "a.vts"] * 2)
    assert b.pairs == [(0, 1)] and abs(b.shapes[0].area - 1) < 1e-12
    np.testing.assert_array_equal(b.shapes[1].correspondence, [0, 3, 1])


def test_malformed_files_name_the_path(tmp_path):
    _write_tet(tmp_path / "a.off")
    with pytest.raises(FileNotFoundError, match="missing.vts"):
        read_vts(tmp_path / "missing.vts")
    (tmp_path / "big.vts").write_text("1\n5\n")
    with pytest.raises(ValueError, match="big.vts"):
        read_vts(tmp_path / "big.vts", 4)
    (tmp_path / "zero.vts").write_text("0\n1\n")
    with pytest.raises(ValueError, match="zero.vts"):
        read_vts(tmp_path / "zero.vts", 4)
    (tmp_path / "text.vts").write_text("1\nabc\n")
    with pytest.raises(ValueError, match="text.vts"):
        read_vts(tmp_path / "text.vts")
    (tmp_path / "bad.off").write_text("OFF\n4 4 0\n0 0 0\n1 0 0\n")
    with pytest.raises(ShapeError, match="bad.off"):
        read_off(tmp_path / "bad.off")
    (tmp_path / "range.off").write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")
    with pytest.raises(ShapeError, match="range.off"):
        read_off(tmp_path / "range.off")
    (tmp_path / "b.vts").write_text("1\n2\n")
    (tmp_path / "c.vts").write_text("1\n2\n3\n")
    with pytest.raises(ValueError, match="c.vts"):
        load_vts_collection([tmp_path / "a.off"] * 2, [tmp_path / "b.vts", tmp_path / "c.vts"])
    with pytest.raises(FileNotFoundError, match="FAUST_r"):
        load_faust_r(tmp_path)
    with pytest.raises(ValueError, match="split"):
        load_faust_r(tmp_path, split="val")


# ---------------------------------------------------------------------- shared data
@pytest.mark.slow
def test_faust_r(shared_data):
    b = load_faust_r(shared_data, split="test", symmetry=True)
    assert len(b.shapes) == 20 and len(b.pairs) == 190
    assert b.shapes[0].name == "tr_reg_080"
    assert all(len(s.correspondence) == 5000 for s in b.shapes)
    assert all(4996 <= s.n_vertices <= 5004 for s in b.shapes)
    assert all(abs(s.area - 1) < 1e-9 for s in b.shapes)
    assert len(b.symmetric_correspondence) == 20
    np.testing.assert_array_equal(b.subjects, np.repeat([8, 9], 10))
    # same folder when given the dataset itself; 1-based on disk, 0-based in memory
    raw = np.loadtxt(shared_data / "FAUST_r/vtx_5k/corres/tr_reg_080.vts", dtype=int)
    one = load_faust_r(shared_data / "FAUST_r", split="test", normalize=False)
    np.testing.assert_array_equal(one.shapes[0].correspondence, raw - 1)


@pytest.mark.slow
def test_smal_scape_shrec_catlion(shared_data):
    tr, te = load_smal_r(shared_data, "train"), load_smal_r(shared_data, "test")
    assert (len(tr.shapes), len(te.shapes)) == (32, 17)
    assert all(len(s.correspondence) == 3889 for s in tr.shapes + te.shapes)
    sc = load_scape_a(shared_data)
    assert len(sc.shapes) == 20 and len(sc.pairs) == 190
    assert all(len(s.correspondence) == 12500 for s in sc.shapes)
    # frame="faust": up (the longest extent) moves from x to y, by a proper rotation
    sf = load_scape_a(shared_data, frame="faust")
    np.testing.assert_array_equal(sf.shapes[0].vertices, sc.shapes[0].vertices[:, [2, 0, 1]])
    ext = np.array([np.ptp(s.vertices, axis=0) for s in sf.shapes]).mean(0)
    assert ext.argmax() == 1
    with pytest.raises(ValueError, match="frame"):
        load_scape_a(shared_data, frame="up")
    sh = load_shrec19(shared_data)
    assert len(sh.shapes) == 19 and len(sh.pairs) == 91 and len(sh.gt_maps) == 91
    assert all(len(s.correspondence) == 6890 for s in sh.shapes)
    (i, j), gt = next(iter(sh.gt_maps.items()))
    assert len(gt) == sh.shapes[i].n_vertices and gt.max() < sh.shapes[j].n_vertices
    cl = load_cat_lion(shared_data)
    cat, lion = cl.shapes
    assert (cat.n_vertices, lion.n_vertices) == (7207, 5000)
    np.testing.assert_array_equal(cl.gt_maps[(1, 0)][cl.landmarks[:, 1]], cl.landmarks[:, 0])


@pytest.mark.slow
def test_scape_r_and_mixed(shared_data):
    sr = load_scape_r(shared_data, "test")
    assert len(sr.shapes) == 20 and sr.shapes[0].name == "mesh052"
    assert all(len(s.correspondence) == 12500 for s in sr.shapes)
    b = load_mixed(shared_data, "train", n_per_dataset=4, turn=0.5, random_state=3)
    assert len(b.shapes) == 12 and b.source == ["FAUST_r"] * 4 + ["SCAPE_r"] * 4 + ["SMAL_r"] * 4
    # pairs within one dataset only; every shape keeps its own ground truth
    assert len(b.pairs) == 3 * 6 and all(b.source[i] == b.source[j] for i, j in b.pairs)
    assert [len(s.correspondence) for s in b.shapes] == [5000] * 4 + [12500] * 4 + [3889] * 4
    # turned shapes differ from their loaded copies by exactly the recorded angle about y
    from ncpkit.geometry.alignment import estimate_axis_rotation

    plain = load_mixed(shared_data, "train", n_per_dataset=4, turn=0.0, random_state=3)
    assert plain.names == b.names and not plain.angles.any() and b.angles.any()
    for s, t, a in zip(plain.shapes, b.shapes, b.angles):
        theta = estimate_axis_rotation(s.vertices, t.vertices)
        assert abs(np.angle(np.exp(1j * (theta - a)))) < 1e-6
        np.testing.assert_array_equal(s.correspondence, t.correspondence)
    again = load_mixed(shared_data, "train", n_per_dataset=4, turn=0.5, random_state=3)
    np.testing.assert_array_equal(again.angles, b.angles)
    with pytest.raises(ValueError, match="datasets"):
        load_mixed(shared_data, datasets=("KITTI",))
    with pytest.raises(ValueError, match="turn"):
        load_mixed(shared_data, turn=2.0)
