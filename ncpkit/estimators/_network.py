"""Machinery shared by the matchers that train a DiffusionNet (stage 1 and stage 2).

Everything torch lives here and in :mod:`ncpkit.nn`; the estimators only see numpy.

Training speed on a CPU comes from choices measured in ``benchmarks/training_speed.py``:
operators are computed once per shape (and cached on disk), networks are trained on
simplified copies of the shapes (``train_vertices``) and applied to the full-resolution
ones (DiffusionNet is discretisation-agnostic), losses look at sampled vertices.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Callable, Optional, Sequence

import numpy as np

from ..shape import Shape
from ._base import BaseMatcher

__all__ = ["NetworkMatcher", "TrainShape"]


@dataclass
class TrainShape:
    """One shape as the training loop sees it (possibly simplified)."""

    shape: Shape                      # training-resolution shape
    tensors: Any                      # ncpkit.nn.ShapeTensors
    to_original: Optional[np.ndarray]  # train vertex -> original vertex (None: identity)
    from_original: Optional[np.ndarray]  # original vertex -> train vertex


@contextmanager
def torch_threads(n: Optional[int]):
    """Run a block with ``n`` torch intra-op threads (``None``: leave the setting alone)."""
    import torch

    if n is None:
        yield
        return
    old = torch.get_num_threads()
    torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(old)


def _resolve_device(device: Any):
    import torch

    dev = torch.device(device if device is not None else "cpu")
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={device!r} was asked for but CUDA is not available here")
    return dev


class NetworkMatcher(BaseMatcher):
    """Base of the DiffusionNet matchers: network building, features, persistence.

    Subclasses set their parameters in ``__init__`` (all stored as given) and implement
    ``fit``; they must have the parameters ``k``, ``width``, ``n_blocks``,
    ``out_channels``, ``input_features``, ``device``, ``random_state``, ``verbose``,
    ``n_jobs``, ``n_threads`` used here.
    """

    def _validate_params(self) -> None:
        """Checks shared by the network matchers; subclasses add their own."""
        if self.n_fmap > self.k:
            raise ValueError(f"n_fmap={self.n_fmap} must be <= k={self.k}")
        if self.mask not in ("resolvent", "squared_difference"):
            raise ValueError(f"mask must be 'resolvent' or 'squared_difference', got {self.mask!r}")
        if self.map_method not in ("fmap", "nn"):
            raise ValueError(f"map_method must be 'fmap' or 'nn', got {self.map_method!r}")
        if self.n_iter < 0:
            raise ValueError(f"n_iter must be >= 0, got {self.n_iter}")

    # ---------------------------------------------------------------- building
    def _in_channels(self) -> int:
        kind = self.input_features
        if kind == "xyz":
            return 3
        if kind in ("hks", "wks"):
            return 16
        raise ValueError(f"input_features must be 'xyz', 'hks' or 'wks', got {kind!r}")

    def _make_network(self, seed: Optional[int]):
        from ..nn import DiffusionNet

        net = DiffusionNet(in_channels=self._in_channels(), out_channels=self.out_channels,
                           width=self.width, n_blocks=self.n_blocks, random_state=seed)
        return net.to(_resolve_device(self.device))

    def _operators(self, shapes: Sequence[Shape]):
        from ..geometry import precompute_operators

        for s in shapes:
            if s.n_vertices <= self.k:
                raise ValueError(f"shape {s.name!r} has {s.n_vertices} vertices: it needs more "
                                 f"than k={self.k} for its spectrum (lower k)")
        return precompute_operators(list(shapes), k=self.k, gradients=True,
                                    n_jobs=self.n_jobs, verbose=bool(self.verbose))

    def _tensors(self, shapes: Sequence[Shape]):
        from ..nn import ShapeTensors

        dev = _resolve_device(self.device)
        ops = self._operators(shapes)
        return [ShapeTensors.from_operators(o, s.vertices, device=dev) for s, o in zip(shapes, ops)]

    def _prepare_training(self, shapes: Sequence[Shape], rng: np.random.RandomState
                          ) -> list[TrainShape]:
        """Simplify (when ``train_vertices`` asks for it) and build the tensors."""
        train_shapes, to_orig, from_orig = [], [], []
        target = getattr(self, "train_vertices", None)
        for s in shapes:
            if target is not None and s.is_mesh and s.n_vertices > target:
                from ..geometry import simplify

                small, to_o, from_o = simplify(s, target, random_state=rng.randint(2**31 - 1),
                                               return_from_original=True)
                train_shapes.append(small)
                to_orig.append(to_o)
                from_orig.append(from_o)
            else:
                train_shapes.append(s)
                to_orig.append(None)
                from_orig.append(None)
        tensors = self._tensors(train_shapes)
        return [TrainShape(s, t, a, b) for s, t, a, b in zip(train_shapes, tensors, to_orig,
                                                              from_orig)]

    def _input(self, tensors, augment: bool = False, generator=None):
        """Network input of one shape (xyz, optionally augmented, or HKS/WKS)."""
        import torch

        if self.input_features == "xyz":
            x = tensors.xyz
            if augment and (self.augment or self.rotate):
                from ..nn import augment as _augment

                x = _augment(x, generator=generator, rotate=self.rotate or False,
                             up_axis=self.up_axis,
                             scale=(0.9, 1.1) if self.augment else None,
                             jitter=0.01 if self.augment else None)
            return x
        cached = getattr(tensors, "_ncpkit_descriptor", None)
        if cached is None:  # computed once per shape, not at every step
            from ..geometry import hks, wks

            evals = tensors.evals.cpu().numpy().astype(float)
            evecs = tensors.evecs.cpu().numpy().astype(float)
            d = (hks(evals, evecs, n_times=16) if self.input_features == "hks"
                 else wks(evals, evecs, n_energies=16))
            cached = torch.as_tensor(d, dtype=tensors.xyz.dtype, device=tensors.xyz.device)
            tensors._ncpkit_descriptor = cached
        return cached

    # ---------------------------------------------------------------- training loop
    def _run_training(self, step: Callable[[int], Any], n_iter: int, desc: str) -> list[float]:
        """Adam over ``network_`` for ``n_iter`` steps or ``max_time`` seconds."""
        import torch
        from tqdm.auto import tqdm

        opt = torch.optim.Adam(self.network_.parameters(), lr=self.lr)
        self.network_.train()
        losses: list[float] = []
        t0 = time.perf_counter()
        bar = tqdm(total=n_iter, desc=desc, disable=not self.verbose, leave=False)
        # stage 1 differentiates through a linear solve that is ill-conditioned for
        # untrained features: clipping keeps the first steps from wrecking the network
        # (benchmarks/results/stage1_probe_clip.json). Only stage 1 has the parameter.
        clip = getattr(self, "clip_grad", None)
        with torch_threads(self.n_threads):
            for it in range(n_iter):
                opt.zero_grad(set_to_none=True)
                loss = step(it)
                loss.backward()
                if clip is not None:
                    torch.nn.utils.clip_grad_norm_(self.network_.parameters(), clip)
                opt.step()
                losses.append(float(loss.detach()))
                bar.update(1)
                if it % 20 == 0:
                    bar.set_postfix(loss=f"{np.mean(losses[-20:]):.4g}")
                if self.max_time is not None and time.perf_counter() - t0 > self.max_time:
                    break
        bar.close()
        self.network_.eval()
        self.fit_time_ = time.perf_counter() - t0
        return losses

    # ---------------------------------------------------------------- features
    def embed(self, shapes: Sequence[Shape]) -> list[np.ndarray]:
        """Per-vertex features of the fitted network, at each shape's full resolution.

        Returns
        -------
        list of ndarray of shape (n_i, out_channels), float32
        """
        import torch
        from sklearn.utils.validation import check_is_fitted

        from ..validation import check_shapes

        check_is_fitted(self, "network_")
        shapes = check_shapes(shapes)
        out = []
        self.network_.eval()
        with torch.no_grad(), torch_threads(self.n_threads):
            for t in self._tensors(shapes):
                out.append(self.network_(self._input(t), t).cpu().numpy())
        return out

    def _spectra(self, shape: Shape, k: int):
        from ..geometry import compute_operators

        ops = compute_operators(shape, k=max(k, 1), gradients=False)
        return ops

    def _map_from_features(self, shape_s: Shape, shape_t: Shape, feat_s: np.ndarray,
                           feat_t: np.ndarray, method: str) -> np.ndarray:
        """``p2p_st`` from features: nearest neighbours or the fmap pipeline."""
        from ..fmaps import features_to_p2p, fmap_to_p2p
        from ..nn import solve_fmap_torch

        if method == "nn":
            p2p_st = features_to_p2p(feat_t, feat_s)
        elif method == "fmap":
            import torch

            k = self.n_fmap
            ops_s, ops_t = self._spectra(shape_s, self.k), self._spectra(shape_t, self.k)
            A_t = torch.as_tensor(ops_t.evecs_trans[:k] @ feat_t, dtype=torch.float64)
            A_s = torch.as_tensor(ops_s.evecs_trans[:k] @ feat_s, dtype=torch.float64)
            C_ts = solve_fmap_torch(A_t, A_s, torch.tensor(ops_t.evals[:k]),
                                    torch.tensor(ops_s.evals[:k]), lam=self.lam,
                                    mask=self.mask).numpy()
            p2p_st = fmap_to_p2p(C_ts, ops_t.evecs[:, :k], ops_s.evecs[:, :k])
        else:
            raise ValueError(f"map_method must be 'nn' or 'fmap', got {method!r}")
        if self.zoomout is not None:
            from .refine import zoomout_refine

            # iterations on 2000 farthest-point samples (dense ZoomOut costs ~20 s a pair
            # at 5k vertices here), one dense conversion at the end
            p2p_st = zoomout_refine(shape_s, shape_t, p2p_st, k_init=min(20, int(self.zoomout)),
                                    k_final=int(self.zoomout), n_subsample=2000, k=self.k)
        return p2p_st

    # ---------------------------------------------------------------- persistence
    def _export_state(self) -> tuple[dict, dict]:
        """Weights and the small fitted attributes (plain data), for :mod:`ncpkit.io`."""
        from sklearn.utils.validation import check_is_fitted

        check_is_fitted(self, "network_")
        extra = {"n_iter_": int(self.n_iter_), "loss_curve_": [float(x) for x in self.loss_curve_],
                 "fit_time_": float(self.fit_time_)}
        return dict(self.network_.state_dict()), extra

    def _import_state(self, state: dict, extra: dict) -> None:
        net = self._make_network(seed=0)
        try:
            net.load_state_dict(state)
        except (RuntimeError, KeyError) as exc:
            raise ValueError(f"weights do not fit a {type(self).__name__} with these "
                             f"parameters: {exc}") from None
        net.eval()
        self.network_ = net
        self.n_iter_ = int(extra["n_iter_"])
        self.loss_curve_ = list(extra["loss_curve_"])
        self.fit_time_ = float(extra["fit_time_"])

    def __getstate__(self) -> dict:
        # Pickle the weights as CPU tensors so a model trained on a GPU loads anywhere
        # (the network is rebuilt from the parameters on unpickling).
        state = dict(self.__dict__)
        net = state.pop("network_", None)
        if net is not None:
            state["_network_state"] = {k: v.detach().cpu() for k, v in net.state_dict().items()}
        return state

    def __setstate__(self, state: dict) -> None:
        weights = state.pop("_network_state", None)
        self.__dict__.update(state)
        if weights is not None:
            net = self._make_network(seed=0)
            net.load_state_dict(weights)
            net.eval()
            self.network_ = net
