"""FewShotKeypointDetector and LabelTransfer on generated shapes with exact correspondence.

Every vertex of these creatures is a template point (``n_template == n_vertices``), so the
ground truth is a bijection between any two shapes and the fake matchers below give exact
maps, corrupted where a test says so.
"""

import pickle
import warnings

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.model_selection import GridSearchCV, KFold
from sklearn.pipeline import Pipeline
from sklearn.utils._param_validation import InvalidParameterError

from ncpkit.datasets import make_creatures
from ncpkit.estimators import BaseMatcher, DescriptorMatcher, FewShotKeypointDetector, LabelTransfer
from ncpkit.transfer import (
    bounding_diagonal,
    greedy_cover,
    merge_keypoints,
    transfer_keypoints,
    transfer_labels,
    vote_labels,
)

N_V = 300
TEMPLATE_KPS = {0: 5, 1: 60, 2: 120, 3: 200, 4: 250, 5: 290}  # keypoint id -> template point


@pytest.fixture(scope="module")
def shapes():
    return make_creatures(6, N_V, n_template=N_V, random_state=0)


def exact_map(s, t):
    """p2p_st through the template: vertex corr_s[k] of s goes to corr_t[k] of t."""
    p2p = np.empty(s.n_vertices, dtype=np.int64)
    p2p[s.correspondence] = t.correspondence
    return p2p


def kps_of(shape, ids=None):
    ids = TEMPLATE_KPS if ids is None else {k: TEMPLATE_KPS[k] for k in ids}
    return {k: int(shape.correspondence[tp]) for k, tp in ids.items()}


def far_vertex(shape, v):
    return int(np.argmax(np.linalg.norm(shape.vertices - shape.vertices[v], axis=1)))


class ExactMatcher(BaseMatcher):
    """Exact maps, except: ``detour[(name_s, v)] = u`` sends vertex ``v`` of shape
    ``name_s`` where ``u`` goes (so its cycle error is ``|x_v - x_u|^2``), and ``noise``
    sends that fraction of every map's vertices to random ones (seeded by the pair)."""

    def __init__(self, detour=None, noise=0.0):
        self.detour = detour
        self.noise = noise

    def fit(self, shapes, y=None):
        self.n_shapes_fit_ = len(shapes)
        return self

    def predict(self, shapes):
        return [np.zeros((s.n_vertices, 1)) for s in shapes]

    def match_pair(self, shape_s, shape_t, feat_s=None, feat_t=None):
        p2p = exact_map(shape_s, shape_t)
        for (name, v), u in (self.detour or {}).items():
            if name == shape_s.name:
                p2p[v] = p2p[u]
        if self.noise:
            seed = sum(map(ord, shape_s.name + "->" + shape_t.name))
            rng = np.random.default_rng(seed)
            bad = rng.random(len(p2p)) < self.noise
            p2p[bad] = rng.integers(0, shape_t.n_vertices, bad.sum())
        return p2p


def labels_of(shape, reference):
    """Four parts of the template (by quartiles of x on ``reference``), on ``shape``."""
    x = reference.vertices[reference.correspondence, 0]
    part = np.searchsorted(np.quantile(x, [0.25, 0.5, 0.75]), x)
    lab = np.empty(shape.n_vertices, dtype=np.int64)
    lab[shape.correspondence] = part
    return lab


# ---------------------------------------------------------------------- numpy steps
def test_transfer_keypoints_cycle_error_is_in_squared_diagonals(shapes):
    s, t = shapes[0], shapes[1]
    v = kps_of(s)[0]
    u = far_vertex(s, v)
    st, ts = exact_map(s, t), exact_map(t, s)
    st[v] = st[u]
    c = transfer_keypoints({0: v, 1: kps_of(s)[1]}, st, ts, s.vertices)
    expected = np.sum((s.vertices[v] - s.vertices[u]) ** 2) / bounding_diagonal(s.vertices) ** 2
    np.testing.assert_allclose(c.cycle_error, [expected, 0.0], atol=1e-12)
    # scale-free: the same shape in millimetres gives the same errors
    c_mm = transfer_keypoints({0: v, 1: kps_of(s)[1]}, st, ts, s.vertices * 1000.0)
    np.testing.assert_allclose(c_mm.cycle_error, c.cycle_error, atol=1e-12)


