"""scikit-learn's estimator checks that apply to estimators over shapes.

``check_estimator`` / ``parametrize_with_checks`` feed random 2-D arrays to ``fit``; matchers
take sequences of :class:`~ncpkit.Shape`, so those checks cannot run. The checks below are
the ones about the estimator *contract* (parameters, cloning, repr, tags), which hold for
every estimator whatever its input.
"""

import pickle
import warnings

import pytest
from sklearn.base import clone
from sklearn.utils.estimator_checks import (
    check_get_params_invariance,
    check_no_attributes_set_in_init,
    check_parameters_default_constructible,
    check_set_params,
)

from ncpkit import estimators

ESTIMATORS = [estimators.UnsupervisedFMapMatcher, estimators.NCPRefiner,
              estimators.DescriptorMatcher, estimators.ZoomOutRefiner, estimators.AxisAligner,
              estimators.RotationAligner, estimators.PairDenoiser,
              estimators.FewShotKeypointDetector,
              estimators.LabelTransfer, estimators.ClusterwiseMatcher,
              estimators.FeatureEnsemble]
MATCHERS = [cls for cls in ESTIMATORS
            if issubclass(cls, (estimators.BaseMatcher, estimators.BaseMapRefiner))]


@pytest.mark.parametrize("cls", ESTIMATORS, ids=lambda c: c.__name__)
def test_contract_checks(cls):
    est = cls()
    name = cls.__name__
    check_parameters_default_constructible(name, est)
    check_no_attributes_set_in_init(name, est)
    check_get_params_invariance(name, est)
    check_set_params(name, est)
    assert clone(est).get_params() == est.get_params()
    assert repr(est).startswith(name)
    pickle.loads(pickle.dumps(est))


@pytest.mark.parametrize("cls", MATCHERS, ids=lambda c: c.__name__)
def test_unfitted_matchers_refuse_to_match(cls):
    from sklearn.exceptions import NotFittedError

    from ncpkit.datasets import make_creatures

    with pytest.raises(NotFittedError):
        cls().match(make_creatures(2, 200, random_state=0))


def test_unfitted_aligner_refuses_to_transform():
    from sklearn.exceptions import NotFittedError

    from ncpkit.datasets import make_creatures

    with pytest.raises(NotFittedError):
        estimators.AxisAligner().transform(make_creatures(2, 200, random_state=0))


# ---------------------------------------------------------------------- parameters
from dataclasses import fields  # noqa: E402

import numpy as np  # noqa: E402
from sklearn.utils._param_validation import InvalidParameterError  # noqa: E402

from ncpkit.datasets import make_creatures  # noqa: E402

TINY = dict(width=8, n_blocks=1, k=20, out_channels=8, random_state=0)


@pytest.fixture(scope="module")
def small():
    return make_creatures(4, 200, random_state=0)


@pytest.mark.parametrize("cls", ESTIMATORS, ids=lambda c: c.__name__)
def test_every_parameter_has_a_constraint(cls):
    # scikit-learn's own validation (_fit_context) checks exactly the declared constraints
    assert set(cls._parameter_constraints) == set(cls().get_params(deep=False))


def test_shared_parameters_are_declared_once():
    shared = set(estimators.NetworkMatcher.shared_parameter_names())
    assert {"k", "width", "n_iter", "lr", "train_vertices", "n_threads"} <= shared
    for cls in (estimators.UnsupervisedFMapMatcher, estimators.NCPRefiner):
        own = {f.name for f in fields(cls)} - shared
        # a subclass re-declares a shared field only to change its default
        redeclared = set(cls.__dataclass_fields__) & shared & set(vars(cls))
        assert redeclared <= {"map_method", "clip_grad"}, redeclared
        assert shared <= set(cls().get_params())
        assert own.isdisjoint(shared)
        assert "{shared_parameters}" not in cls.__doc__ and "train_vertices :" in cls.__doc__


