"""Point-cloud backbones (ncpkit.nn.point_nets), the backbone parameter of the network
estimators, the spectral chamfer loss of the point-cloud stage 1."""

import pickle

import joblib
import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from sklearn.base import clone

from ncpkit.datasets import as_point_clouds, make_creatures
from ncpkit.estimators import (NCPRefiner, PairDenoiser, UnsupervisedFMapMatcher,
                               make_ncp_pipeline)
from ncpkit.nn import (BACKBONES, DGCNN, POINT_BACKBONES, POINTMLP_AUTHORS_CONFIG, PointMLP,
                       PointNet2, ResidualMLP, ShapeTensors, ball_group, build_network,
                       farthest_point_sample, interpolate_features, knn, spectral_chamfer_loss,
                       unsupervised_fmap_loss)

CLASSES = {"pointmlp": PointMLP, "dgcnn": DGCNN, "pointnet2": PointNet2,
           "residual_mlp": ResidualMLP}
# small networks, so that every test stays well under a few seconds on one core
SMALL = {"diffusionnet": {}, "pointmlp": {"embed_dim": 8, "de_dims": (32, 16, 16),
                                         "gmp_dim": 16, "head_dim": 32},
         "dgcnn": {"k": 10, "edge_channels": ((16,), (16,)), "emb_dims": 32,
                   "head_dims": (32,)},
         "pointnet2": {"sa_mlps": ((16,), (32,), (64,)), "fp_mlps": ((32,), (32,), (32,)),
                       "n_neighbors": (16, 16), "head_dim": 32},
         "residual_mlp": {}}
TINY = dict(k=20, n_fmap=10, width=16, n_blocks=2, out_channels=16, random_state=0)


@pytest.fixture(scope="module")
def clouds():
    return as_point_clouds(make_creatures(3, 300, random_state=0))


@pytest.fixture(scope="module")
def tensors(clouds):
    return ShapeTensors.from_shape(clouds[0], k=20)


def brute_knn(q, p, k):
    d = ((q[:, None, :] - p[None, :, :]) ** 2).sum(-1)
    return np.argsort(d, axis=1, kind="stable")[:, :k]


def template_map(shape_s, shape_t):
    """A dense map s -> t through the ground-truth template (nearest template point on s)."""
    cs, ct = shape_s.correspondence, shape_t.correspondence
    return ct[cKDTree(shape_s.vertices[cs]).query(shape_s.vertices)[1]]


def euclidean_error(maps, shapes, pairs):
    """Mean distance x100 between the image of each template point and its true image."""
    out = []
    for s, t in pairs:
        cs, ct = shapes[s].correspondence, shapes[t].correspondence
        X = shapes[t].vertices
        out.append(np.linalg.norm(X[maps[(s, t)][cs]] - X[ct], axis=1).mean())
    return 100 * float(np.mean(out))


# ---------------------------------------------------------------------- sampling, grouping
def test_fps_distinct_and_covers_better_than_random():
    rng = np.random.default_rng(0)
    xyz = torch.as_tensor(rng.normal(size=(2000, 3)))
    idx = farthest_point_sample(xyz, 64)
    assert idx.dtype == torch.long and idx.shape == (64,)
    assert len(set(idx.tolist())) == 64 and idx[0] == 0
    tree_pts = xyz.numpy()

    def covering_radius(sample):  # the farthest any point is from the sample
        return cKDTree(tree_pts[sample]).query(tree_pts)[0].max()

    fps_r = covering_radius(idx.numpy())
    random_r = [covering_radius(rng.choice(2000, 64, replace=False)) for _ in range(5)]
    assert fps_r < min(random_r), (fps_r, random_r)
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    assert torch.equal(farthest_point_sample(xyz, 10, g1), farthest_point_sample(xyz, 10, g2))
    assert len(set(farthest_point_sample(xyz[:50], 50).tolist())) == 50  # all of them
    for bad in (0, 2001, 2.5):
        with pytest.raises(ValueError, match="n must be an integer"):
            farthest_point_sample(xyz, bad)