def test_transfer_keypoints_between_shapes_of_different_sizes():
    # p2p_st has n_s entries in [0, n_t), p2p_ts n_t entries in [0, n_s) (it once asked
    # p2p_ts for n_s entries, so any real pair of meshes, e.g. FAUST_r's, failed)
    X = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])      # n_s = 3
    c = transfer_keypoints({0: 0, 1: 2}, p2p_st=[4, 1, 3], p2p_ts=[0, 1, 1, 2, 0],
                           vertices_s=X)                     # n_t = 5
    assert c.target_vertex.tolist() == [4, 3] and c.cycle_error.tolist() == [0.0, 0.0]
    with pytest.raises(ValueError, match="p2p_ts"):
        transfer_keypoints({0: 0}, [4, 1, 3], [0, 1, 5, 2, 0], X)    # value 5 >= n_s
    with pytest.raises(ValueError, match="p2p_st"):
        transfer_keypoints({0: 0}, [4, 1, 3], [0, 1, 1, 2], X)       # 4 >= n_t = 4
    shapes = make_creatures(3, 300, random_state=0) + make_creatures(1, 340, random_state=1)
    fskd = FewShotKeypointDetector(DescriptorMatcher("wks", k=30, n_fmap=20), n_sources=1)
    pred = fskd.fit(shapes[:3], {0: {0: 3, 1: 40}}).predict(shapes[3:], return_details=True)
    assert set(pred[0][0]) <= {0, 1} and len(pred[1][0]) == 2


def test_merge_keypoints_filter_and_merge_switches():
    Y = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    from ncpkit.transfer import KeypointCandidates

    c = KeypointCandidates(source=np.array([0, 1, 2]), keypoint_id=np.array([7, 7, 7]),
                           source_vertex=np.zeros(3, int), target_vertex=np.array([0, 3, 2]),
                           cycle_error=np.array([0.02, 0.0, 0.5]), kept=np.ones(3, bool),
                           weight=np.full(3, np.nan))
    kps, det = merge_keypoints(c, Y)
    w = np.exp(-2.0)
    np.testing.assert_allclose(det.weight, [w / (1 + w), 1 / (1 + w), 0.0])
    assert kps == {7: 3}  # mean 3 / (1 + e^-2) = 2.64: vertex 3
    assert merge_keypoints(c, Y, merge=False)[0] == {7: 3}  # the smallest error
    assert merge_keypoints(c, Y, cycle_filter=False, merge=False)[0] == {7: 3}
    kps_all, det_all = merge_keypoints(c, Y, cycle_filter=False, sigma=10.0)
    assert det_all.kept.all() and kps_all == {7: 2}  # near-uniform mean of 0, 3, 2
    assert merge_keypoints(c, Y, nu=0.01)[0] == {7: 3}
    assert merge_keypoints(c, Y, nu=-0.0)[0] == {7: 3}
    assert merge_keypoints(c.__class__(*[a[2:] for a in vars(c).values()]), Y)[0] == {}


def test_vote_labels_majority_and_ties_to_the_first():
    assert vote_labels([[1, 1, 2], [1, 3, 3], [2, 4, 3]]).tolist() == [1, 1, 3]
    assert transfer_labels(np.array([4, 5]), [1, 1, 0]).tolist() == [5, 5, 4]
    with pytest.raises(ValueError, match="same length"):
        vote_labels([[0, 1], [0]])


def test_greedy_cover_breaks_ties_by_random_state():
    sets = [{0, 1}, {2, 3}, {4, 5}]
    first = {greedy_cover(sets, 1, random_state=r)[0] for r in range(20)}
    assert first == {0, 1, 2}  # a random one of the tied sets
    assert greedy_cover(sets, 3, random_state=3) == greedy_cover(sets, 3, random_state=3)
    assert sorted(greedy_cover(sets, 5)) == [0, 1, 2]