@pytest.mark.parametrize("bad, name", [
    (dict(n_iter=20.0), "n_iter"), (dict(n_iter="20"), "n_iter"), (dict(n_fmap=0), "n_fmap"),
    (dict(max_time=-1), "max_time"), (dict(lr=0), "lr"), (dict(rotate="yes"), "rotate"),
    (dict(dropout=1.0), "dropout"), (dict(input_features="rgb"), "input_features"),
    (dict(lr_schedule="step"), "lr_schedule"),
])
def test_bad_parameters_are_named_before_any_work(small, bad, name):
    maps = {(0, 1): np.zeros(small[0].n_vertices, int)}
    with pytest.raises(InvalidParameterError, match=f"'{name}' parameter of NCPRefiner"):
        estimators.NCPRefiner(**{**TINY, **bad}).fit(small, maps)
    with pytest.raises(InvalidParameterError, match=name):
        estimators.UnsupervisedFMapMatcher(**{**TINY, **bad}).fit(small)


def test_n_fmap_is_checked_against_k_only_where_an_fmap_is_solved(small):
    maps = {(0, 1): np.zeros(small[0].n_vertices, int)}
    # NCPRefiner's default reads maps by nearest neighbours: n_fmap=30 > k=20 is fine
    estimators.NCPRefiner(n_iter=1, **TINY).fit(small, maps)
    with pytest.raises(ValueError, match="n_fmap=30 must be <= k=20"):
        estimators.NCPRefiner(n_iter=1, map_method="fmap", **TINY).fit(small, maps)
    with pytest.raises(ValueError, match="n_fmap=30 must be <= k=20"):
        estimators.UnsupervisedFMapMatcher(n_iter=1, **TINY).fit(small)
    with pytest.raises(InvalidParameterError, match="'k_init' parameter"):
        estimators.ZoomOutRefiner(k_init=0).fit(small)
    with pytest.raises(InvalidParameterError, match="'descriptor' parameter"):
        estimators.DescriptorMatcher("sift").fit(small)
    with pytest.raises(InvalidParameterError, match="'n_references' parameter"):
        estimators.AxisAligner(n_references=0).fit(small)


def test_make_ncp_pipeline_routes_shared_parameters(small):
    pipe = estimators.make_ncp_pipeline(n_iter=2, stage2={"loss": "nce"}, **TINY)
    assert pipe["stage1"].width == pipe["stage2"].width == 8
    assert pipe["stage2"].loss == "nce" and pipe["stage1"].map_method == "fmap"
    assert clone(pipe).get_params()["stage2__width"] == 8
    with pytest.raises(TypeError, match="loss"):
        estimators.make_ncp_pipeline(loss="nce")


def test_make_ncp_pipeline_repeats_stage_2(small):
    pipe = estimators.make_ncp_pipeline(n_iter=2, n_fmap=10, stage2={"loss": "lie"},
                                        stage2_rounds=2, **TINY)
    assert [n for n, _ in pipe.steps] == ["stage1", "stage2", "stage2_round2"]
    assert pipe["stage2_round2"].loss == "lie" and pipe["stage2_round2"] is not pipe["stage2"]
    pipe.fit(small)
    # round 2 learned from round 1's maps (of the training shapes)
    assert pipe["stage2_round2"].n_train_pairs_ == pipe["stage2"].n_train_pairs_
    out = pipe.transform(small)
    assert out.maps[(0, 1)].shape == (small[0].n_vertices,)
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="stage2_rounds"):
            estimators.make_ncp_pipeline(stage2_rounds=bad)