@pytest.mark.parametrize("d", [3, 8])
def test_knn_matches_brute_force(d):
    rng = np.random.default_rng(d)
    p, q = rng.normal(size=(300, d)), rng.normal(size=(70, d))
    got = knn(torch.as_tensor(q), torch.as_tensor(p), 7, block=16).numpy()  # several blocks
    np.testing.assert_array_equal(got, brute_knn(q, p, 7))
    self_first = knn(torch.as_tensor(p), torch.as_tensor(p), 1).numpy()[:, 0]
    np.testing.assert_array_equal(self_first, np.arange(300))
    with pytest.raises(ValueError, match="k must be an integer in"):
        knn(torch.as_tensor(q), torch.as_tensor(p), 301)
    with pytest.raises(ValueError, match="same dimension"):
        knn(torch.as_tensor(q[:, :2]), torch.as_tensor(p), 3)


def test_ball_group_stays_in_the_ball_and_interpolation_is_exact_at_sources():
    rng = np.random.default_rng(1)
    p = torch.as_tensor(rng.uniform(size=(400, 3)))
    q = p[:20]
    idx = ball_group(q, p, 16, radius=0.15)
    d = (p[idx] - q[:, None]).norm(dim=-1)
    nearest = knn(q, p, 1)
    assert bool(((d <= 0.15) | (idx == nearest)).all())
    f = torch.as_tensor(rng.normal(size=(400, 5)))
    # the 1e-8 of the weights 1 / (d^2 + 1e-8) leaves a little of the other neighbours
    np.testing.assert_allclose(interpolate_features(q, p, f), f[:20], atol=1e-3)
    ones = torch.ones(400, 2, dtype=p.dtype)
    np.testing.assert_allclose(interpolate_features(p + 0.01, p, ones), 1.0, atol=1e-12)


# ---------------------------------------------------------------------- the networks
@pytest.mark.parametrize("backbone", BACKBONES)
def test_backbones_give_finite_per_point_features(backbone, tensors):
    net = build_network(backbone, 3, 16, width=16, n_blocks=2, random_state=0,
                        params=SMALL[backbone])
    out = net(tensors.xyz, tensors)
    assert out.shape == (tensors.n_vertices, 16) and bool(torch.isfinite(out).all())
    out.square().mean().backward()
    grads = [p.grad for p in net.parameters() if p.requires_grad]
    assert all(g is not None and bool(torch.isfinite(g).all()) for g in grads)
    assert torch.allclose(net(None, tensors), out)  # x=None means xyz input
    if backbone != "diffusionnet":
        assert isinstance(net, CLASSES[backbone])
        assert torch.allclose(net(tensors.xyz, tensors.xyz), out)  # positions alone suffice
        hks = torch.randn(tensors.n_vertices, 5)
        net5 = build_network(backbone, 5, 8, random_state=0, params=SMALL[backbone])
        assert net5(hks, tensors).shape == (tensors.n_vertices, 8)
        assert net5.forward_many([(hks, tensors), (hks[:100], tensors.xyz[:100])])[1].shape \
            == (100, 8)


@pytest.mark.parametrize("backbone", POINT_BACKBONES)
def test_point_backbones_name_bad_input(backbone, tensors):
    net = build_network(backbone, 3, 8, random_state=0, params=SMALL[backbone])
    with pytest.raises(ValueError, match=f"shape {tensors.name!r}: input features"):
        net(torch.zeros(10, 3), tensors)
    with pytest.raises(ValueError, match="positions must have shape"):
        net(None, torch.zeros(10, 2))
    with pytest.raises(ValueError, match="x=None means xyz input"):
        build_network(backbone, 4, 8, params=SMALL[backbone])(None, tensors)
    with pytest.raises(ValueError, match=f"backbone {backbone!r}"):
        build_network(backbone, params={"no_such_option": 1})
    with pytest.raises(ValueError, match="backbone must be one of"):
        build_network("pointnet")


@pytest.mark.parametrize("backbone", POINT_BACKBONES)
def test_seeded_initialisation_is_reproducible(backbone):
    before = torch.random.get_rng_state()
    a, b, c = (build_network(backbone, random_state=s, params=SMALL[backbone])
               for s in (0, 0, 1))
    assert torch.equal(torch.random.get_rng_state(), before)  # global state untouched
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert any(not torch.equal(sa[k], sc[k]) for k in sa if sa[k].is_floating_point())


def test_pointmlp_default_is_slimmer_than_the_authors_config():
    slim = sum(p.numel() for p in PointMLP().parameters())
    authors = PointMLP(**POINTMLP_AUTHORS_CONFIG)
    assert len(authors.groupers) == 4 and slim < sum(p.numel() for p in authors.parameters()) / 10
    assert "slimmer" in PointMLP.__doc__
    xyz = torch.randn(256, 3, generator=torch.Generator().manual_seed(0))
    assert authors(None, xyz).shape == (256, 128)  # 256 -> 64 -> 16 -> 4 -> 1 points
    assert PointMLP(random_state=0)(None, xyz[:12]).shape == (12, 128)  # a tiny cloud