# ---------------------------------------------------------------------- FSKD
def test_exact_maps_recover_the_keypoints_exactly(shapes):
    kps = {i: kps_of(shapes[i]) for i in range(3)}
    fskd = FewShotKeypointDetector(ExactMatcher()).fit(shapes, kps)
    assert fskd.keypoint_ids_ == sorted(TEMPLATE_KPS) and fskd.uncovered_ids_ == []
    pred, details = fskd.predict(shapes[3:], return_details=True)
    assert pred == [kps_of(t) for t in shapes[3:]]
    for d in details:
        assert len(d) == 3 * len(TEMPLATE_KPS) and d.kept.all()
        np.testing.assert_allclose(d.cycle_error, 0.0, atol=1e-12)
        assert set(d.source.tolist()) == set(fskd.sources_)


def test_cycle_filter_drops_corrupted_keypoints(shapes):
    # id 2 exists on source 0 only, and its map sends it far away; id 0 is corrupted on
    # source 1 but sources 0 and 2 carry it correctly
    kps = {0: kps_of(shapes[0]), 1: kps_of(shapes[1], [0, 1]), 2: kps_of(shapes[2], [0, 1])}
    v2, v0 = kps[0][2], kps[1][0]
    detour = {(shapes[0].name, v2): far_vertex(shapes[0], v2),
              (shapes[1].name, v0): far_vertex(shapes[1], v0)}
    matcher = ExactMatcher(detour=detour)
    fskd = FewShotKeypointDetector(matcher).fit(shapes, kps)
    pred, details = fskd.predict(shapes[3:], return_details=True)
    for t, p, d in zip(shapes[3:], pred, details):
        truth = kps_of(t)
        assert 2 not in p  # dropped: no source keeps it
        assert p == {k: truth[k] for k in truth if k != 2}
        bad = (d.keypoint_id == 2) | ((d.keypoint_id == 0) & (d.source == 1))
        assert not d.kept[bad].any() and d.kept[~bad].all()
        assert (d.cycle_error[bad] > 0.05).all()
    # without the filter the keypoint no source carries well comes back, wrong; where good
    # candidates exist, the merge weights alone discount the bad one (exp(-l / sigma) ~ 0)
    unfiltered = clone(fskd).set_params(cycle_filter=False).fit(shapes, kps)
    pred, details = unfiltered.predict(shapes[3:], return_details=True)
    for t, p, d in zip(shapes[3:], pred, details):
        assert 2 in p and p[2] != kps_of(t)[2]
        assert p[0] == kps_of(t)[0]
        assert d.kept.all() and d.weight[(d.keypoint_id == 0) & (d.source == 1)] < 1e-6


def test_merge_weights_favour_the_consistent_source(shapes):
    s_good, s_off = shapes[0], shapes[1]
    v = kps_of(s_off)[3]
    # a vertex about 0.14 diagonals away: cycle error 0.02 (kept, weight e^-2 relative)
    d2 = np.sum((s_off.vertices - s_off.vertices[v]) ** 2, axis=1)
    d2 /= bounding_diagonal(s_off.vertices) ** 2
    u = int(np.argmin(np.abs(d2 - 0.02)))
    fskd = FewShotKeypointDetector(ExactMatcher(detour={(s_off.name, v): u}), n_sources=2)
    fskd.fit(shapes, {0: kps_of(s_good, [3]), 1: kps_of(s_off, [3])})
    t = shapes[4]
    (p,), (d,) = fskd.predict([t], return_details=True)
    good = d.source == 0
    w = np.exp(-d2[u] / 0.01)
    np.testing.assert_allclose(d.weight[good], 1 / (1 + w))
    np.testing.assert_allclose(d.weight[~good], w / (1 + w))
    y_good = t.vertices[kps_of(t)[3]]
    y_off = t.vertices[exact_map(s_off, t)[u]]
    mean = (y_good + w * y_off) / (1 + w)
    assert p[3] == int(np.argmin(np.linalg.norm(t.vertices - mean, axis=1)))
    x = t.vertices[p[3]]
    assert np.linalg.norm(x - y_good) < np.linalg.norm(x - y_off)
    # without merging, the consistent source's candidate alone
    assert fskd.set_params(merge=False).predict([t])[0] == {3: kps_of(t)[3]}


