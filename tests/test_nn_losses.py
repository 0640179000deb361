"""Tests of ncpkit.nn.losses: closed forms, ground-truth minima, chunking, gradients."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from ncpkit.nn import (cycle_loss, lie_loss, pairwise_distances,  # noqa: E402
                       point_info_nce_loss, soft_map_rows,
                       supervised_fmap_loss)


def separated_features(n, d=16, scale=50.0, seed=0):
    """Features far apart from each other: soft maps are (nearly) hard."""
    g = torch.Generator().manual_seed(seed)
    return scale * torch.randn(n, d, generator=g, dtype=torch.float64)


def test_pairwise_distances_and_gradient_at_zero():
    a, b = torch.randn(7, 5, dtype=torch.float64), torch.randn(9, 5, dtype=torch.float64)
    assert torch.allclose(pairwise_distances(a, b, eps=0), torch.cdist(a, b), atol=1e-6)
    assert torch.allclose(pairwise_distances(a, b, squared=True), torch.cdist(a, b) ** 2)
    x = torch.randn(6, 3, requires_grad=True)
    pairwise_distances(x, x).sum().backward()  # zero distances on the diagonal
    assert torch.isfinite(x.grad).all()


def test_point_info_nce_formula_and_minimum():
    F = torch.randn(20, 4, dtype=torch.float64)
    G = torch.randn(30, 4, dtype=torch.float64)
    pi, pj = torch.arange(20), torch.randperm(30, generator=torch.Generator().manual_seed(0))[:20]
    loss = point_info_nce_loss(F, G, pi, pj, tau=0.5, n_samples=None)
    # direct formula: -mean_a log( exp(-d_aa/tau) / sum_b exp(-d_ab/tau) )
    d = torch.cdist(F[pi], G[pj]) ** 2
    ref = -(torch.log(torch.exp(-d.diag() / 0.5) / torch.exp(-d / 0.5).sum(1))).mean()
    assert torch.allclose(loss, ref)
    # at a perfect, well separated embedding the loss vanishes; a wrong map costs a lot
    E = separated_features(50, scale=5.0)
    ident = torch.arange(50)
    assert point_info_nce_loss(E, E, ident, ident, n_samples=None) < 1e-6
    wrong = torch.roll(ident, 1)
    assert point_info_nce_loss(E, E, ident, wrong, n_samples=None) > 100
    # sampling is reproducible and never duplicates pairs
    a = point_info_nce_loss(F, G, pi, pj, n_samples=8, generator=1)
    assert torch.equal(a, point_info_nce_loss(F, G, pi, pj, n_samples=8, generator=1))
    Fr = F.clone().requires_grad_()
    point_info_nce_loss(Fr, G, pi, pj, normalize=True).backward()
    assert torch.isfinite(Fr.grad).all()
    with pytest.raises(ValueError, match="pairs_j"):
        point_info_nce_loss(F, G, pi, pj[:5])
    with pytest.raises(ValueError, match="pairs_i"):
        point_info_nce_loss(F, G, pi + 100, pj)


def test_lie_loss_matches_dense_formula_and_chunks():
    m, n = 40, 55
    F = torch.randn(m, 8, dtype=torch.float64, requires_grad=True)
    G = torch.randn(n, 8, dtype=torch.float64, requires_grad=True)
    X = torch.randn(n, 3, dtype=torch.float64)
    p2p = torch.randint(0, n, (m,), generator=torch.Generator().manual_seed(0))
    S = torch.softmax(-torch.cdist(F, G), dim=1)
    ref = ((S @ X - X[p2p]) ** 2).sum(1).mean()
    full = lie_loss(F, G, p2p, X, n_samples=None, chunk=None)
    assert torch.allclose(full, ref, atol=1e-6)
    g_ref = torch.autograd.grad(full, (F, G))
    chunked = lie_loss(F, G, p2p, X, n_samples=None, chunk=7)  # checkpointed blocks
    assert torch.allclose(chunked, full)
    g_chk = torch.autograd.grad(chunked, (F, G))
    assert all(torch.allclose(a, b, atol=1e-8) for a, b in zip(g_ref, g_chk))
    # sampled rows: an unbiased estimate, reproducible with a generator
    a = lie_loss(F, G, p2p, X, n_samples=10, generator=3)
    assert torch.equal(a, lie_loss(F, G, p2p, X, n_samples=10, generator=3))
    est = torch.stack([lie_loss(F, G, p2p, X, n_samples=10, generator=s) for s in range(300)])
    assert abs(float((est.mean() - full).detach())) < 0.1 * float(full.detach())


def test_lie_loss_minimal_at_ground_truth():
    E = separated_features(60)
    X = torch.randn(60, 3, dtype=torch.float64)
    ident = torch.arange(60)
    assert lie_loss(E, E, ident, X, n_samples=None) < 1e-10
    assert lie_loss(E, E, torch.roll(ident, 5), X, n_samples=None) > 1.0
    # identical features (zero distances everywhere): gradient finite thanks to eps
    Z = torch.zeros(10, 4, requires_grad=True)
    lie_loss(Z, Z, torch.arange(10), torch.randn(10, 3)).backward()
    assert torch.isfinite(Z.grad).all()
    with pytest.raises(ValueError, match="p2p"):
        lie_loss(E, E, ident[:10], X)
    with pytest.raises(ValueError, match="X_target"):
        lie_loss(E, E, ident, X[:5])


def test_soft_map_rows_are_stochastic():
    S = soft_map_rows(torch.randn(5, 3), torch.randn(8, 3), rows=torch.tensor([0, 3]))
    assert S.shape == (2, 8) and torch.allclose(S.sum(1), torch.ones(2))


def test_cycle_loss():
    E = separated_features(40)
    X = torch.randn(40, 3, dtype=torch.float64)
    perm = torch.randperm(40, generator=torch.Generator().manual_seed(0))
    # G is a relabelling of F: both soft maps are permutations, the cycle closes exactly
    assert cycle_loss(E, E[perm], X, n_samples=None) < 1e-10
    assert cycle_loss(E, E[perm], X, n_samples=None, hard=True) == 0
    # collapsing map N -> M -> N (many N points share one feature) breaks the cycle
    G = E[torch.arange(40) // 4]
    hard = cycle_loss(E, G, X, n_samples=None, hard=True)
    assert hard > 0.5
    F = torch.randn(30, 6, dtype=torch.float64, requires_grad=True)
    G = torch.randn(25, 6, dtype=torch.float64, requires_grad=True)
    Xg = torch.randn(25, 3, dtype=torch.float64)
    full = cycle_loss(F, G, Xg, n_samples=None, chunk=None)
    P_mn = torch.softmax(-torch.cdist(F, G), 1)
    P_nm = torch.softmax(-torch.cdist(G, F), 1)
    ref = ((Xg - P_nm @ (P_mn @ Xg)) ** 2).sum(1).mean()
    assert torch.allclose(full, ref, atol=1e-6)
    chunked = cycle_loss(F, G, Xg, n_samples=None, chunk=4)
    assert torch.allclose(full, chunked)
    gF, gG = torch.autograd.grad(chunked, (F, G))
    rF, rG = torch.autograd.grad(ref, (F, G))
    assert torch.allclose(gF, rF, atol=1e-8) and torch.allclose(gG, rG, atol=1e-8)


def test_supervised_fmap_loss():
    k = 6
    C = torch.eye(k, dtype=torch.float64)
    assert supervised_fmap_loss(C, torch.eye(k, dtype=C.dtype)) < 1e-18
    D = torch.randn(3, k, k, dtype=torch.float64)
    assert torch.allclose(supervised_fmap_loss(D, torch.zeros_like(D)), (D ** 2).sum() / 3)
    with pytest.raises(ValueError, match="same shape"):
        supervised_fmap_loss(D, torch.zeros(k, k + 1, dtype=D.dtype))


def test_fmap_solver_used_for_training_recovers_a_map():
    from ncpkit.nn import solve_fmap_torch

    k1, k2, d = 6, 5, 20
    A = torch.randn(k1, d, dtype=torch.float64)
    C_true = torch.randn(k2, k1, dtype=torch.float64)
    C = solve_fmap_torch(A, C_true @ A, lam=0.0)
    assert torch.allclose(C, C_true, atol=1e-8)
    # with the Laplacian term, the solution is a stationary point of the energy
    e = torch.linspace(0, 5, 6, dtype=torch.float64)
    B = torch.randn(k2, d, dtype=torch.float64)
    e2 = e[:k2] + 0.3
    C = solve_fmap_torch(A, B, e, e2, lam=0.5, mask="squared_difference").requires_grad_()
    energy = ((C @ A - B) ** 2).sum() + 0.5 * ((C * (e2[:, None] - e[None])) ** 2).sum()
    (grad,) = torch.autograd.grad(energy, C)
    assert grad.abs().max() < 1e-8

