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
    monitored : list of float
        With a ``monitor`` (early stopping): its value at each step, on the weights that
        gave that step's loss (before its update); empty otherwise.
    monitored_steps : list of int
        The steps ``monitored`` was measured at (every step, or every ``monitor_every``).
    best_step : int or None
        With a ``monitor``: the step whose weights had the lowest monitored value (they are
        the network's weights on return), or None when no step beat ``baseline``.
    """

    losses: list = field(default_factory=list)
    seconds: float = 0.0
    diverged_at: Optional[int] = None
    monitored: list = field(default_factory=list)
    monitored_steps: list = field(default_factory=list)
    best_step: Optional[int] = None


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
                verbose: bool = False, desc: str = "training",
                monitor: Optional[Callable[[int], float]] = None,
                patience: Optional[int] = None, baseline: float = float("inf"),
                lr_schedule: str = "constant", monitor_every: int = 1) -> TrainingResult:
    """Adam over ``network`` for ``n_iter`` steps or ``max_time`` seconds.

    With a ``monitor`` the loop does early stopping: ``monitor(it)`` is evaluated at each
    step right after ``step(it)`` (on the weights that gave the loss, before the update; a
    ``step`` may keep what the monitor needs, e.g. the features, to compute it once), the
    weights with the lowest value are kept, and the loop stops after ``patience`` steps
    without a value below the best so far (``baseline`` at the start).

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
    monitor : callable ``(iteration) -> float``, optional
        Early-stopping criterion (lower is better), evaluated without gradients.
    patience : int, optional
        Steps without improvement of ``monitor`` after which the loop stops (``None``: run
        all ``n_iter`` steps, still keeping the best weights).
    baseline : float, default=inf
        The value to beat: with a finite baseline, a run whose ``monitor`` never goes
        below it keeps its last finite weights and reports ``best_step=None``.
    monitor_every : int, default=1
        Evaluate ``monitor`` only every this many steps (and at the last step), for a
        monitor that costs more than a step.
    lr_schedule : {"constant", "cosine"}, default="constant"
        ``"cosine"``: the learning rate decays from ``lr`` to 0 along half a cosine over
        the ``n_iter`` steps (SGDR without restarts); a loop stopped early by
        ``max_time`` or ``patience`` ends before the decay does.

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
    >>> res = fit_network(net, lambda it: (net(x) ** 2).mean(), n_iter=50, lr=1e-2,
    ...                   monitor=lambda it: 1.0, patience=3)   # never improves after step 0
    >>> len(res.losses), res.best_step
    (4, 0)
    """
    if int(monitor_every) < 1:
        raise ValueError(f"monitor_every must be >= 1, got {monitor_every}")
    if lr_schedule not in ("constant", "cosine"):
        raise ValueError(f"lr_schedule must be 'constant' or 'cosine', got {lr_schedule!r}")
    opt = torch.optim.Adam(network.parameters(), lr=lr)
    sched = (torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, n_iter))
             if lr_schedule == "cosine" else None)
    network.train()
    result = TrainingResult()
    good, good_step = _snapshot(network), 0  # the last weights whose loss was finite
    best, best_value = None, float(baseline)  # early stopping: the best monitored weights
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
            if monitor is not None and (it % monitor_every == 0 or it == n_iter - 1):
                with torch.no_grad():
                    watched = float(monitor(it))
                result.monitored.append(watched)
                result.monitored_steps.append(it)
                if watched < best_value:  # NaN never improves
                    best, best_value, result.best_step = good, watched, it
                last = -1 if result.best_step is None else result.best_step
                if patience is not None and it - last >= patience:
                    result.losses.append(value)  # evaluated; no update follows
                    break
            loss.backward()
            if not all(bool(torch.isfinite(p.grad).all()) for p in network.parameters()
                       if p.grad is not None):
                result.diverged_at = it
                break
            if clip_grad is not None:
                torch.nn.utils.clip_grad_norm_(network.parameters(), clip_grad)
            opt.step()
            if sched is not None:
                sched.step()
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
        _restore(network, good if best is None else best)
        kept = (f"{good_step}, the last with a finite loss" if best is None else
                f"{result.best_step}, the best of the monitor")
        warnings.warn(
            f"{desc}: training diverged at step {result.diverged_at} of {n_iter} (the loss "
            f"or its gradient is not finite); stopped there and kept the weights of step "
            f"{kept}. A smaller lr (now {lr:g}) or clip_grad "
            "usually helps.", TrainingDivergedWarning, stacklevel=2)
    elif best is not None:
        _restore(network, best)
    network.eval()
    result.seconds = time.perf_counter() - t0
    return result
