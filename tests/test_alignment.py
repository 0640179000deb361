"""Alignment about the up axis: rotations, 2-D Procrustes, synchronisation, AxisAligner."""

import pickle
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from sklearn.base import BaseEstimator, clone
from sklearn.frozen import FrozenEstimator
from sklearn.utils._param_validation import InvalidParameterError

from ncpkit.datasets import make_creatures
from ncpkit.estimators import AxisAligner, RotationAligner
from ncpkit.geometry.alignment import (
    agreement,
    align_about_axis,
    axis_rotation_fit,
    check_synchronization,
    axis_rotation,
    estimate_axis_rotation,
    estimate_rotation,
    proper_pairs,
    rotate_shape,
    rotation_angle,
    synchronize_axis_rotations,
    synchronize_rotations,
    trimmed_rotation,
    vote_angle,
)
from ncpkit.metrics import ground_truth_map


def _wrap_deg(a):
    return np.degrees((np.asarray(a) + np.pi) % (2 * np.pi) - np.pi)


@pytest.fixture(scope="module")
def creatures():
    return make_creatures(6, 400, random_state=0)


TRUE = np.array([0.0, 2.0, -1.0, 0.5, 3.0, -2.5])


def _turn(shapes, angles, axis="y"):
    return [s.with_vertices(s.vertices @ axis_rotation(a, axis).T) for s, a in zip(shapes, angles)]


class OracleMatcher(BaseEstimator):
    """Ground-truth maps, so that AxisAligner's plumbing is tested on its own."""

    def fit(self, shapes, y=None):
        self.fitted_ = True
        self.n_fits_ = getattr(self, "n_fits_", 0) + 1
        return self

    def match(self, shapes, pairs):
        return {(s, t): ground_truth_map(shapes[s], shapes[t]) for s, t in pairs}


@pytest.mark.parametrize("axis,src,dst", [("x", 1, 2), ("y", 2, 0), ("z", 0, 1)])
def test_axis_rotation_is_right_handed(axis, src, dst):
    R = axis_rotation(np.pi / 2, axis)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)
    np.testing.assert_allclose(R @ np.eye(3)[src], np.eye(3)[dst], atol=1e-12)


def test_axis_rotation_rejects_bad_axis():
    with pytest.raises(ValueError, match="axis"):
        axis_rotation(1.0, "up")


def test_estimate_axis_rotation_recovers_angle_despite_translation_and_noise():
    rng = np.random.RandomState(0)
    X = rng.randn(200, 3)
    Y = X @ axis_rotation(2.5, "y").T + [1.0, -2.0, 3.0] + 0.01 * rng.randn(200, 3)
    assert abs(_wrap_deg(estimate_axis_rotation(X, Y, "y") - 2.5)) < 1.0
    assert abs(_wrap_deg(estimate_axis_rotation(Y, X, "y") + 2.5)) < 1.0


def test_estimate_axis_rotation_flags_mirrored_matches():
    rng = np.random.RandomState(0)
    X = rng.randn(300, 3) * [2.0, 1.0, 0.5]  # wider (x) than deep (z), like a body
    turned = X @ axis_rotation(0.3, "y").T
    assert estimate_axis_rotation(X, turned, return_mirror=True)[1] is False
    mirrored = turned * [-1.0, 1.0, 1.0]  # a left-right flip after the turn
    theta, flip = estimate_axis_rotation(X, mirrored, return_mirror=True)
    assert flip is True
    assert abs(abs(_wrap_deg(theta - 0.3)) - 180) < 60  # reads as about a half turn


def test_proper_pairs_drops_mirrored_unless_it_disconnects():
    rel = {(0, 1): 0.1, (1, 2): 0.2, (0, 2): 3.0}
    assert proper_pairs(rel, {(0, 2)}, 3) == {(0, 1): 0.1, (1, 2): 0.2}
    assert proper_pairs(rel, {(0, 1), (1, 2)}, 3) == rel  # shape 1 would be cut off


