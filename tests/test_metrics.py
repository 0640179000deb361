import numpy as np
import pytest

from ncpkit import Shape
from ncpkit import metrics as M
from ncpkit.datasets import make_creatures


@pytest.fixture(scope="module")
def pair():
    return make_creatures(2, 500, random_state=0)


def test_identity_has_zero_error(pair):
    s, _ = pair
    e = M.geodesic_errors(np.arange(s.n_vertices), s, s)
    assert e.shape == (len(s.correspondence),)
    assert np.all(e == 0)
    assert M.mean_geodesic_error(np.arange(s.n_vertices), s, s) == 0.0


def test_ground_truth_map_has_zero_error_and_random_does_not(pair):
    s, t = pair
    p2p = M.ground_truth_map(s, t)
    assert M.geodesic_errors(p2p, s, t).max() == 0.0
    rnd = np.random.RandomState(0).randint(0, t.n_vertices, s.n_vertices)
    err = M.mean_geodesic_error(rnd, s, t)
    assert 20 < err < 100  # random maps on unit-area shapes: tens of units


def test_ground_truth_map_many_to_one_and_errors(pair):
    s, t = pair
    # two template rows on one vertex of s: the first row decides, errors stay zero on it
    corr_s = s.correspondence.copy()
    corr_s[1] = corr_s[0]
    s2 = Shape(s.vertices, s.faces, name="s2", correspondence=corr_s)
    p2p = M.ground_truth_map(s2, t)
    assert p2p.dtype == np.int64 and p2p.shape == (s.n_vertices,)
    assert p2p[corr_s[0]] == t.correspondence[0]
    with pytest.raises(ValueError, match="'bare'"):
        M.ground_truth_map(Shape(s.vertices, s.faces, name="bare"), t)


def test_permuted_copy_has_zero_error(pair):
    s, _ = pair
    perm = np.random.RandomState(1).permutation(s.n_vertices)  # new i = old perm[i]
    inv = np.argsort(perm)
    t = Shape(s.vertices[perm], inv[s.faces], name="perm", correspondence=inv[s.correspondence])
    # the map s -> t sending old vertex v to its new index
    assert M.geodesic_errors(inv, s, t).max() == 0.0
    assert M.geodesic_errors(np.arange(s.n_vertices), s, t).mean() > 0.1


def test_geodesic_scale_normalisation(pair):
    s, t = pair
    rnd = np.random.RandomState(0).randint(0, t.n_vertices, s.n_vertices)
    e1 = M.geodesic_errors(rnd, s, t)
    big_t = t.with_vertices(3.0 * t.vertices)
    np.testing.assert_allclose(M.geodesic_errors(rnd, s, big_t), e1, rtol=1e-6, atol=1e-9)


def test_geodesic_cache_reuses_rows(pair):
    s, t = pair
    cache = M.GeodesicCache()
    rng = np.random.RandomState(0)
    a = M.geodesic_errors(rng.randint(0, t.n_vertices, s.n_vertices), s, t, solver=cache)
    n1 = cache.n_solves
    assert n1 == len(np.unique(t.correspondence))
    m2 = rng.randint(0, t.n_vertices, s.n_vertices)
    b = M.geodesic_errors(m2, s, t, solver=cache)
    assert cache.n_solves == n1  # same target: no new solve
    np.testing.assert_allclose(b, M.geodesic_errors(m2, s, t), rtol=1e-5, atol=1e-6)
    assert a.shape == b.shape
    small = M.GeodesicCache(max_bytes=1)  # too small to keep anything: still correct
    np.testing.assert_allclose(M.geodesic_errors(m2, s, t, solver=small), b, rtol=1e-6,
                               atol=1e-9)
    assert small.nbytes == 0


def test_geodesic_errors_from_gt(pair):
    s, t = pair
    gt = M.ground_truth_map(s, t)
    assert M.geodesic_errors_from_gt(gt, gt, t).max() == 0
    rnd = np.random.RandomState(0).randint(0, t.n_vertices, s.n_vertices)
    e_at = M.geodesic_errors_from_gt(rnd, gt, t, at=s.correspondence)
    np.testing.assert_allclose(e_at, M.geodesic_errors(rnd, s, t), rtol=1e-5, atol=1e-7)
    with pytest.raises(ValueError, match="entries"):
        M.geodesic_errors_from_gt(rnd[:10], gt, t)


def test_princeton_curve_and_auc():
    e = np.array([0.0, 0.01, 0.05, 0.1, 0.3])
    thr, frac = M.princeton_curve(e)
    assert thr[0] == 0 and thr[-1] == 0.25 and len(thr) == 101
    assert np.all(np.diff(frac) >= 0)
    assert frac[0] == 0.2 and frac[-1] == 0.8
    thr, frac = M.princeton_curve(e, thresholds=[0, 0.05, 0.3])
    np.testing.assert_allclose(frac, [0.2, 0.6, 1.0])
    assert M.princeton_auc(np.zeros(10)) == 1.0
    assert M.princeton_auc(np.full(10, 1.0)) == 0.0
    # uniform errors on [0, 0.25]: the curve is the diagonal, AUC 1/2
    u = np.linspace(0, 0.25, 100001)
    assert abs(M.princeton_auc(u) - 0.5) < 1e-3
    assert M.princeton_auc(M.princeton_curve(u)) == M.princeton_auc(u)
    with pytest.raises(ValueError):
        M.princeton_curve([])
    with pytest.raises(ValueError):
        M.princeton_curve([0.1, np.nan])