def test_greedy_cover_picks_the_sources_covering_most_ids(shapes):
    subsets = {0: [0, 1], 1: [0, 1, 2, 3], 2: [4, 5], 3: [2, 3, 4]}
    kps = {i: kps_of(shapes[i], ids) for i, ids in subsets.items()}
    fskd = FewShotKeypointDetector(ExactMatcher(), n_sources=2).fit(shapes, kps)
    assert fskd.sources_ == [1, 2] and fskd.uncovered_ids_ == []
    one = clone(fskd).set_params(n_sources=1).fit(shapes, kps)
    assert one.sources_ == [1] and one.uncovered_ids_ == [4, 5]
    assert set(one.predict(shapes[4:5])[0]) == {0, 1, 2, 3}


def test_predict_on_a_source_returns_its_own_keypoints(shapes):
    kps = {0: {0: 11, 1: 22}, 1: {0: 33}}
    fskd = FewShotKeypointDetector(ExactMatcher(noise=0.5), n_sources=2).fit(shapes, kps)
    assert fskd.predict(shapes[:2]) == [{0: 11, 1: 22}, {0: 33}]


def test_string_ids_and_list_annotations(shapes):
    kps = [{"nose": kps_of(s)[0], "tail": kps_of(s)[5]} if i < 2 else None
           for i, s in enumerate(shapes)]
    fskd = FewShotKeypointDetector(ExactMatcher(), n_sources=None).fit(shapes, kps)
    assert fskd.keypoint_ids_ == ["nose", "tail"] and fskd.sources_ in ([0, 1], [1, 0])
    assert fskd.predict(shapes[5:]) == [{"nose": kps_of(shapes[5])[0],
                                         "tail": kps_of(shapes[5])[5]}]


def test_point_clouds_work_as_meshes_do(shapes):
    from ncpkit import Shape

    clouds = [Shape(s.vertices, None, name=s.name, correspondence=s.correspondence)
              for s in shapes]
    kps = {0: kps_of(clouds[0]), 1: kps_of(clouds[1], [0]), 2: None}
    fskd = FewShotKeypointDetector(ExactMatcher(), n_sources=2).fit(clouds, kps)
    assert fskd.predict(clouds[3:]) == [kps_of(t) for t in clouds[3:]]
    lt = LabelTransfer(ExactMatcher()).fit(clouds, {1: labels_of(clouds[1], clouds[0])})
    np.testing.assert_array_equal(lt.predict(clouds[2:3])[0], labels_of(clouds[2], clouds[0]))


def test_keypoint_ids_restricts_detection(shapes):
    kps = {i: kps_of(shapes[i]) for i in range(2)}
    fskd = FewShotKeypointDetector(ExactMatcher(), n_sources=2,
                                   keypoint_ids=[4, 1]).fit(shapes, kps)
    assert fskd.keypoint_ids_ == [1, 4]
    assert set(fskd.predict(shapes[3:4])[0]) == {1, 4}


def test_fskd_with_a_real_matcher_and_a_pipeline(shapes):
    kps = {i: kps_of(shapes[i]) for i in range(3)}
    pipe = Pipeline([("m", DescriptorMatcher("wks", k=30, n_fmap=20))])
    fskd = FewShotKeypointDetector(pipe).fit(shapes, kps)
    truth = [kps_of(t) for t in shapes[3:]]
    score = fskd.score(shapes[3:], dict(zip(range(3), truth)), threshold=0.1)
    assert 0.0 <= score <= 1.0
    with pytest.raises(TypeError, match="no match"):
        FewShotKeypointDetector(Pipeline([("p", "passthrough")])).fit(shapes, kps)


