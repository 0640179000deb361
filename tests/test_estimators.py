"""Stage 1 / stage 2 estimators: the NCP effect, the scikit-learn contract, persistence."""

import pickle
import subprocess
import sys

import joblib
import numpy as np
import pytest
from scipy.spatial import cKDTree
from sklearn.base import clone
from sklearn.frozen import FrozenEstimator
from sklearn.model_selection import GridSearchCV, KFold
from sklearn.pipeline import Pipeline, make_pipeline
from sklearn.utils._param_validation import InvalidParameterError

from ncpkit.datasets import make_creatures
from ncpkit.estimators import (NCPRefiner, UnsupervisedFMapMatcher, ZoomOutRefiner,
                               iterated_projections, projection_params)
from ncpkit.fmaps import zoomout_refine
from ncpkit.metrics import evaluate_maps

TINY = dict(k=30, width=32, n_blocks=2, out_channels=32, random_state=0)


@pytest.fixture(scope="module")
def creatures():
    return make_creatures(6, 400, random_state=0)


def template_map(shape_s, shape_t):
    """A dense map s -> t through the ground-truth template (nearest template point on s)."""
    cs, ct = shape_s.correspondence, shape_t.correspondence
    nearest = cKDTree(shape_s.vertices[cs]).query(shape_s.vertices)[1]
    return ct[nearest]


def noisy_maps(shapes, fraction, seed=0):
    rng = np.random.default_rng(seed)
    maps = {}
    for s in range(len(shapes)):
        for t in range(len(shapes)):
            if s == t:
                continue
            p2p = template_map(shapes[s], shapes[t]).copy()
            bad = rng.random(len(p2p)) < fraction
            p2p[bad] = rng.integers(0, shapes[t].n_vertices, bad.sum())
            maps[(s, t)] = p2p
    return maps


def test_ncp_effect_stage2_beats_its_noisy_input(creatures):
    maps = noisy_maps(creatures, fraction=0.3)
    from ncpkit.maps import PairMaps

    input_error = evaluate_maps(PairMaps.from_dict(creatures, maps), creatures)
    ncp = NCPRefiner(n_iter=50, lr=3e-3, augment=False, n_samples=400, **TINY)
    ncp.fit(creatures, maps)
    output_error = evaluate_maps(ncp.match(creatures), creatures)
    assert output_error < 0.8 * input_error, (input_error, output_error)
    assert ncp.n_iter_ == 50 and len(ncp.loss_curve_) == 50
    assert ncp.loss_curve_[-1] < ncp.loss_curve_[0]


def test_zoomout_sampling_reaches_the_maps(creatures):
    """``zoomout_sampling`` is passed to ZoomOut: with few samples "source" gives other
    maps than "both", without refitting."""
    maps = noisy_maps(creatures[:3], 0.2)
    ncp = NCPRefiner(n_iter=3, zoomout=20, zoomout_init=10, zoomout_subsample=60,
                     **TINY).fit(creatures[:3], maps)
    both = ncp.match(creatures[:3], [(0, 1)])[(0, 1)]
    ncp.set_params(zoomout_sampling="source")
    source = ncp.match(creatures[:3], [(0, 1)])[(0, 1)]
    assert not np.array_equal(both, source)
    with pytest.raises(ValueError, match="zoomout_sampling"):
        NCPRefiner(zoomout_sampling="dense", **TINY).fit(creatures[:3], maps)


