"""Functional-map engine: solvers, conversions, ZoomOut, losses."""

import numpy as np
import pytest
import torch

from ncpkit import Shape
from ncpkit.fmaps import (descriptor_operators, features_to_p2p, fmap_energy, fmap_to_p2p,
                          laplacian_mask, nearest_neighbors, orientation_operators,
                          p2p_to_fmap, solve_fmap, spectral_descriptors, zoomout)
from ncpkit.fmaps.energy import _energy_grad
from ncpkit.nn import (bijectivity_loss, coupling_loss, laplacian_commutativity_loss,
                       laplacian_mask_torch, orthogonality_loss, solve_fmap_torch,
                       spectral_chamfer_loss)
from ncpkit.geometry import eigendecomposition, laplacian_and_mass

K = 40


def _bumpy(subdivisions=3):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions)
    v = np.asarray(m.vertices)
    # anisotropic, asymmetric deformation: no intrinsic symmetry, simple spectrum
    v = v * np.array([1.0, 0.7, 0.5]) + 0.15 * np.sin(3 * v[:, [1]] + 1) * v + 0.1 * v[:, [0]] ** 2
    return v, np.asarray(m.faces)


def _spectrum(shape, k=K):
    L, M = laplacian_and_mass(shape)
    e, P = eigendecomposition(L, M, k)
    return e, P, M


def _wks_like(e, P, n=40):
    le = np.log(np.maximum(e[1:], 1e-12))
    es = np.linspace(le.min(), le.max(), n)
    sig = 7 * (es[1] - es[0])
    c = np.exp(-(es[None] - le[:, None]) ** 2 / (2 * sig ** 2))
    F = (P[:, 1:] ** 2) @ c
    return F / F.sum(0)


@pytest.fixture(scope="module")
def pair():
    """A shape and its vertex-permuted, rotated copy; ``perm`` is the true p2p_21."""
    v, f = _bumpy(3)
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(v))  # vertex i of shape 2 is vertex perm[i] of shape 1
    inv = np.argsort(perm)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))  # a proper rotation: orientation is kept
    s1 = Shape(v, f, name="bumpy")
    s2 = Shape(v[perm] @ R.T, inv[f], name="bumpy-permuted")
    e1, P1, M1 = _spectrum(s1)
    e2, P2, M2 = _spectrum(s2)
    return dict(s1=s1, s2=s2, perm=perm, e1=e1, P1=P1, M1=M1, e2=e2, P2=P2, M2=M2,
                F1=_wks_like(e1, P1), F2=_wks_like(e2, P2))


# ---------------------------------------------------------------------- recovery
def test_permuted_copy_recovered_exactly_by_fmap_and_zoomout(pair):
    p = pair
    k = 15
    A = spectral_descriptors(p["F1"], (p["P1"] * p["M1"][:, None]).T, k=k, normalize=True,
                             mass=p["M1"])
    B = spectral_descriptors(p["F2"], (p["P2"] * p["M2"][:, None]).T, k=k, normalize=True,
                             mass=p["M2"])
    C = solve_fmap(A, B, p["e1"], p["e2"], lam_lap=1e-3, mask="resolvent")
    assert C.shape == (k, k)
    C_z, p2p = zoomout(C, p["P1"], p["P2"], k_final=K, mass2=p["M2"])
    assert C_z.shape == (K, K)
    np.testing.assert_array_equal(p2p, p["perm"])
    # the refined map is (close to) a signed permutation-free diagonal: orthogonal
    np.testing.assert_allclose(C_z.T @ C_z, np.eye(K), atol=1e-6)


def noisy_start(p, share, seed=1):
    """The true ``p2p_21`` of the pair with ``share`` of its entries drawn at random."""
    rng = np.random.default_rng(seed)
    noisy = p["perm"].copy()
    bad = rng.random(len(noisy)) < share
    noisy[bad] = rng.integers(0, len(p["P1"]), bad.sum())
    return noisy


def test_zoomout_repairs_a_noisy_p2p_start(pair):
    p = pair
    noisy = noisy_start(p, 0.3)
    _, p2p = zoomout(noisy, p["P1"], p["P2"], k_init=10, k_final=K, mass2=p["M2"])
    assert np.mean(p2p == p["perm"]) > 0.98 > np.mean(noisy == p["perm"])


