"""FeatureEnsemble, rounds_ensemble and concatenate_features."""

import pickle

import joblib
import numpy as np
import pytest
from sklearn.base import clone
from sklearn.frozen import FrozenEstimator
from sklearn.pipeline import make_pipeline

from ncpkit.datasets import make_creatures
from ncpkit.estimators import (DescriptorMatcher, FeatureEnsemble, NCPRefiner,
                               iterated_projections, make_ncp_pipeline, rounds_ensemble)
from ncpkit.fmaps import concatenate_features, features_to_p2p
from ncpkit.metrics import evaluate_maps

TINY = dict(width=8, n_blocks=1, k=20, n_fmap=10, out_channels=8, random_state=0)


@pytest.fixture(scope="module")
def shapes():
    return make_creatures(4, 300, random_state=0)


@pytest.fixture(scope="module")
def pipe(shapes):
    return make_ncp_pipeline(n_iter=3, stage2_rounds=2, **TINY).fit(shapes)


def test_concatenate_features_scales_each_model_to_unit_rms():
    rng = np.random.default_rng(0)
    a = [rng.normal(size=(50, 4)), rng.normal(size=(30, 4))]
    b = [rng.normal(size=(50, 2)), rng.normal(size=(30, 2))]
    out = concatenate_features([a, b])
    assert [f.shape for f in out] == [(50, 6), (30, 6)] and out[0].dtype == np.float32
    for f in out:  # each block has unit RMS row norm
        for block in (f[:, :4], f[:, 4:]):
            assert np.sqrt(np.mean(np.sum(block.astype(float) ** 2, 1))) == pytest.approx(1, 1e-5)
    # a model's scale does not matter; its weight does
    again = concatenate_features([[7.0 * x for x in a], b])
    np.testing.assert_allclose(again[0], out[0], rtol=1e-5)
    heavy = concatenate_features([a, b], weights=[4.0, 1.0])
    np.testing.assert_allclose(heavy[0][:, :4], 2 * out[0][:, :4], rtol=1e-5)


@pytest.mark.parametrize("kwargs, match", [
    (dict(weights=[1.0]), "2 positive numbers"), (dict(weights=[1.0, 0.0]), "positive"),
])
def test_concatenate_features_rejects_bad_weights(kwargs, match):
    a = [np.ones((3, 2))]
    with pytest.raises(ValueError, match=match):
        concatenate_features([a, a], **kwargs)


def test_concatenate_features_names_the_mismatch():
    with pytest.raises(ValueError, match="same shapes"):
        concatenate_features([[np.ones((3, 2))], [np.ones((3, 2))] * 2])
    with pytest.raises(ValueError, match="shape 0: the features of model 1"):
        concatenate_features([[np.ones((3, 2))], [np.ones((4, 2))]])


def test_feature_ensemble_reads_maps_off_all_members(shapes):
    members = [DescriptorMatcher("wks", n_descr=20), DescriptorMatcher("hks", n_descr=16)]
    ens = FeatureEnsemble(members).fit(shapes)
    assert all(m is not e for m, e in zip(members, ens.estimators_))  # clones were fitted
    feats = ens.predict(shapes)
    assert feats[0].shape == (shapes[0].n_vertices, 36)
    own = concatenate_features([e.predict(shapes) for e in ens.estimators_])
    np.testing.assert_array_equal(feats[1], own[1])
    np.testing.assert_array_equal(ens.match(shapes, pairs=[(0, 1)])[(0, 1)],
                                  features_to_p2p(feats[1], feats[0]))
    # it is neither member: its maps differ from each member's own nearest neighbours
    p2p = ens.match(shapes, pairs=[(0, 1)])[(0, 1)]
    for est in ens.estimators_:
        f0, f1 = est.predict(shapes[:2])
        assert np.mean(features_to_p2p(f1, f0) != p2p) > 0.01