def test_zoomout_final_iter_reaches_the_maps(creatures):
    """``zoomout_final_iter`` iterates the projection at ``zoomout``: other maps, a
    validated parameter, kept by ``clone``."""
    maps = noisy_maps(creatures[:3], 0.4)
    ncp = NCPRefiner(n_iter=3, zoomout=20, zoomout_init=20, zoomout_subsample=None,
                     **TINY).fit(creatures[:3], maps)
    once = ncp.match(creatures[:3], [(0, 1)])[(0, 1)]
    ncp.set_params(zoomout_final_iter=3)
    four = ncp.match(creatures[:3], [(0, 1)])[(0, 1)]
    assert not np.array_equal(once, four)
    assert clone(ncp).get_params()["zoomout_final_iter"] == 3
    with pytest.raises(ValueError, match="zoomout_final_iter"):
        NCPRefiner(zoomout_final_iter=-1, **TINY).fit(creatures[:3], maps)
    refiner = ZoomOutRefiner(k_init=20, k_final=20, k=30, n_final_iter=3).fit(creatures[:3])
    np.testing.assert_array_equal(refiner.refine(creatures[0], creatures[1], maps[(0, 1)]),
                                  zoomout_refine(creatures[0], creatures[1], maps[(0, 1)],
                                                 k_init=20, k_final=20, k=30,
                                                 n_final_iter=3))
    with pytest.raises(ValueError, match="n_final_iter"):
        ZoomOutRefiner(n_final_iter=-2).fit(creatures[:3])
    # both directions together: other maps, the function's
    ncp.set_params(zoomout_bijective=True)
    assert not np.array_equal(ncp.match(creatures[:3], [(0, 1)])[(0, 1)], four)
    refiner.set_params(bijective=True)
    np.testing.assert_array_equal(refiner.refine(creatures[0], creatures[1], maps[(0, 1)]),
                                  zoomout_refine(creatures[0], creatures[1], maps[(0, 1)],
                                                 k_init=20, k_final=20, k=30,
                                                 n_final_iter=3, bijective=True))
    with pytest.raises(ValueError, match="zoomout_sampling='source'"):
        ncp.set_params(zoomout_subsample=60, zoomout_sampling="source").fit(creatures[:3],
                                                                             maps)
    # a schedule of sizes: the refiner's and the network matcher's are the function's
    ncp.set_params(zoomout_subsample=None, zoomout_sampling="both")
    direct = zoomout_refine(creatures[0], creatures[1], maps[(0, 1)], sizes=[20, 20, 30],
                            k=30, bijective=True)
    refiner = iterated_projections([20, 30], [2, 1], bijective=True).fit(creatures[:3])
    np.testing.assert_array_equal(refiner.refine(creatures[0], creatures[1], maps[(0, 1)]),
                                  direct)
    assert clone(refiner).get_params()["sizes"] == [20, 20, 30]
    ncp.set_params(**projection_params([20, 30], [2, 1], bijective=True))
    assert ncp.get_params()["zoomout"] == [20, 20, 30]
    assert not np.array_equal(ncp.match(creatures[:3], [(0, 1)])[(0, 1)], four)
    for bad in ([20, 0], []):
        with pytest.raises(ValueError, match="zoomout"):
            clone(ncp).set_params(zoomout=bad).fit(creatures[:3], maps)
        with pytest.raises(ValueError, match="sizes"):
            ZoomOutRefiner(sizes=bad).fit(creatures[:3])
    with pytest.raises(ValueError, match="largest of sizes"):
        ZoomOutRefiner(sizes=[20, 40], k=30).fit(creatures[:3])
    with pytest.raises(ValueError, match="same length"):
        iterated_projections([20, 30], [2])
    with pytest.raises(ValueError, match="both as ints or both as sequences"):
        projection_params([20, 30], 2)
    # a refinement larger than the network's k computes its own eigenpairs
    ncp.set_params(zoomout=40, zoomout_init=40, zoomout_sampling="both",
                   zoomout_subsample=None, zoomout_final_iter=3,
                   zoomout_bijective=True).fit(creatures[:3], maps)
    assert ncp.match(creatures[:3], [(0, 1)])[(0, 1)].shape == (creatures[0].n_vertices,)