def test_zoomout_subsampled_and_history(pair):
    p = pair
    C0 = p2p_to_fmap(p["perm"], p["P1"][:, :10], p["P2"][:, :10], p["M2"])
    C, p2p, hist = zoomout(C0, p["P1"], p["P2"], k_final=30, step=5, n_subsample=300,
                           points1=p["s1"].vertices, points2=p["s2"].vertices,
                           random_state=0, return_history=True)
    assert [h.shape[0] for h in hist] == [10, 15, 20, 25, 30]
    assert p2p.shape == (len(p["P2"]),)
    assert np.mean(p2p == p["perm"]) > 0.95
    with pytest.raises(ValueError, match="points1"):
        zoomout(C0, p["P1"], p["P2"], k_final=20, n_subsample=100)
    _, p2p_r = zoomout(C0, p["P1"], p["P2"], k_final=20, n_subsample=300, subsample="random",
                       random_state=0)
    assert np.mean(p2p_r == p["perm"]) > 0.9


def test_zoomout_source_sampling_is_not_quantised_to_the_samples(pair):
    """``sampling="source"`` sends each sample to any vertex of shape 1 (area-weighted fit):
    on 100 samples of 642 it recovers what plain two-sided sampling cannot."""
    from ncpkit.fmaps import sample_areas

    p = pair
    noisy = noisy_start(p, 0.3)
    kw = dict(k_init=10, k_final=K, mass2=p["M2"], n_subsample=100, points1=p["s1"].vertices,
              points2=p["s2"].vertices, random_state=0)
    _, both = zoomout(noisy, p["P1"], p["P2"], **kw)
    _, source = zoomout(noisy, p["P1"], p["P2"], sampling="source", **kw)
    assert np.mean(source == p["perm"]) > 0.99 > 0.8 > np.mean(both == p["perm"])
    # the pair form: shape 1 is searched whole whatever idx1 says
    idx2 = np.sort(np.random.default_rng(0).choice(len(p["P2"]), 100, replace=False))
    _, a = zoomout(noisy, p["P1"], p["P2"], k_init=10, k_final=K, mass2=p["M2"],
                   points2=p["s2"].vertices, n_subsample=(np.arange(5), idx2), sampling="source")
    _, b = zoomout(noisy, p["P1"], p["P2"], k_init=10, k_final=K, mass2=p["M2"],
                   points2=p["s2"].vertices, n_subsample=(np.arange(len(p["P1"])), idx2),
                   sampling="source")
    np.testing.assert_array_equal(a, b)
    areas = sample_areas(p["s2"].vertices, p["M2"], idx2)
    assert areas.shape == (100,) and np.all(areas > 0)
    np.testing.assert_allclose(areas.sum(), p["M2"].sum())
    with pytest.raises(ValueError, match="sampling must be"):
        zoomout(noisy, p["P1"], p["P2"], k_final=20, sampling="one")
    with pytest.raises(ValueError, match="mass2 and points2"):
        zoomout(noisy, p["P1"], p["P2"], k_final=20, n_subsample=100, sampling="source",
                points2=p["s2"].vertices)
    with pytest.raises(ValueError, match="bijective"):
        zoomout(noisy, p["P1"], p["P2"], k_final=20, sampling="source", bijective=True, **{
            k: v for k, v in kw.items() if k not in ("k_init", "k_final")})


def test_zoomout_descriptors_steer_the_conversions(pair):
    p = pair
    rng = np.random.default_rng(2)
    bad = rng.integers(0, len(p["P1"]), len(p["P2"]))  # a map with no information
    _, plain = zoomout(bad, p["P1"], p["P2"], k_init=10, k_final=K, mass2=p["M2"])
    # descriptors that agree across the pair (shape 1's positions, carried by the truth)
    X1 = p["s1"].vertices
    D1, D2 = 10 * X1, 10 * X1[p["perm"]]
    _, steered = zoomout(bad, p["P1"], p["P2"], k_init=10, k_final=K, mass2=p["M2"],
                         descr1=D1, descr2=D2)
    assert np.mean(steered == p["perm"]) > 0.98 > 0.5 > np.mean(plain == p["perm"])
    _, sub = zoomout(bad, p["P1"], p["P2"], k_init=10, k_final=K, n_subsample=300,
                     points1=p["s1"].vertices, points2=p["s2"].vertices, random_state=0,
                     descr1=D1, descr2=D2)
    assert np.mean(sub == p["perm"]) > 0.95
    with pytest.raises(ValueError, match="both descr1 and descr2"):
        zoomout(bad, p["P1"], p["P2"], k_final=20, descr1=D1)
    with pytest.raises(ValueError, match="descr1"):
        zoomout(bad, p["P1"], p["P2"], k_final=20, descr1=D1[:10], descr2=D2)