@pytest.mark.filterwarnings("ignore::ncpkit.estimators.CycleConsistencyWarning")
def test_make_ncp_pipeline_refines_every_supervision(small):
    refiner = estimators.ZoomOutRefiner(k_init=15, k_final=15, k=20, n_final_iter=1,
                                        bijective=True)
    pipe = estimators.make_ncp_pipeline(n_iter=2, n_fmap=10, stage2_rounds=2,
                                        supervision_refiner=refiner, **TINY)
    assert [n for n, _ in pipe.steps] == ["stage1", "refine_stage1", "stage2",
                                          "refine_stage2", "stage2_round2"]
    assert pipe["refine_stage1"] is not refiner and pipe["refine_stage2"] is not refiner
    pipe.fit(small)
    # each round learned from the refined maps of the one before
    given = pipe[:4].transform(small)
    assert given.source == "NCPRefiner+ZoomOutRefiner"
    np.testing.assert_array_equal(
        given.maps[(0, 1)], refiner.refine(small[0], small[1],
                                           pipe["stage2"].match(small, [(0, 1)])[(0, 1)]))
    assert clone(pipe).get_params()["refine_stage2__k_final"] == 15
    with pytest.raises(TypeError, match="supervision_refiner must be a map refiner"):
        estimators.make_ncp_pipeline(supervision_refiner=estimators.NCPRefiner())


# ---------------------------------------------------------------------- verbs
def test_one_meaning_per_verb(small):
    maps = {(0, 1): np.zeros(small[0].n_vertices, int)}
    fitted = [estimators.UnsupervisedFMapMatcher(n_iter=1, n_fmap=10, **TINY).fit(small),
              estimators.NCPRefiner(n_iter=1, **TINY).fit(small, maps),
              estimators.DescriptorMatcher("wks", k=20, n_fmap=10).fit(small)]
    for m in fitted:
        feats = m.predict(small[:2])  # predict: features
        assert [f.shape[0] for f in feats] == [s.n_vertices for s in small[:2]]
        p2p = m.match(small[:2], [(0, 1)])[(0, 1)]  # match: maps
        np.testing.assert_array_equal(m.match_pair(small[0], small[1]), p2p)
        out = m.transform(small[:2])  # transform: MatchedShapes
        assert len(out.features) == 2 and (0, 1) in out.maps
    refiner = estimators.ZoomOutRefiner(k_init=10, k_final=15, k=20)
    assert not hasattr(refiner, "predict")  # a map refiner has no features
    assert isinstance(refiner, estimators.BaseMapRefiner)


# ---------------------------------------------------------------------- defects
def test_diverged_training_says_so_and_keeps_finite_weights(small):
    from ncpkit.nn import TrainingDivergedWarning

    maps = {(0, 1): np.zeros(small[0].n_vertices, int), (1, 2): np.zeros(small[1].n_vertices, int)}
    with pytest.warns(TrainingDivergedWarning, match="stage 2: training diverged at step"):
        m = estimators.NCPRefiner(n_iter=30, lr=1e3, loss="lie", **TINY).fit(small, maps)
    assert m.diverged_ and m.n_iter_ < 30
    feats = m.predict(small[2:])
    assert all(np.isfinite(f).all() for f in feats)
    assert np.isfinite(m.loss_curve_).all()


def test_non_finite_features_are_refused(small):
    import torch

    m = estimators.NCPRefiner(n_iter=1, **TINY).fit(small, {(0, 1): np.zeros(200, int)})
    with torch.no_grad():
        next(m.network_.parameters()).fill_(float("nan"))
    with pytest.raises(ValueError, match="not finite"):
        m.predict(small[:1])


def test_shapes_in_other_units_give_the_same_maps(small):
    mm = [s.with_vertices(s.vertices * 100.0 + 7.0) for s in small]
    m = estimators.DescriptorMatcher("wks", k=30, n_fmap=20).fit(small)
    np.testing.assert_array_equal(m.match(mm, [(0, 1)])[(0, 1)],
                                  m.match(small, [(0, 1)])[(0, 1)])
    s1 = estimators.UnsupervisedFMapMatcher(n_iter=3, n_fmap=10, **TINY)
    a = clone(s1).fit(small).match(small, [(0, 1)])[(0, 1)]
    b = clone(s1).fit(mm).match(mm, [(0, 1)])[(0, 1)]
    np.testing.assert_array_equal(a, b)


