"""The training loop of ncpkit's networks, and what it needs from torch.

:func:`fit_network` runs Adam over a network for a number of steps (or seconds), one loss
per step from a callable, and stops at the first non-finite loss or gradient with the last
finite weights restored and a :class:`TrainingDivergedWarning`: a diverged network would
otherwise give NaN features and every vertex mapped to vertex 0, silently.
"""

from __future__ import annotations

import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Optional

import numpy as np
import torch
from tqdm.auto import tqdm

__all__ = ["TrainingDivergedWarning", "TrainingResult", "fit_network", "resolve_device",
           "torch_threads"]


class TrainingDivergedWarning(RuntimeWarning):
    """Training stopped at a non-finite loss or gradient (the last finite weights are kept)."""


@dataclass
class TrainingResult:
    """What :func:`fit_network` did.

    Attributes
    ----------
    losses : list of float
        The loss of each completed step.
    seconds : float
        Wall time of the loop.
    diverged_at : int or None
        The step whose loss or gradient was not finite (training stopped there), or None.
    """

    losses: list = field(default_factory=list)
    seconds: float = 0.0
    diverged_at: Optional[int] = None


@contextmanager
def torch_threads(n: Optional[int]) -> Iterator[None]:
    """Run a block with ``n`` torch intra-op threads (``None``: leave the setting alone)."""
    if n is None:
        yield
        return
    old = torch.get_num_threads()
    torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(old)


def resolve_device(device: Any) -> torch.device:
    """``torch.device`` of a parameter value, refusing CUDA where there is none."""
    dev = torch.device(device if device is not None else "cpu")
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={device!r} was asked for but CUDA is not available here")
    return dev


def _snapshot(network: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in network.parameters()]


def _restore(network: torch.nn.Module, weights: list[torch.Tensor]) -> None:
    with torch.no_grad():
        for p, w in zip(network.parameters(), weights):
            p.copy_(w)


def fit_network(network: torch.nn.Module, step: Callable[[int], torch.Tensor], *,
                n_iter: int, lr: float, max_time: Optional[float] = None,
                clip_grad: Optional[float] = None, n_threads: Optional[int] = None,
                verbose: bool = False, desc: str = "training") -> TrainingResult:
    """Adam over ``network`` for ``n_iter`` steps or ``max_time`` seconds.

    Parameters
    ----------
    network : torch.nn.Module
        Trained in place; in ``eval`` mode on return.
    step : callable ``(iteration) -> loss``
        Builds one step's scalar loss (a random pair, augmentation, ...).
    n_iter : int
        Steps to run at most.
    lr : float
        Adam's learning rate.
    max_time : float, optional
        Stop after this many seconds.
    clip_grad : float, optional
        Clip the gradient's norm to this value before each update.
    n_threads : int, optional
        Torch intra-op threads for the loop (restored afterwards).
    verbose : bool, default=False
        A progress bar with the running loss.
    desc : str
        Names the loop in the progress bar and in the divergence warning.

    Returns
    -------
    TrainingResult

    Examples
    --------
    >>> net = torch.nn.Linear(2, 1)
    >>> x = torch.ones(4, 2)
    >>> res = fit_network(net, lambda it: (net(x) ** 2).mean(), n_iter=5, lr=1e-2)
    >>> len(res.losses), res.diverged_at
    (5, None)
    """
    opt = torch.optim.Adam(network.parameters(), lr=lr)
    network.train()
    result = TrainingResult()
    good, good_step = _snapshot(network), 0  # the last weights whose loss was finite
    t0 = time.perf_counter()
    bar = tqdm(total=n_iter, desc=desc, disable=not verbose, leave=False)
    with torch_threads(n_threads):
        for it in range(n_iter):
            opt.zero_grad(set_to_none=True)
            loss = step(it)
            value = float(loss.detach())
            if not np.isfinite(value):
                result.diverged_at = it
                break
            good, good_step = _snapshot(network), it
            loss.backward()
            if not all(bool(torch.isfinite(p.grad).all()) for p in network.parameters()
                       if p.grad is not None):
                result.diverged_at = it
                break
            if clip_grad is not None:
                torch.nn.utils.clip_grad_norm_(network.parameters(), clip_grad)
            opt.step()
            result.losses.append(value)
            bar.update(1)
            if it % 20 == 0:
                bar.set_postfix(loss=f"{np.mean(result.losses[-20:]):.4g}")
            if max_time is not None and time.perf_counter() - t0 > max_time:
                break
    bar.close()
    if result.diverged_at is None and not all(bool(torch.isfinite(p).all())
                                              for p in network.parameters()):
        result.diverged_at = len(result.losses)  # the very last update overflowed
    if result.diverged_at is not None:
        _restore(network, good)
        warnings.warn(
            f"{desc}: training diverged at step {result.diverged_at} of {n_iter} (the loss "
            f"or its gradient is not finite); stopped there and kept the weights of step "
            f"{good_step}, the last with a finite loss. A smaller lr (now {lr:g}) or clip_grad "
            "usually helps.", TrainingDivergedWarning, stacklevel=2)
    network.eval()
    result.seconds = time.perf_counter() - t0
    return result