def test_zoomout_refine_features(pair):
    from ncpkit.fmaps import zoomout_refine

    p = pair
    s1, s2 = p["s1"], p["s2"]
    inv = np.argsort(p["perm"])  # p2p_12: vertex j of shape 1 is vertex inv[j] of shape 2
    bad = np.random.default_rng(3).integers(0, s2.n_vertices, s1.n_vertices)
    X1 = s1.vertices
    out = zoomout_refine(s1, s2, bad, k_init=10, k_final=K, k=K,
                         features=(X1, X1[p["perm"]]), feature_weight=30.0)
    assert np.mean(out == inv) > 0.98
    with pytest.raises(ValueError, match="feat_t"):
        zoomout_refine(s1, s2, bad, k_final=20, k=K, features=(X1, X1[:5]))
    with pytest.raises(ValueError, match="channels"):
        zoomout_refine(s1, s2, bad, k_final=20, k=K, features=(X1, X1[p["perm"], :2]))


def test_iterated_projections_at_a_fixed_size(pair):
    """``n_final_iter`` repeats the projection at ``k_final``: the same as chaining single
    projections (dense), and more of them repair a start that one projection cannot."""
    p = pair
    noisy = noisy_start(p, 0.7)
    one = zoomout(noisy, p["P1"], p["P2"], k_init=20, k_final=20, mass2=p["M2"])[1]
    chained = zoomout(one, p["P1"], p["P2"], k_init=20, k_final=20, mass2=p["M2"])[1]
    C, two, hist = zoomout(noisy, p["P1"], p["P2"], k_init=20, k_final=20, mass2=p["M2"],
                           n_final_iter=1, return_history=True)
    np.testing.assert_array_equal(two, chained)
    assert [h.shape[0] for h in hist] == [20, 20]
    four = zoomout(noisy, p["P1"], p["P2"], k_init=20, k_final=20, mass2=p["M2"],
                   n_final_iter=3)[1]
    assert np.mean(four == p["perm"]) == 1.0 > 0.9 > np.mean(one == p["perm"])
    # after a ladder: n_final_iter more steps at k_final, in every mode
    hist = zoomout(noisy, p["P1"], p["P2"], k_init=10, k_final=20, step=5, n_final_iter=2,
                   mass2=p["M2"], return_history=True)[2]
    assert [h.shape[0] for h in hist] == [10, 15, 20, 20, 20]
    hist = zoomout(noisy, p["P1"], p["P2"], k_init=10, k_final=20, step=5, n_final_iter=2,
                   mass2=p["M2"], mass1=p["M1"], bijective=True, return_history=True)[2]
    assert [h.shape[0] for h in hist] == [10, 15, 20, 20, 20]
    with pytest.raises(ValueError, match="n_final_iter"):
        zoomout(noisy, p["P1"], p["P2"], k_final=20, n_final_iter=-1)


def test_a_schedule_of_sizes_is_the_ladder_and_goes_coarse_to_fine(pair):
    """``sizes`` lists every projection: ZoomOut's ladder and iterated projections are
    schedules, and a coarse-to-fine one repairs more than its coarse rung alone."""
    p = pair
    noisy = noisy_start(p, 0.7)
    for kw, sizes in ((dict(k_init=10, k_final=20, step=5, n_final_iter=2),
                       [10, 15, 20, 20, 20]),
                      (dict(k_init=20, k_final=20, n_final_iter=3), [20] * 4)):
        for both in (False, True):
            a = zoomout(noisy, p["P1"], p["P2"], mass2=p["M2"], mass1=p["M1"],
                        bijective=both, **kw)
            b = zoomout(noisy, p["P1"], p["P2"], mass2=p["M2"], mass1=p["M1"],
                        bijective=both, sizes=sizes)
            np.testing.assert_array_equal(a[1], b[1])
            np.testing.assert_allclose(a[0], b[0])
    C, fine, hist = zoomout(noisy, p["P1"], p["P2"], mass2=p["M2"], mass1=p["M1"],
                            bijective=True, sizes=[10, 10, K, K], return_history=True)
    assert [h.shape[0] for h in hist] == [10, 10, K, K] and C.shape == (K, K)
    coarse = zoomout(noisy, p["P1"], p["P2"], mass2=p["M2"], mass1=p["M1"], bijective=True,
                     sizes=[10, 10])[1]
    assert np.mean(fine == p["perm"]) > np.mean(coarse == p["perm"])
    # a C_12 start: every entry is an iteration
    hist = zoomout(np.eye(10), p["P1"], p["P2"], sizes=[15, 20], return_history=True)[2]
    assert [h.shape[0] for h in hist] == [10, 15, 20]
    for bad, match in (([], "non-empty"), ([20, 0], "ints >= 1"), ("20", "sequence"),
                       ([K + 5], "k_final")):
        with pytest.raises(ValueError, match=match):
            zoomout(noisy, p["P1"], p["P2"], sizes=bad)
    with pytest.raises(ValueError, match="k_init=12 disagrees"):
        zoomout(noisy, p["P1"], p["P2"], sizes=[10, 20], k_init=12)
    with pytest.raises(ValueError, match="k_final or sizes"):
        zoomout(noisy, p["P1"], p["P2"])