def test_a_frozen_matcher_is_reused_not_refitted(shapes):
    from sklearn.frozen import FrozenEstimator

    kps = {0: kps_of(shapes[0]), 1: kps_of(shapes[1])}
    first = FewShotKeypointDetector(ExactMatcher(), n_sources=2).fit(shapes, kps)
    frozen = FrozenEstimator(first.matcher_)
    again = FewShotKeypointDetector(frozen, n_sources=2).fit(shapes, kps)
    assert again.matcher_ is frozen and clone(again).matcher is frozen
    assert again.predict(shapes[3:]) == first.predict(shapes[3:])
    pipe = Pipeline([("m", DescriptorMatcher("xyz", method="nn"))]).fit(shapes)
    lt = LabelTransfer(FrozenEstimator(pipe)).fit(shapes, {0: labels_of(shapes[0], shapes[0])})
    assert lt.predict(shapes[1:2])[0].shape == (N_V,)
    with pytest.raises(TypeError, match="no match"):
        LabelTransfer(FrozenEstimator(Pipeline([("p", "passthrough")]))).fit(
            shapes, {0: np.zeros(N_V, int)})


def test_fskd_clone_pickle_and_grid_search(shapes):
    kps_list = [kps_of(s) for s in shapes]
    detour = {(s.name, kps_of(s)[0]): far_vertex(s, kps_of(s)[0]) for s in shapes}
    est = FewShotKeypointDetector(ExactMatcher(detour=detour), n_sources=2)
    assert clone(est).get_params()["nu"] == 0.05
    fitted = est.fit(shapes, kps_list)
    again = pickle.loads(pickle.dumps(fitted))
    assert again.predict(shapes[3:]) == fitted.predict(shapes[3:])
    grid = GridSearchCV(est, {"cycle_filter": [False, True]}, cv=KFold(2),
                        error_score="raise").fit(shapes, kps_list)
    assert grid.best_params_ == {"cycle_filter": True}
    n = len(TEMPLATE_KPS)  # filtered: id 0 missed (FN); unfiltered: also a false positive
    np.testing.assert_allclose(grid.cv_results_["mean_test_score"], [(n - 1) / (n + 1),
                                                                     (n - 1) / n])


# ---------------------------------------------------------------------- bad inputs
def test_bad_keypoint_inputs_name_the_problem(shapes):
    est = FewShotKeypointDetector(ExactMatcher())
    good = {0: kps_of(shapes[0]), 1: kps_of(shapes[1])}
    with pytest.raises(ValueError, match=r"keypoint_ids \[99\] are on none of the labelled"):
        clone(est).set_params(keypoint_ids=[0, 99]).fit(shapes, good)
    with pytest.raises(ValueError, match=r"shape 1 \('creature_001'\): keypoint 3 is on "
                                         r"vertex 5000, which does not exist"):
        est.fit(shapes, {0: kps_of(shapes[0]), 1: {3: 5000}})
    with pytest.raises(ValueError, match="shape index 6 is out of range"):
        est.fit(shapes, {6: {0: 1}})
    with pytest.raises(ValueError, match="shape index -1 is out of range"):
        est.fit(shapes, {-1: {0: 1}})
    with pytest.raises(ValueError, match="no shape carries a keypoint"):
        est.fit(shapes, {0: {}, 1: {}})
    with pytest.raises(ValueError, match="keypoints are required"):
        est.fit(shapes)
    with pytest.raises(ValueError, match="a list of 2 entries for 6 shapes"):
        est.fit(shapes, [kps_of(shapes[0]), None])
    with pytest.raises(TypeError, match="all ints or all strings"):
        est.fit(shapes, {0: {0: 1}, 1: {"a": 2}})
    with pytest.raises(TypeError, match=r"shape 0 \('creature_000'\): keypoint 0 must be on a "
                                        "vertex index"):
        est.fit(shapes, {0: {0: 1.5}})
    with pytest.raises(InvalidParameterError, match="'nu' parameter"):
        clone(est).set_params(nu=-1.0).fit(shapes, good)
    with pytest.raises(InvalidParameterError, match="'matcher' parameter"):
        FewShotKeypointDetector(matcher="wks").fit(shapes, good)


