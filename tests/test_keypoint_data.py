"""Point clouds from meshes, template keypoints and parts, KeypointNet, keypoint metrics."""

import json

import numpy as np
import pytest

from ncpkit import Shape, metrics
from ncpkit.datasets import (TEMPLATE_ANNOTATIONS, carry_keypoints, carry_labels,
                             farthest_template_rows, keypointnet_pairs, load_clouds,
                             load_faust_r, load_keypointnet, make_creatures, read_pcd,
                             sample_clouds, template_row_labels)
from ncpkit.datasets import loaders
from ncpkit.metrics import (cloud_geodesic_errors, keypoint_iou, keypoint_iou_curve,
                            keypoint_transfer_errors)


@pytest.fixture(scope="module")
def creatures():
    shapes, spheres = make_creatures(3, 400, random_state=0, return_sphere=True)
    return shapes, spheres


def _line(n=30, step=0.01, name="line"):
    return Shape(np.c_[np.arange(n) * step, np.zeros((n, 2))], name=name)


# ---------------------------------------------------------------------- clouds
def test_sample_clouds_seeded(creatures):
    shapes, _ = creatures
    a = sample_clouds(shapes, 64, random_state=3)
    b = sample_clouds(shapes, 64, random_state=3)
    c = sample_clouds(shapes, 64, random_state=4)
    assert np.array_equal(a.template_rows, b.template_rows)
    assert all(np.array_equal(x.vertices, y.vertices) for x, y in zip(a.shapes, b.shapes))
    assert not np.array_equal(a.template_rows, c.template_rows)


def test_sample_clouds_ground_truth_is_exact(creatures):
    shapes, spheres = creatures
    b = sample_clouds(shapes, 100, random_state=0)
    assert b.one_to_one  # creatures' template points are distinct vertices
    for cloud, mesh, verts in zip(b.shapes, b.meshes, b.mesh_vertices):
        assert cloud.faces is None and cloud.n_vertices == 100 and cloud.name == mesh.name
        assert np.array_equal(cloud.correspondence, np.arange(100))
        assert np.array_equal(cloud.vertices, mesh.vertices[verts])
        assert np.array_equal(verts, mesh.correspondence[b.template_rows])
    # cloud point i of shape 0 and of shape 2 are the same point of the parameter domain
    p0 = spheres[0][b.mesh_vertices[0]]
    p2 = spheres[2][b.mesh_vertices[2]]
    np.testing.assert_allclose(p0, p2, atol=1e-12)


def test_sample_clouds_many_to_one_tops_up():
    mesh = make_creatures(1, 300, random_state=1)[0]
    corr = np.asarray(mesh.correspondence)
    n_groups = len(corr) // 3
    g = np.arange(n_groups) * 3
    collide = []  # rows (3i, 3i+1, 3i+2): each of three shapes puts a different two together
    for a, b in ((0, 1), (1, 2), (0, 2)):
        c = corr.copy()
        c[g + b] = c[g + a]
        collide.append(Shape(mesh.vertices, mesh.faces, name=f"collide{a}{b}",
                             correspondence=c))
    n_points = n_groups + 20  # more than the conflict-free rows (one per group)
    b = sample_clouds(collide, n_points, random_state=0)
    assert not b.one_to_one and b.n_conflict_free == n_groups + len(corr) % 3
    for cloud, m, verts in zip(b.shapes, b.meshes, b.mesh_vertices):
        assert cloud.n_vertices == n_points and len(np.unique(verts)) == n_points
        # correspondence row i is the vertex standing for template_rows[i]
        np.testing.assert_array_equal(verts[cloud.correspondence],
                                      m.correspondence[b.template_rows])
        assert np.all(np.isin(verts, m.correspondence))  # only ground-truth vertices