def test_zoomout_bad_input(pair):
    p = pair
    with pytest.raises(ValueError, match="k_final"):
        zoomout(np.eye(10), p["P1"], p["P2"], k_final=K + 5)
    with pytest.raises(ValueError, match="square"):
        zoomout(np.ones((10, 12)), p["P1"], p["P2"], k_final=20)
    with pytest.raises(ValueError, match="step"):
        zoomout(np.eye(10), p["P1"], p["P2"], k_final=20, step=0)


# ---------------------------------------------------------------------- conversions
def test_p2p_fmap_round_trip(pair):
    p = pair
    for mass in (p["M2"], None):
        C = p2p_to_fmap(p["perm"], p["P1"][:, :20], p["P2"][:, :20], mass2=mass)
        assert C.shape == (20, 20)
        # same eigenbasis up to the permutation (and fixed signs): C is the identity
        np.testing.assert_allclose(np.abs(C), np.eye(20), atol=1e-6)
        np.testing.assert_array_equal(fmap_to_p2p(C, p["P1"], p["P2"]), p["perm"])
    # and a map to itself projects to exactly the identity (M-orthonormal basis)
    ident = np.arange(len(p["P1"]))
    np.testing.assert_allclose(p2p_to_fmap(ident, p["P1"], p["P1"], p["M1"]), np.eye(K),
                               atol=1e-10)


def test_p2p_to_fmap_rectangular_and_errors(pair):
    p = pair
    C = p2p_to_fmap(p["perm"], p["P1"][:, :12], p["P2"][:, :8], p["M2"])
    assert C.shape == (8, 12)
    with pytest.raises(ValueError, match="one entry per vertex"):
        p2p_to_fmap(p["perm"][:-1], p["P1"], p["P2"])
    with pytest.raises(ValueError, match="lie in"):
        p2p_to_fmap(p["perm"] + len(p["P1"]), p["P1"], p["P2"])
    with pytest.raises(ValueError, match="mass2"):
        p2p_to_fmap(p["perm"], p["P1"], p["P2"], mass2=np.ones(3))
    with pytest.raises(ValueError, match="columns"):
        fmap_to_p2p(np.eye(K + 1), p["P1"], p["P2"])


def test_nearest_neighbors_methods_agree_and_features_to_p2p():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(700, 30))
    perm = rng.permutation(700)
    Y = X[perm] + 1e-3 * rng.normal(size=X.shape)
    i_kd, d_kd = nearest_neighbors(X, Y, method="kdtree", return_distance=True)
    i_br, d_br = nearest_neighbors(X, Y, method="brute", return_distance=True)
    np.testing.assert_array_equal(i_kd, perm)
    np.testing.assert_array_equal(i_br, perm)
    np.testing.assert_allclose(d_kd, d_br, atol=1e-6)
    np.testing.assert_array_equal(features_to_p2p(torch.tensor(X), torch.tensor(Y)), perm)
    np.testing.assert_array_equal(features_to_p2p(X[:, 0], X[perm, 0]), perm)  # 1-D input
    with pytest.raises(ValueError, match="share d"):
        nearest_neighbors(X, Y[:, :3])


