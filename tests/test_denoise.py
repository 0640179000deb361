"""PairDenoiser (test-time NCP) and the early stopping of fit_network it runs on."""

import pickle
import warnings

import numpy as np
import pytest
import torch
from joblib import parallel_config
from scipy.spatial import cKDTree
from sklearn.base import clone
from sklearn.pipeline import Pipeline
from sklearn.utils._param_validation import InvalidParameterError

from ncpkit.datasets import make_creatures
from ncpkit.estimators import PairDenoiser, UnsupervisedFMapMatcher
from ncpkit.maps import MatchedShapes
from ncpkit.metrics import mean_geodesic_error
from ncpkit.nn import TrainingDivergedWarning, fit_network, map_cycle_loss

SMALL = dict(width=16, n_blocks=1, k=20, out_channels=16, n_threads=1, random_state=0)


@pytest.fixture(scope="module")
def data():
    shapes, spheres = make_creatures(3, 300, random_state=0, return_sphere=True)
    exact = {(s, t): cKDTree(spheres[t]).query(spheres[s])[1]
             for s in range(3) for t in range(3) if s != t}
    rng = np.random.RandomState(0)
    noisy = {}
    for pair, p2p in exact.items():  # 30 % of the rows sent to random vertices
        p2p = p2p.copy()
        rows = rng.choice(len(p2p), int(0.3 * len(p2p)), replace=False)
        p2p[rows] = rng.randint(0, shapes[pair[1]].n_vertices, len(rows))
        noisy[pair] = p2p
    return shapes, exact, noisy


def test_denoising_beats_the_corrupted_map(data):
    shapes, _, noisy = data
    den = PairDenoiser(n_iter=60, patience=20, **SMALL).fit(shapes, noisy)
    out = den.match(shapes, [(0, 1)])[(0, 1)]
    before = mean_geodesic_error(noisy[(0, 1)], shapes[0], shapes[1])
    after = mean_geodesic_error(out, shapes[0], shapes[1])
    assert after < 0.6 * before, (before, after)
    trace = den.traces_[(0, 1)]
    assert not trace["kept_input"] and trace["best_iteration"] is not None
    assert len(trace["loss"]) == len(trace["cycle_loss"]) == trace["n_iter"]
    assert min(trace["cycle_loss"]) < trace["input_cycle_loss"]


def test_early_stopping_triggers_and_the_best_weights_are_kept(data):
    shapes, _, noisy = data
    den = PairDenoiser(n_iter=200, patience=5, **SMALL).fit(shapes, noisy)
    den.match(shapes, [(1, 0)])[(1, 0)]
    trace = den.traces_[(1, 0)]
    assert trace["n_iter"] < 200
    assert trace["n_iter"] - 1 - trace["best_iteration"] == 5
    assert trace["cycle_loss"][trace["best_iteration"]] == min(trace["cycle_loss"])


def test_a_never_improving_pair_keeps_its_input_and_says_so(data):
    shapes = data[0]
    perm = np.random.RandomState(1).permutation(shapes[0].n_vertices)  # cycle loss 0
    den = PairDenoiser(n_iter=50, patience=4, **SMALL).fit(shapes, {(0, 2): perm})
    with pytest.warns(RuntimeWarning, match=r"pair \(0, 2\).*kept the input map"):
        out = den.match(shapes)[(0, 2)]
    np.testing.assert_array_equal(out, perm)
    assert den.traces_[(0, 2)]["kept_input"] and den.traces_[(0, 2)]["n_iter"] == 4


@pytest.mark.slow
def test_results_do_not_depend_on_n_jobs_nor_on_the_pairs_asked(data):
    shapes, _, noisy = data
    pairs = [(0, 1), (2, 0)]
    kw = dict(n_iter=8, patience=100, **SMALL)
    one = PairDenoiser(n_jobs=1, **kw).fit(shapes, noisy).denoise(shapes, pairs=pairs)
    two = PairDenoiser(n_jobs=2, **kw).fit(shapes, noisy).denoise(shapes, pairs=pairs)
    with parallel_config(backend="threading", n_jobs=2):
        den = PairDenoiser(**kw).fit(shapes, noisy)
        threads = den.match(shapes, pairs)
    alone = PairDenoiser(**kw).fit(shapes, noisy).match(shapes, [(2, 0)])[(2, 0)]
    for p in pairs:
        np.testing.assert_array_equal(one[p], two[p])
        np.testing.assert_array_equal(one[p], threads[p])
    np.testing.assert_array_equal(one[(2, 0)], alone)
    assert set(den.traces_) == set(pairs)