def test_smoothness_closed_form(sphere):
    # identity map: Dirichlet energy of the coordinates = 2 * area (cotan Laplacian,
    # exact on a Delaunay mesh such as an icosphere)
    e = M.map_smoothness(np.arange(sphere.n_vertices), sphere, sphere)
    assert abs(e - 2 * sphere.area) < 1e-3 * sphere.area
    rnd = np.random.RandomState(0).permutation(sphere.n_vertices)
    assert M.map_smoothness(rnd, sphere, sphere) > 10 * e


def test_smoothness_gt_below_random(pair):
    s, t = pair
    gt = M.ground_truth_map(s, t)
    rnd = np.random.RandomState(0).randint(0, t.n_vertices, s.n_vertices)
    assert M.map_smoothness(gt, s, t) < M.map_smoothness(rnd, s, t) / 5


def test_coverage_bijectivity_cycle(pair):
    s, _ = pair
    n = s.n_vertices
    perm = np.random.RandomState(0).permutation(n)
    inv = np.argsort(perm)
    assert M.coverage(perm, n) == 1.0
    assert M.coverage(np.zeros(n, int), s) == 1 / n
    assert M.bijectivity(perm, inv) == 1.0
    assert M.cycle_error(perm, inv, s) == 0.0
    assert M.cycle_error(perm, inv, s, metric="geodesic") == 0.0
    const = np.zeros(n, int)
    assert M.bijectivity(const, const) == 1 / n
    ce = M.cycle_error(const, const, s)
    expect = 100 * np.linalg.norm(s.vertices - s.vertices[0], axis=1).mean() / np.sqrt(s.area)
    assert abs(ce - expect) < 1e-9
    assert M.cycle_error(const, const, s, metric="geodesic") > ce * 0.99  # geodesic >= chord
    d = M.cycle_distances(const, const, s)  # per vertex, unit-area units
    assert d.shape == (n,) and d[0] == 0.0 and abs(100 * d.mean() - ce) < 1e-9
    with pytest.raises(ValueError, match="metric"):
        M.cycle_error(perm, inv, s, metric="l1")


def test_keypoints_pck_iou(pair):
    s, _ = pair
    k = s.correspondence[:10]
    assert np.all(M.keypoint_errors(k, k, s) == 0)
    e = M.keypoint_errors(k[::-1], k, s)
    assert e.shape == (10,) and e.max() > 0
    assert M.pck([0.0, 0.1, 0.2, 0.3], 0.15) == 0.5
    assert M.label_transfer_iou([0, 0, 1, 1], [0, 0, 1, 1]) == 1.0
    # class 0: inter 1 / union 2, class 1: inter 1 / union 2 (-> 0.5); class 2 absent
    assert M.label_transfer_iou([0, 1, 1, 0], [0, 0, 1, 1], n_classes=3) == pytest.approx(1 / 3)
    with pytest.raises(ValueError):
        M.label_transfer_iou([0, 1], [0, 1, 2])


def test_bad_inputs_name_the_shape(pair):
    s, t = pair
    with pytest.raises(ValueError, match="creature_000"):
        M.geodesic_errors(np.arange(10), s, t)
    with pytest.raises(ValueError, match="creature_001"):
        M.geodesic_errors(np.full(s.n_vertices, t.n_vertices), s, t)
    no_gt = Shape(t.vertices, t.faces, name="nogt")
    with pytest.raises(ValueError, match="nogt"):
        M.geodesic_errors(np.zeros(s.n_vertices, int), s, no_gt)
    other = Shape(t.vertices, t.faces, name="short", correspondence=t.correspondence[:5])
    with pytest.raises(ValueError, match="short"):
        M.ground_truth_pairs(s, other)
    with pytest.raises(ValueError, match="creature_000"):
        M.map_smoothness(np.zeros(3, int), s, t)


class _OracleMatcher:
    """A 'matcher' returning ground-truth-like maps (or a constant map)."""

    def __init__(self, broken=False):
        self.broken = broken
        self.calls = []

    def match(self, shapes, pairs):
        from ncpkit.maps import PairMaps

        self.calls.append(list(pairs))

        def compute(a, b):
            if self.broken:
                return np.zeros(shapes[a].n_vertices, int)
            return M.ground_truth_map(shapes[a], shapes[b])

        return PairMaps(shapes, pairs, compute=compute)


