"""Training losses of NCP (supplement, "Background" section), in torch, memory-bounded.

Notation: ``F`` (m, d) are the features of the source shape M, ``G`` (n, d) those of the
target shape N, ``X`` (n, 3) the coordinates of N. A map "from M to N" is given as an
integer tensor ``p2p`` of length ``m`` whose entry ``i`` is the vertex of N matched to
vertex ``i`` of M (``p2p_NM`` in the notation of ``DEVELOPERS.md``, i.e.
``PairMaps[(M, N)]``).

Nothing here builds an ``m x n`` matrix for a whole shape unless asked: the soft-map
losses work on sampled source rows and in row chunks, each chunk recomputed during the
backward pass (gradient checkpointing), so peak memory is ``chunk x n`` floats.
"""

from __future__ import annotations

from typing import Any, Optional

import torch
import torch.nn.functional as nnf
from torch.utils.checkpoint import checkpoint

from .tensors import take_rows, torch_generator

__all__ = [
    "pairwise_distances",
    "point_info_nce_loss",
    "lie_loss",
    "cycle_loss",
    "soft_map_rows",
    "supervised_fmap_loss",
]


# ---------------------------------------------------------------------- helpers
def pairwise_distances(a: torch.Tensor, b: torch.Tensor, squared: bool = False,
                       eps: float = 1e-8) -> torch.Tensor:
    """Euclidean distances between the rows of ``a`` (p, d) and ``b`` (q, d): (p, q).

    Computed as ``|a|^2 + |b|^2 - 2 a b^T`` (one matrix product). The non-squared
    distance is ``sqrt(d2 + eps)``: the ``eps`` keeps the gradient finite where two
    features coincide (the derivative of ``sqrt`` is infinite at 0).
    """
    d2 = (a * a).sum(1, keepdim=True) + (b * b).sum(1)[None, :] - 2.0 * (a @ b.T)
    d2 = d2.clamp_min(0.0)
    return d2 if squared else torch.sqrt(d2 + eps)


def _check_features(F: torch.Tensor, G: torch.Tensor) -> None:
    if F.dim() != 2 or G.dim() != 2:
        raise ValueError(f"features must be 2-d (n, d), got F {tuple(F.shape)} and "
                         f"G {tuple(G.shape)}")
    if F.shape[1] != G.shape[1]:
        raise ValueError(f"F and G must have the same feature size, got {F.shape[1]} "
                         f"and {G.shape[1]}")


def _as_index(p: Any, length: Optional[int], upper: int, what: str,
              device: torch.device) -> torch.Tensor:
    p = torch.as_tensor(p, device=device)
    if p.dtype.is_floating_point or p.dtype == torch.bool:
        raise ValueError(f"{what} must hold integer vertex indices, got dtype {p.dtype}")
    p = p.long().reshape(-1)
    if length is not None and p.numel() != length:
        raise ValueError(f"{what} must have length {length}, got {p.numel()}")
    if p.numel() and (int(p.min()) < 0 or int(p.max()) >= upper):
        raise ValueError(f"{what} indices must lie in [0, {upper}), got "
                         f"[{int(p.min())}, {int(p.max())}]")
    return p


def _sample_rows(m: int, n_samples: Optional[int], generator: Any,
                 device: torch.device) -> torch.Tensor:
    """``n_samples`` distinct rows of ``range(m)`` (all of them when None or >= m)."""
    if n_samples is None or n_samples >= m:
        return torch.arange(m, device=device)
    if n_samples < 1:
        raise ValueError(f"n_samples must be positive or None, got {n_samples}")
    g = torch_generator(generator)
    return torch.randperm(m, generator=g)[:n_samples].to(device)


def _chunked(fn, rows: torch.Tensor, chunk: Optional[int], *tensors: torch.Tensor
             ) -> torch.Tensor:
    """Concatenate ``fn(rows[a:b], *tensors)`` over chunks; checkpoint each chunk when
    gradients flow so that only one chunk's ``(chunk, n)`` intermediates are alive."""
    if chunk is None or chunk >= rows.numel():
        return fn(rows, *tensors)
    if chunk < 1:
        raise ValueError(f"chunk must be positive or None, got {chunk}")
    need_grad = torch.is_grad_enabled() and any(t.requires_grad for t in tensors)
    outs = []
    for r in torch.split(rows, chunk):
        if need_grad:
            outs.append(checkpoint(fn, r, *tensors, use_reentrant=False))
        else:
            outs.append(fn(r, *tensors))
    return torch.cat(outs, 0)


