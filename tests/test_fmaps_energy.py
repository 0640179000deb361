"""The pyFM-style normalised fmap energy: normalisers, exact and L-BFGS solves, matcher."""

import numpy as np
import pytest

from ncpkit.fmaps import (constant_coefficient, descriptor_operators, effective_n_descriptors,
                          energy_normalizers, fmap_energy, laplacian_mask, solve_fmap, zoomout)
from ncpkit.fmaps.energy import _energy_grad, _quadratic_form


def _problem(k1=6, k2=5, p=4, seed=0):
    rng = np.random.default_rng(seed)
    A, B = rng.normal(size=(k1, p)), rng.normal(size=(k2, p))
    o1 = rng.normal(size=(p, k1, k1))
    o2 = rng.normal(size=(p, k2, k2))
    o1, o2 = o1 + o1.transpose(0, 2, 1), o2 + o2.transpose(0, 2, 1)  # symmetric, as Phi^+ f Phi
    e1, e2 = np.sort(rng.random(k1)) * 10, np.sort(rng.random(k2)) * 10
    e1[0] = e2[0] = 0.0
    return A, B, (o1, o2), e1, e2


def test_quadratic_form_reproduces_energy_and_gradient():
    A, B, (o1, o2), e1, e2 = _problem()
    rng = np.random.default_rng(1)
    r1, r2 = rng.normal(size=(2, 6, 6)), rng.normal(size=(2, 5, 5))  # not symmetric
    D = laplacian_mask(e1, e2, "resolvent")
    args = (A, B, D, 0.3, o1, o2, 0.7, r1, r2, 0.2, 1.3)
    H, b = _quadratic_form(*args)
    E0 = _energy_grad(np.zeros((5, 6)), *args)[0]
    for _ in range(3):
        C = rng.normal(size=(5, 6))
        E, G = _energy_grad(C, *args)
        c = C.ravel()
        assert 0.5 * c @ H @ c - b @ c + E0 == pytest.approx(E, rel=1e-12)
        np.testing.assert_allclose(H @ c - b, G.ravel(), rtol=1e-10, atol=1e-10)


def test_normalizers_closed_form_values():
    # orthonormal descriptor columns (no constant row): p_eff = p and tau_descr = m/k1 * p / p
    k, p = 4, 3
    A = np.zeros((k, p))
    A[1:, :] = np.eye(3)
    assert effective_n_descriptors(A) == pytest.approx(3.0)
    assert effective_n_descriptors(np.repeat(A[:, :1], 3, axis=1)) == pytest.approx(1.0)
    mask = np.full((k, k), 2.0)
    I3 = np.stack([np.eye(k)] * p)
    taus = energy_normalizers(A, A, mask, (2 * I3, 2 * I3), (I3, I3))
    assert taus[0] == pytest.approx(1.0)  # m/k1 * ||A[1:]||^2 / p_eff = 1 * 3 / 3
    assert taus[1] == pytest.approx(8.0)  # m/(k1 k2) * sum(mask) = 4/16 * 32
    # commuting multiples of the identity: the cross term cancels everything -> 1.0
    assert taus[2] == 1.0
    # skew (orientation): (k ||I||^2 + k ||I||^2) * p * m/(k k) / p_eff = 96 * 4/16 / 3
    assert taus[3] == pytest.approx(8.0)
    assert energy_normalizers(A, A) == (1.0, 1.0, 1.0, 1.0)


def test_normalizers_match_pyfm_when_installed():
    weights = pytest.importorskip("pyFM.optimize.weights")
    A, B, ops, e1, e2 = _problem(8, 7, 5)
    D = laplacian_mask(e1, e2, "resolvent")
    rng = np.random.default_rng(3)
    orient = (rng.normal(size=(5, 8, 8)), rng.normal(size=(5, 7, 7)))
    ref = weights.canonical_taus(A, B, ops, orient, D)
    np.testing.assert_allclose(energy_normalizers(A, B, D, ops, orient), ref, rtol=1e-12)