# ---------------------------------------------------------------------- chamfer loss
def test_spectral_chamfer_loss_zero_for_identity_positive_otherwise(tensors):
    k = 10
    eye = torch.eye(k, dtype=tensors.dtype)
    args = (tensors.evecs, tensors.evecs_trans, tensors.xyz)
    assert float(spectral_chamfer_loss(eye, eye, *args)) == pytest.approx(0.0, abs=1e-6)
    rng = torch.Generator().manual_seed(0)
    C = (eye + 0.3 * torch.randn(k, k, generator=rng)).requires_grad_(True)
    loss = spectral_chamfer_loss(C, C.T, *args)
    assert float(loss.detach()) > 1e-3
    loss.backward()
    assert C.grad is not None and bool(torch.isfinite(C.grad).all()) and C.grad.abs().sum() > 0


def test_unsupervised_fmap_loss_adds_the_chamfer_term(clouds):
    ts, tt = (ShapeTensors.from_shape(c, k=20, gradients=False) for c in clouds[:2])
    g = torch.Generator().manual_seed(0)
    F_s = torch.randn(ts.n_vertices, 16, generator=g)
    F_t = torch.randn(tt.n_vertices, 16, generator=g)
    kw = dict(n_fmap=10, lam=0.0, mask="resolvent", w_orth=0.0)
    base = unsupervised_fmap_loss(F_s, F_t, ts, tt, **kw)
    with_chamfer = unsupervised_fmap_loss(F_s, F_t, ts, tt, w_chamfer=2.0, **kw)
    assert float(with_chamfer) > float(base)


# ---------------------------------------------------------------------- estimators
@pytest.mark.parametrize("backbone", BACKBONES)
def test_each_backbone_trains_in_both_stages_and_round_trips(backbone, clouds, tmp_path):
    params = SMALL[backbone] or None
    stage1 = UnsupervisedFMapMatcher(backbone=backbone, backbone_params=params, n_iter=3,
                                     lam=0, w_orth=0, w_chamfer=1.0, **TINY).fit(clouds)
    assert stage1.n_iter_ == 3 and np.isfinite(stage1.loss_curve_).all()
    feats = stage1.predict(clouds)
    assert feats[0].shape == (300, 16) and np.isfinite(feats[0]).all()
    # clone, pickle, joblib and the fitted state keep the backbone
    assert clone(stage1).get_params()["backbone"] == backbone
    again = pickle.loads(pickle.dumps(stage1))
    np.testing.assert_allclose(again.predict(clouds)[0], feats[0], atol=1e-5)
    joblib.dump(stage1, tmp_path / "m.joblib")
    np.testing.assert_allclose(joblib.load(tmp_path / "m.joblib").predict(clouds)[0],
                               feats[0], atol=1e-5)
    rebuilt = clone(stage1)
    rebuilt.set_fitted_state(stage1.get_fitted_state())
    assert type(rebuilt.network_) is type(stage1.network_)
    np.testing.assert_allclose(rebuilt.predict(clouds)[0], feats[0], atol=1e-5)

    pairs = [(0, 1), (1, 0), (1, 2), (2, 1)]
    maps = stage1.match(clouds, pairs)
    stage2 = NCPRefiner(backbone=backbone, backbone_params=params, n_iter=3, n_samples=200,
                        **TINY).fit(clouds, maps)
    assert stage2.n_iter_ == 3 and stage2.cycle_error_ is not None
    p2p = stage2.match(clouds, [(0, 2)])[(0, 2)]
    assert p2p.shape == (300,) and 0 <= p2p.min() and p2p.max() < 300


def test_fitted_state_of_another_backbone_is_refused(clouds):
    maps = {(0, 1): template_map(clouds[0], clouds[1])}
    fitted = NCPRefiner(backbone="residual_mlp", n_iter=1, check_pairs=0, **TINY)
    fitted.fit(clouds, maps)
    other = NCPRefiner(backbone="pointmlp", **TINY)
    with pytest.raises(ValueError, match="weights do not fit a NCPRefiner"):
        other.set_fitted_state(fitted.get_fitted_state())