def test_brute_force_is_blocked(monkeypatch):
    import ncpkit.fmaps.convert as cv

    monkeypatch.setattr(cv, "_BLOCK_ELEMENTS", 1000)  # many blocks of a few rows
    rng = np.random.default_rng(3)
    X = rng.normal(size=(300, 5))
    Y = rng.normal(size=(257, 5))
    ref = np.argmin(((Y[:, None] - X[None]) ** 2).sum(-1), axis=1)
    np.testing.assert_array_equal(cv.nearest_neighbors(X, Y, method="brute"), ref)


# ---------------------------------------------------------------------- masks
def test_squared_difference_mask_is_the_commutator_norm():
    rng = np.random.default_rng(0)
    e1, e2 = np.sort(rng.random(7)) * 10, np.sort(rng.random(5)) * 10
    C = rng.normal(size=(5, 7))
    D = laplacian_mask(e1, e2, "squared_difference")
    assert D.shape == (5, 7)
    comm = C @ np.diag(e1) - np.diag(e2) @ C
    np.testing.assert_allclose((D * C ** 2).sum(), (comm ** 2).sum())
    loss = laplacian_commutativity_loss(torch.tensor(C), torch.tensor(e1), torch.tensor(e2))
    np.testing.assert_allclose(loss.item(), (comm ** 2).sum())


def test_resolvent_mask_properties():
    e = np.array([0.0, 1.0, 4.0, 9.0, 16.0])
    D = laplacian_mask(e, e, "resolvent")
    np.testing.assert_allclose(np.diag(D), 0, atol=1e-15)
    assert np.all(D >= 0) and np.all(D <= 2)
    # scale-free: multiplying both spectra by 7 changes nothing
    np.testing.assert_allclose(laplacian_mask(7 * e, 7 * e, "resolvent"), D, atol=1e-15)
    Dt = laplacian_mask_torch(torch.tensor(e)[None].repeat(3, 1),
                              torch.tensor(e)[None].repeat(3, 1), "resolvent")
    assert Dt.shape == (3, 5, 5)
    np.testing.assert_allclose(Dt[1].numpy(), D, atol=1e-15)  # zero diagonal: absolute
    with pytest.raises(ValueError, match="mask kind"):
        laplacian_mask(e, e, "bogus")


# ---------------------------------------------------------------------- solvers
def _reference_rows(A, B, D, lam):
    k2, k1 = B.shape[0], A.shape[0]
    C = np.zeros((k2, k1))
    for i in range(k2):
        C[i] = np.linalg.solve(A @ A.T + lam * np.diag(D[i]), A @ B[i])
    return C


@pytest.mark.parametrize("mask", ["resolvent", "squared_difference"])
@pytest.mark.parametrize("lam", [0.0, 1e-2])
def test_batched_torch_solver_matches_per_row_reference(mask, lam):
    rng = np.random.default_rng(0)
    bsz, k1, k2, d = 3, 9, 7, 20
    A = rng.normal(size=(bsz, k1, d))
    B = rng.normal(size=(bsz, k2, d))
    e1 = np.sort(rng.random((bsz, k1)) * 5, axis=1)
    e2 = np.sort(rng.random((bsz, k2)) * 5, axis=1)
    C = solve_fmap_torch(torch.tensor(A), torch.tensor(B), torch.tensor(e1), torch.tensor(e2),
                         lam=lam, mask=mask)
    assert C.shape == (bsz, k2, k1)
    for b in range(bsz):
        D = laplacian_mask(e1[b], e2[b], mask)
        np.testing.assert_allclose(C[b].numpy(), _reference_rows(A[b], B[b], D, lam),
                                   rtol=1e-9, atol=1e-10)
        # unbatched call gives the same, and so does the numpy closed form
        Cu = solve_fmap_torch(torch.tensor(A[b]), torch.tensor(B[b]), torch.tensor(e1[b]),
                              torch.tensor(e2[b]), lam=lam, mask=mask)
        np.testing.assert_allclose(Cu.numpy(), C[b].numpy(), rtol=1e-10, atol=1e-12)
        Cn = solve_fmap(A[b], B[b], e1[b], e2[b], lam_lap=lam, mask=mask)
        np.testing.assert_allclose(Cn, C[b].numpy(), rtol=1e-8, atol=1e-10)


