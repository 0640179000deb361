"""The per-step objectives of NCP-UN's two stages, and the networks' input.

Stage 1 (:func:`unsupervised_fmap_loss`) asks the functional maps solved from a pair's
learned features to be bijective and orthogonal; stage 2 (:func:`ncp_loss`) asks the
features to induce given noisy maps. The estimators in :mod:`ncpkit.estimators` draw the
pairs and call these; everything torch stays in :mod:`ncpkit.nn`.
"""

from __future__ import annotations

import math
from typing import Any, Optional

import torch

from ..geometry import hks, wks
from .augment import augment
from .fmap_layer import solve_fmap_torch
from .fmap_losses import (bijectivity_loss, coupling_loss, laplacian_commutativity_loss,
                          orthogonality_loss, spectral_chamfer_loss)
from .losses import lie_loss, point_info_nce_loss, supervised_fmap_loss
from .tensors import ShapeTensors

__all__ = ["INPUT_FEATURES", "NCP_LOSSES", "descriptor_of", "input_channels", "network_input",
           "ncp_loss", "reads_xyz", "unsupervised_fmap_loss"]

#: What a network can read at each vertex: positions, a spectral descriptor, or both
#: side by side (the positions first).
INPUT_FEATURES = ("xyz", "hks", "wks", "xyz+hks", "xyz+wks")
#: Stage 2's losses: LIE (Marin et al. 2020), PointInfoNCE, supervised fmap (GeomFMaps).
NCP_LOSSES = ("lie", "nce", "fmap")


def input_channels(kind: str, n_descr: int) -> int:
    """Input channels of a network reading ``kind``: 3 for xyz, ``n_descr`` for HKS / WKS,
    both summed for ``"xyz+hks"`` / ``"xyz+wks"``.

    >>> input_channels("xyz", 16), input_channels("wks", 16), input_channels("xyz+wks", 16)
    (3, 16, 19)
    """
    if kind not in INPUT_FEATURES:
        raise ValueError(f"input_features must be one of {INPUT_FEATURES}, got {kind!r}")
    return (3 if reads_xyz(kind) else 0) + (int(n_descr) if descriptor_of(kind) else 0)


def reads_xyz(kind: str) -> bool:
    """Whether input ``kind`` holds the positions (then in its first three columns)."""
    return kind.startswith("xyz")


def descriptor_of(kind: str) -> Optional[str]:
    """The spectral descriptor input ``kind`` holds (``"hks"``, ``"wks"``), or None."""
    return kind.rpartition("+")[2] if kind != "xyz" else None


def network_input(tensors: ShapeTensors, kind: str = "xyz", n_descr: int = 16, *,
                  generator: Any = None, rotate: Optional[str] = None, up_axis: str = "y",
                  scale: Optional[tuple] = None, jitter: Optional[float] = None,
                  max_angle: float = math.pi) -> torch.Tensor:
    """Network input of one shape: xyz (optionally augmented), HKS / WKS, or both.

    With ``"xyz+hks"`` / ``"xyz+wks"`` the columns are the (augmented) positions, then
    the descriptor: an extrinsic reading that tells left from right beside an intrinsic
    one that does not change with pose.

    Parameters
    ----------
    tensors : ShapeTensors
    kind : {"xyz", "hks", "wks", "xyz+hks", "xyz+wks"}, default="xyz"
    n_descr : int, default=16
        HKS times / WKS energies (descriptor input only; computed once per tensors object).
    generator : torch.Generator, optional
        Randomness of the augmentation.
    rotate : {None, "up", "so3"}
        Random rotation (xyz only): about ``up_axis``, or uniform on SO(3).
    scale : (float, float), optional
        Random uniform scaling range (xyz only).
    jitter : float, optional
        Standard deviation of Gaussian noise on the coordinates (xyz only).
    max_angle : float, default=pi
        With ``rotate="up"``: the largest rotation angle, radians.

    Returns
    -------
    torch.Tensor of shape (n, input_channels(kind, n_descr))
    """
    input_channels(kind, n_descr)
    parts = []
    if reads_xyz(kind):
        x = tensors.xyz
        if rotate or scale is not None or jitter is not None:
            x = augment(x, generator=generator, rotate=rotate or False, up_axis=up_axis,
                        scale=scale, jitter=jitter, max_angle=max_angle)
        parts.append(x)
    descriptor = descriptor_of(kind)
    if descriptor is not None:
        key = (descriptor, int(n_descr))
        cache = tensors.__dict__.setdefault("_descriptor_input", {})
        if key not in cache:  # computed once per shape, not at every step
            evals = tensors.evals.cpu().numpy().astype(float)
            evecs = tensors.evecs.cpu().numpy().astype(float)
            d = (hks(evals, evecs, n_times=n_descr) if descriptor == "hks"
                 else wks(evals, evecs, n_energies=n_descr))
            cache[key] = torch.as_tensor(d, dtype=tensors.xyz.dtype,
                                         device=tensors.xyz.device)
        parts.append(cache[key])
    return parts[0] if len(parts) == 1 else torch.cat(parts, dim=1)