def test_scorers():
    shapes = make_creatures(3, 300, random_state=1)
    good, bad = _OracleMatcher(), _OracleMatcher(broken=True)
    assert M.geodesic_error_scorer(good, shapes) == 0.0
    assert good.calls[-1] == [(0, 1), (0, 2), (1, 2)]
    assert M.geodesic_error_scorer(bad, shapes) < -10
    M.geodesic_error_scorer(good, shapes, ordered=True, max_pairs=2)
    assert len(good.calls[-1]) == 2
    c_good = M.cycle_consistency_scorer(good, shapes)
    c_bad = M.cycle_consistency_scorer(bad, shapes)
    assert c_bad < c_good <= 0
    assert set(good.calls[-1]) == {(0, 1), (1, 0), (0, 2), (2, 0), (1, 2), (2, 1)}
    no_gt = [Shape(s.vertices, s.faces, name=f"free{i}") for i, s in enumerate(shapes)]
    with pytest.raises(ValueError, match="free0"):
        M.geodesic_error_scorer(good, no_gt)
    with pytest.raises(ValueError, match="free1"):
        M.geodesic_error_scorer(good, [shapes[0], no_gt[1]], pairs=[(0, 1)])
    # skips shapes without ground truth when pairs are not given
    assert M.geodesic_error_scorer(good, shapes + no_gt[:1]) == 0.0
    assert M.cycle_consistency_scorer(bad, no_gt) == c_bad


def test_evaluate_maps_matches_scorer():
    shapes = make_creatures(3, 300, random_state=2)
    maps = {(0, 1): M.ground_truth_map(shapes[0], shapes[1]),
            (2, 1): np.zeros(shapes[2].n_vertices, int)}
    err = M.evaluate_maps(maps, shapes)
    expect = np.mean([0.0, M.mean_geodesic_error(maps[(2, 1)], shapes[2], shapes[1])])
    assert err == pytest.approx(expect)
    assert M.evaluate_maps(maps, shapes, pairs=[(0, 1)]) == 0.0
    per = M.pair_errors(maps, shapes, pairs=[(2, 1), (0, 1)])
    assert list(per) == [(2, 1), (0, 1)]  # the order asked, whatever the evaluation order
    assert per[(0, 1)] == 0.0 and per[(2, 1)] == pytest.approx(2 * expect)
    with pytest.raises(ValueError, match="no pairs"):
        M.pair_errors(maps, shapes, pairs=[])


# ---------------------------------------------------------------------- bounded cache
def test_geodesic_cache_memory_is_bounded(monkeypatch):
    """The rows held at once stay within the budget whatever the number of ground-truth
    points, and the errors equal the unbounded ones."""
    from ncpkit.geometry import GeodesicSolver

    s, t = make_creatures(2, 400, random_state=3)
    p2p = np.random.RandomState(0).randint(0, t.n_vertices, s.n_vertices)
    ref = M.geodesic_errors(p2p, s, t, solver=M.GeodesicCache())
    n_gt = len(np.unique(t.correspondence))
    budget = 10 * 4 * t.n_vertices  # ten float32 rows
    assert n_gt > 30  # the budget holds far fewer rows than the ground truth has
    cache = M.GeodesicCache(max_bytes=budget)
    seen = []
    real_rows = GeodesicSolver.rows

    def rows(self, sources):
        seen.append((len(np.atleast_1d(sources)), cache.nbytes))
        return real_rows(self, sources)

    monkeypatch.setattr(GeodesicSolver, "rows", rows)
    got = M.geodesic_errors(p2p, s, t, solver=cache)
    np.testing.assert_array_equal(got, ref)
    assert seen and cache.n_solves == n_gt
    for n_rows, held in seen:  # rows solved at once, and rows stored beside them
        assert n_rows * 4 * t.n_vertices <= budget
        assert held <= budget
    assert 0 < cache.nbytes <= budget
    # the stored rows are reused, the others solved again: same errors
    np.testing.assert_array_equal(M.geodesic_errors(p2p, s, t, solver=cache), ref)
    assert cache.nbytes <= budget


# ---------------------------------------------------------------------- pipelines
def test_scorers_accept_pipelines():
    from sklearn.model_selection import GridSearchCV
    from sklearn.pipeline import Pipeline, make_pipeline

    from ncpkit.estimators import DescriptorMatcher, ZoomOutRefiner

    shapes = make_creatures(3, 300, random_state=0)
    one = Pipeline([("m", DescriptorMatcher("wks", k=30, n_fmap=20))]).fit(shapes)
    two = make_pipeline(DescriptorMatcher("wks", k=30, n_fmap=20),
                        ZoomOutRefiner(k_init=20, k_final=30, k=30)).fit(shapes)
    for pipe in (one, two):
        assert np.isfinite(M.geodesic_error_scorer(pipe, shapes))
        assert np.isfinite(M.cycle_consistency_scorer(pipe, shapes))
    grid = GridSearchCV(Pipeline([("m", DescriptorMatcher("wks", k=30))]),
                        {"m__n_fmap": [10, 20]}, scoring=M.geodesic_error_scorer,
                        cv=[(np.array([0]), np.array([1, 2]))], error_score="raise")
    grid.fit(shapes)
    assert np.all(np.isfinite(grid.cv_results_["mean_test_score"]))
    with pytest.raises(TypeError, match="Pipeline"):
        M.geodesic_error_scorer(make_pipeline(ZoomOutRefiner(), "passthrough"), shapes)
    with pytest.raises(TypeError, match="int"):
        M.cycle_consistency_scorer(3, shapes)
