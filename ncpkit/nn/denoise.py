"""Test-time denoising of one map (NCP main text Sec. 4.2): the torch side.

A freshly initialised network is trained to induce one noisy map ``p2p_st``
(:func:`~ncpkit.nn.ncp_loss`: NCE, LIE or fmap) with :func:`~ncpkit.nn.fit_network`'s early
stopping on the cycle loss ``L_cycle = mean_i ||X_s - Pi_st Pi_ts X_s||^2_i`` of the maps
read off the features, evaluated at every step on a fixed set of sampled rows of ``s``.

The ``Pi`` are *hard* (nearest-neighbour, binary) maps, as the paper says ("computed via
nearest neighbors between optimized features, and represented as binary matrices"): they
are the maps the denoiser returns, the criterion needs no gradient, and on ``r`` sampled
rows it costs ``r (n_s + n_t) d`` (never an ``n_s x n_t`` matrix). The input maps' own
cycle loss (:func:`map_cycle_loss`: with the input map back ``p2p_ts`` when there is one,
else with the input inverted on its image) is the baseline that a network has to beat.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional

import torch

from .losses import _sample_rows, cycle_loss
from .objectives import ncp_loss
from .tensors import ShapeTensors
from .training import fit_network

__all__ = ["DenoiseResult", "denoise_map_network", "map_cycle_loss"]


@dataclass
class DenoiseResult:
    """What :func:`denoise_map_network` did.

    Attributes
    ----------
    losses, cycle_losses : list of float
        Training loss and hard cycle loss at each step (before the step's update).
    best_step : int or None
        The step whose weights were kept (lowest cycle loss), None when no step beat
        ``baseline`` (the network's maps are then no better than the input by the criterion).
    baseline : float
        The cycle loss of the input map.
    errors : list of (int, float)
        ``(step, track(network))`` every ``track_every`` steps when ``track`` was given.
    seconds : float
    diverged_at : int or None
    """

    losses: list = field(default_factory=list)
    cycle_losses: list = field(default_factory=list)
    best_step: Optional[int] = None
    baseline: float = float("inf")
    errors: list = field(default_factory=list)
    seconds: float = 0.0
    diverged_at: Optional[int] = None


def map_cycle_loss(p2p_st: torch.Tensor, X_s: torch.Tensor, rows: torch.Tensor,
                   p2p_ts: Optional[torch.Tensor] = None) -> float:
    """Hard cycle loss of given maps, ``mean_r ||X_s[r] - X_s[p2p_ts[p2p_st[r]]]||^2``.

    Without the map back ``p2p_ts``, ``p2p_st`` is inverted on its image (each hit target
    vertex goes back to its smallest preimage), so the loss measures how far from
    injective the map is: 0 for a bijection, large where noisy rows share a target with
    correct ones.

    Examples
    --------
    >>> X = torch.eye(3)
    >>> map_cycle_loss(torch.tensor([2, 1, 0]), X, torch.arange(3))
    0.0
    >>> round(map_cycle_loss(torch.tensor([0, 0, 1]), X, torch.arange(3)), 4)
    0.6667
    >>> back = torch.tensor([2, 2, 2])                  # the map back, when there is one
    >>> round(map_cycle_loss(torch.tensor([0, 0, 1]), X, torch.arange(3), back), 4)
    1.3333
    """
    if p2p_ts is not None:
        back = p2p_ts[p2p_st[rows]]
        return float(((X_s[rows] - X_s[back]) ** 2).sum(1).mean())
    n = int(p2p_st.max()) + 1
    pre = torch.full((n,), p2p_st.numel(), dtype=torch.long, device=p2p_st.device)
    pre = pre.scatter_reduce(0, p2p_st, torch.arange(p2p_st.numel(), device=p2p_st.device),
                             reduce="amin")
    back = pre[p2p_st[rows]]
    return float(((X_s[rows] - X_s[back]) ** 2).sum(1).mean())


def denoise_map_network(network: torch.nn.Module, ts: ShapeTensors, tt: ShapeTensors,
                        x_s: torch.Tensor, x_t: torch.Tensor, p2p_st: torch.Tensor, *,
                        p2p_ts: Optional[torch.Tensor] = None, loss: str = "nce",
                        n_iter: int = 1000, lr: float = 1e-3,
                        patience: Optional[int] = 100, n_samples: int = 1000,
                        tau: float = 0.07, seed: int = 0, C_ts: Optional[torch.Tensor] = None,
                        n_fmap: int = 30, lam: float = 1e-3, mask: str = "resolvent",
                        clip_grad: Optional[float] = None, n_threads: Optional[int] = None,
                        track: Optional[Callable[[torch.nn.Module], float]] = None,
                        track_every: int = 10, verbose: bool = False,
                        desc: str = "denoise") -> DenoiseResult:
    """Train ``network`` to induce ``p2p_st``, keeping the weights of lowest cycle loss.

    Parameters
    ----------
    network : torch.nn.Module
        A fresh network; trained in place, on return it holds the kept weights.
    ts, tt : ShapeTensors
        The pair's operators (training resolution).
    x_s, x_t : torch.Tensor
        The network input of each shape (no augmentation: the same at every step).
    p2p_st : torch.Tensor of int64, shape (n_s,)
        The noisy map, on the training resolution.
    p2p_ts : torch.Tensor of int64, shape (n_t,), optional
        The input map back, if there is one: with it, the input's cycle loss (the baseline
        to beat) is that of the two input maps, as the network's is that of its two maps;
        without it, that of ``p2p_st`` and its inverse on its image
        (:func:`map_cycle_loss`).
    loss : {"nce", "lie", "fmap"}, default="nce"
        See :func:`~ncpkit.nn.ncp_loss` (``"fmap"`` needs ``C_ts``).
    n_iter : int
        Most steps.
    patience : int or None, default=100
        Steps without a lower cycle loss before stopping.
    n_samples : int
        Rows sampled per step by the loss, and rows of ``s`` (fixed) of the cycle loss.
    seed : int
        Seeds the loss's sampling and the cycle loss's rows.
    track : callable ``(network) -> float``, optional
        Called every ``track_every`` steps (and at step 0) on the current weights, e.g.
        the geodesic error of the map they give (for experiments; never used to stop).

    Returns
    -------
    DenoiseResult

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> from ncpkit.geometry import compute_operators
    >>> from ncpkit.nn import DiffusionNet
    >>> s, t = make_creatures(2, 300, random_state=0)
    >>> ts, tt = (ShapeTensors.from_operators(compute_operators(m, k=20), m.vertices)
    ...           for m in (s, t))
    >>> net = DiffusionNet(3, 8, width=8, n_blocks=1, random_state=0)
    >>> res = denoise_map_network(net, ts, tt, ts.xyz, tt.xyz, torch.arange(300), n_iter=5,
    ...                           patience=2)
    >>> len(res.losses) <= 5, res.best_step            # the identity map cannot be beaten
    (True, None)
    """
    gen = torch.Generator().manual_seed(int(seed))
    rows = _sample_rows(ts.xyz.shape[0], n_samples, int(seed) + 1, ts.xyz.device)
    result = DenoiseResult(baseline=map_cycle_loss(p2p_st, ts.xyz, rows, p2p_ts))
    held: dict[str, torch.Tensor] = {}

    def step(it: int) -> torch.Tensor:
        F_s, F_t = network(x_s, ts), network(x_t, tt)
        held["F_s"], held["F_t"] = F_s.detach(), F_t.detach()
        return ncp_loss(loss, F_s, F_t, p2p_st, ts, tt, n_samples=n_samples, tau=tau,
                        generator=gen, C_ts=C_ts, n_fmap=n_fmap, lam=lam, mask=mask)

    def monitor(it: int) -> float:
        if track is not None and it % track_every == 0:
            result.errors.append((it, float(track(network))))
        # rows of s: X_s - Pi_st Pi_ts X_s (cycle_loss's N is s, its M is t)
        return float(cycle_loss(held["F_t"], held["F_s"], ts.xyz, n_samples=n_samples,
                                generator=int(seed) + 1, hard=True))

    trained = fit_network(network, step, n_iter=n_iter, lr=lr, clip_grad=clip_grad,
                          n_threads=n_threads, verbose=verbose, desc=desc, monitor=monitor,
                          patience=patience, baseline=result.baseline)
    result.losses = trained.losses
    result.cycle_losses = trained.monitored
    result.best_step = trained.best_step
    result.seconds = trained.seconds
    result.diverged_at = trained.diverged_at
    return result