def test_tracked_error_is_recorded_but_never_decides(data):
    shapes, _, noisy = data
    kw = dict(n_iter=12, patience=100, **SMALL)
    tracked = PairDenoiser(track_error=True, track_every=5, **kw).fit(shapes, noisy)
    plain = PairDenoiser(**kw).fit(shapes, noisy)
    a = tracked.match(shapes, [(0, 1)])[(0, 1)]
    np.testing.assert_array_equal(a, plain.match(shapes, [(0, 1)])[(0, 1)])
    assert [it for it, _ in tracked.traces_[(0, 1)]["error"]] == [0, 5, 10]
    assert "error" not in plain.traces_[(0, 1)]


def test_in_a_pipeline_after_stage_1(data):
    shapes = data[0]
    pipe = Pipeline([("stage1", UnsupervisedFMapMatcher(n_iter=2, n_fmap=10, **SMALL)),
                     ("denoise", PairDenoiser(n_iter=3, patience=2, **SMALL))])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        out = pipe.fit(shapes[:2]).transform(shapes[:2])
        assert isinstance(out, MatchedShapes) and out.source.endswith("+PairDenoiser")
        assert out.maps[(0, 1)].shape == (shapes[0].n_vertices,)
    assert (0, 1) in pipe["denoise"].traces_


@pytest.mark.parametrize("maps, pairs, error, match", [
    ({(0, 0): np.zeros(300, int)}, None, ValueError, r"pair \(0, 0\).* to itself"),
    ({(0, 1): np.zeros(299, int)}, None, ValueError, r"maps\[\(0, 1\)\].*299 entries"),
    ({(0, 1): np.full(300, 300)}, None, ValueError, r"maps\[\(0, 1\)\].*\[0, 300\)"),
    ({(0, 1): np.zeros(300, int)}, [(0, 7)], ValueError, r"\(0, 7\) names shape 7"),
    ({(0, 1): np.zeros(300, int)}, [(1, 1)], ValueError, r"pair \(1, 1\) maps shape 1"),
    ({(0, 1): np.zeros(300, int)}, [(1, 2)], KeyError, r"no input map for pair \(1, 2\)"),
])
def test_bad_input_is_named(data, maps, pairs, error, match):
    shapes = data[0]
    with pytest.raises(error, match=match):
        PairDenoiser(**SMALL).fit(shapes, maps).match(shapes, pairs)


def test_bad_maps_given_to_match_are_named(data):
    shapes = data[0]
    den = PairDenoiser(**SMALL).fit(shapes)
    with pytest.raises(ValueError, match=r"input map \(0, 1\).*\[0, 300\)"):
        den.match(shapes, maps={(0, 1): np.full(300, -1)})
    with pytest.raises(ValueError, match="needs maps"):
        den.match(shapes)


@pytest.mark.parametrize("bad, name", [
    (dict(patience=0), "patience"), (dict(loss="l2"), "loss"), (dict(n_samples=0), "n_samples"),
    (dict(tau=0.0), "tau"), (dict(width=0), "width"), (dict(n_iter=1.5), "n_iter"),
    (dict(track_every=0), "track_every"),
])
def test_bad_parameters_are_named(data, bad, name):
    with pytest.raises(InvalidParameterError, match=f"'{name}' parameter of PairDenoiser"):
        PairDenoiser(**{**SMALL, **bad}).fit(data[0], {(0, 1): np.zeros(300, int)})
    with pytest.raises(ValueError, match="n_fmap=30 must be <= k=20"):
        PairDenoiser(loss="fmap", **SMALL).fit(data[0], {(0, 1): np.zeros(300, int)})


def test_network_parameters_are_networkmatchers(data):
    from dataclasses import fields

    from ncpkit.estimators import NetworkMatcher
    from ncpkit.estimators.denoise import NETWORK_PARAMETERS

    shared = {f.name: f.default for f in fields(NetworkMatcher)}
    params = PairDenoiser().get_params()
    for name in NETWORK_PARAMETERS:
        assert params[name] == shared[name]
        assert (PairDenoiser._parameter_constraints[name]
                is NetworkMatcher._parameter_constraints[name])
    assert "train_vertices :" in PairDenoiser.__doc__ and "augment :" not in PairDenoiser.__doc__
    assert not hasattr(PairDenoiser, "predict")


def test_clone_and_pickle(data):
    shapes, _, noisy = data
    den = PairDenoiser(n_iter=3, patience=2, loss="lie", **SMALL)
    assert clone(den).get_params() == den.get_params()
    den.fit(shapes, noisy)
    maps = den.match(shapes, [(0, 1)])
    again = pickle.loads(pickle.dumps(maps))  # the lazy maps pickle with the denoiser
    np.testing.assert_array_equal(again[(0, 1)], maps[(0, 1)])
    assert pickle.loads(pickle.dumps(den)).seed_ == den.seed_