def test_stage2_worse_than_its_supervision_warns(small):
    from ncpkit.estimators import CycleConsistencyWarning

    rng = np.random.default_rng(0)
    n = small[0].n_vertices
    perm = {(s, t): rng.permutation(n) for s in range(3) for t in range(s + 1, 3)}
    # perfectly cycle-consistent supervision: p2p_ts is the inverse of p2p_st
    consistent = {**perm, **{(t, s): np.argsort(p) for (s, t), p in perm.items()}}
    with pytest.warns(CycleConsistencyWarning, match="less cycle-consistent"):
        m = estimators.NCPRefiner(n_iter=2, **TINY).fit(small[:3], consistent)
    assert m.cycle_error_ > m.supervision_cycle_error_ == 0
    # independent random maps both ways: any network's maps are more consistent than those
    noisy = {(s, t): rng.integers(0, n, n) for s in range(3) for t in range(3) if s != t}
    with warnings.catch_warnings():
        warnings.simplefilter("error", CycleConsistencyWarning)
        m = estimators.NCPRefiner(n_iter=2, **TINY).fit(small[:3], noisy)
    assert m.cycle_error_ < m.supervision_cycle_error_
    quiet = estimators.NCPRefiner(n_iter=2, check_pairs=0, **TINY).fit(small[:3], consistent)
    assert quiet.cycle_error_ is None


def test_stage2_less_consistent_than_its_input_on_new_shapes_warns(small):
    # the same check as in fit, on shapes stage 2 never saw: in a Pipeline its match gets
    # the previous stage's MatchedShapes, and says when its maps are the worse ones there
    from ncpkit.estimators import CycleConsistencyWarning
    from ncpkit.maps import MatchedShapes, PairMaps

    rng = np.random.default_rng(1)
    n = small[0].n_vertices
    new = small[2:]
    fitted = estimators.NCPRefiner(n_iter=2, **TINY).fit(
        small[:2], {(0, 1): rng.integers(0, n, n), (1, 0): rng.integers(0, n, n)})
    perm = rng.permutation(n)
    consistent = PairMaps.from_dict(new, {(0, 1): perm, (1, 0): np.argsort(perm)})
    feats = [np.zeros((s.n_vertices, 1)) for s in new]
    given = MatchedShapes(new, feats, consistent, source="exact")
    with pytest.warns(CycleConsistencyWarning, match="on these shapes.*exact"):
        maps = fitted.match(given, [(0, 1)])
    assert maps[(0, 1)].shape == (n,)
    own, inp, k = fitted.compare_with_input(given)
    assert inp == 0 < own and k == 1
    noisy = PairMaps.from_dict(new, {(0, 1): rng.integers(0, n, n),
                                     (1, 0): rng.integers(0, n, n)})
    with warnings.catch_warnings():
        warnings.simplefilter("error", CycleConsistencyWarning)
        fitted.match(MatchedShapes(new, feats, noisy), [(0, 1)])
        fitted.match(list(new), [(0, 1)])  # plain shapes: nothing to compare with
        estimators.NCPRefiner(n_iter=2, check_pairs=0, **TINY).fit(
            small[:2], {(0, 1): perm}).match(given, [(0, 1)])
    with pytest.raises(TypeError, match="MatchedShapes"):
        fitted.compare_with_input(list(new))


def _tiny_stage2_and_four_new_shapes():
    """A 2-step stage 2 fitted on random maps of two creatures, four new creatures, its own
    ``MatchedShapes`` of them and their ordered pairs."""
    shapes = make_creatures(6, 200, random_state=3)
    rng = np.random.default_rng(3)
    n = shapes[0].n_vertices
    fitted = estimators.NCPRefiner(n_iter=2, **TINY).fit(
        shapes[:2], {(0, 1): rng.integers(0, n, n), (1, 0): rng.integers(0, n, n)})
    new = shapes[2:]
    pairs = [(s, t) for s in range(4) for t in range(4) if s != t]
    return fitted, new, fitted.transform(new), pairs