def test_fit_predict_reads_like_the_docs(creatures):
    maps = noisy_maps(creatures[:3], 0.2)
    feats = NCPRefiner(n_iter=3, **TINY).fit(creatures[:3], maps).predict(creatures[3:])
    assert [f.shape for f in feats] == [(s.n_vertices, 32) for s in creatures[3:]]


def test_pipeline_stage1_then_stage2_and_repeat(creatures):
    pipe = Pipeline([("stage1", UnsupervisedFMapMatcher(n_iter=5, n_fmap=20, **TINY)),
                     ("stage2", NCPRefiner(n_iter=5, **TINY)),
                     ("again", NCPRefiner(n_iter=5, **TINY))])  # "repeat stage 2"
    pipe.fit(creatures[:4])
    out = pipe.transform(creatures[4:])
    p2p = out.maps[(0, 1)]
    assert p2p.shape == (creatures[4].n_vertices,) and p2p.max() < creatures[5].n_vertices
    assert pipe[-1].n_train_pairs_ == 12


def test_pipeline_stage2_learns_from_refined_maps(creatures):
    """A map refiner between the stages: stage 2 learns from the projected stage-1 maps
    (a label-free refinement of the supervision, ``ncp_meshes.py --supervision-projections``)."""
    projections = dict(k_init=20, k_final=20, k=30, n_final_iter=1, bijective=True)
    pipe = Pipeline([("stage1", UnsupervisedFMapMatcher(n_iter=5, n_fmap=20, **TINY)),
                     ("refine", ZoomOutRefiner(**projections)),
                     ("stage2", NCPRefiner(n_iter=5, **TINY))])
    pipe.fit(creatures[:4])
    raw = pipe["stage1"].transform(creatures[:4])
    given = pipe[:2].transform(creatures[:4])
    np.testing.assert_array_equal(given.maps[(0, 1)],
                                  zoomout_refine(given[0], given[1], raw.maps[(0, 1)],
                                                 **projections))
    unrefined = NCPRefiner(n_iter=5, **TINY).fit(raw)
    assert pipe["stage2"].supervision_cycle_error_ != unrefined.supervision_cycle_error_


def test_test_time_ncp_fits_a_fresh_stage_2_on_new_shapes_maps(creatures):
    """Test-time NCP (doc/estimators.md): a fitted pipeline, frozen, gives the maps of new
    shapes; a fresh NCPRefiner after it learns from those maps, on those shapes only."""
    trained = Pipeline([("stage1", UnsupervisedFMapMatcher(n_iter=5, n_fmap=20, **TINY)),
                        ("stage2", NCPRefiner(n_iter=5, **TINY))]).fit(creatures[:3])
    before = trained.transform(creatures[3:]).maps
    adapted = make_pipeline(FrozenEstimator(trained), NCPRefiner(n_iter=5, **TINY))
    adapted.fit(creatures[3:])
    after = adapted[-1].match(creatures[3:])
    assert adapted[-1].n_train_pairs_ == 6  # the ordered pairs of the three new shapes
    assert set(adapted[-1].train_pairs_) == set(before)
    assert after[(0, 1)].shape == before[(0, 1)].shape
    assert not np.array_equal(after[(0, 1)], before[(0, 1)])
    # the frozen pipeline was not refitted
    np.testing.assert_array_equal(trained.transform(creatures[3:]).maps[(0, 1)],
                                  before[(0, 1)])


@pytest.mark.parametrize("n_threads", [1, 2])
def test_reproducible_with_random_state(creatures, n_threads):
    # Noisy maps send many vertices to one: on two threads the backward pass of a plain
    # gather added their gradients in a changing order (`ncpkit demo` ended 1.75-1.89),
    # once the gathered block passed torch's grain size (400 x 128 floats does).
    maps = noisy_maps(creatures[:3], 0.2)
    tiny = {**TINY, "out_channels": 128, "n_threads": n_threads}
    a = NCPRefiner(n_iter=4, **tiny).fit(creatures[:3], maps).predict(creatures[3:4])[0]
    b = NCPRefiner(n_iter=4, **tiny).fit(creatures[:3], maps).predict(creatures[3:4])[0]
    np.testing.assert_array_equal(a, b)
    c = NCPRefiner(n_iter=4, **{**tiny, "random_state": 1}).fit(
        creatures[:3], maps).predict(creatures[3:4])[0]
    assert not np.allclose(a, c)