def test_map_cycle_loss_is_zero_for_a_bijection_only():
    X = torch.randn(50, 3, generator=torch.Generator().manual_seed(0))
    rows = torch.arange(50)
    assert map_cycle_loss(torch.randperm(50), X, rows) == 0.0
    assert map_cycle_loss(torch.zeros(50, dtype=torch.long), X, rows) > 0.1


def test_fit_network_early_stopping_keeps_the_best_weights_and_divergence_still_works():
    torch.manual_seed(0)
    net = torch.nn.Linear(2, 1)
    x = torch.ones(4, 2)
    values = iter([3.0, 1.0, 2.0, 2.0, 2.0, 2.0])
    seen = {}

    def step(it):
        seen[it] = [p.detach().clone() for p in net.parameters()]
        return (net(x) ** 2).mean()

    res = fit_network(net, step, n_iter=50, lr=0.1, monitor=lambda it: next(values),
                      patience=3)
    assert res.best_step == 1 and len(res.losses) == 5 and res.monitored[:2] == [3.0, 1.0]
    for p, w in zip(net.parameters(), seen[1]):
        torch.testing.assert_close(p.detach(), w)
    net2 = torch.nn.Linear(2, 1)
    with pytest.warns(TrainingDivergedWarning, match="the best of the monitor"):
        res = fit_network(net2, lambda it: (net2(x) ** 2).mean() * (1.0 if it < 3 else
                                                                     float("nan")),
                          n_iter=10, lr=0.1, monitor=lambda it: float(-it))
    assert res.diverged_at == 3 and res.best_step == 2
    assert all(torch.isfinite(p).all() for p in net2.parameters())


def test_fit_network_cosine_schedule_shrinks_the_late_steps():
    x = torch.ones(4, 2)

    def run(schedule):
        torch.manual_seed(0)
        net = torch.nn.Linear(2, 1)
        trace = []

        def step(it):
            trace.append(torch.cat([p.detach().flatten() for p in net.parameters()]))
            return (net(x) - 5.0).pow(2).mean()

        fit_network(net, step, n_iter=20, lr=0.1, lr_schedule=schedule)
        moves = [float((b - a).norm()) for a, b in zip(trace, trace[1:])]
        return moves

    constant, cosine = run("constant"), run("cosine")
    # Adam's steps are about lr each: constant stays near 0.1, cosine decays towards 0
    assert cosine[0] == pytest.approx(constant[0], rel=1e-3)
    assert cosine[-1] < 0.1 * constant[-1]
    with pytest.raises(ValueError, match="lr_schedule"):
        fit_network(torch.nn.Linear(2, 1), lambda it: x.sum(), n_iter=1, lr=0.1,
                    lr_schedule="linear")


def test_the_input_map_back_sets_the_cycle_loss_to_beat(data):
    shapes, _, noisy = data
    kw = dict(n_iter=2, patience=100, **SMALL)
    both = PairDenoiser(**kw).fit(shapes, noisy)
    one = PairDenoiser(**kw).fit(shapes, {(0, 1): noisy[(0, 1)]})
    a, b = both.match(shapes, [(0, 1)])[(0, 1)], one.match(shapes)[(0, 1)]
    np.testing.assert_array_equal(a, b)  # the map back changes the baseline only
    with_back = both.traces_[(0, 1)]["input_cycle_loss"]
    alone = one.traces_[(0, 1)]["input_cycle_loss"]
    assert with_back > alone > 0  # two noisy maps are less consistent than one inverted


@pytest.mark.slow
def test_pairs_run_on_a_dask_cluster_with_the_local_results(data):
    """A user with a cluster: ``joblib.parallel_config(backend="dask")`` over a Client."""
    distributed = pytest.importorskip("dask.distributed")
    shapes, _, noisy = data
    pairs = [(0, 1), (2, 0), (1, 2)]
    kw = dict(n_iter=6, patience=100, **SMALL)
    local = PairDenoiser(n_jobs=1, **kw).fit(shapes, noisy).denoise(shapes, pairs=pairs)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        with parallel_config(backend="dask"), distributed.get_task_stream(client) as tasks:
            den = PairDenoiser(**kw).fit(shapes, noisy)
            remote = den.match(shapes, pairs)
    assert len(tasks.data) >= 1  # the pairs did run on the cluster's workers
    for p in pairs:
        np.testing.assert_array_equal(local[p], remote[p])
    assert set(den.traces_) == set(pairs)
