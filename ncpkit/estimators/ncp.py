"""Stage 2 of NCP-UN: the Neural Correspondence Prior refiner.

A freshly initialised DiffusionNet is trained, over the whole collection at once, to
*induce* given noisy maps (paper Algorithm 1, steps 3-5). Because a network finds smooth,
consistent features much more easily than the inconsistent errors of many noisy maps, the
maps read off its features (nearest neighbours, or the fmap pipeline) are better than its
supervision, on the training shapes and on new ones.
"""

from __future__ import annotations

from typing import Any, Optional, Sequence

import numpy as np
from sklearn.utils import check_random_state

from ..maps import MatchedShapes
from ..shape import Shape
from ..validation import check_maps, check_shapes
from ._network import NetworkMatcher

__all__ = ["NCPRefiner"]

_LOSSES = ("lie", "nce", "fmap")


class NCPRefiner(NetworkMatcher):
    """Fit a fresh network on noisy maps; predict features that give better maps.

    Parameters
    ----------
    loss : {"lie", "nce", "fmap"}, default="lie"
        ``"lie"``: soft-correspondence loss of Marin et al. 2020 (supplement eq. LIE);
        ``"nce"``: PointInfoNCE (tau = ``tau``); ``"fmap"``: supervised functional-map loss
        of GeomFMaps (NCP-UN_fmap).
    map_method : {"nn", "fmap"}, default="nn"
        How maps are read off the features: nearest neighbours in feature space, or the
        fmap pipeline ("Stage2 + fmap" in the paper).
    n_fmap, lam, mask :
        Functional-map size, regulariser weight and mask for ``loss="fmap"`` and
        ``map_method="fmap"`` (see :class:`UnsupervisedFMapMatcher`).
    zoomout : int, optional
        Refine predicted maps with ZoomOut up to this spectral size.
    n_samples : int, default=1000
        Source vertices sampled per step for the LIE and NCE losses (memory-bounded).
    tau : float, default=0.07
        PointInfoNCE temperature.
    max_train_pairs : int, optional
        Train on at most this many (randomly chosen) of the given pairs.
    warm_start : bool, default=False
        Continue training the fitted network on a new ``fit`` instead of starting fresh
        ("repeat stage 2" is a second ``NCPRefiner`` in the Pipeline instead).
    k, width, n_blocks, out_channels, input_features, n_iter, max_time, lr, train_vertices,
    augment, rotate, up_axis, device, random_state, verbose, n_jobs, n_threads :
        As for :class:`UnsupervisedFMapMatcher`.

    Attributes
    ----------
    network_ : torch.nn.Module
    n_iter_ : int
    loss_curve_ : list of float
    fit_time_ : float
    n_train_pairs_ : int

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> from ncpkit.estimators import NCPRefiner
    >>> shapes = make_creatures(3, 300, random_state=0)
    >>> noisy = {(0, 1): np.zeros(shapes[0].n_vertices, int)}
    >>> feats = NCPRefiner(n_iter=2, width=16, n_blocks=1, k=20,
    ...                    random_state=0).fit(shapes, noisy).predict(shapes)
    >>> feats[0].shape
    (300, 128)
    """

    def __init__(self, loss: str = "lie", map_method: str = "nn", n_fmap: int = 30,
                 lam: float = 1e-3, mask: str = "resolvent", zoomout: Optional[int] = None,
                 n_samples: int = 1000, tau: float = 0.07, max_train_pairs: Optional[int] = None,
                 warm_start: bool = False, k: int = 128, width: int = 128, n_blocks: int = 4,
                 out_channels: int = 128, input_features: str = "xyz", n_iter: int = 1000,
                 max_time: Optional[float] = None, lr: float = 1e-3,
                 train_vertices: Optional[int] = None, augment: bool = True,
                 rotate: Optional[str] = None, up_axis: str = "y",
                 device: str = "cpu", random_state: Any = None, verbose: bool = False,
                 n_jobs: Optional[int] = None, n_threads: Optional[int] = None) -> None:
        self.loss = loss
        self.map_method = map_method
        self.n_fmap = n_fmap
        self.lam = lam
        self.mask = mask
        self.zoomout = zoomout
        self.n_samples = n_samples
        self.tau = tau
        self.max_train_pairs = max_train_pairs
        self.warm_start = warm_start
        self.k = k
        self.width = width
        self.n_blocks = n_blocks
        self.out_channels = out_channels
        self.input_features = input_features
        self.n_iter = n_iter
        self.max_time = max_time
        self.lr = lr
        self.train_vertices = train_vertices
        self.augment = augment
        self.rotate = rotate
        self.up_axis = up_axis
        self.device = device
        self.random_state = random_state
        self.verbose = verbose
        self.n_jobs = n_jobs
        self.n_threads = n_threads

    def _validate_params(self) -> None:
        super()._validate_params()
        if self.loss not in _LOSSES:
            raise ValueError(f"loss must be one of {_LOSSES}, got {self.loss!r}")
        if self.n_samples < 1:
            raise ValueError(f"n_samples must be >= 1, got {self.n_samples}")

    # ---------------------------------------------------------------- fit
    def fit(self, shapes: Sequence[Shape], maps: Any = None) -> "NCPRefiner":
        """Train a fresh network so that its features induce ``maps``.

        Parameters
        ----------
        shapes : sequence of Shape, or MatchedShapes
            The collection. A :class:`~ncpkit.maps.MatchedShapes` (the output of a previous
            matcher's ``transform``, e.g. stage 1 in a ``Pipeline``) brings its maps along.
        maps : mapping or iterable, optional
            ``{(s, t): p2p_st}`` or ``(s, t, p2p_st)`` triples: noisy maps *from* shape
            ``s`` *to* shape ``t`` (length ``n_s``, values in ``[0, n_t)``). Required unless
            ``shapes`` is a MatchedShapes. (In a Pipeline, the ``y`` passed to ``fit``
            lands here; leave it ``None`` there.)
        """
        import torch

        from ..nn import torch_generator

        self._validate_params()
        rng = check_random_state(self.random_state)
        if maps is None and isinstance(shapes, MatchedShapes):
            maps = shapes.maps
        if maps is None:
            raise ValueError("NCPRefiner.fit needs maps: pass fit(shapes, maps) or put a "
                             "stage-1 matcher before it in a Pipeline")
        shapes = check_shapes(shapes, min_shapes=2, allow_point_clouds=False)
        pairs = list(maps.keys()) if hasattr(maps, "keys") else None
        if pairs is not None and self.max_train_pairs is not None and \
                len(pairs) > self.max_train_pairs:
            keep = rng.choice(len(pairs), self.max_train_pairs, replace=False)
            pairs = [pairs[i] for i in sorted(keep)]
            maps = {p: maps[p] for p in pairs}
        maps = check_maps(maps, shapes)  # reads lazy maps once: int arrays, small
        seed = int(rng.randint(0, 2**31 - 1))
        gen = torch_generator(seed)
        train = self._prepare_training(shapes, rng)
        supervision = self._supervision(train, maps)
        if not (self.warm_start and hasattr(self, "network_")):
            self.network_ = self._make_network(seed)
        self.n_train_pairs_ = len(supervision)
        step = self._make_step(train, supervision, rng, gen)
        self.loss_curve_ = self._run_training(step, self.n_iter, "stage 2")
        self.n_iter_ = len(self.loss_curve_)
        return self

    def _supervision(self, train, maps) -> list[tuple[int, int, Any]]:
        """Maps moved to the training resolution, as torch index tensors."""
        import torch

        dev = train[0].tensors.xyz.device
        out = []
        for (s, t), p2p in maps.items():
            if train[s].to_original is not None:
                p2p = p2p[train[s].to_original]
            if train[t].from_original is not None:
                p2p = train[t].from_original[p2p]
            out.append((s, t, torch.as_tensor(p2p, dtype=torch.long, device=dev)))
        return out

    def _make_step(self, train, supervision, rng, gen):
        import torch

        from ..nn import lie_loss, point_info_nce_loss, supervised_fmap_loss

        k = self.n_fmap
        if self.loss == "fmap":
            from ..fmaps import p2p_to_fmap
            from ..nn import solve_fmap_torch

            C_gt = []
            for s, t, p2p in supervision:
                ts, tt = train[s].tensors, train[t].tensors
                # p2p_st <-> C_ts (k_s, k_t) = Phi_s^+ Pi_st Phi_t
                C = p2p_to_fmap(p2p.cpu().numpy(), tt.evecs[:, :k].cpu().numpy(),
                                ts.evecs[:, :k].cpu().numpy(), train[s].tensors.mass.cpu().numpy())
                C_gt.append(torch.as_tensor(C, dtype=ts.xyz.dtype, device=ts.xyz.device))

        def step(_: int):
            j = int(rng.randint(len(supervision)))
            s, t, p2p = supervision[j]
            ts, tt = train[s].tensors, train[t].tensors
            F_s = self.network_(self._input(ts, True, gen), ts)
            F_t = self.network_(self._input(tt, True, gen), tt)
            if self.loss == "lie":
                return lie_loss(F_s, F_t, p2p, tt.xyz, n_samples=self.n_samples, generator=gen)
            if self.loss == "nce":
                n = p2p.shape[0]
                m = min(self.n_samples, n)
                rows = torch.randperm(n, generator=gen)[:m].to(p2p.device)
                return point_info_nce_loss(F_s, F_t, rows, p2p[rows], tau=self.tau)
            A_s = ts.evecs_trans[:k] @ F_s
            A_t = tt.evecs_trans[:k] @ F_t
            C_ts = solve_fmap_torch(A_t, A_s, tt.evals[:k], ts.evals[:k], lam=self.lam,
                                    mask=self.mask)
            return supervised_fmap_loss(C_ts, C_gt[j])

        return step

    # ---------------------------------------------------------------- predict
    def predict(self, shapes: Sequence[Shape]) -> list[np.ndarray]:
        """Feature embeddings of (new) shapes: a list of ``(n_i, out_channels)`` arrays."""
        return self.embed(shapes)

    def _map_pair(self, shape_s, shape_t, feat_s, feat_t) -> np.ndarray:
        return self._map_from_features(shape_s, shape_t, feat_s, feat_t, self.map_method)
