"""Structural losses on functional maps (torch), used to train feature extractors.

(Moved from ``ncpkit.fmaps.losses``: torch code lives in :mod:`ncpkit.nn`.)

Every loss accepts a single map ``(k2, k1)`` or a batch ``(batch, k2, k1)``; a batch is
reduced with ``reduction`` ("mean" over pairs by default, "sum", or "none" for one value
per pair). Each per-pair value is a squared Frobenius norm, as in the NCP supplement.
"""

from __future__ import annotations

from typing import Optional

import torch

__all__ = [
    "bijectivity_loss",
    "orthogonality_loss",
    "laplacian_commutativity_loss",
    "spectral_chamfer_loss",
    "coupling_loss",
]


def _reduce(per_pair, reduction: str):
    if reduction == "mean":
        return per_pair.mean()
    if reduction == "sum":
        return per_pair.sum()
    if reduction == "none":
        return per_pair
    raise ValueError(f"reduction must be 'mean', 'sum' or 'none', got {reduction!r}")


def _eye_like(C, k):
    return torch.eye(k, dtype=C.dtype, device=C.device)


def bijectivity_loss(C12, C21, reduction: str = "mean"):
    """``||C12 C21 - I||_F^2``: mapping 2 -> 1 -> 2 is the identity.

    Parameters
    ----------
    C12 : torch.Tensor of shape (k2, k1) or (batch, k2, k1)
    C21 : torch.Tensor of shape (k1, k2) or (batch, k1, k2)
    reduction : {"mean", "sum", "none"}, default="mean"
        Over the batch dimension (a 0-d tensor for unbatched input either way).
    """
    if C12.shape[-1] != C21.shape[-2] or C12.shape[-2] != C21.shape[-1]:
        raise ValueError(f"C12 (k2, k1) and C21 (k1, k2) do not match: {tuple(C12.shape)} and "
                         f"{tuple(C21.shape)}")
    R = C12 @ C21 - _eye_like(C12, C12.shape[-2])
    return _reduce(R.square().sum((-2, -1)), reduction)


def orthogonality_loss(C, reduction: str = "mean"):
    """``||C^T C - I||_F^2``: the map preserves the L2 inner product (area preservation).

    Parameters
    ----------
    C : torch.Tensor of shape (k2, k1) or (batch, k2, k1)
    reduction : {"mean", "sum", "none"}, default="mean"
    """
    R = C.transpose(-2, -1) @ C - _eye_like(C, C.shape[-1])
    return _reduce(R.square().sum((-2, -1)), reduction)


def laplacian_commutativity_loss(C, evals1, evals2, reduction: str = "mean",
                                 normalize: bool = False):
    """``||C Delta_1 - Delta_2 C||_F^2 = sum_ij C_ij^2 (mu1_j - mu2_i)^2`` (isometry prior).

    Parameters
    ----------
    C : torch.Tensor of shape (k2, k1) or (batch, k2, k1)
    evals1 : torch.Tensor of shape (>= k1,) or (batch, >= k1)
    evals2 : torch.Tensor of shape (>= k2,) or (batch, >= k2)
    reduction : {"mean", "sum", "none"}, default="mean"
    normalize : bool, default=False
        Divide the eigenvalues by the largest of both spectra first (scale-free).
    """
    k2, k1 = C.shape[-2:]
    e1 = torch.as_tensor(evals1, dtype=C.dtype, device=C.device)[..., :k1]
    e2 = torch.as_tensor(evals2, dtype=C.dtype, device=C.device)[..., :k2]
    if normalize:
        s = torch.maximum(e1.amax(-1, keepdim=True), e2.amax(-1, keepdim=True)).clamp_min(
            torch.finfo(C.dtype).tiny)
        e1, e2 = e1 / s, e2 / s
    D = e1[..., None, :] - e2[..., :, None]
    return _reduce((C * D).square().sum((-2, -1)), reduction)


def _nn_index(X, Y, block: int = 4096):
    """Index of the nearest row of ``Y`` for each row of ``X`` (no grad, blocked)."""
    with torch.no_grad():
        out = torch.empty(X.shape[0], dtype=torch.long, device=X.device)
        for s in range(0, X.shape[0], block):
            out[s:s + block] = torch.cdist(X[s:s + block], Y).argmin(dim=1)
    return out