def test_torch_solver_float32_and_shared_evals():
    rng = np.random.default_rng(0)
    A = torch.tensor(rng.normal(size=(2, 6, 30)), dtype=torch.float32)
    B = torch.tensor(rng.normal(size=(2, 6, 30)), dtype=torch.float32)
    e = torch.linspace(0, 3, 6)
    C = solve_fmap_torch(A, B, e, e, lam=1e-3)
    assert C.dtype == torch.float32 and C.shape == (2, 6, 6)
    C64 = solve_fmap_torch(A.double(), B.double(), e.double(), e.double(), lam=1e-3)
    np.testing.assert_allclose(C.numpy(), C64.numpy(), atol=1e-4)


def test_torch_solver_gradcheck():
    rng = np.random.default_rng(0)
    A = torch.tensor(rng.normal(size=(2, 4, 6)), requires_grad=True)
    B = torch.tensor(rng.normal(size=(2, 3, 6)), requires_grad=True)
    e1 = torch.tensor([0.0, 1.0, 2.5, 4.0])
    e2 = torch.tensor([0.0, 1.2, 2.0])
    for mask in ("resolvent", "squared_difference"):
        assert torch.autograd.gradcheck(
            lambda a, b: solve_fmap_torch(a, b, e1.double(), e2.double(), lam=0.1, mask=mask),
            (A, B))


def test_torch_solver_k200_batched_completes():
    # batched LU in torch 2.13 CPU fails or hangs here; Cholesky must not
    torch.manual_seed(0)
    k, d = 200, 256
    A = torch.randn(2, k, d, dtype=torch.float64)
    B = torch.randn(2, k, d, dtype=torch.float64)
    e = torch.linspace(0, 50, k)
    C = solve_fmap_torch(A, B, e, e, lam=1e-3, mask="resolvent")
    assert C.shape == (2, k, k) and torch.isfinite(C).all()
    # optimality: the gradient of the energy vanishes
    D = laplacian_mask_torch(e.double(), e.double(), "resolvent")
    grad = (C @ A - B) @ A.transpose(1, 2) + 1e-3 * D * C
    assert grad.abs().max() < 1e-8 * (B @ A.transpose(1, 2)).abs().max()


def test_lambda_zero_underdetermined_uses_ridge():
    rng = np.random.default_rng(0)
    A = torch.tensor(rng.normal(size=(10, 4)))  # d=4 < k1=10: A A^T is singular
    B = torch.tensor(rng.normal(size=(8, 4)))
    C = solve_fmap_torch(A, B, lam=0.0)
    assert torch.isfinite(C).all()
    np.testing.assert_allclose((C @ A).numpy(), B.numpy(), atol=1e-5)  # still interpolates
    Cn = solve_fmap(A.numpy(), B.numpy(), lam_lap=0.0)
    np.testing.assert_allclose(Cn @ A.numpy(), B.numpy(), atol=1e-5)


def test_torch_solver_errors():
    A = torch.zeros(3, 5, dtype=torch.float64)
    with pytest.raises(ValueError, match="same number of descriptors"):
        solve_fmap_torch(A, torch.zeros(3, 4, dtype=torch.float64), lam=0)
    with pytest.raises(ValueError, match="evals1"):
        solve_fmap_torch(A, A, lam=1e-3)
    with pytest.raises(TypeError, match="torch tensors"):
        solve_fmap_torch(A.numpy(), A.numpy())
    with pytest.raises(np.linalg.LinAlgError):
        solve_fmap_torch(torch.full((3, 5), float("nan"), dtype=torch.float64), A, lam=0)


def test_energy_gradient_matches_finite_differences():
    from scipy.optimize import check_grad

    rng = np.random.default_rng(0)
    k1, k2, d, p = 5, 4, 7, 3
    A, B = rng.normal(size=(k1, d)), rng.normal(size=(k2, d))
    D = rng.random((k2, k1))
    o1, o2 = rng.normal(size=(p, k1, k1)), rng.normal(size=(p, k2, k2))
    r1, r2 = rng.normal(size=(p, k1, k1)), rng.normal(size=(p, k2, k2))
    args = (A, B, D, 0.3, o1, o2, 0.2, r1, r2, 0.1, 1.5)

    def f(x):
        return _energy_grad(x.reshape(k2, k1), *args)[0]

    def g(x):
        return _energy_grad(x.reshape(k2, k1), *args)[1].ravel()

    assert check_grad(f, g, rng.normal(size=k2 * k1)) < 1e-5