def test_shapes_where_stage2_and_its_input_disagree_warn(small):
    # a part swapped in every pair of one shape keeps the cycle error low; the maps move
    from ncpkit.estimators import MapDisagreementWarning
    from ncpkit.maps import MatchedShapes, PairMaps

    # input maps equal to the fitted ones: nothing to say
    fitted, new, own, pairs = _tiny_stage2_and_four_new_shapes()
    with warnings.catch_warnings():
        warnings.simplefilter("error", MapDisagreementWarning)
        fitted.match(own, pairs)
    # the input sends every vertex of new[1] somewhere else, and every vertex to new[1]'s
    # far end: only that shape's pairs disagree
    moved = {p: own.maps[p] if 1 not in p else
             np.full(new[p[0]].n_vertices, np.argmax(new[p[1]].vertices[:, 0]))
             for p in pairs}
    given = MatchedShapes(new, own.features, PairMaps.from_dict(new, moved), source="swapped")
    with pytest.warns(MapDisagreementWarning, match=f"on 1 of 4 shapes.*swapped.*"
                      f"'{new[1].name}'"):
        fitted.match(given, pairs)
    with warnings.catch_warnings():  # check_pairs=0 skips it
        warnings.simplefilter("error", MapDisagreementWarning)
        fitted.set_params(check_pairs=0).match(given, pairs)


def test_shapes_whose_fitted_maps_tear_warn_though_the_input_agrees(monkeypatch):
    # the fitted maps of new[1]'s pairs scatter its vertices (as a part sent to its twin
    # tears along the seam) and the input maps are the same: no disagreement, tears
    from ncpkit.estimators import MapDisagreementWarning, TornMapWarning
    from ncpkit.maps import MatchedShapes, PairMaps
    from ncpkit.metrics import ground_truth_map

    fitted, new, own, pairs = _tiny_stage2_and_four_new_shapes()
    rng = np.random.default_rng(0)
    maps = {p: ground_truth_map(new[p[0]], new[p[1]]) for p in pairs}
    maps = {p: rng.permutation(m) if p[0] == 1 else m for p, m in maps.items()}
    monkeypatch.setattr(fitted, "_fitted_maps", lambda shapes, chosen, computed: {
        p: maps[p] for p in chosen})
    given = MatchedShapes(new, own.features, PairMaps.from_dict(new, maps), source="same")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fitted.match(given, pairs)
    kinds = [w.category for w in caught if issubclass(w.category, MapDisagreementWarning)]
    assert kinds == [TornMapWarning]
    assert f"'{new[1].name}'" in str(next(w.message for w in caught
                                          if w.category is TornMapWarning))
    monkeypatch.undo()  # the real fitted maps, the true input maps: nothing to say
    true = MatchedShapes(new, own.features, PairMaps.from_dict(new, own.maps), source="own")
    with warnings.catch_warnings():
        warnings.simplefilter("error", MapDisagreementWarning)
        fitted.match(true, pairs)


def test_fallback_keeps_the_less_distorted_map_on_flagged_shapes():
    # the input holds other maps (the true ones) of new[1]'s pairs: the check flags new[1],
    # and each of its pairs gets whichever of the two maps is less distorted, the other
    # pairs the model's
    from ncpkit.estimators import MapDisagreementWarning
    from ncpkit.maps import MatchedShapes, PairMaps
    from ncpkit.metrics import geodesic_distortion, ground_truth_map

    fitted, new, own, pairs = _tiny_stage2_and_four_new_shapes()
    given = {p: ground_truth_map(new[p[0]], new[p[1]]) if 1 in p else own.maps[p]
             for p in pairs}
    given = MatchedShapes(new, own.features, PairMaps.from_dict(new, given), source="true")
    with pytest.warns(MapDisagreementWarning, match="less distorted"):
        out = fitted.match(given, pairs)
    took_input = 0
    for p in pairs:
        d_own, d_given = (geodesic_distortion(m[p], new[p[0]], new[p[1]])
                          for m in (own.maps, given.maps))
        expected = given.maps[p] if 1 in p and d_given < d_own else own.maps[p]
        assert np.array_equal(out[p], expected), p
        took_input += 1 in p and d_given < d_own
    assert 0 < took_input < 6  # both kinds of choice happen here
    with pytest.warns(MapDisagreementWarning, match="compare those shapes"):
        kept = fitted.set_params(fallback=None).match(given, pairs)
    assert all(np.array_equal(kept[p], own.maps[p]) for p in pairs)
    assert pickle.loads(pickle.dumps(out))[(0, 1)].shape == (new[0].n_vertices,)
    with pytest.raises(ValueError, match="fallback"):
        estimators.NCPRefiner(n_iter=1, fallback="cycle", **TINY).fit(
            new[:2], {(0, 1): own.maps[(0, 1)]})


