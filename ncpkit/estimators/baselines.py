"""Axiomatic baseline matchers: HKS / WKS / XYZ descriptors, matched by nearest neighbours
or by a functional map (optionally refined by ZoomOut).

These are the "Axiom" rows of the NCP paper's Figure 2 (HKS + NN, WKS + NN, HKS + FMAP,
WKS + FMAP). Nothing is learned: :meth:`DescriptorMatcher.fit` only validates.
"""

from __future__ import annotations

from typing import Any, Optional, Sequence

import numpy as np

from ..shape import Shape
from ..validation import check_shapes
from ._base import BaseMatcher

__all__ = ["DescriptorMatcher"]

_DESCRIPTORS = ("wks", "hks", "xyz")
_METHODS = ("nn", "fmap")


class DescriptorMatcher(BaseMatcher):
    """Match shapes with axiomatic descriptors (no training).

    Parameters
    ----------
    descriptor : {"wks", "hks", "xyz"}, default="wks"
        Wave or heat kernel signature (``n_descr`` log-spaced energies / times, computed from
        ``k`` eigenpairs) or the vertex coordinates.
    n_descr : int, default=100
        Number of WKS energies / HKS times (the NCP paper uses 100).
    k : int, default=128
        Eigenpairs computed per shape (descriptors and ZoomOut use up to ``k``).
    method : {"nn", "fmap"}, default="fmap"
        ``"nn"``: nearest neighbour in descriptor space. ``"fmap"``: solve the functional map
        of the supplement's eq. ``fmap_energy`` from the projected descriptors and convert
        it to a point-to-point map (eq. ``p2p_fmap``).
    n_fmap : int, default=30
        Size of the functional map (``method="fmap"``).
    lam : float, default=0.1
        Laplacian-commutativity weight of the fmap solve (its meaning depends on ``mask``).
        The defaults (``n_fmap=30``, squared-difference mask, ``lam=0.1``) were chosen on
        five FAUST_r *training* pairs with WKS (``doc/functional_maps.md``); they assume
        unit-area shapes, since the squared-difference mask scales like area^-2.
    mask : {"squared_difference", "resolvent"}, default="squared_difference"
        See :func:`ncpkit.fmaps.laplacian_mask`. With 100 unit-norm descriptors the
        resolvent mask (bounded by 2) needs a much larger ``lam`` to have an effect.
    descr_step : int, default=1
        Use every ``descr_step``-th descriptor channel in the fmap solve (pyFM uses 5 of
        100); nearest neighbours always use them all.
    normalize_descr : bool, default=True
        Scale each descriptor channel to unit L2 norm on the surface before the fmap solve.
    lam_desc_comm : float, default=0.0
        Weight of the descriptor-commutativity term (Nogneng & Ovsjanikov 2017); ``> 0``
        switches the solve to L-BFGS (:func:`ncpkit.fmaps.solve_fmap`).
    zoomout : int, optional
        Refine every map with ZoomOut up to this spectral size (``<= k``).
    zoomout_init : int, default=20
        Starting size of ZoomOut for ``method="nn"`` (for ``"fmap"`` it starts from
        the ``n_fmap`` map).
    zoomout_step : int, default=1
    zoomout_subsample : int, optional
        Run ZoomOut on this many farthest-point samples of each shape (faster).
    random_state : int or None, default=0
        Seed of the ZoomOut subsampling.

    Attributes
    ----------
    n_shapes_fit_ : int
        Number of shapes seen by :meth:`fit` (nothing else is learned).

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> from ncpkit.estimators.baselines import DescriptorMatcher
    >>> shapes = make_creatures(2, 300, random_state=0)
    >>> m = DescriptorMatcher("wks", k=30, n_fmap=20).fit(shapes)
    >>> p2p_01 = m.match(shapes)[(0, 1)]
    >>> p2p_01.shape
    (300,)
    """

    def __init__(self, descriptor: str = "wks", n_descr: int = 100, k: int = 128,
                 method: str = "fmap", n_fmap: int = 30, lam: float = 0.1,
                 mask: str = "squared_difference", descr_step: int = 1, normalize_descr: bool = True,
                 lam_desc_comm: float = 0.0, zoomout: Optional[int] = None,
                 zoomout_init: int = 20, zoomout_step: int = 1,
                 zoomout_subsample: Optional[int] = None, random_state: Any = 0) -> None:
        self.descriptor = descriptor
        self.n_descr = n_descr
        self.k = k
        self.method = method
        self.n_fmap = n_fmap
        self.lam = lam
        self.mask = mask
        self.descr_step = descr_step
        self.normalize_descr = normalize_descr
        self.lam_desc_comm = lam_desc_comm
        self.zoomout = zoomout
        self.zoomout_init = zoomout_init
        self.zoomout_step = zoomout_step
        self.zoomout_subsample = zoomout_subsample
        self.random_state = random_state

    # ------------------------------------------------------------------ params
    def _check_params(self) -> None:
        if self.descriptor not in _DESCRIPTORS:
            raise ValueError(f"descriptor must be one of {_DESCRIPTORS}, got "
                             f"{self.descriptor!r}")
        if self.method not in _METHODS:
            raise ValueError(f"method must be one of {_METHODS}, got {self.method!r}")
        for name in ("n_descr", "k", "n_fmap", "descr_step", "zoomout_init", "zoomout_step"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if self.method == "fmap" and self.n_fmap > self.k:
            raise ValueError(f"n_fmap={self.n_fmap} needs k >= n_fmap eigenpairs (k={self.k})")
        if self.zoomout is not None:
            start = self.n_fmap if self.method == "fmap" else self.zoomout_init
            if not (start <= int(self.zoomout) <= self.k):
                raise ValueError(f"zoomout={self.zoomout} must lie in [{start}, k={self.k}]")
        if self.lam < 0 or self.lam_desc_comm < 0:
            raise ValueError("lam and lam_desc_comm must be >= 0")

    # ------------------------------------------------------------------ API
    def fit(self, shapes: Sequence[Shape], y: Any = None) -> "DescriptorMatcher":
        """Validate the parameters and the shapes (nothing is learned).

        Parameters
        ----------
        shapes : sequence of Shape
        y : ignored

        Returns
        -------
        self
        """
        self._check_params()
        shapes = check_shapes(shapes, min_shapes=1)
        self.n_shapes_fit_ = len(shapes)
        return self

    def _ops(self, shape: Shape):
        from ..geometry import compute_operators

        k = min(int(self.k), shape.n_vertices - 1)
        # the in-process LRU and the disk cache make repeated calls cheap
        return compute_operators(shape, k=k, gradients=False)

    def embed(self, shapes: Sequence[Shape]) -> list[np.ndarray]:
        """Per-vertex descriptors ``(n_i, n_descr)`` (``(n_i, 3)`` for ``"xyz"``)."""
        from ..geometry import hks, wks

        self._check_params()
        shapes = check_shapes(shapes)
        out = []
        for s in shapes:
            if self.descriptor == "xyz":
                out.append(np.array(s.vertices, dtype=float))
                continue
            ops = self._ops(s)
            f = wks if self.descriptor == "wks" else hks
            out.append(f(ops.evals, ops.evecs, self.n_descr))
        return out

    def _map_pair(self, shape_s: Shape, shape_t: Shape, feat_s: np.ndarray,
                  feat_t: np.ndarray) -> np.ndarray:
        from ..fmaps import features_to_p2p, fmap_to_p2p, zoomout

        ops_s = ops_t = None
        C_ts = None
        if self.method == "nn":
            p2p_st = features_to_p2p(feat_t, feat_s)
        else:
            ops_s, ops_t = self._ops(shape_s), self._ops(shape_t)
            C_ts = self.fmap(shape_s, shape_t, feat_s, feat_t, ops_s=ops_s, ops_t=ops_t)
            p2p_st = fmap_to_p2p(C_ts, ops_t.evecs, ops_s.evecs)
        if self.zoomout is None:
            return p2p_st
        ops_s = self._ops(shape_s) if ops_s is None else ops_s
        ops_t = self._ops(shape_t) if ops_t is None else ops_t
        k_final = int(self.zoomout)
        if k_final > min(ops_s.k, ops_t.k):
            raise ValueError(f"zoomout={k_final} needs {k_final} eigenpairs but shapes "
                             f"{shape_s.name!r} / {shape_t.name!r} have {ops_s.k} / {ops_t.k}")
        init = C_ts if C_ts is not None else p2p_st
        sub = self.zoomout_subsample
        if sub is not None:  # one farthest-point subsample per shape, reused by its pairs
            sub = (self._fps(shape_t), self._fps(shape_s))
        _, p2p_st = zoomout(init, ops_t.evecs, ops_s.evecs, k_init=(
            None if C_ts is not None else min(int(self.zoomout_init), k_final)),
            k_final=k_final, step=int(self.zoomout_step), mass2=ops_s.mass,
            n_subsample=sub, random_state=self.random_state)
        return p2p_st

    def _per_shape(self, kind: str, shape: Shape, compute):
        """Small per-shape memo (FPS samples, descriptor operators) keyed by content."""
        memo = self.__dict__.setdefault("_memo", {})
        key = (kind, shape.content_hash())
        if key not in memo:
            if len(memo) >= 256:  # bound the memory: drop the oldest entry
                memo.pop(next(iter(memo)))
            memo[key] = compute()
        return memo[key]

    def _fps(self, shape: Shape) -> np.ndarray:
        from ..geometry.simplify import farthest_point_sampling

        n_sub = int(self.zoomout_subsample)
        if n_sub >= shape.n_vertices:
            return np.arange(shape.n_vertices)
        return self._per_shape(("fps", n_sub, self.random_state), shape, lambda: np.sort(
            farthest_point_sampling(shape.vertices, n_sub, random_state=self.random_state)))

    def fmap(self, shape_s: Shape, shape_t: Shape, feat_s: Optional[np.ndarray] = None,
             feat_t: Optional[np.ndarray] = None, *, ops_s=None, ops_t=None) -> np.ndarray:
        """The functional map ``C_ts`` of shape ``(n_fmap, n_fmap)`` behind ``p2p_st``.

        ``C_ts`` maps spectral coefficients of ``shape_t`` to those of ``shape_s``, so that
        ``fmap_to_p2p(C_ts, evecs_t, evecs_s)`` is the map from ``s`` to ``t``.
        """
        from ..fmaps import descriptor_operators, solve_fmap, spectral_descriptors

        if feat_s is None or feat_t is None:
            feat_s, feat_t = self.embed([shape_s, shape_t])
        ops_s = self._ops(shape_s) if ops_s is None else ops_s
        ops_t = self._ops(shape_t) if ops_t is None else ops_t
        k = min(int(self.n_fmap), ops_s.k, ops_t.k)
        F_s = feat_s[:, ::int(self.descr_step)]
        F_t = feat_t[:, ::int(self.descr_step)]
        norm = bool(self.normalize_descr)
        A = spectral_descriptors(F_t, ops_t.evecs_trans, k=k, normalize=norm, mass=ops_t.mass)
        B = spectral_descriptors(F_s, ops_s.evecs_trans, k=k, normalize=norm, mass=ops_s.mass)
        kw: dict = {}
        if self.lam_desc_comm > 0:
            if norm:  # operators of the same (normalised) descriptors
                F_t = F_t / np.sqrt(np.einsum("nd,n,nd->d", F_t, ops_t.mass, F_t))
                F_s = F_s / np.sqrt(np.einsum("nd,n,nd->d", F_s, ops_s.mass, F_s))
            kw = dict(lam_desc_comm=float(self.lam_desc_comm), descr_ops=(
                descriptor_operators(F_t, ops_t.evecs[:, :k], ops_t.evecs_trans[:k]),
                descriptor_operators(F_s, ops_s.evecs[:, :k], ops_s.evecs_trans[:k])))
        return solve_fmap(A, B, ops_t.evals, ops_s.evals, lam_lap=float(self.lam),
                          mask=self.mask, **kw)

    def predict(self, shapes: Sequence[Shape], pairs: Any = None):
        """Maps between the shapes asked (lazy): same as :meth:`match`."""
        return self.match(shapes, pairs)