def test_solve_fmap_with_commutativity_terms_lowers_the_energy(pair):
    p = pair
    k = 12
    Pt1 = (p["P1"] * p["M1"][:, None]).T[:k]
    Pt2 = (p["P2"] * p["M2"][:, None]).T[:k]
    F1 = p["F1"][:, ::8]
    # perturbed descriptors on shape 2, so the closed form is not already optimal
    noise = np.random.default_rng(0).normal(scale=0.3, size=p["F2"][:, ::8].shape)
    F2 = p["F2"][:, ::8] * (1 + noise)
    A = spectral_descriptors(F1, Pt1, normalize=True, mass=p["M1"])
    B = spectral_descriptors(F2, Pt2, normalize=True, mass=p["M2"])
    ops = (descriptor_operators(F1, p["P1"][:, :k], Pt1),
           descriptor_operators(F2, p["P2"][:, :k], Pt2))
    assert ops[0].shape == (F1.shape[1], k, k)
    C0 = solve_fmap(A, B, p["e1"], p["e2"], lam_lap=1e-2)
    C = solve_fmap(A, B, p["e1"], p["e2"], lam_lap=1e-2, lam_desc_comm=1.0, descr_ops=ops)
    D = laplacian_mask(p["e1"][:k], p["e2"][:k])
    kw = dict(mask=D, lam_lap=1e-2, ops1=ops[0], ops2=ops[1], lam_desc_comm=1.0)
    assert fmap_energy(C, A, B, **kw) < fmap_energy(C0, A, B, **kw)
    # with exact descriptors, the true map commutes with the descriptor operators
    O1 = descriptor_operators(p["F1"][:, ::8], p["P1"][:, :k], Pt1)
    O2 = descriptor_operators(p["F2"][:, ::8], p["P2"][:, :k], Pt2)
    Ct = p2p_to_fmap(p["perm"], p["P1"][:, :k], p["P2"][:, :k], p["M2"])
    assert np.linalg.norm(Ct @ O1 - O2 @ Ct) < 1e-8 * np.linalg.norm(O1)
    with pytest.raises(ValueError, match="descr_ops"):
        solve_fmap(A, B, p["e1"], p["e2"], lam_desc_comm=1.0)


def test_orientation_operators_commute_with_the_true_map(pair):
    p = pair
    k = 15
    F1, F2 = p["F1"][:, ::10], p["F2"][:, ::10]
    R1 = orientation_operators(p["s1"].vertices, p["s1"].faces, F1, p["P1"][:, :k])
    R2 = orientation_operators(p["s2"].vertices, p["s2"].faces, F2, p["P2"][:, :k])
    R2r = orientation_operators(p["s2"].vertices, p["s2"].faces, F2, p["P2"][:, :k],
                                reversing=True)
    C = p2p_to_fmap(p["perm"], p["P1"][:, :k], p["P2"][:, :k], p["M2"])
    rel = np.linalg.norm(C @ R1 - R2 @ C) / np.linalg.norm(R1)
    rel_rev = np.linalg.norm(C @ R1 - R2r @ C) / np.linalg.norm(R1)
    assert rel < 1e-6 < 1.0 < rel_rev
    # the operator of a descriptor annihilates constants (gradient of a constant is 0)
    const = np.zeros(k)
    const[0] = 1.0
    assert np.abs(R1 @ const).max() < 1e-8 * np.abs(R1).max()


# ---------------------------------------------------------------------- losses
def test_losses_vanish_at_the_identity(pair):
    eye = torch.eye(6, dtype=torch.float64)
    assert bijectivity_loss(eye, eye).item() == 0
    assert orthogonality_loss(eye).item() == 0
    e = torch.linspace(0, 5, 6, dtype=torch.float64)
    assert laplacian_commutativity_loss(eye, e, e).item() == 0
    # a rotation is orthogonal and bijective with its transpose
    Q = torch.tensor(np.linalg.qr(np.random.default_rng(0).normal(size=(6, 6)))[0])
    assert orthogonality_loss(Q).item() < 1e-20
    assert bijectivity_loss(Q, Q.T).item() < 1e-20
    assert bijectivity_loss(2 * eye, eye).item() == pytest.approx(6.0)
    p = pair
    P1 = torch.tensor(p["P1"][:, :20])
    Pt1 = torch.tensor((p["P1"][:, :20] * p["M1"][:, None]).T)
    X1 = torch.tensor(p["s1"].vertices)
    I20 = torch.eye(20, dtype=torch.float64)
    assert spectral_chamfer_loss(I20, I20, P1, Pt1, X1).item() < 1e-12
    scramble = torch.tensor(np.linalg.qr(np.random.default_rng(1).normal(size=(20, 20)))[0])
    C12 = scramble.clone().requires_grad_(True)
    loss = spectral_chamfer_loss(C12, I20, P1, Pt1, X1)
    assert loss.item() > 1e-2
    loss.backward()
    assert torch.isfinite(C12.grad).all() and C12.grad.abs().max() > 0
    sampled = spectral_chamfer_loss(scramble, I20, P1, Pt1, X1, n_samples=200,
                                    generator=torch.Generator().manual_seed(0))
    assert sampled.item() > 1e-2