def test_fewer_labelled_shapes_than_sources_warns_and_uses_all(shapes):
    with pytest.warns(UserWarning, match="n_sources=3 but only 2 shapes carry keypoints"):
        fskd = FewShotKeypointDetector(ExactMatcher()).fit(
            shapes, {0: kps_of(shapes[0]), 4: kps_of(shapes[4], [1])})
    assert fskd.sources_ == [0, 4]
    with pytest.warns(UserWarning, match=r"keypoint ids \[1\] are on none of the 1 chosen"):
        FewShotKeypointDetector(ExactMatcher(), n_sources=1, keypoint_ids=[0, 1, 2]).fit(
            shapes, {0: kps_of(shapes[0], [0, 2, 3]), 4: kps_of(shapes[4], [1])})


def test_unfitted_refuses_to_predict(shapes):
    from sklearn.exceptions import NotFittedError

    with pytest.raises(NotFittedError):
        FewShotKeypointDetector().predict(shapes[:1])
    with pytest.raises(NotFittedError):
        LabelTransfer().predict(shapes[:1])


# ---------------------------------------------------------------------- labels
def test_label_transfer_with_exact_maps_has_iou_one(shapes):
    labels = {i: labels_of(shapes[i], shapes[0]) for i in range(2)}
    lt = LabelTransfer(ExactMatcher()).fit(shapes, labels)
    assert lt.classes_.tolist() == [0, 1, 2, 3] and len(lt.sources_) == 1
    pred = lt.predict(shapes[2:])
    for t, p in zip(shapes[2:], pred):
        np.testing.assert_array_equal(p, labels_of(t, shapes[0]))
    truth = {i: labels_of(t, shapes[0]) for i, t in enumerate(shapes[2:])}
    assert lt.score(shapes[2:], truth) == 1.0


def test_vote_over_three_sources_beats_one_corrupted_source(shapes):
    labels = {i: labels_of(shapes[i], shapes[0]) for i in range(3)}
    truth = {j: labels_of(t, shapes[0]) for j, t in enumerate(shapes[3:])}
    noisy = ExactMatcher(noise=0.3)
    one = LabelTransfer(noisy, n_sources=1).fit(shapes, labels).score(shapes[3:], truth)
    three = LabelTransfer(noisy, n_sources=3).fit(shapes, labels).score(shapes[3:], truth)
    assert three > one + 0.1, (one, three)


def test_label_transfer_negative_labels_grid_search_and_pickle(shapes):
    labs = [labels_of(s, shapes[0]) - 1 for s in shapes]  # -1 is a label like any other
    lt = LabelTransfer(ExactMatcher(noise=0.3), n_sources=3)
    fitted = lt.fit(shapes, labs)
    assert fitted.classes_.tolist() == [-1, 0, 1, 2]
    again = pickle.loads(pickle.dumps(fitted))
    np.testing.assert_array_equal(again.predict(shapes[4:])[0], fitted.predict(shapes[4:])[0])
    grid = GridSearchCV(lt, {"n_sources": [1, 3]}, cv=KFold(2), error_score="raise")
    grid.fit(shapes, labs)
    assert grid.best_params_ == {"n_sources": 3}


def test_bad_label_inputs_name_the_problem(shapes):
    lt = LabelTransfer(ExactMatcher())
    with pytest.raises(ValueError, match=r"labels of shape 2 \('creature_002'\): expected one "
                                         r"label per vertex \(300\)"):
        lt.fit(shapes, {0: np.zeros(N_V, int), 2: np.zeros(N_V - 1, int)})
    with pytest.raises(ValueError, match="labels must be integers"):
        lt.fit(shapes, {0: np.full(N_V, 0.5)})
    with pytest.raises(ValueError, match="labels must be integers"):
        lt.fit(shapes, {0: np.array(["a"] * N_V)})
    with pytest.raises(ValueError, match="shape index 9 is out of range"):
        lt.fit(shapes, {9: np.zeros(N_V, int)})
    with pytest.raises(ValueError, match="no shape is labelled"):
        lt.fit(shapes, [None] * len(shapes))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lt.fit(shapes, {0: np.zeros(N_V, int)})  # n_sources=1: no warning
    with pytest.warns(UserWarning, match="n_sources=2 but only 1 shapes carry labels"):
        LabelTransfer(ExactMatcher(), n_sources=2).fit(shapes, {0: np.zeros(N_V, int)})