def soft_map_rows(F: torch.Tensor, G: torch.Tensor, rows: Optional[torch.Tensor] = None,
                  tau: float = 1.0, eps: float = 1e-8) -> torch.Tensor:
    """Rows of the soft correspondence ``S_ij = softmax_j(-||F_i - G_j|| / tau)``.

    Parameters
    ----------
    F : (m, d), G : (n, d) torch.Tensor
    rows : int tensor, optional
        Which rows ``i`` (default: all; beware, that is ``m x n``).
    tau : float, default=1.0
        Temperature (the LIE loss of the supplement uses 1).

    Returns
    -------
    torch.Tensor of shape (len(rows), n)
    """
    Fi = F if rows is None else F[rows]
    return torch.softmax(-pairwise_distances(Fi, G, eps=eps) / tau, dim=1)


# ---------------------------------------------------------------------- p2p losses
def point_info_nce_loss(F: torch.Tensor, G: torch.Tensor, pairs_i: Any, pairs_j: Any,
                        tau: float = 0.07, n_samples: Optional[int] = 2048,
                        generator: Any = None, normalize: bool = False) -> torch.Tensor:
    """PointInfoNCE on matched point pairs (Xie et al. 2020, NCP supplement eq. 2).

    For sampled pairs ``(i_a, j_a)``, a = 1..s, the logits are the *negative* squared
    feature distances over the temperature,

    ``logit[a, b] = -||F[i_a] - G[j_b]||^2 / tau``,

    and the loss is the cross-entropy of each row against its own pair,
    ``mean_a -log softmax_b(logit[a, :])[a]``. (The supplement writes ``exp(d / tau)``
    with ``d`` the squared distance; with that sign the loss would push matched
    points apart, so the minus sign is the intended reading.) The sum of the paper is
    replaced by a mean, which does not depend on the number of sampled pairs.

    Parameters
    ----------
    F : torch.Tensor of shape (m, d)
    G : torch.Tensor of shape (n, d)
    pairs_i, pairs_j : int arrays of the same length
        Matched vertices: ``pairs_i`` index ``F``, ``pairs_j`` index ``G``. For a map
        ``p2p`` from M to N use ``pairs_i = arange(m), pairs_j = p2p``.
    tau : float, default=0.07
    n_samples : int or None, default=2048
        Pairs drawn (without replacement) per call; memory is ``n_samples^2``. ``None``
        uses every pair.
    generator : None, int or torch.Generator
        Randomness of the sampling.
    normalize : bool, default=False
        L2-normalise the features first (as PointContrast); then ``||f - g||^2 = 2 - 2 cos``.

    Returns
    -------
    torch.Tensor
        Scalar loss.
    """
    _check_features(F, G)
    if tau <= 0:
        raise ValueError(f"tau must be positive, got {tau}")
    pi = _as_index(pairs_i, None, F.shape[0], "pairs_i", F.device)
    pj = _as_index(pairs_j, pi.numel(), G.shape[0], "pairs_j", F.device)
    if pi.numel() == 0:
        raise ValueError("point_info_nce_loss needs at least one matched pair")
    sel = _sample_rows(pi.numel(), n_samples, generator, F.device)
    a, b = take_rows(F, pi[sel]), take_rows(G, pj[sel])  # pj repeats: see take_rows
    if normalize:
        a, b = nnf.normalize(a, dim=1), nnf.normalize(b, dim=1)
    logits = -pairwise_distances(a, b, squared=True) / tau
    return nnf.cross_entropy(logits, torch.arange(sel.numel(), device=F.device))


def lie_loss(F: torch.Tensor, G: torch.Tensor, p2p: Any, X_target: torch.Tensor,
             n_samples: Optional[int] = 1024, chunk: Optional[int] = 256,
             generator: Any = None, tau: float = 1.0, eps: float = 1e-8) -> torch.Tensor:
    """LIE loss (Marin et al. 2020, NCP supplement eq. 3): soft map vs. given map.

    ``S_ij = exp(-||F_i - G_j||) / sum_k exp(-||F_i - G_k||)`` over *all* target vertices,
    and the loss is ``mean_i ||(S X)_i - X[p2p[i]]||^2`` over sampled source rows ``i``
    (the squared Frobenius norm of the paper divided by the number of rows).

    Parameters
    ----------
    F : torch.Tensor of shape (m, d)
        Source features.
    G : torch.Tensor of shape (n, d)
        Target features.
    p2p : int array of length m
        ``p2p[i]`` is the vertex of the target matched to source vertex ``i``.
    X_target : torch.Tensor of shape (n, 3)
        Target coordinates ``N``.
    n_samples : int or None, default=1024
        Source rows per call (``None``: all ``m``, the full loss).
    chunk : int or None, default=256
        Rows per block; each block is checkpointed so that peak memory is ``chunk x n``.
        ``None`` computes all sampled rows at once.
    generator : None, int or torch.Generator
    tau : float, default=1.0
        Temperature of the soft map (1 in the paper).
    eps : float, default=1e-8
        Added under the square root of the distances (finite gradients at 0).

    Returns
    -------
    torch.Tensor
        Scalar loss.
    """
    _check_features(F, G)
    X = torch.as_tensor(X_target, device=G.device, dtype=G.dtype)
    if X.dim() != 2 or X.shape[0] != G.shape[0]:
        raise ValueError(f"X_target must have shape ({G.shape[0]}, c), got {tuple(X.shape)}")
    p = _as_index(p2p, F.shape[0], G.shape[0], "p2p", F.device)
    rows = _sample_rows(F.shape[0], n_samples, generator, F.device)

    def block(r: torch.Tensor, F_: torch.Tensor, G_: torch.Tensor) -> torch.Tensor:
        S = soft_map_rows(F_, G_, r, tau=tau, eps=eps)
        return ((S @ X - X[p[r]]) ** 2).sum(1)

    return _chunked(block, rows, chunk, F, G).mean()


