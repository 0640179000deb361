"""DescriptorMatcher (axiomatic baselines) and ZoomOutRefiner."""

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError
from sklearn.pipeline import make_pipeline

from ncpkit import Shape
from ncpkit.datasets import make_creatures
from ncpkit.estimators.baselines import DescriptorMatcher
from ncpkit.estimators import ZoomOutRefiner
from ncpkit.fmaps import zoomout_refine
from ncpkit.maps import MatchedShapes, PairMaps


@pytest.fixture(scope="module")
def twins():
    """A bumpy sphere and its vertex-permuted copy: ``perm`` is the map from 1 to 0."""
    import trimesh

    m = trimesh.creation.icosphere(3)
    v = np.asarray(m.vertices)
    v = v * np.array([1.0, 0.7, 0.5]) + 0.15 * np.sin(3 * v[:, [1]] + 1) * v + 0.1 * v[:, [0]] ** 2
    f = np.asarray(m.faces)
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(v))
    s0 = Shape(v, f, name="bumpy", correspondence=np.arange(len(v)))
    s1 = Shape(v[perm], np.argsort(perm)[f], name="bumpy-perm", correspondence=np.argsort(perm))
    return [s0, s1], perm


def test_xyz_nearest_neighbours_follow_the_pair_convention(twins):
    shapes, perm = twins
    m = DescriptorMatcher("xyz", method="nn").fit(shapes)
    maps = m.match(shapes)
    # maps[(s, t)] has length n_s and values in t: vertex i of shape 1 is vertex perm[i] of 0
    np.testing.assert_array_equal(maps[(1, 0)], perm)
    np.testing.assert_array_equal(maps[(0, 1)], np.argsort(perm))


@pytest.mark.parametrize("descriptor", ["wks", "hks"])
def test_fmap_and_zoomout_recover_an_isometric_copy(twins, descriptor):
    shapes, perm = twins
    m = DescriptorMatcher(descriptor, k=40, n_fmap=15, zoomout=40).fit(shapes)
    np.testing.assert_array_equal(m.match(shapes, [(1, 0)])[(1, 0)], perm)
    C = m.fmap(shapes[1], shapes[0])
    assert C.shape == (15, 15)
    np.testing.assert_allclose(np.abs(np.diag(C)), 1.0, atol=0.05)
    # the scorer sees an exact map: zero error
    assert m.score(shapes) == pytest.approx(0.0, abs=1e-9)


def test_descriptor_nn_and_commutativity_variants(twins):
    shapes, perm = twins
    nn = DescriptorMatcher("wks", k=40, method="nn", zoomout=40, zoomout_init=10).fit(shapes)
    np.testing.assert_array_equal(nn.match(shapes, [(1, 0)])[(1, 0)], perm)
    dc = DescriptorMatcher("wks", k=40, n_fmap=12, descr_step=10, lam_desc_comm=1e-1,
                           zoomout=40).fit(shapes)
    np.testing.assert_array_equal(dc.match(shapes, [(1, 0)])[(1, 0)], perm)


def test_descriptor_zoomout_final_iter_iterates_the_projection():
    """A poor nn start on a non-isometric pair: more projections at a fixed size move the
    maps, here towards the truth (``score`` is minus the mean geodesic error)."""
    shapes = make_creatures(2, 400, random_state=0)
    kw = dict(k=40, method="nn", n_descr=8, zoomout=10, zoomout_init=10)
    once = DescriptorMatcher("wks", **kw).fit(shapes)
    more = DescriptorMatcher("wks", **kw, zoomout_final_iter=4).fit(shapes)
    assert not np.array_equal(once.match(shapes)[(0, 1)], more.match(shapes)[(0, 1)])
    assert more.score(shapes) > once.score(shapes)
    # the same five projections as a schedule of sizes; a coarse-to-fine one differs
    sched = DescriptorMatcher("wks", **{**kw, "zoomout": [10] * 5}).fit(shapes)
    np.testing.assert_array_equal(sched.match(shapes)[(0, 1)], more.match(shapes)[(0, 1)])
    fine = clone(sched).set_params(zoomout=[10, 10, 20, 20]).fit(shapes)
    assert not np.array_equal(fine.match(shapes)[(0, 1)], more.match(shapes)[(0, 1)])
    for bad in ([10, 50], [0]):
        with pytest.raises(ValueError, match="zoomout"):
            clone(sched).set_params(zoomout=bad).fit(shapes)