def test_coupling_loss_zero_at_the_features_own_fmap(pair):
    p = pair
    P1 = torch.tensor(p["P1"][:, :20])
    Pt1 = torch.tensor((p["P1"][:, :20] * p["M1"][:, None]).T)
    # shape 1 with itself, features = the first eigenvectors: the soft map is nearly the
    # identity at a low temperature, so the implied fmap is nearly I
    F = P1[:, :10].clone().requires_grad_(True)
    I20 = torch.eye(20, dtype=torch.float64)
    at_id = coupling_loss(I20, F, F, P1, Pt1, temperature=1e-3)
    scramble = torch.tensor(np.linalg.qr(np.random.default_rng(2).normal(size=(20, 20)))[0])
    off = coupling_loss(scramble, F, F, P1, Pt1, temperature=1e-3)
    assert at_id.item() < 0.1 * off.item()
    off.backward()
    assert torch.isfinite(F.grad).all() and F.grad.abs().max() > 0  # reaches the features
    batched = coupling_loss(torch.stack([I20, scramble]), torch.stack([F, F]),
                            torch.stack([F, F]), torch.stack([P1, P1]), torch.stack([Pt1, Pt1]),
                            temperature=1e-3, reduction="none")
    # at_id is ~1e-9: relative alone would ask for ~1e-19 absolute agreement
    np.testing.assert_allclose(batched.detach().numpy(), [at_id.item(), off.item()], rtol=1e-10,
                               atol=1e-12)


def test_losses_batched_reduction():
    rng = np.random.default_rng(0)
    C = torch.tensor(rng.normal(size=(4, 5, 3)))
    C21 = torch.tensor(rng.normal(size=(4, 3, 5)))
    per = bijectivity_loss(C, C21, reduction="none")
    assert per.shape == (4,)
    np.testing.assert_allclose(bijectivity_loss(C, C21).item(), per.mean().item())
    np.testing.assert_allclose(orthogonality_loss(C, reduction="sum").item(),
                               sum(orthogonality_loss(c).item() for c in C))
    with pytest.raises(ValueError, match="do not match"):
        bijectivity_loss(C, C)
    with pytest.raises(ValueError, match="reduction"):
        orthogonality_loss(C, reduction="max")


def test_numpy_mask_refuses_tensors_and_matches_torch_mask():
    e = np.array([0.0, 1.0, 4.0, 9.0])
    with pytest.raises(TypeError, match="laplacian_mask_torch"):
        laplacian_mask(torch.tensor(e), torch.tensor(e))
    for kind in ("squared_difference", "resolvent"):
        np.testing.assert_allclose(laplacian_mask_torch(torch.tensor(e), torch.tensor(2 * e),
                                                        kind).numpy(),
                                   laplacian_mask(e, 2 * e, kind), rtol=1e-12)


def test_bijective_zoomout_repairs_a_noisy_start_both_ways(pair):
    p = pair
    noisy = noisy_start(p, 0.5)
    C, p2p = zoomout(noisy, p["P1"], p["P2"], k_init=10, k_final=K, mass2=p["M2"],
                     mass1=p["M1"], bijective=True)
    assert C.shape == (K, K)
    assert np.mean(p2p == p["perm"]) > 0.98 > 0.6 > np.mean(noisy == p["perm"])
    _, sub = zoomout(noisy, p["P1"], p["P2"], k_init=10, k_final=K, n_subsample=300,
                     points1=p["s1"].vertices, points2=p["s2"].vertices, random_state=0,
                     bijective=True)
    assert np.mean(sub == p["perm"]) > 0.95
    with pytest.raises(ValueError, match="bijective"):
        zoomout(noisy, p["P1"], p["P2"], k_final=20, bijective=True,
                descr1=p["s1"].vertices, descr2=p["s1"].vertices[p["perm"]])