def unsupervised_fmap_loss(F_s: torch.Tensor, F_t: torch.Tensor, ts: ShapeTensors,
                           tt: ShapeTensors, *, n_fmap: int, lam: float, mask: str,
                           w_bij: float = 1.0, w_orth: float = 1.0, w_lap: float = 0.0,
                           w_couple: float = 0.0, tau: float = 0.07,
                           w_chamfer: float = 0.0) -> torch.Tensor:
    """Stage 1's loss on one pair: the fmaps of its features, bijective and orthogonal.

    Both directions are solved in one batched solve, ``C_st`` of shape ``(k_t, k_s)`` and
    ``C_ts`` of shape ``(k_s, k_t)``; the loss is
    ``w_bij (||C_st C_ts - I||^2 + ||C_ts C_st - I||^2) + w_orth (||C_st^T C_st - I||^2
    + ||C_ts^T C_ts - I||^2)`` plus, when their weights are positive, Laplacian
    commutativity, the coupling of each fmap with the soft point map of the features, and
    the spectral chamfer loss of the NCP supplement's point-cloud stage 1 in both
    directions, ``w_chamfer (L_chamfer(s) + L_chamfer(t))``: the chamfer distance between
    ``Phi_s Phi_s^+ X_s`` and ``Phi_s C_ts C_st Phi_s^+ X_s`` (the coordinates sent
    through the target's spectrum and back; :func:`~ncpkit.nn.spectral_chamfer_loss`,
    a mean over points where the supplement sums).
    """
    k = n_fmap
    A_s = ts.evecs_trans[:k] @ F_s
    A_t = tt.evecs_trans[:k] @ F_t
    C = solve_fmap_torch(torch.stack([A_s, A_t]), torch.stack([A_t, A_s]),
                         torch.stack([ts.evals[:k], tt.evals[:k]]),
                         torch.stack([tt.evals[:k], ts.evals[:k]]), lam=lam, mask=mask)
    C_st, C_ts = C[0], C[1]
    loss = w_bij * (bijectivity_loss(C_st, C_ts) + bijectivity_loss(C_ts, C_st))
    loss = loss + w_orth * (orthogonality_loss(C_st) + orthogonality_loss(C_ts))
    if w_lap:
        loss = loss + w_lap * (laplacian_commutativity_loss(C_st, ts.evals[:k], tt.evals[:k])
                               + laplacian_commutativity_loss(C_ts, tt.evals[:k],
                                                              ts.evals[:k]))
    if w_couple:
        loss = loss + w_couple * (
            coupling_loss(C_st, F_s, F_t, ts.evecs, tt.evecs_trans, temperature=tau)
            + coupling_loss(C_ts, F_t, F_s, tt.evecs, ts.evecs_trans, temperature=tau))
    if w_chamfer:
        loss = loss + w_chamfer * (
            spectral_chamfer_loss(C_st, C_ts, ts.evecs, ts.evecs_trans, ts.xyz)
            + spectral_chamfer_loss(C_ts, C_st, tt.evecs, tt.evecs_trans, tt.xyz))
    return loss


def ncp_loss(kind: str, F_s: torch.Tensor, F_t: torch.Tensor, p2p_st: torch.Tensor,
             ts: ShapeTensors, tt: ShapeTensors, *, n_samples: int = 1000, tau: float = 0.07,
             generator: Any = None, C_ts: Optional[torch.Tensor] = None, n_fmap: int = 30,
             lam: float = 1e-3, mask: str = "resolvent",
             rows: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Stage 2's loss on one pair: how far the features are from inducing ``p2p_st``.

    Parameters
    ----------
    kind : {"lie", "nce", "fmap"}
        LIE soft-correspondence loss, PointInfoNCE (temperature ``tau``), or the
        supervised fmap loss against ``C_ts`` (the fmap of ``p2p_st``).
    F_s, F_t : torch.Tensor
        The pair's features.
    p2p_st : torch.Tensor of int64, shape (n_s,)
        The (noisy) supervision map.
    n_samples : int
        Source vertices sampled per step (LIE, NCE).
    rows : torch.Tensor of int64, optional
        The source vertices to sample from (LIE, NCE; e.g. those the supervision is
        trusted on); ``None``: all of them.
    """
    if kind != "fmap" and rows is not None:  # learn from these source vertices only
        F_s, p2p_st = F_s[rows], p2p_st[rows]
    if kind == "lie":
        return lie_loss(F_s, F_t, p2p_st, tt.xyz, n_samples=n_samples, generator=generator)
    if kind == "nce":
        n = p2p_st.shape[0]
        picked = torch.randperm(n, generator=generator)[:min(n_samples, n)].to(p2p_st.device)
        return point_info_nce_loss(F_s, F_t, picked, p2p_st[picked], tau=tau)
    if kind == "fmap":
        if rows is not None:
            raise ValueError("ncp_loss('fmap') fits the whole map: rows does not apply")
        if C_ts is None:
            raise ValueError("ncp_loss('fmap') needs C_ts, the fmap of the supervision map")
        k = n_fmap
        A_s = ts.evecs_trans[:k] @ F_s
        A_t = tt.evecs_trans[:k] @ F_t
        pred = solve_fmap_torch(A_t, A_s, tt.evals[:k], ts.evals[:k], lam=lam, mask=mask)
        return supervised_fmap_loss(pred, C_ts)
    raise ValueError(f"loss must be one of {NCP_LOSSES}, got {kind!r}")