def test_sample_clouds_include_rows_and_errors(creatures):
    shapes, _ = creatures
    b = sample_clouds(shapes, 30, random_state=0, include_rows=[5, 17])
    assert {5, 17} <= set(b.template_rows.tolist())
    n_rows = len(shapes[0].correspondence)
    with pytest.raises(ValueError, match="n_points must be in"):
        sample_clouds(shapes, n_rows + 1)
    few = Shape(shapes[0].vertices, shapes[0].faces, name="few",
                correspondence=np.zeros(n_rows, dtype=int))
    with pytest.raises(ValueError, match="'few' has only 1 distinct"):
        sample_clouds([few], 2)
    with pytest.raises(ValueError, match="no template correspondence"):
        sample_clouds([Shape(shapes[0].vertices, shapes[0].faces)], 10)


def test_cloud_geodesic_errors_on_meshes(creatures):
    shapes, _ = creatures
    b = sample_clouds(shapes[:2], 80, random_state=0)
    s, t = b.shapes
    gt = np.arange(80)
    err = cloud_geodesic_errors(gt, s, t, b.meshes[1], b.mesh_vertices[1])
    assert err.shape == (80,) and err.max() == 0.0
    wrong = np.roll(gt, 1)
    err = cloud_geodesic_errors(wrong, s, t, b.meshes[1], b.mesh_vertices[1])
    assert err.min() > 0
    pe = metrics.point_errors({(0, 1): wrong}, b.shapes, meshes=b.meshes,
                              mesh_vertices=b.mesh_vertices)
    np.testing.assert_allclose(pe[(0, 1)], err, rtol=1e-6)
    with pytest.raises(ValueError, match="both meshes and mesh_vertices"):
        metrics.point_errors({(0, 1): wrong}, b.shapes, meshes=b.meshes)
    with pytest.raises(ValueError, match="mesh vertex of each cloud point"):
        cloud_geodesic_errors(gt, s, t, b.meshes[1], b.mesh_vertices[1][:-1])


# ---------------------------------------------------------------------- templates
def test_carry_keypoints_and_labels(creatures):
    shapes, _ = creatures
    rows = farthest_template_rows(shapes[0], 6)
    assert len(set(shapes[0].correspondence[rows].tolist())) == 6
    row_labels = template_row_labels(shapes[0], rows[:3])
    assert sorted(set(row_labels.tolist())) == [0, 1, 2]
    for s in shapes:
        kp = carry_keypoints(rows, s)
        assert list(kp) == list(range(6))
        assert [kp[i] for i in range(6)] == s.correspondence[rows].tolist()
        lab = carry_labels(row_labels, s)
        assert lab.shape == (s.n_vertices,)
        np.testing.assert_array_equal(lab[s.correspondence], row_labels)
    # the seeds carry their own part on every shape
    for p, r in enumerate(rows[:3]):
        assert all(carry_labels(row_labels, s)[s.correspondence[r]] == p for s in shapes)


def test_template_input_errors(creatures):
    s = creatures[0][0]
    n_rows = len(s.correspondence)
    with pytest.raises(ValueError, match=f"keypoint 3: template row {n_rows} is out of range"):
        carry_keypoints({3: n_rows}, s)
    with pytest.raises(ValueError, match="give one label per row"):
        carry_labels(np.zeros(n_rows - 1, dtype=int), s)
    with pytest.raises(ValueError, match="non-negative integers"):
        carry_labels(-np.ones(n_rows, dtype=int), s)
    with pytest.raises(ValueError, match="no template correspondence"):
        carry_keypoints([0], Shape(s.vertices, s.faces, name="bare"))
    with pytest.raises(ValueError, match="n_rows must be in"):
        farthest_template_rows(s, 10 ** 6)