def spectral_chamfer_loss(C12, C21, evecs1, evecs_trans1, X1, *,
                          n_samples: Optional[int] = None, generator=None,
                          reduction: str = "mean"):
    """Chamfer distance between shape 1 and its round trip through shape 2's spectrum.

    The NCP supplement (Implementation details, the ``L_chamfer`` loss) writes, for a
    source ``M`` and target ``N``, ``M_source = Phi_M Phi_M^+ X`` and ``M_target =
    Phi_M C_NM C_MN Phi_M^+ X``. With our convention (``C_12`` of shape ``(k2, k1)`` maps
    coefficients of shape 1 to shape 2, so ``C_MN = C12`` with ``M = 1``) this is::

        source = Phi1 (Phi1^+ X1)               (n1, 3)
        target = Phi1 C21 C12 (Phi1^+ X1)       (n1, 3), C21 C12 is (k1, k1)

    and the loss is the symmetric chamfer distance
    ``mean_m min_n ||m - n|| + mean_n min_m ||m - n||`` (the supplement sums over points;
    we average so the scale does not grow with ``n``: multiply by ``n`` to compare).

    Memory stays ``O(n)`` in the autograd graph: nearest neighbours are found without
    gradient in blocks, and only the matched distances are differentiated (the gradient
    of a min is the gradient at its argmin, so this is exact).

    Parameters
    ----------
    C12 : torch.Tensor of shape (k2, k1) or (batch, k2, k1)
    C21 : torch.Tensor of shape (k1, k2) or (batch, k1, k2)
    evecs1 : torch.Tensor of shape (n1, >= k1) or (batch, n1, >= k1)
        Eigenvectors of shape 1.
    evecs_trans1 : torch.Tensor of shape (>= k1, n1) or batched
        ``Phi1^T M1``.
    X1 : torch.Tensor of shape (n1, 3) or (batch, n1, 3)
        Coordinates (or any functions) of shape 1.
    n_samples : int, optional
        Compare only this many random points of each set (the projection still uses all
        vertices).
    generator : torch.Generator, optional
        For the sampling.
    reduction : {"mean", "sum", "none"}, default="mean"
        Over the batch.
    """
    k2, k1 = C12.shape[-2:]
    if C21.shape[-2:] != (k1, k2):
        raise ValueError(f"C21 must have shape (k1, k2) = ({k1}, {k2}), got "
                         f"{tuple(C21.shape[-2:])}")
    Phi = evecs1[..., :k1]
    coefs = evecs_trans1[..., :k1, :] @ X1  # (.., k1, 3)
    src = Phi @ coefs
    tgt = Phi @ (C21 @ C12 @ coefs)
    unbatched = src.dim() == 2
    if unbatched:
        src, tgt = src[None], tgt[None]
    vals = []
    for b in range(src.shape[0]):  # pairs in the batch, not vertices
        s, t = src[b], tgt[b]
        if n_samples is not None and n_samples < s.shape[0]:
            i = torch.randperm(s.shape[0], generator=generator, device=s.device)[:n_samples]
            j = torch.randperm(t.shape[0], generator=generator, device=t.device)[:n_samples]
            s, t = s[i], t[j]
        d_st = (s - t[_nn_index(s, t)]).norm(dim=-1).mean()
        d_ts = (t - s[_nn_index(t, s)]).norm(dim=-1).mean()
        vals.append(d_st + d_ts)
    per_pair = torch.stack(vals)
    if unbatched:
        return per_pair[0]
    return _reduce(per_pair, reduction)


def coupling_loss(C12, feat1, feat2, evecs1, evecs_trans2, *, temperature: float = 0.07,
                  reduction: str = "mean"):
    """``||C12 - Phi2^+ S21 Phi1||_F^2``: the fmap agrees with the features' soft map.

    The coupling term of Cao et al. 2023 (ULRSSM): ``S21 = softmax_j(<f2_i, f1_j> / T)`` on
    L2-normalised features is the soft point map from shape 2 to shape 1 that the features
    induce, and ``Phi2^+ S21 Phi1`` (``(k2, k1)``, our ``C12`` convention) is the functional
    map it implies. Bijectivity and orthogonality only ask ``C12`` to be *some* orthogonal
    map; this term also asks the features to match points the way ``C12`` maps functions,
    which gives the network a direct, per-point training signal.

    ``S21`` is a dense ``n2 x n1`` matrix: use it at training resolution (a few thousand
    vertices), not on full 20k-vertex shapes.

    Parameters
    ----------
    C12 : torch.Tensor of shape (k2, k1) or (batch, k2, k1)
    feat1 : torch.Tensor of shape (n1, d) or (batch, n1, d)
    feat2 : torch.Tensor of shape (n2, d) or (batch, n2, d)
    evecs1 : torch.Tensor of shape (n1, >= k1) or batched
    evecs_trans2 : torch.Tensor of shape (>= k2, n2) or batched
        ``Phi2^T M2``.
    temperature : float, default=0.07
    reduction : {"mean", "sum", "none"}, default="mean"
    """
    k2, k1 = C12.shape[-2:]
    f1 = torch.nn.functional.normalize(feat1, dim=-1)
    f2 = torch.nn.functional.normalize(feat2, dim=-1)
    S21 = torch.softmax((f2 @ f1.transpose(-2, -1)) / temperature, dim=-1)
    C_soft = evecs_trans2[..., :k2, :] @ (S21 @ evecs1[..., :k1])
    return _reduce((C12 - C_soft).square().sum((-2, -1)), reduction)