def test_predict_is_permutation_equivariant_and_clone(twins):
    shapes, perm = twins
    m = DescriptorMatcher("hks", n_descr=16, k=30, n_fmap=20)
    feats = m.fit(shapes).predict(shapes)
    assert [f.shape for f in feats] == [(s.n_vertices, 16) for s in shapes]
    # intrinsic descriptors move with the vertices
    np.testing.assert_allclose(feats[1], feats[0][perm], rtol=1e-6, atol=1e-9)
    assert clone(m).get_params() == m.get_params()


@pytest.mark.parametrize("kw, match", [
    (dict(descriptor="shot"), "descriptor"),
    (dict(method="lbfgs"), "method"),
    (dict(n_fmap=200, k=100), "n_fmap"),
    (dict(zoomout=300), "zoomout"),
    (dict(n_descr=0), "n_descr"),
    (dict(lam=-1.0), "lam"),
    (dict(zoomout=40, zoomout_final_iter=-1), "zoomout_final_iter"),
])
def test_bad_parameters(twins, kw, match):
    with pytest.raises(ValueError, match=match):
        DescriptorMatcher(**kw).fit(twins[0])


def test_unfitted():
    with pytest.raises(NotFittedError):
        DescriptorMatcher().match([])
    with pytest.raises(NotFittedError):
        ZoomOutRefiner().match([])


def _noisy(perm, n_target, frac=0.3, seed=1):
    rng = np.random.default_rng(seed)
    out = perm.copy()
    bad = rng.random(len(out)) < frac
    out[bad] = rng.integers(0, n_target, bad.sum())
    return out


def test_zoomout_refine_function(twins):
    shapes, perm = twins
    noisy = _noisy(perm, shapes[0].n_vertices)
    out = zoomout_refine(shapes[1], shapes[0], noisy, k_init=10, k_final=40)
    assert np.mean(out == perm) > 0.98 > np.mean(noisy == perm)
    with pytest.raises(ValueError, match="entries"):
        zoomout_refine(shapes[1], shapes[0], noisy[:-1], k_final=40)
    with pytest.raises(ValueError, match="k_init"):
        zoomout_refine(shapes[1], shapes[0], noisy, k_init=50, k_final=40)


def test_zoomout_refine_subsampled_reuses_per_shape_samples(twins):
    from ncpkit.geometry.simplify import subsample_shape

    shapes, perm = twins
    noisy = _noisy(perm, shapes[0].n_vertices)
    out = zoomout_refine(shapes[1], shapes[0], noisy, k_init=10, k_final=40, n_subsample=400)
    assert np.mean(out == perm) > 0.9 > np.mean(noisy == perm)
    idx = subsample_shape(shapes[1], 400, 0)
    assert idx is subsample_shape(shapes[1], 400, 0)  # cached by content:
    assert idx is subsample_shape(shapes[1].copy(), 400, 0)  # an equal copy hits it
    assert not idx.flags.writeable
    assert len(np.unique(idx)) == 400 and np.all(np.diff(idx) > 0)
    # the same samples as before: a second call gives the same map
    again = zoomout_refine(shapes[1], shapes[0], noisy, k_init=10, k_final=40, n_subsample=400)
    np.testing.assert_array_equal(out, again)