# ---------------------------------------------------------------------- metrics
def test_keypoint_iou_hand_made_cases():
    line = _line()
    assert keypoint_iou({0: 3, 1: 20}, {0: 3, 1: 20}, line) == 1.0
    assert keypoint_iou([0], [29], line, threshold=0.1) == 0.0
    assert keypoint_iou([], [5], line) == 0.0          # nothing predicted
    thr, iou = keypoint_iou_curve([[0, 10, 29]], [[1, 10]], [line],
                                  thresholds=[0.0, 0.01, 0.1])
    # at 0: only 10 matches -> (2 - 1) / (2 + 2); from 0.01: 0 matches 1, 29 stays FP
    np.testing.assert_allclose(iou, [0.25, 2 / 3, 2 / 3])
    # pooled over shapes: sums of counts, not a mean of per-shape IoUs
    _, pooled = keypoint_iou_curve([[0, 10, 29], [5]], [[1, 10], [5]], [line, line],
                                     thresholds=[0.0])
    assert pooled[0] == pytest.approx((3 - 1) / (3 + 2))
    thr, iou = keypoint_iou_curve([[3]], [[3]], [line])
    np.testing.assert_allclose(thr, np.arange(11) * 0.01)
    assert np.all(iou == 1.0)


def test_keypoint_iou_uses_graph_geodesics():
    # a U of two arms 0.05 apart, joined at x = 0.5: the arm tips are 0.05 apart in space
    # but 1.05 along the 20-NN graph (its edges are a few steps of 0.001 long)
    x = np.arange(501) * 0.001
    y = np.arange(1, 50) * 0.001
    pts = np.r_[np.c_[x, 0 * x, 0 * x], np.c_[x, 0 * x + 0.05, 0 * x],
                np.c_[0 * y + 0.5, y, 0 * y]]
    u = Shape(pts, name="U")
    assert keypoint_iou([501], [0], u, threshold=0.1) == 0.0   # graph distance 1.05
    assert keypoint_iou([100], [0], u, threshold=0.1) == 1.0   # along the arm: 0.1


def test_keypoint_metric_errors():
    line = _line(name="L")
    with pytest.raises(ValueError, match="keypoint 7 is vertex 30, but shape 'L' has 30"):
        keypoint_iou({7: 30}, {7: 0}, line)
    with pytest.raises(ValueError, match="one prediction and one ground truth per shape"):
        keypoint_iou_curve([[0]], [[0], [1]], [line])
    p2p = np.arange(30)
    with pytest.raises(ValueError, match=r"\[2\] only on 'L'"):
        keypoint_transfer_errors(p2p, {0: 1, 2: 3}, {0: 1}, line, line)
    with pytest.raises(ValueError, match=r"ids \[5\] are missing on shape 'L'"):
        keypoint_transfer_errors(p2p, {0: 1}, {0: 1}, line, line, ids=[0, 5])
    err = keypoint_transfer_errors(p2p, {0: 1, 2: 3}, {0: 1, 2: 8}, line, line)
    np.testing.assert_allclose(err, [0.0, 0.05])
    assert keypoint_transfer_errors(p2p, {0: 1, 2: 3}, {0: 4}, line, line, ids=[0]) == \
        pytest.approx(0.03)


def test_mean_iou_is_label_transfer_iou():
    assert metrics.mean_iou is metrics.label_transfer_iou
    assert metrics.mean_iou([0, 0, 1, 1], [0, 0, 1, 1]) == 1.0
    assert metrics.mean_iou([0, 1, 1, 1], [0, 0, 1, 1]) == pytest.approx((0.5 + 2 / 3) / 2)
    with pytest.raises(ValueError, match="same length"):
        metrics.mean_iou([0, 1], [0, 1, 1])


def test_keypointnet_pairs_rule():
    assert keypointnet_pairs([{1: 0, 2: 0}, {3: 0}, {2: 5, 1: 9}, {1: 0, 2: 0, 3: 0}]) == \
        [(0, 2), (2, 0)]


def test_read_pcd_errors(tmp_path):
    bad = tmp_path / "bin.pcd"
    bad.write_text("VERSION .7\nFIELDS x y z\nPOINTS 1\nDATA binary\n")
    with pytest.raises(ValueError, match="not an ASCII PCD"):
        read_pcd(bad)
    short = tmp_path / "short.pcd"
    short.write_text("FIELDS x y z rgb\nPOINTS 2\nDATA ascii\n0 0 0 1\n")
    with pytest.raises(ValueError, match="announces 2 points"):
        read_pcd(short)
    ok = tmp_path / "ok.pcd"
    ok.write_text("FIELDS x y z rgb\nPOINTS 2\nDATA ascii\n0 1 2 7\n3 4 5 7\n")
    np.testing.assert_array_equal(read_pcd(ok), [[0, 1, 2], [3, 4, 5]])