@pytest.mark.parametrize("optimizer", ["exact", "lbfgs"])
def test_normalised_solve_is_invariant_to_scales_and_duplicated_descriptors(optimizer):
    """With ``normalize_weights`` only the ratios of the weights matter, and scaling the
    descriptors, the mask, or duplicating every descriptor leaves ``C`` unchanged. Without
    the per-term normalisation these change the solution (checked below)."""
    A, B, (o1, o2), e1, e2 = _problem()
    D = laplacian_mask(e1, e2, "resolvent")
    kw = dict(normalize_weights=True, constant_coef=1.0, optimizer=optimizer, init="zeros",
              factr=10.0, pgtol=1e-12)

    def solve(A, B, o1, o2, D, w=(1.0, 1e-2, 1e-1)):
        return solve_fmap(A, B, w_descr=w[0], lam_lap=w[1], mask=D, lam_desc_comm=w[2],
                          descr_ops=(o1, o2), **kw)

    C = solve(A, B, o1, o2, D)
    tol = dict(rtol=1e-6, atol=1e-6) if optimizer == "lbfgs" else dict(rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(solve(3 * A, 3 * B, 5 * o1, 5 * o2, 7 * D), C, **tol)
    np.testing.assert_allclose(solve(A, B, o1, o2, D, w=(10.0, 0.1, 1.0)), C, **tol)
    dup = (np.hstack([A, A]), np.hstack([B, B]), np.concatenate([o1, o1]),
           np.concatenate([o2, o2]))
    np.testing.assert_allclose(solve(*dup, D), C, **tol)
    # the same scalings move the unnormalised solution: the test above can fail
    kw["normalize_weights"] = False
    assert np.abs(solve(3 * A, 3 * B, 5 * o1, 5 * o2, 7 * D) - C).max() > 1e-3


def test_exact_and_lbfgs_agree_and_the_constant_column_is_fixed():
    A, B, ops, e1, e2 = _problem()
    kw = dict(lam_lap=1e-2, mask="resolvent", lam_desc_comm=1e-1, descr_ops=ops,
              normalize_weights=True, constant_coef=-1.5)
    Ce = solve_fmap(A, B, e1, e2, optimizer="exact", **kw)
    Cl = solve_fmap(A, B, e1, e2, optimizer="lbfgs", init="zeros", factr=10.0, pgtol=1e-12,
                    **kw)
    np.testing.assert_allclose(Ce[:, 0], [-1.5, 0, 0, 0, 0])
    np.testing.assert_allclose(Cl[:, 0], [-1.5, 0, 0, 0, 0])
    np.testing.assert_allclose(Cl, Ce, atol=1e-6)
    # the exact solve is a minimiser over the free entries: zero gradient there
    taus = energy_normalizers(A, B, laplacian_mask(e1, e2, "resolvent"), ops)
    w = np.array([1.0, 1e-2, 1e-1]) / 1.11 / np.array(taus[:3])
    G = _energy_grad(Ce, A, B, laplacian_mask(e1, e2, "resolvent"), w[1], ops[0], ops[1],
                     w[2], None, None, 0.0, w[0])[1]
    assert np.abs(G[:, 1:]).max() < 1e-10 * np.abs(G[:, 0]).max() + 1e-12
    # and it has a lower energy than the closed form of the first two terms
    Cc = solve_fmap(A, B, e1, e2, lam_lap=1e-2, mask="resolvent")
    Cc[:, 0] = Ce[:, 0]
    ekw = dict(mask=laplacian_mask(e1, e2, "resolvent"), lam_lap=w[1], ops1=ops[0],
               ops2=ops[1], lam_desc_comm=w[2], w_descr=w[0])
    assert fmap_energy(Ce, A, B, **ekw) < fmap_energy(Cc, A, B, **ekw)
    with pytest.raises(ValueError, match="optimizer"):
        solve_fmap(A, B, e1, e2, optimizer="newton", **kw)


def test_descriptor_operators_symmetric_fast_path_equals_reference():
    rng = np.random.default_rng(0)
    n, k, p = 400, 7, 5
    Phi, m, F = rng.normal(size=(n, k)), rng.random(n) + 0.1, rng.normal(size=(n, p))
    for Pt in ((Phi * m[:, None]).T, rng.normal(size=(k, n))):  # symmetric, general
        ref = np.stack([Pt @ (F[:, q, None] * Phi) for q in range(p)])
        np.testing.assert_allclose(descriptor_operators(F, Phi, Pt), ref, rtol=1e-10,
                                   atol=1e-10)


def test_constant_coefficient_sign_and_area():
    e1 = np.full((4, 3), 0.5)
    e2 = -np.full((9, 3), 1 / 3)
    assert constant_coefficient(e1, e2, 4.0, 9.0) == pytest.approx(-1.5)


def test_zoomout_accepts_given_subsamples():
    rng = np.random.default_rng(0)
    n, k = 300, 12
    P1 = np.linalg.qr(rng.normal(size=(n, k)))[0]
    perm = rng.permutation(n)
    P2 = P1[perm]
    idx = np.sort(rng.choice(n, 150, replace=False))
    C0 = np.eye(4)
    _, p_a = zoomout(C0, P1, P2, k_final=k, n_subsample=(idx, np.sort(np.argsort(perm)[idx])))
    np.testing.assert_array_equal(p_a, perm)
    with pytest.raises(ValueError, match="idx2"):
        zoomout(C0, P1, P2, k_final=k, n_subsample=(idx, np.array([n])))