def test_zoomout_refiner_on_given_maps_and_in_a_pipeline(twins):
    shapes, perm = twins
    noisy = _noisy(perm, shapes[0].n_vertices)
    ref = ZoomOutRefiner(k_init=10, k_final=40).fit(shapes)
    maps = ref.match(shapes, maps={(1, 0): noisy})
    assert isinstance(maps, PairMaps) and list(maps) == [(1, 0)]
    assert np.mean(maps[(1, 0)] == perm) > 0.98
    with pytest.raises(ValueError, match="needs maps"):
        ref.match(shapes)
    np.testing.assert_array_equal(ref.refine(shapes[1], shapes[0], noisy), maps[(1, 0)])

    # a coarse first stage (xyz nearest neighbours on a copy rotated by 0.3 rad), refined
    c, s_ = np.cos(0.3), np.sin(0.3)
    R = np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1]])
    shapes = [shapes[0], shapes[1].with_vertices(shapes[1].vertices @ R.T)]
    pipe = make_pipeline(DescriptorMatcher("xyz", method="nn"),
                         ZoomOutRefiner(k_init=10, k_final=40))
    out = pipe.fit(shapes).transform(shapes)
    assert isinstance(out, MatchedShapes) and "ZoomOut" in out.source
    assert out.features[0].shape == (shapes[0].n_vertices, 3)
    raw = pipe[0].match(shapes, [(1, 0)])[(1, 0)]
    assert np.mean(raw == perm) < 0.5
    assert np.mean(out.maps[(1, 0)] == perm) > max(0.98, np.mean(raw == perm))
    # score of the pipeline: refined maps on shapes with ground truth
    assert pipe.score(shapes) > -1.0
    with pytest.raises(ValueError, match="k_init"):
        ZoomOutRefiner(k_init=50, k_final=40).fit(shapes)


def test_zoomout_refiner_source_sampling(twins):
    """``sampling="source"`` on 100 samples recovers the copy where two-sided sampling does
    not; it is validated and survives ``clone``."""
    from sklearn.base import clone

    shapes, perm = twins
    noisy = _noisy(perm, shapes[0].n_vertices)
    acc = {}
    for sampling in ("both", "source"):
        ref = ZoomOutRefiner(k_init=10, k_final=40, n_subsample=100, sampling=sampling)
        acc[sampling] = np.mean(ref.fit(shapes).refine(shapes[1], shapes[0], noisy) == perm)
        assert clone(ref).sampling == sampling
    assert acc["source"] > 0.98 > 0.9 > acc["both"]
    with pytest.raises(ValueError, match="sampling"):
        ZoomOutRefiner(sampling="target").fit(shapes)


def test_energy_solver_recovers_the_copy_and_matches_solve_fmap(twins):
    shapes, perm = twins
    m = DescriptorMatcher("wks", k=40, n_fmap=12, descr_step=10, solver="energy",
                          zoomout=40).fit(shapes)
    assert m._weights() == (1e-2, "resolvent", 1e-1)
    np.testing.assert_array_equal(m.match(shapes, [(1, 0)])[(1, 0)], perm)
    C = m.fmap(shapes[1], shapes[0])
    # the constant function goes to the constant function (same area, sign of the evecs)
    assert abs(C[0, 0]) == pytest.approx(1.0) and np.all(C[1:, 0] == 0)
    # L-BFGS (pyFM's optimiser) lands close to the exact minimiser
    Cl = clone(m).set_params(optimizer="lbfgs").fit(shapes).fmap(shapes[1], shapes[0])
    assert np.linalg.norm(Cl - C) < 0.05 * np.linalg.norm(C)
    # the orientation term runs on meshes and keeps the direct map
    mo = clone(m).set_params(lam_orient=0.1).fit(shapes)
    np.testing.assert_array_equal(mo.match(shapes, [(1, 0)])[(1, 0)], perm)
    with pytest.raises(ValueError, match="solver"):
        DescriptorMatcher(solver="pyfm").fit(shapes)
    with pytest.raises(ValueError, match="lam_orient"):
        DescriptorMatcher(lam_orient=1.0).fit(shapes)