def _stage2_on_new_shapes(small, seed):
    """A tiny stage 2 fitted on random maps of two shapes, the other two shapes and its
    own (unrefined) ``MatchedShapes`` of them."""
    rng = np.random.default_rng(seed)
    n = small[0].n_vertices
    fitted = estimators.NCPRefiner(n_iter=2, **TINY).fit(
        small[:2], {(0, 1): rng.integers(0, n, n), (1, 0): rng.integers(0, n, n)})
    new = small[2:]
    return fitted, new, fitted.transform(new)


def test_label_free_check_refines_its_maps_like_a_refined_input(small):
    # projected maps are more cycle-consistent than raw ones whatever their accuracy: given
    # refined input maps, stage 2's maps are refined the same way before the comparison
    from ncpkit.estimators import CycleConsistencyWarning, iterated_projections
    from ncpkit.maps import MatchedShapes

    fitted, new, own = _stage2_on_new_shapes(small, 2)  # own.refiners == (): raw maps
    refiner = iterated_projections(20, 4, bijective=True).fit(own)
    refined = refiner.transform(own)
    assert own.refiners == () and refined.refiners == (refiner,)
    # the input is stage 2's own maps refined: like with like, both errors are equal
    with warnings.catch_warnings():
        warnings.simplefilter("error", CycleConsistencyWarning)
        fitted.match(refined, [(0, 1)])
    ours, given, _ = fitted.compare_with_input(refined)
    assert ours == given
    # the same refined maps, their refinement forgotten: the raw maps look the worse ones
    forgotten = MatchedShapes(new, refined.features, refined.maps, source="forgotten")
    ours_raw, given_raw, _ = fitted.compare_with_input(forgotten)
    assert given_raw == given < ours_raw
    with pytest.warns(CycleConsistencyWarning, match="on these shapes the maps are less"):
        fitted.match(forgotten, [(0, 1)])
    # a model that refines its own maps is compared as it is
    fitted.set_params(zoomout=10, zoomout_init=10, zoomout_subsample=None)
    assert fitted.compare_with_input(refined)[0] != ours
    # in fit too: trained on refined maps, its check refines its own maps first
    with warnings.catch_warnings():
        warnings.simplefilter("error", CycleConsistencyWarning)
        m = estimators.NCPRefiner(n_iter=2, **TINY).fit(refined)
    with pytest.warns(CycleConsistencyWarning, match="the fitted maps are less"):
        plain = estimators.NCPRefiner(n_iter=2, **TINY).fit(list(new), dict(refined.maps))
    assert m.supervision_cycle_error_ == plain.supervision_cycle_error_
    assert m.cycle_error_ < plain.cycle_error_


def test_refiners_chain_in_a_pipeline_and_the_check_applies_them_in_order(small):
    # a coarse-to-fine chain of projections (FAUST_r: 4 at 128, then 2 at 256) is two
    # refiners in a row; the MatchedShapes names both, and stage 2's check replays both
    from sklearn.pipeline import make_pipeline

    from ncpkit.estimators import iterated_projections

    fitted, new, own = _stage2_on_new_shapes(small, 3)
    chain = make_pipeline(iterated_projections(10, 2, bijective=True),
                          iterated_projections(20, 2, bijective=True))
    refined = chain.fit(own).transform(own)
    first, second = (step for _, step in chain.steps)
    assert refined.refiners == (first, second)
    p2p = second.refine(new[0], new[1], first.refine(new[0], new[1], own.maps[(0, 1)]))
    np.testing.assert_array_equal(refined.maps[(0, 1)], p2p)
    ours, given, _ = fitted.compare_with_input(refined)
    assert ours == given