# ---------------------------------------------------------------------- real data
def test_keypointnet_airplanes(shared_data):
    b = load_keypointnet(shared_data, "airplane", split="all")
    assert len(b.shapes) == 13 and b.n_annotated == 1022 and b.n_dropped == 1009
    assert len(b.pairs) == 38  # the staged airplanes' ordered same-id-set pairs
    assert all(set(b.keypoints[s]) == set(b.keypoints[t]) for s, t in b.pairs)
    assert all(s.n_vertices == 2048 and s.faces is None for s in b.shapes)
    assert sorted(b.split_of) == ["test"] * 2 + ["train"] * 11
    records = {r["model_id"]: r for r in json.loads(
        (shared_data / "KeypointNet" / "annotations" / "airplane.json").read_text())}
    for shape, kp in zip(b.shapes, b.keypoints):
        for k in records[shape.name]["keypoints"]:
            np.testing.assert_allclose(shape.vertices[kp[k["semantic_id"]]], k["xyz"],
                                       atol=1e-6)
    _, iou = keypoint_iou_curve(b.keypoints, b.keypoints, b.shapes)
    assert np.all(iou == 1.0)
    test = load_keypointnet(shared_data, "airplane", split="test")
    assert len(test.shapes) == 2 and test.n_annotated == 205 and test.n_dropped == 203
    chair = load_keypointnet(shared_data, "chair", split="train")
    assert len(chair.shapes) == 1 and chair.n_annotated == 699 and chair.pairs == []
    with pytest.raises(ValueError, match="category must be one of"):
        load_keypointnet(shared_data, "plane")


def test_template_rows_rederive(shared_data):
    for dataset, ann in TEMPLATE_ANNOTATIONS.items():
        ref = loaders._reference_shape(dataset, shared_data / dataset)
        np.testing.assert_array_equal(farthest_template_rows(ref, len(ann.keypoint_rows)),
                                      ann.keypoint_rows)


def test_faust_r_keypoints_and_parts(shared_data):
    b = load_faust_r(shared_data, "test", keypoints=True, parts=True)
    rows = TEMPLATE_ANNOTATIONS["FAUST_r"].keypoint_rows
    for s, kp, lab in zip(b.shapes, b.keypoints, b.labels):
        assert list(kp) == list(range(20))
        assert [kp[i] for i in range(20)] == s.correspondence[list(rows)].tolist()
        assert len(set(kp.values())) == 20
        assert lab.shape == (s.n_vertices,) and set(lab.tolist()) == set(range(6))
        np.testing.assert_array_equal(lab[[kp[p] for p in range(6)]], np.arange(6))
    assert b.n_parts == 6 and len(b.row_labels) == 5000


def test_load_clouds_faust_r(shared_data):
    b = load_clouds("FAUST_r", "test", 1024, root=shared_data, keypoints=True, parts=True)
    assert b.one_to_one and len(b.shapes) == 20 and len(b.pairs) == 190
    train = load_clouds("FAUST_r", "train", 1024, root=shared_data)
    np.testing.assert_array_equal(train.template_rows, b.template_rows)
    for cloud, kp, mkp, lab, mlab, verts in zip(b.shapes, b.keypoints, b.mesh_keypoints,
                                                b.labels, b.mesh_labels, b.mesh_vertices):
        assert cloud.n_vertices == 1024
        assert [verts[kp[i]] for i in range(20)] == [mkp[i] for i in range(20)]
        np.testing.assert_array_equal(lab, mlab[verts])
    big = load_clouds("SMAL_r", "test", 2048, root=shared_data)
    assert not big.one_to_one and all(c.n_vertices == 2048 for c in big.shapes)
