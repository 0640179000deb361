"""Stage 1 of NCP-UN: an unsupervised deep functional-map matcher.

A siamese DiffusionNet gives per-vertex features ``F``; their spectral projections give a
functional map per pair through the regularised least-squares solve (supplement eq.
``fmap_energy``), and the network is trained without labels by asking those maps to be
bijective and orthogonal (Roufosse et al. 2019, Sharma & Ovsjanikov 2020, Sharp et al.
2022). Maps are read off the fmap (supplement eq. ``p2p_fmap``).
"""

from __future__ import annotations

from typing import Any, Optional, Sequence

import numpy as np
from sklearn.utils import check_random_state

from ..shape import Shape
from ..validation import check_shapes
from ._network import NetworkMatcher

__all__ = ["UnsupervisedFMapMatcher"]


class UnsupervisedFMapMatcher(NetworkMatcher):
    """Unsupervised deep functional maps (stage 1): DiffusionNet + bijectivity/orthogonality.

    Parameters
    ----------
    n_fmap : int, default=30
        Size of the functional maps (eigenpairs used in the fmap solve).
    lam : float, default=1e-3
        Weight of the Laplacian-commutativity regulariser in the fmap solve (the paper uses
        1e-3 on SMAL and 0 on SHREC'20); ``0`` disables it.
    mask : {"resolvent", "squared_difference"}, default="resolvent"
        Which regulariser mask: the resolvent mask of DPFM/ULRSSM or the squared
        eigenvalue-difference mask of GeomFMaps (their ``lam`` scales differ).
    w_bij, w_orth, w_lap : float, default=(1.0, 1.0, 0.0)
        Weights of the bijectivity ``||C_12 C_21 - I||^2``, orthogonality
        ``||C^T C - I||^2`` and Laplacian-commutativity losses.
    w_couple : float, default=0.0
        Weight of the coupling loss ``||C_st - Phi_t^+ S_ts Phi_s||^2`` between each fmap
        and the soft point map of the features (ULRSSM, Cao et al. 2023; see
        :func:`ncpkit.fmaps.coupling_loss`). ``0`` trains with the paper's losses only.
    tau : float, default=0.07
        Temperature of that soft map.
    k : int, default=128
        Eigenpairs of the operators used by the network's diffusion.
    width, n_blocks, out_channels : int, default=(128, 4, 128)
        DiffusionNet size (NCP supplement defaults).
    input_features : {"xyz", "hks", "wks"}, default="xyz"
    n_iter : int, default=1000
        Training steps (one random pair per step).
    max_time : float, optional
        Stop training after this many seconds.
    lr : float, default=1e-3
        Adam learning rate.
    clip_grad : float or None, default=1.0
        Clip the gradient's norm to this value before each step (``None``: no clipping).
        The fmap solve is ill-conditioned for untrained features and its first gradients
        are huge: on FAUST_r (300 steps, ``benchmarks/stage1_probe.py``) clipping took the
        error from 6.37 (untrained) to 3.66, where unclipped training made it 10.69. On
        the generated demo it changes little (stage 1 2.09 against 1.98, stage 2 1.72
        against 1.79).
    train_vertices : int, optional
        Train on simplified copies of the shapes with about this many vertices (fast on a
        CPU); features and maps are always computed on the full shapes.
    augment : bool, default=True
        Data augmentation during training (supplement): random scaling in [0.9, 1.1] and
        Gaussian jitter (sigma 0.01).
    warm_start : bool, default=False
        Continue training the fitted network on a new ``fit`` (a fresh optimiser each
        time) instead of starting from a new one: e.g. to follow the error along training.
    rotate : {None, "up", "so3"}, default=None
        Random rotations during training: about ``up_axis``, or uniform on SO(3). The paper
        rotates its inputs; with xyz input on consistently aligned data, rotations make the
        network learn an invariance it does not need, and on a CPU budget of a few hundred
        steps they cost accuracy (on the generated default, stage 2 after 100 steps:
        1.6 without rotations, 8.1 with ``"up"``). Use them for data of mixed orientation.
    up_axis : {"x", "y", "z"}, default="y"
        The vertical axis for ``rotate="up"`` ("y" for FAUST_r, "z" for
        :func:`~ncpkit.datasets.make_creatures`).
    map_method : {"fmap", "nn"}, default="fmap"
        How maps are read off the features: the fmap pipeline (stage 1's own), or nearest
        neighbours in feature space. With ``n_iter=0`` the network is untrained: the
        "neural bias" experiment of the paper (Fig. 2, left).
    zoomout : int, optional
        Refine every predicted map with ZoomOut up to this spectral size.
    device : str, default="cpu"
    random_state : int, RandomState or None
    verbose : bool, default=False
        Progress bars.
    n_jobs : int, optional
        Parallel operator precomputation.
    n_threads : int, optional
        Torch intra-op threads while training and embedding (restored afterwards);
        ``None`` leaves torch's setting. On a shared machine, 1 thread per process avoids
        the oversubscription that made steps 15x slower here
        (``benchmarks/results/training_speed.json``).

    Attributes
    ----------
    network_ : torch.nn.Module
    n_iter_ : int
        Steps actually run.
    loss_curve_ : list of float
    fit_time_ : float
        Seconds spent training.

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> shapes = make_creatures(3, 300, random_state=0)
    >>> m = UnsupervisedFMapMatcher(n_iter=2, width=16, n_blocks=1, k=20, n_fmap=10,
    ...                             random_state=0).fit(shapes)
    >>> maps = m.predict(shapes, pairs=[(0, 1)])
    >>> maps[(0, 1)].shape == (shapes[0].n_vertices,)
    True
    """

    def __init__(self, n_fmap: int = 30, lam: float = 1e-3, mask: str = "resolvent",
                 w_bij: float = 1.0, w_orth: float = 1.0, w_lap: float = 0.0,
                 w_couple: float = 0.0, tau: float = 0.07, k: int = 128,
                 width: int = 128, n_blocks: int = 4, out_channels: int = 128,
                 input_features: str = "xyz", n_iter: int = 1000,
                 max_time: Optional[float] = None, lr: float = 1e-3,
                 clip_grad: Optional[float] = 1.0, train_vertices: Optional[int] = None,
                 augment: bool = True, warm_start: bool = False,
                 rotate: Optional[str] = None, up_axis: str = "y", map_method: str = "fmap",
                 zoomout: Optional[int] = None, device: str = "cpu", random_state: Any = None,
                 verbose: bool = False, n_jobs: Optional[int] = None,
                 n_threads: Optional[int] = None) -> None:
        self.n_fmap = n_fmap
        self.lam = lam
        self.mask = mask
        self.w_bij = w_bij
        self.w_orth = w_orth
        self.w_lap = w_lap
        self.w_couple = w_couple
        self.tau = tau
        self.k = k
        self.width = width
        self.n_blocks = n_blocks
        self.out_channels = out_channels
        self.input_features = input_features
        self.n_iter = n_iter
        self.max_time = max_time
        self.lr = lr
        self.clip_grad = clip_grad
        self.warm_start = warm_start
        self.train_vertices = train_vertices
        self.augment = augment
        self.rotate = rotate
        self.up_axis = up_axis
        self.map_method = map_method
        self.zoomout = zoomout
        self.device = device
        self.random_state = random_state
        self.verbose = verbose
        self.n_jobs = n_jobs
        self.n_threads = n_threads

    def fit(self, shapes: Sequence[Shape], y: Any = None) -> "UnsupervisedFMapMatcher":
        """Train the network on a collection, without labels.

        Parameters
        ----------
        shapes : sequence of Shape
            At least two triangle meshes (normalised to unit area, as the loaders and
            :func:`~ncpkit.datasets.make_creatures` give them).
        y : ignored
            Unsupervised: ground truth on the shapes is never read.
        """
        import torch

        from ..nn import (bijectivity_loss, coupling_loss, laplacian_commutativity_loss,
                          orthogonality_loss)
        from ..nn import solve_fmap_torch
        from ..nn import torch_generator

        self._validate_params()
        shapes = check_shapes(shapes, min_shapes=2, allow_point_clouds=False)
        rng = check_random_state(self.random_state)
        seed = int(rng.randint(0, 2**31 - 1))
        gen = torch_generator(seed)
        train = self._prepare_training(shapes, rng)
        if not (self.warm_start and hasattr(self, "network_")):
            self.network_ = self._make_network(seed)
        k = self.n_fmap
        n = len(train)

        def step(_: int):
            s, t = rng.choice(n, size=2, replace=False)
            ts, tt = train[s].tensors, train[t].tensors
            F_s = self.network_(self._input(ts, True, gen), ts)
            F_t = self.network_(self._input(tt, True, gen), tt)
            A_s = ts.evecs_trans[:k] @ F_s
            A_t = tt.evecs_trans[:k] @ F_t
            # both directions in one batched solve: C_st (k_t, k_s) and C_ts (k_s, k_t)
            C = solve_fmap_torch(torch.stack([A_s, A_t]), torch.stack([A_t, A_s]),
                                 torch.stack([ts.evals[:k], tt.evals[:k]]),
                                 torch.stack([tt.evals[:k], ts.evals[:k]]),
                                 lam=self.lam, mask=self.mask)
            C_st, C_ts = C[0], C[1]
            loss = self.w_bij * (bijectivity_loss(C_st, C_ts) + bijectivity_loss(C_ts, C_st))
            loss = loss + self.w_orth * (orthogonality_loss(C_st) + orthogonality_loss(C_ts))
            if self.w_lap:
                loss = loss + self.w_lap * (
                    laplacian_commutativity_loss(C_st, ts.evals[:k], tt.evals[:k])
                    + laplacian_commutativity_loss(C_ts, tt.evals[:k], ts.evals[:k]))
            if self.w_couple:
                loss = loss + self.w_couple * (
                    coupling_loss(C_st, F_s, F_t, ts.evecs, tt.evecs_trans, temperature=self.tau)
                    + coupling_loss(C_ts, F_t, F_s, tt.evecs, ts.evecs_trans,
                                    temperature=self.tau))
            return loss

        self.loss_curve_ = self._run_training(step, self.n_iter, "stage 1")
        self.n_iter_ = len(self.loss_curve_)
        return self

    def _validate_params(self) -> None:
        super()._validate_params()
        for name in ("w_bij", "w_orth", "w_lap", "w_couple"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.clip_grad is not None and not self.clip_grad > 0:
            raise ValueError(f"clip_grad must be > 0 or None, got {self.clip_grad}")
        if not self.tau > 0:
            raise ValueError(f"tau must be > 0, got {self.tau}")

    def _map_pair(self, shape_s, shape_t, feat_s, feat_t) -> np.ndarray:
        return self._map_from_features(shape_s, shape_t, feat_s, feat_t, self.map_method)

    def predict(self, shapes: Sequence[Shape], pairs: Any = None):
        """Maps between the shapes asked (lazy): same as :meth:`match`."""
        return self.match(shapes, pairs)
