"""Differentiable functional-map layer (torch): the batched closed-form solve, its
Laplacian mask and the soft point-to-point map.

Conventions (see ``DEVELOPERS.md``): ``C_12`` has shape ``(k2, k1)``. The mask formula is
written once, in :func:`ncpkit.fmaps.energy.mask_entries`, and shared with the numpy
:func:`ncpkit.fmaps.laplacian_mask`.

(Moved from ``ncpkit.fmaps``: torch code lives in :mod:`ncpkit.nn`.)
"""

from __future__ import annotations

from typing import Any, Optional

import numpy as np
import torch

from ..fmaps.energy import MaskLike, check_mask_kind, mask_entries

__all__ = ["solve_fmap_torch", "laplacian_mask_torch", "soft_p2p_torch"]


def laplacian_mask_torch(evals1: torch.Tensor, evals2: torch.Tensor,
                         kind: str = "squared_difference", gamma: float = 0.5) -> torch.Tensor:
    """Laplacian-commutativity mask ``(k2, k1)`` of torch eigenvalues.

    The torch twin of :func:`ncpkit.fmaps.laplacian_mask` (same formula and kinds).

    Parameters
    ----------
    evals1 : torch.Tensor of shape (k1,) or (batch, k1)
    evals2 : torch.Tensor of shape (k2,) or (batch, k2)
    kind : {"squared_difference", "resolvent"}, default="squared_difference"
    gamma : float, default=0.5
        Resolvent exponent.

    Returns
    -------
    mask : torch.Tensor of shape (k2, k1) or (batch, k2, k1)
        dtype and device of ``evals1``.
    """
    check_mask_kind(kind)
    e1 = torch.as_tensor(evals1)
    e2 = torch.as_tensor(evals2, dtype=e1.dtype, device=e1.device)
    e1, e2 = e1.clamp_min(0), e2.clamp_min(0)
    scale = None
    if kind == "resolvent":  # the largest eigenvalue of both shapes (per pair)
        scale = torch.maximum(e1.amax(-1, keepdim=True), e2.amax(-1, keepdim=True))
        scale = torch.where(scale > 0, scale, torch.ones_like(scale))
    return mask_entries(e1, e2, kind, gamma, scale)


def solve_fmap_torch(A: torch.Tensor, B: torch.Tensor, evals1: Optional[torch.Tensor] = None,
                     evals2: Optional[torch.Tensor] = None, lam: float = 1e-3,
                     mask: MaskLike = "resolvent", *, gamma: float = 0.5,
                     ridge: Optional[float] = None) -> torch.Tensor:
    """Differentiable, batched closed-form functional map ``C_12``.

    Minimises ``||C A - B||^2 + lam * sum_ij mask_ij C_ij^2`` row by row: row ``i`` of
    ``C`` solves ``(A A^T + lam diag(mask_i)) c_i = A B_i^T``. All rows of all pairs are
    factorised in one batched Cholesky call (``torch.linalg.cholesky_ex`` +
    ``cholesky_solve``), never with LU: batched LU in torch 2.13 CPU fails or hangs for
    batch >= 2, k >= ~150 with 2 threads.

    Parameters
    ----------
    A : torch.Tensor of shape (k1, d) or (batch, k1, d)
        Spectral descriptors of shape 1, ``Phi1^+ F``.
    B : torch.Tensor of shape (k2, d) or (batch, k2, d)
        Spectral descriptors of shape 2, ``Phi2^+ G``.
    evals1, evals2 : torch.Tensor of shape (k1,) / (k2,) or batched, optional
        Eigenvalues; needed unless ``lam == 0`` or ``mask`` is a tensor. Treated as
        constants (no gradient flows into them).
    lam : float, default=1e-3
        Weight of the Laplacian term; ``0`` gives the plain least-squares map
        ``C = B A^+``.
    mask : {"resolvent", "squared_difference"} or torch.Tensor of shape (k2, k1), default="resolvent"
        See :func:`laplacian_mask_torch`.
    gamma : float, default=0.5
        Resolvent exponent.
    ridge : float, optional
        Relative Tikhonov term ``ridge * mean(diag(A A^T))`` added to every system. By
        default none is added unless a factorisation fails (``A A^T`` singular, e.g.
        ``lam=0`` with fewer descriptors than eigenvectors, or a mask entry of zero on a
        rank-deficient row): then ``1e-10`` is tried, then ``1e-8``, ... up to ``1e-2``.
        A tiny ridge picks the minimum-norm-like solution among the exact minimisers.

    Returns
    -------
    C : torch.Tensor of shape (k2, k1) or (batch, k2, k1)
        Same dtype and device as ``A``.

    Notes
    -----
    Memory is ``batch * k2 * k1^2`` numbers for the stacked systems (64 MB per pair at
    ``k=200`` in float64).
    """
    if not (torch.is_tensor(A) and torch.is_tensor(B)):
        raise TypeError("solve_fmap_torch expects torch tensors A and B; use solve_fmap for "
                        "numpy arrays")
    unbatched = A.dim() == 2
    if A.dim() not in (2, 3) or B.dim() != A.dim():
        raise ValueError(f"A and B must both be (k, d) or (batch, k, d), got {tuple(A.shape)} "
                         f"and {tuple(B.shape)}")
    if unbatched:
        A, B = A[None], B[None]
    if A.shape[-1] != B.shape[-1] or A.shape[0] != B.shape[0]:
        raise ValueError("A (k1, d) and B (k2, d) must have the same number of descriptors d "
                         f"and batch size, got {tuple(A.shape)} and {tuple(B.shape)}")
    bsz, k1, _ = A.shape
    k2 = B.shape[1]
    if lam < 0:
        raise ValueError(f"lam must be >= 0, got {lam}")

    AAt = A @ A.transpose(1, 2)  # (b, k1, k1)
    BAt = B @ A.transpose(1, 2)  # (b, k2, k1): row i is the right-hand side of row i
    if lam > 0:
        D = _torch_mask(mask, evals1, evals2, gamma, A, k1, k2)  # (b or 1, k2, k1)
        D = D.expand(bsz, k2, k1)
        systems = AAt[:, None] + lam * torch.diag_embed(D)  # (b, k2, k1, k1)
    else:
        systems = AAt[:, None].expand(bsz, k2, k1, k1)
    rhs = BAt[..., None]  # (b, k2, k1, 1)

    scale = AAt.diagonal(dim1=-2, dim2=-1).mean(-1).clamp_min(torch.finfo(A.dtype).tiny)
    scale = scale[:, None, None, None]
    eye = torch.eye(k1, dtype=A.dtype, device=A.device)
    tries = [ridge] if ridge is not None else [0.0, 1e-10, 1e-8, 1e-6, 1e-4, 1e-2]
    for r in tries:
        S = systems + (r * scale) * eye if r else systems
        L, info = torch.linalg.cholesky_ex(S)
        if not bool((info > 0).any()):
            break
    else:
        raise np.linalg.LinAlgError(
            "solve_fmap_torch: the normal equations are not positive definite even with a "
            f"ridge of {tries[-1]:g}; check A for NaNs or all-zero descriptors")
    C = torch.cholesky_solve(rhs, L)[..., 0]  # (b, k2, k1)
    return C[0] if unbatched else C