def test_warm_start_continues_training(creatures):
    import torch

    maps = noisy_maps(creatures[:3], 0.2)
    est = NCPRefiner(n_iter=3, warm_start=True, **TINY).fit(creatures[:3], maps)
    first = [p.detach().clone() for p in est.network_.parameters()]
    net = est.network_
    est.fit(creatures[:3], maps)
    assert est.network_ is net  # the same network, trained further
    assert any(not torch.allclose(a, b) for a, b in zip(first, est.network_.parameters()))
    cold = NCPRefiner(n_iter=3, **TINY).fit(creatures[:3], maps)
    assert clone(cold).fit(creatures[:3], maps).network_ is not cold.network_


def test_stage1_warm_start_continues_training(creatures):
    import torch

    est = UnsupervisedFMapMatcher(n_iter=2, n_fmap=10, warm_start=True, **TINY)
    net = est.fit(creatures[:3]).network_
    first = [p.detach().clone() for p in net.parameters()]
    assert est.fit(creatures[:3]).network_ is net
    assert any(not torch.allclose(a, b) for a, b in zip(first, net.parameters()))
    est.set_params(warm_start=False)
    assert est.fit(creatures[:3]).network_ is not net


def test_clone_params_and_grid_search(creatures):
    est = NCPRefiner(n_iter=2, **TINY)
    assert clone(est).get_params() == est.get_params()
    est.set_params(lr=0.01)
    assert est.lr == 0.01
    pipe = Pipeline([("stage1", UnsupervisedFMapMatcher(n_iter=2, n_fmap=10, **TINY)),
                     ("stage2", NCPRefiner(n_iter=2, **TINY))])
    grid = GridSearchCV(pipe, {"stage2__loss": ["lie", "nce"]}, cv=KFold(2), error_score="raise")
    grid.fit(creatures)
    assert set(grid.cv_results_["param_stage2__loss"]) == {"lie", "nce"}
    assert np.all(np.isfinite(grid.cv_results_["mean_test_score"]))
    assert grid.best_score_ <= 0  # minus a geodesic error