def test_estimate_axis_rotation_errors():
    with pytest.raises(ValueError, match="matching"):
        estimate_axis_rotation(np.zeros((5, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="weights"):
        estimate_axis_rotation(np.ones((5, 3)), np.ones((5, 3)), weights=np.zeros(5))


def test_synchronize_outvotes_flipped_pairs():
    rng = np.random.RandomState(1)
    n = 12
    phi = rng.uniform(-np.pi, np.pi, n)
    phi -= phi[0]
    rel = {}
    for s in range(n):
        for t in range(s + 1, n):
            noise = 0.03 * rng.randn() + (np.pi if rng.rand() < 0.2 else 0.0)
            rel[(s, t)] = phi[s] - phi[t] + noise
    est, res = synchronize_axis_rotations(n, rel)
    assert est[0] == 0.0
    assert np.max(np.abs(_wrap_deg(est - phi))) < 5.0
    assert res.shape == (n,) and np.all(res < np.radians(30))


def test_synchronize_errors():
    with pytest.raises(ValueError, match="connect"):
        synchronize_axis_rotations(4, {(0, 1): 0.0, (2, 3): 0.0})
    with pytest.raises(ValueError, match="reference"):
        synchronize_axis_rotations(2, {(0, 1): 0.0}, reference=5)


def test_align_about_axis_with_exact_maps(creatures):
    # one creature turned six ways: exact maps must give back the same shape six times
    turned = _turn([creatures[0]] * 6, TRUE)
    identity = np.arange(creatures[0].n_vertices)
    maps = {(s, t): identity for s in range(6) for t in range(s + 1, 6)}
    aligned, phi = align_about_axis(turned, maps, "y")
    np.testing.assert_allclose(_wrap_deg(phi), _wrap_deg(TRUE[0] - TRUE), atol=1e-6)
    for a in aligned:
        np.testing.assert_allclose(a.vertices - a.vertices.mean(0),
                                   turned[0].vertices - turned[0].vertices.mean(0), atol=1e-9)
        assert a.name == turned[0].name
        assert np.array_equal(a.correspondence, turned[0].correspondence)
    with pytest.raises(ValueError, match="one entry per vertex"):
        align_about_axis(turned, {(0, 1): np.zeros(3, dtype=int)})


def test_axis_aligner_fit_transform_and_new_shapes(creatures):
    turned = _turn(creatures, TRUE)
    al = AxisAligner(matcher=OracleMatcher(), n_partners=2, n_references=2).fit(turned[:4])
    assert al.angles_.shape == (4,) and len(al.references_) == 2
    # different creatures: the best rotation between two of them is a few degrees off
    np.testing.assert_allclose(_wrap_deg(al.angles_), _wrap_deg(-TRUE[:4]), atol=5.0)
    # new shapes are turned to the heading of the fitted collection
    np.testing.assert_allclose(_wrap_deg(al.angles(turned[4:])), _wrap_deg(-TRUE[4:]),
                               atol=5.0)
    out = al.transform(turned[4:])
    assert [s.name for s in out] == [s.name for s in turned[4:]]
    assert np.array_equal(out[0].faces, turned[4].faces)
    # fitted shapes keep their synchronised angle; the inputs are left untouched
    before = turned[1].vertices.copy()
    np.testing.assert_allclose(al.angles([turned[1]]), al.angles_[[1]], atol=1e-9)
    assert np.array_equal(turned[1].vertices, before)


def test_vote_angle_ignores_a_half_turned_minority():
    rng = np.random.RandomState(0)
    right = 0.4 + np.radians(rng.uniform(-5, 5, 6))
    flipped = 0.4 + np.pi + np.radians(rng.uniform(-10, 10, 5))
    got = vote_angle(np.concatenate([flipped, right]), np.radians(30))
    assert abs(_wrap_deg(got - np.mean(right))) < 1e-6
    assert abs(_wrap_deg(vote_angle([np.pi - 0.01, -np.pi + 0.01]) - np.pi)) < 1e-6  # wraps
    with pytest.raises(ValueError, match="at least one"):
        vote_angle([])


def test_axis_aligner_joint_transform(creatures):
    turned = _turn(creatures, TRUE)
    al = AxisAligner(matcher=OracleMatcher(), n_partners=2, n_references=2).fit(turned[:3])
    each = al.angles(turned[3:])
    joint = al.set_params(joint_transform=True).angles(turned[3:])
    np.testing.assert_allclose(_wrap_deg(joint), _wrap_deg(-TRUE[3:]), atol=5.0)
    np.testing.assert_allclose(_wrap_deg(joint - each), 0.0, atol=5.0)
    assert len(al.transform(turned[3:])) == 3
    # one shape alone has nothing to synchronise with: the per-shape rule
    np.testing.assert_allclose(al.angles(turned[3:4]), each[:1], atol=1e-9)
    # the fitted shapes keep their fitted angles
    np.testing.assert_allclose(al.angles(turned[:3]), al.angles_, atol=1e-9)  # angles_[0] ~ 0


def test_axis_aligner_references_come_from_the_better_half(creatures):
    turned = _turn(creatures, TRUE)
    al = AxisAligner(matcher=OracleMatcher(), n_partners=None, n_references=2,
                     random_state=1).fit(turned)
    good = set(np.argsort(al.residuals_, kind="stable")[:3])
    names = [s.name for s in turned]
    picked = {names.index(r.name) for r in al.references_}
    assert len(picked) == 2 and picked <= good
    # as many references as fitted shapes: every shape is one
    al = AxisAligner(matcher=OracleMatcher(), n_partners=None, n_references=50).fit(turned[:3])
    assert len(al.references_) == 3


def test_axis_aligner_is_an_estimator(creatures):
    al = AxisAligner(n_partners=3, axis="z")
    assert clone(al).get_params() == al.get_params()
    fitted = AxisAligner(matcher=OracleMatcher(), n_partners=2).fit(creatures[:3])
    again = pickle.loads(pickle.dumps(fitted))
    np.testing.assert_allclose(again.angles(creatures[3:4]), fitted.angles(creatures[3:4]),
                               atol=1e-9)  # radians, near 0 for an unturned creature


@pytest.mark.parametrize("params,match", [({"axis": "up"}, "axis"),
                                          ({"n_partners": 0}, "n_partners"),
                                          ({"n_references": 0}, "n_references"),
                                          ({"outlier_angle": 0}, "outlier_angle"),
                                          ({"min_gain": 2.0}, "min_gain"),
                                          ({"clusters": 0}, "clusters"),
                                          ({"clusters": "many"}, "clusters"),
                                          ({"joint_transform": True, "clusters": 2},
                                           "joint_transform")])
def test_axis_aligner_bad_params(creatures, params, match):
    with pytest.raises(ValueError, match=match):
        AxisAligner(**params).fit(creatures[:2])


def test_axis_aligner_needs_two_shapes(creatures):
    with pytest.raises(ValueError):
        AxisAligner().fit(creatures[:1])


@pytest.mark.slow
def test_axis_aligner_smal_headings(shared_data):
    """SMAL_r animals face their own ways; WKS + fmap maps recover most headings."""
    from ncpkit.datasets import load_smal_r

    shapes = load_smal_r(shared_data / "SMAL_r", split="test").shapes
    al = AxisAligner(n_partners=4).fit(shapes)
    ref = shapes[0]
    gt = np.array([estimate_axis_rotation(s.vertices[s.correspondence],
                                          ref.vertices[ref.correspondence]) for s in shapes])
    d = al.angles_ - gt
    ok = np.abs(_wrap_deg(d - vote_angle(d))) < 20  # up to one turn of the whole set
    assert ok.mean() >= 0.8, [s.name for s, g in zip(shapes, ok) if not g]


def test_axis_aligner_in_a_pipeline(creatures):
    from sklearn.pipeline import Pipeline

    from ncpkit.estimators import UnsupervisedFMapMatcher

    turned = _turn(creatures, TRUE)
    pipe = Pipeline([("align", AxisAligner(matcher=OracleMatcher(), n_partners=2)),
                     ("stage1", UnsupervisedFMapMatcher(n_iter=2, n_fmap=10, k=30, width=32,
                                                        n_blocks=2, out_channels=32,
                                                        random_state=0))])
    pipe.fit(turned[:4])
    assert pipe[-1].n_iter_ == 2
    assert np.isfinite(pipe.score(turned[4:]))  # the new shapes are aligned first



@pytest.mark.slow
def test_axis_aligner_turns_back_faust_pose_8(shared_data):
    """FAUST_r's pose 8 faces about 90 degrees away, and WKS maps from it often flip left
    and right (a half turn on a human): the orientation term and the vote over several
    references still turn it back."""
    from ncpkit.datasets import load_faust_r
    from ncpkit.estimators import DescriptorMatcher

    shapes = load_faust_r(shared_data / "FAUST_r", split="all").shapes
    fit, new = shapes[:80:8], [shapes[94], shapes[98]]
    matcher = DescriptorMatcher("wks", n_fmap=30, solver="energy", lam_orient=1.0)
    al = AxisAligner(matcher=matcher, n_partners=4).fit(fit)
    for s in al.transform(new):
        err = [estimate_axis_rotation(s.vertices[s.correspondence],
                                      r.vertices[r.correspondence]) for r in al.references_]
        assert abs(np.median(_wrap_deg(err))) < 20, (s.name, _wrap_deg(err))


# ---------------------------------------------------------------- the label-free check
class TwoClassMatcher(OracleMatcher):
    """Ground truth within a class (shape index < split or >= split), garbage across."""

    def __init__(self, split=4):
        self.split = split

    def match(self, shapes, pairs):
        rng = np.random.RandomState(0)
        out = {}
        for s, t in pairs:
            if (s < self.split) == (t < self.split):
                out[(s, t)] = ground_truth_map(shapes[s], shapes[t])
            else:  # smooth-looking but unrelated: a random rotation of t's vertex order
                out[(s, t)] = rng.randint(0, shapes[t].n_vertices, shapes[s].n_vertices)
        return out


def test_axis_rotation_fit_coherence():
    rng = np.random.RandomState(0)
    X = rng.randn(200, 3)
    theta, flip, rho = axis_rotation_fit(X, 2.0 * X @ axis_rotation(-0.7, "y").T + 1.0)
    assert abs(theta + 0.7) < 1e-9 and not flip and abs(rho - 1) < 1e-9
    assert axis_rotation_fit(X, rng.randn(200, 3))[2] < 0.3
    assert estimate_axis_rotation(X, X @ axis_rotation(0.3, "y").T) == pytest.approx(0.3)


def test_check_synchronization_held_out_agreement():
    rng = np.random.RandomState(2)
    n = 10
    phi = rng.uniform(-np.pi, np.pi, n)
    rel = {(s, t): phi[s] - phi[t] + 0.02 * rng.randn() for s in range(n)
           for t in range(s + 1, n)}
    check = check_synchronization(n, rel)
    assert check.after[0] == 1.0 and check.before[0] < 0.4 and check.n_checked[0] == len(rel)
    # pairs that carry no heading: held out, the synchronisation predicts them no better
    # than leaving the shapes alone does
    noise = {p: rng.uniform(-np.pi, np.pi) for p in rel}
    check = check_synchronization(n, noise)
    assert check.after[0] < check.before[0] + 0.1
    assert agreement(np.zeros(0)) != agreement(np.zeros(0))  # NaN


def test_axis_aligner_check_still_aligns_a_consistent_collection(creatures):
    turned = _turn(creatures, TRUE)
    al = AxisAligner(matcher=OracleMatcher(), n_partners=None).fit(turned)
    assert al.aligned_clusters_.all() and al.agreement_after_ > al.agreement_before_ + 0.5
    np.testing.assert_allclose(_wrap_deg(al.angles_ - al.angles_[0]),
                               _wrap_deg(-TRUE + TRUE[0]), atol=5.0)
    # an aligned collection: nothing to gain, left as it is and no warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        al = AxisAligner(matcher=OracleMatcher(), n_partners=None).fit(creatures)
    np.testing.assert_allclose(al.angles_, 0.0, atol=1e-12)


def test_axis_aligner_significant_gain_turns_a_few_shapes_facing_away(creatures, monkeypatch):
    import ncpkit.estimators.align as align_module

    # one shape of six turned away: only its pairs can gain, too few for a 60-point
    # margin, enough for the sign test; an aligned collection is left as it is
    angles = np.zeros(len(creatures))
    angles[1] = 1.6
    turned = _turn(creatures, angles)
    kw = dict(matcher=OracleMatcher(), n_partners=None)
    check = AxisAligner(min_gain=0.6, **kw).fit(turned)
    assert not check.aligned_clusters_.any()
    monkeypatch.setattr(align_module, "SIGNIFICANT_SHARE", 0.6)  # the sign test alone
    sign = AxisAligner(min_gain="significant", **kw).fit(turned)
    assert sign.aligned_clusters_.all()
    np.testing.assert_allclose(_wrap_deg(sign.angles_ - sign.angles_[0]),
                               _wrap_deg(-angles + angles[0]), atol=5.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        al = AxisAligner(min_gain="significant", **kw).fit(creatures)
    np.testing.assert_allclose(al.angles_, 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="min_gain"):
        AxisAligner(min_gain="sometimes", **kw).fit(creatures)


def test_axis_aligner_references_do_not_depend_on_the_check(creatures, monkeypatch):
    # the check draws its folds from a copy of the generator, so the references (and the
    # turns of new shapes) are those an aligner without the check draws; drawing from the
    # generator itself changed them and flipped two SMAL_r test hippos
    import ncpkit.estimators.align as align_module

    turned = _turn(creatures, TRUE)
    kw = dict(matcher=OracleMatcher(), n_partners=3, n_references=1)
    names = [[r.name for r in AxisAligner(random_state=seed, **kw).fit(turned).references_]
             for seed in range(4)]
    original = align_module.check_synchronization

    def greedy(*args, random_state=None, **kwargs):  # a check that draws more numbers
        out = original(*args, random_state=random_state, **kwargs)
        random_state.rand(1000)
        return out

    monkeypatch.setattr(align_module, "check_synchronization", greedy)
    again = [[r.name for r in AxisAligner(random_state=seed, **kw).fit(turned).references_]
             for seed in range(4)]
    assert again == names


@pytest.fixture(scope="module")
def two_classes():
    """4 creatures of one kind turned about y, 4 of another (no ears, other limbs) as loaded."""
    a = _turn(make_creatures(4, 400, random_state=0), TRUE[:4])
    b = make_creatures(4, 400, n_limbs=3, random_state=5)
    return a + b


def _within_class_share(shapes, angles, split=4, tol=20.0):
    """Share of within-class pairs facing within ``tol`` degrees (ground-truth headings)."""
    out = _turn(shapes, angles)
    pairs = [(s, t) for s in range(len(out)) for t in range(s + 1, len(out))
             if (s < split) == (t < split)]
    return np.mean([abs(_wrap_deg(estimate_axis_rotation(
        out[s].vertices[out[s].correspondence], out[t].vertices[out[t].correspondence])))
        < tol for s, t in pairs])


def test_axis_aligner_refuses_or_clusters_a_mixed_collection(two_classes):
    shapes = two_classes
    as_loaded = _within_class_share(shapes, np.zeros(8))
    # garbage maps across classes: with a strict check the global synchronisation is
    # either refused (angles 0, a warning) or does not make within-class headings worse
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        al = AxisAligner(matcher=TwoClassMatcher(), n_partners=None, min_gain=0.3).fit(shapes)
    if not al.aligned_clusters_.any():
        np.testing.assert_allclose(al.angles_, 0.0)
        assert any("left unturned" in str(w.message) for w in caught)
    assert _within_class_share(shapes, al.angles_) >= as_loaded
    # without the check, nothing stops it
    blind = AxisAligner(matcher=TwoClassMatcher(), n_partners=None, min_gain=None).fit(shapes)
    assert blind.aligned_clusters_.all()
    # clusters: each class is found (the cross-class maps explain nothing by a rotation)
    # and synchronised on its own: every within-class pair ends up facing the same way
    al = AxisAligner(matcher=TwoClassMatcher(), n_partners=None, clusters=2).fit(shapes)
    assert len(set(al.clusters_[:4])) == 1 and len(set(al.clusters_[4:])) == 1
    assert al.clusters_[0] != al.clusters_[4]
    assert _within_class_share(shapes, al.angles_) == 1.0
    assert al.cluster_agreement_.shape == (2, 3)
    # the class-B cluster was already aligned: nothing gained, left as loaded
    assert not al.aligned_clusters_[al.clusters_[4]]
    np.testing.assert_allclose(al.angles_[4:], 0.0)
    # a new class-A shape is turned through the references of its own cluster
    new = _turn(make_creatures(5, 400, random_state=0)[4:], [1.5])
    turned = al.angles(new)
    assert abs(_wrap_deg(turned[0] + 1.5 - (al.angles_[0] + TRUE[0]))) < 10


# ---------------------------------------------------------------------- full rotations


def test_estimate_rotation_recovers_flags_and_scores():
    rng = np.random.RandomState(0)
    X = rng.randn(200, 3)
    Q = Rotation.random(random_state=1).as_matrix()
    R, mirrored, rho = estimate_rotation(X, X @ Q.T + [1.0, -2.0, 0.5], rng.rand(200))
    np.testing.assert_allclose(R, Q, atol=1e-10)
    assert not mirrored and rho == pytest.approx(1.0)
    assert np.linalg.det(R) == pytest.approx(1.0)
    R, mirrored, _ = estimate_rotation(X, (X * [-1, 1, 1]) @ Q.T)
    assert mirrored and np.linalg.det(R) == pytest.approx(1.0)
    assert estimate_rotation(X, rng.randn(200, 3))[2] < 0.3
    with pytest.raises(ValueError, match="matching"):
        estimate_rotation(X, X[:10])


def test_trimmed_rotation_ignores_a_swapped_part():
    rng = np.random.RandomState(0)
    X = rng.randn(300, 3) * [3.0, 1.0, 0.5]
    Q = Rotation.random(random_state=2).as_matrix()
    Y = X @ Q.T
    Y[:90] = X[:90] @ (Q @ axis_rotation(np.pi / 2, "z")).T  # 30 % matched to a turned part
    assert rotation_angle(estimate_rotation(X, Y)[0], Q) > 1e-3
    assert rotation_angle(trimmed_rotation(X, Y)[0], Q) < 1e-8


def test_rotation_angle_is_vectorised():
    angles = np.array([0.0, 0.1, 1.0, 3.0])
    Rs = np.stack([Rotation.from_rotvec([0, a, 0]).as_matrix() for a in angles])
    np.testing.assert_allclose(rotation_angle(Rs), angles, atol=1e-9)
    np.testing.assert_allclose(rotation_angle(Rs, Rs[::-1]), np.abs(angles - angles[::-1]),
                               atol=1e-9)


def test_synchronize_rotations_with_noise_and_outliers():
    rng = np.random.RandomState(0)
    n = 10
    R = Rotation.random(n, random_state=0).as_matrix()
    rel = {(s, t): Rotation.from_rotvec(rng.randn(3) * np.radians(1)).as_matrix()
           @ R[t].T @ R[s] for s in range(n) for t in range(s + 1, n)}
    keys = list(rel)
    bad = rng.choice(len(keys), len(keys) // 10, replace=False)
    for b in bad:
        rel[keys[b]] = Rotation.random(random_state=rng).as_matrix()
    est, res = synchronize_rotations(n, rel)
    np.testing.assert_allclose(est[0], np.eye(3), atol=1e-9)
    err = np.degrees(rotation_angle(est, R[0].T @ R))
    assert err.max() < 2.0, err
    # the shapes in outlier pairs disagree more on average
    hit = np.unique(np.array(keys)[bad])
    assert res[hit].mean() > res[np.setdiff1d(np.arange(n), hit)].mean()


def test_synchronize_rotations_names_disconnected_shapes():
    rel = {(0, 1): np.eye(3), (2, 3): np.eye(3)}
    with pytest.raises(ValueError, match=r"shapes \[2, 3\]"):
        synchronize_rotations(4, rel)


def _gt_rotation(a, b):
    return estimate_rotation(a.vertices[a.correspondence], b.vertices[b.correspondence])[0]


def _pair_errors(shapes):
    return np.degrees([rotation_angle(_gt_rotation(shapes[i], shapes[j]))
                       for i in range(len(shapes)) for j in range(i + 1, len(shapes))])


@pytest.fixture(scope="module")
def tumbled():
    shapes = make_creatures(7, 400, random_state=0)
    turns = Rotation.random(len(shapes), random_state=0).as_matrix()
    return [rotate_shape(s, R) for s, R in zip(shapes, turns)]


def test_rotation_aligner_aligns_tumbled_creatures(tumbled):
    fitted, new = tumbled[:6], tumbled[6:]
    assert np.median(_pair_errors(fitted)) > 45
    al = RotationAligner(random_state=0)  # default WKS matcher: no ground truth used
    out = al.fit_transform(fitted)
    err = _pair_errors(out)
    assert np.median(err) < 15 and np.mean(err < 20) > 0.8, err
    assert al.rotations_.shape == (6, 3, 3) and al.residuals_.shape == (6,)
    assert [s.name for s in out] == [s.name for s in fitted]
    assert np.array_equal(out[0].faces, fitted[0].faces)
    assert np.array_equal(out[0].correspondence, fitted[0].correspondence)
    moved = al.transform(new)[0]
    to_fitted = np.degrees([rotation_angle(_gt_rotation(moved, o)) for o in out])
    assert np.median(to_fitted) < 15, to_fitted


def test_rotation_aligner_is_an_estimator(tumbled):
    al = RotationAligner(n_partners=3, outlier_angle=20)
    assert clone(al).get_params() == al.get_params()
    fitted = RotationAligner(n_partners=None, n_references=2, random_state=0).fit(tumbled[:3])
    assert len(fitted.references_) == len(fitted.reference_indices_) == 2
    again = pickle.loads(pickle.dumps(fitted))
    np.testing.assert_allclose(again.rotations(tumbled[3:4]), fitted.rotations(tumbled[3:4]),
                               atol=1e-9)


@pytest.mark.parametrize("params", [{"n_partners": 0}, {"n_references": 0},
                                    {"outlier_angle": 0}, {"trim": 0}, {"matcher": "wks"}])
def test_rotation_aligner_bad_params(tumbled, params):
    with pytest.raises(InvalidParameterError, match=next(iter(params))):
        RotationAligner(**params).fit(tumbled[:2])


def test_rotation_aligner_bad_input(tumbled):
    with pytest.raises(ValueError, match="at least 2"):
        RotationAligner().fit(tumbled[:1])
    with pytest.raises(TypeError, match=r"shapes\[1\]"):
        RotationAligner().fit([tumbled[0], "mesh"])


@pytest.mark.parametrize("Aligner", [AxisAligner, RotationAligner])
def test_aligners_take_a_frozen_fitted_matcher(tumbled, Aligner):
    # a matcher fitted beforehand (a stage-1 network, say) is given frozen, not refitted
    fitted = OracleMatcher().fit(tumbled[:4])
    al = Aligner(matcher=FrozenEstimator(fitted), n_partners=None, random_state=0)
    al.fit(tumbled[:4])
    assert al.matcher_.estimator is fitted and fitted.n_fits_ == 1
    assert len(al.transform(tumbled[4:5])) == 1