def _torch_mask(mask: Any, evals1: Any, evals2: Any, gamma: float, ref: torch.Tensor, k1: int,
                k2: int) -> torch.Tensor:
    """The ``(batch or 1, k2, k1)`` mask of a solve, as a tensor like ``ref``."""
    if torch.is_tensor(mask) or isinstance(mask, np.ndarray):
        D = torch.as_tensor(mask, dtype=ref.dtype, device=ref.device)
    else:
        if evals1 is None or evals2 is None:
            raise ValueError("evals1 and evals2 are needed for a Laplacian mask (lam > 0)")
        e1 = torch.as_tensor(evals1, dtype=ref.dtype, device=ref.device).detach()
        e2 = torch.as_tensor(evals2, dtype=ref.dtype, device=ref.device).detach()
        if e1.shape[-1] < k1 or e2.shape[-1] < k2:
            raise ValueError(f"need {k1} eigenvalues for shape 1 and {k2} for shape 2, got "
                             f"{e1.shape[-1]} and {e2.shape[-1]}")
        D = laplacian_mask_torch(e1[..., :k1], e2[..., :k2], kind=mask or "resolvent",
                                 gamma=gamma)
    if D.shape[-2:] != (k2, k1):
        raise ValueError(f"mask must have shape (k2, k1) = ({k2}, {k1}), got {tuple(D.shape)}")
    return D if D.dim() == 3 else D[None]


def soft_p2p_torch(feat1: torch.Tensor, feat2: torch.Tensor, temperature: float = 1.0, *,
                   normalize: bool = False) -> torch.Tensor:
    """Soft correspondence ``S_21`` (n2, n1): row-wise softmax of ``-||feat2_i - feat1_j||/T``.

    Differentiable (torch). This *is* a dense ``n2 x n1`` matrix: use it on shapes or
    subsamples of a few thousand points (e.g. the LIE loss of the NCP supplement), never on
    full 20k-vertex shapes. ``S_21 @ X1`` transfers a function from shape 1 to shape 2.

    Parameters
    ----------
    feat1 : torch.Tensor of shape (..., n1, d)
    feat2 : torch.Tensor of shape (..., n2, d)
    temperature : float, default=1.0
    normalize : bool, default=False
        L2-normalise the features first.
    """
    if normalize:
        feat1 = torch.nn.functional.normalize(feat1, dim=-1)
        feat2 = torch.nn.functional.normalize(feat2, dim=-1)
    d = torch.cdist(feat2, feat1)
    return torch.softmax(-d / temperature, dim=-1)