def test_backbone_is_a_checked_shared_parameter(clouds):
    from sklearn.utils._param_validation import InvalidParameterError

    with pytest.raises(InvalidParameterError, match="'backbone' parameter"):
        UnsupervisedFMapMatcher(backbone="pointnet", **TINY).fit(clouds)
    with pytest.raises(InvalidParameterError, match="'backbone_params' parameter"):
        NCPRefiner(backbone_params=[1], **TINY).fit(clouds, {(0, 1): np.zeros(300, int)})
    pipe = make_ncp_pipeline(backbone="pointmlp", lam=0, stage1={"w_chamfer": 1.0})
    assert pipe["stage1"].backbone == pipe["stage2"].backbone == "pointmlp"
    assert pipe["stage1"].w_chamfer == 1.0 and UnsupervisedFMapMatcher().w_chamfer == 0.0
    assert PairDenoiser(backbone="dgcnn").get_params()["backbone"] == "dgcnn"


@pytest.mark.filterwarnings("ignore:PairDenoiser:RuntimeWarning")  # may keep its input
def test_pair_denoiser_with_a_point_backbone(clouds):
    noisy = template_map(clouds[0], clouds[1]).copy()
    noisy[::3] = 0
    den = PairDenoiser(backbone="pointmlp", backbone_params=SMALL["pointmlp"], n_iter=4,
                       patience=2, **{k: v for k, v in TINY.items() if k != "n_fmap"})
    out = den.fit(clouds, {(0, 1): noisy}).match(clouds)[(0, 1)]
    assert out.shape == (300,) and den.traces_[(0, 1)]["n_iter"] <= 4


def test_stage2_pointmlp_learns_exact_maps_better_than_random_features():
    shapes = as_point_clouds(make_creatures(4, 300, random_state=0))
    maps = {(s, t): template_map(shapes[s], shapes[t])
            for s in range(4) for t in range(4) if s != t}
    pairs = [(0, 1), (1, 2), (2, 3), (3, 0)]
    kw = dict(backbone="pointmlp", k=20, out_channels=32, lr=3e-3, augment=False,
              n_samples=300, check_pairs=0, random_state=0)
    untrained = NCPRefiner(n_iter=0, **kw).fit(shapes, maps)
    trained = NCPRefiner(n_iter=20, **kw).fit(shapes, maps)
    before = euclidean_error(untrained.match(shapes, pairs), shapes, pairs)
    after = euclidean_error(trained.match(shapes, pairs), shapes, pairs)
    assert after < 0.3 * before, (before, after)


def test_cli_fits_and_matches_point_clouds_with_a_point_backbone(tmp_path, capsys):
    from ncpkit.cli import main
    from ncpkit.io import load_map, load_model

    folder = tmp_path / "clouds"
    folder.mkdir()
    for i, s in enumerate(make_creatures(3, 200, random_state=2)):
        np.savetxt(folder / f"c{i}.txt", s.vertices * 2.0)  # any scale: normalised
    model = tmp_path / "m.ncp"
    assert main(["fit", str(folder), "--out", str(model), "--backbone", "pointmlp",
                 "--n-iter", "2", "--k", "40", "--threads", "1"]) == 0
    assert load_model(model).backbone == "pointmlp"
    out = tmp_path / "map.txt"
    assert main(["match", str(model), str(folder / "c0.txt"), str(folder / "c1.txt"),
                 "--out", str(out)]) == 0
    assert load_map(out).shape == (200,)


def test_point_backbones_run_on_meshes_ignoring_faces():
    meshes = make_creatures(3, 300, random_state=0)
    maps = {(s, t): template_map(meshes[s], meshes[t])
            for s in range(3) for t in range(3) if s != t}
    ncp = NCPRefiner(backbone="dgcnn", backbone_params=SMALL["dgcnn"], n_iter=2, check_pairs=0,
                     train_vertices=150, n_samples=100, **TINY).fit(meshes, maps)
    feats = ncp.predict(meshes)  # trained on ~150-vertex copies, applied at full resolution
    assert feats[0].shape == (300, 16) and np.isfinite(feats[0]).all()
    # the faces are never read: a mesh and the cloud of its vertices, placed alike, agree
    net = ncp.network_
    cloud_tensors = ShapeTensors.from_shape(as_point_clouds(meshes[0])[0], k=20,
                                            gradients=False)
    mesh_tensors = ShapeTensors.from_shape(meshes[0], k=20, gradients=False)
    with torch.no_grad():
        assert torch.allclose(net(None, cloud_tensors), net(None, mesh_tensors))