def test_feature_ensemble_validates_its_members(shapes):
    with pytest.raises(ValueError, match="needs estimators"):
        FeatureEnsemble().fit(shapes)
    with pytest.raises(ValueError, match=r"estimators\[1\] \(ndarray\)"):
        FeatureEnsemble([DescriptorMatcher(), np.zeros(3)]).fit(shapes)
    with pytest.raises(ValueError, match="weights must be 2 positive numbers"):
        FeatureEnsemble([DescriptorMatcher(), DescriptorMatcher("hks")],
                        weights=[1.0, -1.0]).fit(shapes)


def test_rounds_ensemble_freezes_the_fitted_rounds(pipe, shapes):
    ens = rounds_ensemble(pipe)
    rounds = [pipe["stage2"], pipe["stage2_round2"]]
    assert [m.estimator for m in ens.estimators_] == rounds  # the same objects
    weights_before = [p.detach().clone() for p in rounds[0].network_.parameters()]
    ens.fit(shapes)  # frozen: trains nothing
    for a, b in zip(weights_before, rounds[0].network_.parameters()):
        assert bool((a == b).all())
    feats = ens.predict(shapes[:2])
    assert feats[0].shape == (shapes[0].n_vertices, 16)
    # it changes the result: not the maps of either round alone
    p2p = ens.match(shapes, pairs=[(0, 1)])[(0, 1)]
    for r in rounds:
        assert np.mean(r.match(shapes, pairs=[(0, 1)])[(0, 1)] != p2p) > 0.01


def test_rounds_ensemble_refuses_what_it_cannot_read(shapes):
    with pytest.raises(TypeError, match="fitted Pipeline"):
        rounds_ensemble(DescriptorMatcher())
    with pytest.raises(ValueError, match="no NCPRefiner step"):
        rounds_ensemble(make_pipeline(DescriptorMatcher()))
    from sklearn.exceptions import NotFittedError
    with pytest.raises(NotFittedError):
        rounds_ensemble(make_ncp_pipeline(stage2_rounds=2))


def test_feature_ensemble_round_trips(pipe, shapes):
    ens = rounds_ensemble(pipe, weights=[1.0, 2.0])
    assert clone(ens).get_params()["weights"] == [1.0, 2.0]
    assert isinstance(clone(ens).estimators[0], FrozenEstimator)
    want = ens.predict(shapes[:1])[0]
    for restored in (pickle.loads(pickle.dumps(ens)),):
        np.testing.assert_array_equal(restored.predict(shapes[:1])[0], want)
    import io
    buf = io.BytesIO()
    joblib.dump(ens, buf)
    buf.seek(0)
    np.testing.assert_array_equal(joblib.load(buf).predict(shapes[:1])[0], want)


def test_feature_ensemble_then_projections_in_a_pipeline(pipe, shapes):
    ens = rounds_ensemble(pipe)
    refined = make_pipeline(ens, iterated_projections(20, 2)).fit(shapes)
    maps = refined.transform(shapes).maps
    raw = ens.match(shapes, pairs=[(0, 1)])[(0, 1)]
    assert maps[(0, 1)].shape == raw.shape and np.any(maps[(0, 1)] != raw)
    assert np.isfinite(evaluate_maps(maps, shapes, pairs=[(0, 1), (1, 0)]))


def test_feature_ensemble_of_stage_2_members_takes_the_maps(shapes):
    maps = {(0, 1): np.arange(shapes[0].n_vertices) % shapes[1].n_vertices,
            (1, 0): np.arange(shapes[1].n_vertices) % shapes[0].n_vertices}
    ens = FeatureEnsemble([NCPRefiner(n_iter=2, **TINY),
                           NCPRefiner(n_iter=2, **{**TINY, "random_state": 1})])
    ens.fit(shapes, maps)
    a, b = ens.estimators_
    assert a.n_iter_ == b.n_iter_ == 2
    assert not np.allclose(a.predict(shapes[:1])[0], b.predict(shapes[:1])[0])