def cycle_loss(F: torch.Tensor, G: torch.Tensor, X: torch.Tensor,
               n_samples: Optional[int] = 1024, chunk: Optional[int] = 256,
               generator: Any = None, hard: bool = False, tau: float = 1.0,
               eps: float = 1e-8) -> torch.Tensor:
    """Cycle loss ``mean_r ||X_r - (Pi_NM Pi_MN X)_r||^2`` on sampled rows ``r`` of N.

    ``Pi_MN`` (m, n) sends functions of N to M (row ``i``: where vertex ``i`` of M goes on
    N) and ``Pi_NM`` (n, m) back; both come from nearest neighbours in feature space.
    With ``hard=False`` they are the soft maps ``softmax(-||.|| / tau)`` (differentiable;
    ``Pi_MN X`` needs every row of M, computed in checkpointed chunks); with
    ``hard=True`` they are the nearest-neighbour maps (no gradient, cost ``s (m + n) d``),
    the criterion used for early stopping in test-time denoising (main text, Sec. 4.2).

    Parameters
    ----------
    F : torch.Tensor of shape (m, d)
        Features of M.
    G : torch.Tensor of shape (n, d)
        Features of N.
    X : torch.Tensor of shape (n, 3)
        Coordinates of N.
    n_samples : int or None, default=1024
        Rows of N evaluated (``None``: all).
    chunk : int or None, default=256
    generator : None, int or torch.Generator
    hard : bool, default=False
    tau : float, default=1.0
    eps : float, default=1e-8

    Returns
    -------
    torch.Tensor
        Scalar loss.
    """
    _check_features(F, G)
    X = torch.as_tensor(X, device=G.device, dtype=G.dtype)
    if X.dim() != 2 or X.shape[0] != G.shape[0]:
        raise ValueError(f"X must have shape ({G.shape[0]}, c), got {tuple(X.shape)}")
    rows = _sample_rows(G.shape[0], n_samples, generator, G.device)
    if hard:
        with torch.no_grad():
            c = chunk or rows.numel()
            j = torch.cat([pairwise_distances(G[r], F, squared=True).argmin(1)
                           for r in torch.split(rows, c)])  # N -> M
            k = torch.cat([pairwise_distances(F[r], G, squared=True).argmin(1)
                           for r in torch.split(j, c)])  # M -> N
            return ((X[rows] - X[k]) ** 2).sum(1).mean()

    def to_m(r: torch.Tensor, F_: torch.Tensor, G_: torch.Tensor) -> torch.Tensor:
        return soft_map_rows(F_, G_, r, tau=tau, eps=eps) @ X  # (Pi_MN X)[r]

    Y = _chunked(to_m, torch.arange(F.shape[0], device=F.device), chunk, F, G)

    def back(r: torch.Tensor, G_: torch.Tensor, F_: torch.Tensor, Y_: torch.Tensor
             ) -> torch.Tensor:
        return ((soft_map_rows(G_, F_, r, tau=tau, eps=eps) @ Y_ - X[r]) ** 2).sum(1)

    return _chunked(back, rows, chunk, G, F, Y).mean()


# ---------------------------------------------------------------------- fmap losses
def supervised_fmap_loss(C_pred: torch.Tensor, C_gt: torch.Tensor) -> torch.Tensor:
    """GeomFMaps loss ``||C_pred - C_gt||_F^2`` (mean over a leading batch axis, if any)."""
    C_pred = torch.as_tensor(C_pred)
    C_gt = torch.as_tensor(C_gt, device=C_pred.device, dtype=C_pred.dtype)
    if C_pred.shape != C_gt.shape or C_pred.dim() < 2:
        raise ValueError(f"C_pred and C_gt must be matrices of the same shape, got "
                         f"{tuple(C_pred.shape)} and {tuple(C_gt.shape)}")
    return ((C_pred - C_gt) ** 2).sum((-2, -1)).mean()