def test_pickle_joblib_and_fresh_process(creatures, tmp_path):
    maps = noisy_maps(creatures[:3], 0.2)
    est = NCPRefiner(n_iter=3, **TINY).fit(creatures[:3], maps)
    ref = est.predict(creatures[3:4])[0]
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(est)).predict(creatures[3:4])[0], ref)
    path = tmp_path / "est.joblib"
    joblib.dump(est, path)
    np.save(tmp_path / "ref.npy", ref)
    code = (
        "import joblib, numpy as np\n"
        "from ncpkit.datasets import make_creatures\n"
        f"est = joblib.load({str(path)!r})\n"
        "shape = make_creatures(6, 400, random_state=0)[3]\n"
        f"ref = np.load({str(tmp_path / 'ref.npy')!r})\n"
        "np.testing.assert_allclose(est.predict([shape])[0], ref, rtol=0, atol=1e-6)\n"
        "print('same')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and "same" in out.stdout, out.stderr


def test_lr_schedule_changes_training_and_round_trips(creatures, tmp_path):
    from ncpkit.io import load_model, save_model

    maps = noisy_maps(creatures[:3], 0.2)
    kw = dict(n_iter=6, lr=3e-3, augment=False, n_samples=200, **TINY)
    const = NCPRefiner(**kw).fit(creatures[:3], maps)
    cos = NCPRefiner(lr_schedule="cosine", **kw).fit(creatures[:3], maps)
    assert const.loss_curve_[0] == pytest.approx(cos.loss_curve_[0])  # same start
    assert const.loss_curve_[-1] != pytest.approx(cos.loss_curve_[-1])  # smaller late steps
    assert clone(cos).get_params()["lr_schedule"] == "cosine"
    back = load_model(save_model(cos, tmp_path / "cos.ncp"))
    assert back.lr_schedule == "cosine"
    np.testing.assert_allclose(back.predict(creatures[3:4])[0], cos.predict(creatures[3:4])[0],
                               atol=1e-6)


def test_model_file_round_trip_and_tampering(creatures, tmp_path):
    from ncpkit.io import ModelFileError, load_model, save_model

    maps = noisy_maps(creatures[:3], 0.2)
    est = NCPRefiner(n_iter=3, **TINY).fit(creatures[:3], maps)
    path = save_model(est, tmp_path / "m.ncp")
    with pytest.raises(FileExistsError):
        save_model(est, path)
    back = load_model(path)
    assert back.get_params() == est.get_params()
    np.testing.assert_allclose(back.predict(creatures[3:4])[0], est.predict(creatures[3:4])[0],
                               atol=1e-6)
    # a file that would run code on load is refused
    import torch

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    bad = tmp_path / "evil.ncp"
    torch.save({"format": "ncpkit-model", "payload": Evil()}, bad)
    with pytest.raises(ModelFileError, match="refused"):
        load_model(bad)
    (tmp_path / "junk.ncp").write_bytes(b"not a model")
    with pytest.raises(ModelFileError):
        load_model(tmp_path / "junk.ncp")


@pytest.mark.parametrize("maps, match", [
    ({(0, 1): np.zeros(3, int)}, "entries but"),
    ({(0, 1): None}, "1-D"),
    ({(0, 9): np.zeros(400, int)}, "names shape 9"),
    ({(0, 1): np.full(400, 10**6)}, r"\[0, "),
])
def test_bad_maps_get_clear_errors(creatures, maps, match):
    with pytest.raises(ValueError, match=match):
        NCPRefiner(n_iter=1, **TINY).fit(creatures[:2], maps)


def test_stage1_coupling_loss_trains(creatures):
    m = UnsupervisedFMapMatcher(n_iter=5, w_couple=1.0, n_fmap=10, **TINY).fit(creatures[:3])
    assert m.n_iter_ == 5 and np.isfinite(m.loss_curve_).all()
    with pytest.raises(ValueError, match="w_couple"):
        UnsupervisedFMapMatcher(n_iter=1, w_couple=-1.0, **TINY).fit(creatures[:2])
    with pytest.raises(ValueError, match="tau"):
        UnsupervisedFMapMatcher(n_iter=1, tau=0.0, **TINY).fit(creatures[:2])


def test_stage1_gradient_clipping(creatures):
    plain = UnsupervisedFMapMatcher(n_iter=4, n_fmap=10, **TINY).fit(creatures[:3])
    clipped = UnsupervisedFMapMatcher(n_iter=4, n_fmap=10, clip_grad=1e-3,
                                      **TINY).fit(creatures[:3])
    assert plain.loss_curve_[0] == pytest.approx(clipped.loss_curve_[0])  # same start
    assert plain.loss_curve_[1:] != pytest.approx(clipped.loss_curve_[1:])  # other steps
    with pytest.raises(ValueError, match="clip_grad"):
        UnsupervisedFMapMatcher(n_iter=1, clip_grad=0.0, **TINY).fit(creatures[:2])


def test_other_bad_inputs(creatures):
    with pytest.raises(ValueError, match="needs maps"):
        NCPRefiner(n_iter=1, **TINY).fit(creatures[:2])
    with pytest.raises(ValueError, match="at least 2"):
        UnsupervisedFMapMatcher(n_iter=1, **TINY).fit(creatures[:1])
    with pytest.raises(ValueError, match="empty"):
        UnsupervisedFMapMatcher(n_iter=1, **TINY).fit([])
    with pytest.raises(ValueError, match="'loss' parameter"):
        NCPRefiner(loss="bogus", **TINY).fit(creatures[:2], {(0, 1): np.zeros(400, int)})
    from sklearn.exceptions import NotFittedError

    with pytest.raises(NotFittedError):
        NCPRefiner().predict(creatures[:1])
    with pytest.raises(ValueError, match="needs more than k"):
        NCPRefiner(n_iter=1, **{**TINY, "k": 500}).fit(creatures[:2], {(0, 1): np.zeros(400, int)})


def test_heading_check_reads_a_backwards_shape_turned(creatures, tmp_path):
    from ncpkit.geometry.alignment import rotate_about_axis
    from ncpkit.io import load_model, save_model

    shapes = make_creatures(8, 400, random_state=0)
    backwards = [rotate_about_axis(s, np.pi, "z", center="area") if i == 2 else s
                 for i, s in enumerate(shapes)]
    kw = dict(n_iter=300, k=30, width=32, n_blocks=2, out_channels=32, n_fmap=15,
              up_axis="z", random_state=0)
    m = UnsupervisedFMapMatcher(heading_check=True, **kw).fit(backwards)
    np.testing.assert_array_equal(m.heading_angles_ != 0, np.arange(8) == 2)
    # the turned reading is the shape as it should face: the same features
    np.testing.assert_allclose(m.predict([backwards[2]])[0], m.predict([shapes[2]])[0],
                               atol=1e-4)
    new = rotate_about_axis(shapes[5], np.pi, "z", center="area")  # new, facing backwards
    assert np.allclose(m.headings([new, shapes[5]]), [np.pi, 0.0])
    # how decisive the check is: the median ratio of the two readings of the fitted shapes
    chosen = m.heading_scores_[np.arange(8), (m.heading_angles_ != 0).astype(int)]
    other = m.heading_scores_[np.arange(8), (m.heading_angles_ == 0).astype(int)]
    assert m.heading_separation_ == pytest.approx(np.median(other / chosen))

    def with_(params=None, **fitted):
        out = clone(m).set_params(**(params or {}))
        out.__dict__.update({k: v for k, v in m.__dict__.items() if k.endswith("_")})
        out.__dict__.update(fitted)
        return out

    # a new shape is turned only into a reading as consistent as the training shapes'
    assert m.heading_limit_ == pytest.approx(chosen.max())
    assert not with_(heading_limit_=0.0).headings([new]).any()
    # "fitted": the fitted shapes keep their check, new shapes are read as they come
    fitted_only = with_({"heading_check": "fitted"})
    assert not fitted_only.headings([new]).any()
    np.testing.assert_array_equal(fitted_only.headings(backwards) != 0, np.arange(8) == 2)
    passed_on = m.transform(backwards)
    np.testing.assert_allclose(passed_on[2].vertices, shapes[2].vertices, atol=1e-9)
    assert passed_on[3] is backwards[3]
    # off: nothing turned, the same features as before the option existed
    off = UnsupervisedFMapMatcher(**kw).fit(backwards)
    assert off.heading_angles_ is None and not off.headings([new]).any()
    back = load_model(save_model(m, tmp_path / "h.ncp"))
    np.testing.assert_array_equal(back.heading_angles_, m.heading_angles_)
    assert back.heading_limit_ == m.heading_limit_
    assert back.heading_separation_ == m.heading_separation_
    assert np.allclose(back.headings([new]), [np.pi])
    assert clone(m).get_params()["heading_check"] is True
    with pytest.raises(ValueError, match="heading_check=True .* rotate=None"):
        UnsupervisedFMapMatcher(heading_check=True, rotate="up", **kw).fit(backwards)


def test_positions_beside_a_descriptor(creatures):
    import torch

    from ncpkit.geometry.alignment import rotate_about_axis
    from ncpkit.nn import input_channels, network_input

    kw = dict(n_iter=3, n_fmap=10, up_axis="z", n_input_descr=8, **TINY)
    m = UnsupervisedFMapMatcher(input_features="xyz+wks", heading_check=True, **kw)
    m.fit(creatures[:3])
    assert m.network_.first_lin.in_features == input_channels("xyz+wks", 8) == 11
    assert m.predict(creatures[:1])[0].shape == (400, 32)
    t = m._tensors(creatures[:1])[0]
    x = network_input(t, "xyz+wks", 8)
    np.testing.assert_allclose(x[:, :3].numpy(), t.xyz.numpy())
    np.testing.assert_allclose(x[:, 3:].numpy(), network_input(t, "wks", 8).numpy())
    # augmentation moves the positions only
    moved = network_input(t, "xyz+wks", 8, generator=torch.Generator().manual_seed(0),
                          rotate="up", up_axis="z", jitter=0.01)
    assert not np.allclose(moved[:, :3].numpy(), x[:, :3].numpy())
    np.testing.assert_array_equal(moved[:, 3:].numpy(), x[:, 3:].numpy())
    # a heading turn too: the half-turned reading is the turned shape's own reading
    turned = rotate_about_axis(creatures[0], np.pi, "z", center="area")
    [[as_read, half]] = m._turned_features([t], (0.0, np.pi))
    [[as_turned]] = m._turned_features(m._tensors([turned]), (0.0,))
    np.testing.assert_allclose(half, as_turned, atol=2e-3)  # the operators' float32 noise
    assert np.abs(half - as_read).max() > 100 * np.abs(half - as_turned).max()
    # the descriptor alone has no positions to turn
    with pytest.raises(ValueError, match="heading_check=True .* with positions"):
        UnsupervisedFMapMatcher(input_features="wks", heading_check=True,
                                **kw).fit(creatures[:2])


def test_small_rotations_about_the_up_axis(creatures):
    kw = dict(n_iter=3, n_fmap=10, up_axis="z", **TINY)
    m = UnsupervisedFMapMatcher(rotate="up", max_angle=30, heading_check=True, **kw)
    m.fit(creatures[:3])
    assert m.heading_angles_ is not None and np.isfinite(m.loss_curve_).all()
    full = UnsupervisedFMapMatcher(rotate="up", **kw).fit(creatures[:3])
    assert full.loss_curve_[0] != pytest.approx(m.loss_curve_[0])  # other draws, same start
    with pytest.raises(ValueError, match="max_angle=30 .* rotate='up'"):
        UnsupervisedFMapMatcher(max_angle=30, **kw).fit(creatures[:2])
    with pytest.raises(ValueError, match="heading_check=True .* max_angle < 90"):
        UnsupervisedFMapMatcher(rotate="up", max_angle=90, heading_check=True,
                                **kw).fit(creatures[:2])
    with pytest.raises(InvalidParameterError, match="max_angle"):
        UnsupervisedFMapMatcher(rotate="up", max_angle=200, **kw).fit(creatures[:2])


def test_cycle_tolerance_learns_from_the_vertices_the_maps_agree_on(creatures, tmp_path):
    from ncpkit.io import load_model, save_model
    from ncpkit.maps import PairMaps

    maps = noisy_maps(creatures, 0.3)
    kw = dict(n_iter=50, lr=3e-3, augment=False, n_samples=400, **TINY)
    plain = NCPRefiner(**kw).fit(creatures, maps)
    kept = NCPRefiner(cycle_tolerance=0.05, **kw).fit(creatures, maps)
    # a random target rarely comes back: about the vertices right both ways stay
    assert 0.3 < kept.trusted_fraction_ < 0.7 and plain.trusted_fraction_ is None
    assert evaluate_maps(kept.match(creatures), creatures) < \
        0.9 * evaluate_maps(plain.match(creatures), creatures)
    assert kept.loss_curve_ != plain.loss_curve_
    # maps given one way only are used whole: training is the unfiltered one
    one_way = {p: m for p, m in maps.items() if p[0] < p[1]}
    a = NCPRefiner(cycle_tolerance=0.05, **dict(kw, n_iter=3)).fit(creatures, one_way)
    b = NCPRefiner(**dict(kw, n_iter=3)).fit(creatures, one_way)
    assert a.trusted_fraction_ is None and a.loss_curve_ == b.loss_curve_
    # lazy maps (a previous stage's) are read for the reverses too
    lazy = NCPRefiner(cycle_tolerance=0.05, **dict(kw, n_iter=2)).fit(
        creatures, PairMaps.from_dict(creatures, maps))
    assert lazy.trusted_fraction_ == pytest.approx(kept.trusted_fraction_)
    triples = NCPRefiner(cycle_tolerance=0.05, **dict(kw, n_iter=2)).fit(
        creatures, [(s, t, m) for (s, t), m in maps.items()])
    assert triples.trusted_fraction_ == pytest.approx(kept.trusted_fraction_)
    back = load_model(save_model(kept, tmp_path / "kept.ncp"))
    assert back.trusted_fraction_ == kept.trusted_fraction_
    assert clone(kept).cycle_tolerance == 0.05
    with pytest.raises(ValueError, match="no supervision vertex"):
        NCPRefiner(cycle_tolerance=0.0, **dict(kw, n_iter=2)).fit(
            creatures[:2], {(0, 1): np.arange(400), (1, 0): (np.arange(400) + 1) % 400})
    with pytest.raises(ValueError, match="cycle_tolerance .* loss='fmap'"):
        NCPRefiner(cycle_tolerance=0.05, loss="fmap", **kw).fit(creatures, maps)
    with pytest.raises(InvalidParameterError, match="cycle_tolerance"):
        NCPRefiner(cycle_tolerance=-1.0, **kw).fit(creatures, maps)


def test_select_every_keeps_the_most_cycle_consistent_weights(creatures, tmp_path):
    from ncpkit.io import load_model, save_model

    maps = noisy_maps(creatures[:4], 0.3)
    kw = dict(n_iter=21, lr=3e-3, augment=False, n_samples=200, **TINY)
    sel = NCPRefiner(select_every=5, check_pairs=3, **kw).fit(creatures[:4], maps)
    steps = [s for s, _ in sel.selection_curve_]
    values = [v for _, v in sel.selection_curve_]
    assert steps == [0, 5, 10, 15, 20]
    assert sel.selected_step_ == steps[int(np.argmin(values))]
    # the kept weights are the ones that gave the lowest value
    again = sel._selection_monitor(sel._prepare_training(creatures[:4],
                                                         np.random.RandomState(0)))
    assert again(0) == pytest.approx(min(values), rel=1e-4)
    last = NCPRefiner(**kw).fit(creatures[:4], maps)
    assert last.selected_step_ is None and last.selection_curve_ == []
    back = load_model(save_model(sel, tmp_path / "sel.ncp"))
    assert back.selected_step_ == sel.selected_step_
    with pytest.raises(InvalidParameterError, match="select_every"):
        NCPRefiner(select_every=0, **kw).fit(creatures[:4], maps)
    # held-out shapes: never learned from, the selection measured between them
    val = NCPRefiner(select_every=5, validation_fraction=0.3, **kw).fit(creatures, noisy_maps(
        creatures, 0.3))
    held = set(val.validation_shapes_.tolist())
    assert len(held) == 2 and not held & {i for p in val.train_pairs_ for i in p}
    assert len(val.selection_curve_) == 5
    with pytest.raises(ValueError, match="at least 2 must be left"):
        NCPRefiner(select_every=5, validation_fraction=0.9, **kw).fit(creatures, maps)
