"""Axiomatic baseline matchers: HKS / WKS / XYZ descriptors, matched by nearest neighbours
or by a functional map (optionally refined by ZoomOut).

These are the "Axiom" rows of the NCP paper's Figure 2 (HKS + NN, WKS + NN, HKS + FMAP,
WKS + FMAP). Nothing is learned: :meth:`DescriptorMatcher.fit` only validates.
"""

from __future__ import annotations

import hashlib
from numbers import Integral, Real
from typing import Any, Optional, Sequence

import numpy as np
from sklearn.base import _fit_context
from sklearn.utils._param_validation import Interval, StrOptions

from .. import _cache
from ..fmaps import (constant_coefficient, descriptor_operators, features_to_p2p, fmap_to_p2p,
                     orientation_operators, solve_fmap, spectral_descriptors, zoomout)
from ..geometry import compute_operators, hks, subsample_shape, wks
from ..shape import Shape
from ..validation import check_shapes
from ._base import BaseMatcher, unit_area, zoomout_schedule

__all__ = ["DescriptorMatcher"]

_positive_int = [Interval(Integral, 1, None, closed="left")]
_optional_weight = [Interval(Real, 0, None, closed="left"), None]

#: Per-shape operators of the fmap energy (descriptor and orientation operators) and
#: unseeded farthest-point samples, keyed by shape content and parameters. Module-level,
#: not in the estimator, so that they are never pickled with it.
_PER_SHAPE = _cache.lru("descriptor_operators", max_items=256)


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
    solver : {"closed_form", "energy"}, default="closed_form"
        How the fmap is solved. ``"closed_form"``: descriptor + Laplacian terms with
        absolute weights, exact row-separable solve (``lam_desc_comm > 0`` adds descriptor
        commutativity, unnormalised, by L-BFGS). ``"energy"``: the full energy of pyFM's
        ``FunctionalMapping.fit`` (descriptor preservation, Laplacian commutativity,
        descriptor commutativity, optional orientation term) with *relative* weights
        rescaled per term (:func:`ncpkit.fmaps.energy_normalizers`) and the constant
        function mapped to the constant function; solved exactly by default
        (``optimizer``). Its defaults are pyFM's README weights: ``lam=1e-2``,
        ``lam_desc_comm=1e-1``, ``mask="resolvent"``; on FAUST_r inter-subject pairs it
        avoids the left-right flips of the closed form (``doc/functional_maps.md``).
    lam : float, optional
        Laplacian-commutativity weight (its meaning depends on ``mask`` and ``solver``).
        Default ``0.1`` for ``"closed_form"`` (with ``n_fmap=30`` and the squared-difference
        mask, chosen on five FAUST_r *training* pairs with WKS; it assumes unit-area shapes,
        since that mask scales like area^-2) and ``1e-2`` (relative) for ``"energy"``.
    mask : {"squared_difference", "resolvent"}, optional
        See :func:`ncpkit.fmaps.laplacian_mask`. Default ``"squared_difference"`` for
        ``"closed_form"`` (with 100 unit-norm descriptors the resolvent mask, bounded by 2,
        needs a much larger ``lam`` there) and ``"resolvent"`` for ``"energy"``.
    descr_step : int, default=1
        Use every ``descr_step``-th descriptor channel in the fmap solve (pyFM uses 5 of
        100); nearest neighbours always use them all.
    normalize_descr : bool, default=True
        Scale each descriptor channel to unit L2 norm on the surface before the fmap solve.
    lam_desc_comm : float, optional
        Weight of the descriptor-commutativity term (Nogneng & Ovsjanikov 2017). Default
        ``0`` for ``"closed_form"`` (``> 0`` switches that solve to L-BFGS) and ``1e-1``
        (relative) for ``"energy"``.
    lam_orient : float, default=0.0
        Weight of the orientation-preserving term (Ren et al. 2018), ``"energy"`` only
        (relative; pyFM's default is 0). Needs triangle meshes.
    orient_reversing : bool, default=False
        Use orientation-reversing operators instead (``"energy"`` with ``lam_orient > 0``).
    optimizer : {"exact", "lbfgs"}, default="exact"
        ``"energy"`` only: the exact minimiser of the quadratic energy (one Cholesky solve
        with ``n_fmap^2`` unknowns) or pyFM's L-BFGS from zeros with its stopping rule
        (an early-stopped minimiser; up to 40x slower).
    zoomout : int or sequence of int, optional
        Refine every map with ZoomOut up to this spectral size (``<= k``); a sequence is the
        size of every projection in order (:func:`ncpkit.fmaps.zoomout`'s ``sizes``; then
        ``zoomout_init``, ``zoomout_step`` and ``zoomout_final_iter`` are unused).
    zoomout_init : int, default=20
        Starting size of ZoomOut for ``method="nn"`` (for ``"fmap"`` it starts from
        the ``n_fmap`` map).
    zoomout_step : int, default=1
    zoomout_subsample : int, optional
        Run ZoomOut on this many farthest-point samples of each shape (faster).
    zoomout_final_iter : int, default=0
        More ZoomOut iterations at its final size (iterated projections:
        :func:`ncpkit.fmaps.zoomout`'s ``n_final_iter``).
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
                 method: str = "fmap", n_fmap: int = 30, solver: str = "closed_form",
                 lam: Optional[float] = None, mask: Optional[str] = None, descr_step: int = 1,
                 normalize_descr: bool = True, lam_desc_comm: Optional[float] = None,
                 lam_orient: float = 0.0, orient_reversing: bool = False,
                 optimizer: str = "exact", zoomout: Optional[int] = None,
                 zoomout_init: int = 20, zoomout_step: int = 1,
                 zoomout_subsample: Optional[int] = None, zoomout_final_iter: int = 0,
                 random_state: Any = 0) -> None:
        self.descriptor = descriptor
        self.n_descr = n_descr
        self.k = k
        self.method = method
        self.n_fmap = n_fmap
        self.solver = solver
        self.lam = lam
        self.mask = mask
        self.descr_step = descr_step
        self.normalize_descr = normalize_descr
        self.lam_desc_comm = lam_desc_comm
        self.lam_orient = lam_orient
        self.orient_reversing = orient_reversing
        self.optimizer = optimizer
        self.zoomout = zoomout
        self.zoomout_init = zoomout_init
        self.zoomout_step = zoomout_step
        self.zoomout_subsample = zoomout_subsample
        self.zoomout_final_iter = zoomout_final_iter
        self.random_state = random_state

    _parameter_constraints: dict = {
        "descriptor": [StrOptions({"wks", "hks", "xyz"})],
        "n_descr": _positive_int,
        "k": _positive_int,
        "method": [StrOptions({"nn", "fmap"})],
        "n_fmap": _positive_int,
        "solver": [StrOptions({"closed_form", "energy"})],
        "lam": _optional_weight,
        "mask": [StrOptions({"squared_difference", "resolvent"}), None],
        "descr_step": _positive_int,
        "normalize_descr": ["boolean"],
        "lam_desc_comm": _optional_weight,
        "lam_orient": [Interval(Real, 0, None, closed="left")],
        "orient_reversing": ["boolean"],
        "optimizer": [StrOptions({"exact", "lbfgs"})],
        "zoomout": [Interval(Integral, 1, None, closed="left"), list, tuple, None],
        "zoomout_init": _positive_int,
        "zoomout_step": _positive_int,
        "zoomout_subsample": [Interval(Integral, 1, None, closed="left"), None],
        "zoomout_final_iter": [Interval(Integral, 0, None, closed="left")],
        "random_state": [Interval(Integral, 0, None, closed="left"), None],
    }

    # ------------------------------------------------------------------ params
    def _check_consistency(self) -> None:
        """Checks between parameters (each alone is checked by scikit-learn)."""
        if self.method == "fmap" and self.n_fmap > self.k:
            raise ValueError(f"n_fmap={self.n_fmap} needs k >= n_fmap eigenpairs (k={self.k})")
        if self.zoomout is not None:
            sizes, largest = zoomout_schedule(self.zoomout)  # a schedule is validated here
            start = self.n_fmap if self.method == "fmap" else self.zoomout_init
            if sizes is not None and largest > self.k:
                raise ValueError(f"zoomout={self.zoomout!r} needs sizes <= k={self.k}")
            if sizes is None and not (start <= largest <= self.k):
                raise ValueError(f"zoomout={self.zoomout} must lie in [{start}, k={self.k}]")
        if self.lam_orient > 0 and self.solver != "energy":
            raise ValueError("lam_orient > 0 needs solver='energy'")

    def _weights(self) -> tuple[float, str, float]:
        """``(lam, mask, lam_desc_comm)`` with the solver's defaults filled in."""
        energy = self.solver == "energy"
        lam = (1e-2 if energy else 0.1) if self.lam is None else float(self.lam)
        mask = ("resolvent" if energy else "squared_difference") if self.mask is None \
            else self.mask
        dc = (1e-1 if energy else 0.0) if self.lam_desc_comm is None \
            else float(self.lam_desc_comm)
        return lam, mask, dc

    # ------------------------------------------------------------------ API
    @_fit_context(prefer_skip_nested_validation=True)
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
        self._check_consistency()
        shapes = check_shapes(shapes, min_shapes=1)
        self.n_shapes_fit_ = len(shapes)
        return self

    def _ops(self, shape: Shape):
        k = min(int(self.k), shape.n_vertices - 1)
        # the in-process LRU and the disk cache make repeated calls cheap
        return compute_operators(shape, k=k, gradients=False)

    def predict(self, shapes: Sequence[Shape]) -> list[np.ndarray]:
        """Per-vertex descriptors ``(n_i, n_descr)`` (``(n_i, 3)`` for ``"xyz"``), of the
        shapes normalised to unit area where they are not (:func:`unit_area`)."""
        self._check_consistency()
        shapes = unit_area(check_shapes(shapes))
        out = []
        for s in shapes:
            if self.descriptor == "xyz":
                out.append(np.array(s.vertices, dtype=float))
                continue
            ops = self._ops(s)
            f = wks if self.descriptor == "wks" else hks
            out.append(f(ops.evals, ops.evecs, self.n_descr))
        return out

    def match_pair(self, shape_s: Shape, shape_t: Shape, feat_s: Optional[np.ndarray] = None,
                   feat_t: Optional[np.ndarray] = None) -> np.ndarray:
        """``p2p_st`` from the descriptors: nearest neighbours or the fmap (``method``),
        then ZoomOut when ``zoomout`` is set."""
        feat_s, feat_t = self._pair_features(shape_s, shape_t, feat_s, feat_t)
        shape_s, shape_t = unit_area([shape_s, shape_t])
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
        sizes, k_final = zoomout_schedule(self.zoomout)
        if k_final > min(ops_s.k, ops_t.k):
            raise ValueError(f"zoomout={k_final} needs {k_final} eigenpairs but shapes "
                             f"{shape_s.name!r} / {shape_t.name!r} have {ops_s.k} / {ops_t.k}")
        init = C_ts if C_ts is not None else p2p_st
        sub = self.zoomout_subsample
        if sub is not None:  # one farthest-point subsample per shape, reused by its pairs
            sub = (self._fps(shape_t), self._fps(shape_s))
        _, p2p_st = zoomout(init, ops_t.evecs, ops_s.evecs, k_init=(
            None if C_ts is not None or sizes else min(int(self.zoomout_init), k_final)),
            k_final=k_final, step=int(self.zoomout_step), mass2=ops_s.mass,
            n_subsample=sub, random_state=self.random_state,
            n_final_iter=int(self.zoomout_final_iter), sizes=sizes)
        return p2p_st

    def _per_shape(self, kind: Any, shape: Shape, compute):
        """Per-shape operators (descriptor, orientation) keyed by content and parameters."""
        return _PER_SHAPE.get_or_compute((kind, shape.content_hash()), compute)

    def _fps(self, shape: Shape) -> np.ndarray:
        n_sub, seed = int(self.zoomout_subsample), self.random_state
        if isinstance(seed, (int, np.integer)):
            return subsample_shape(shape, n_sub, seed)  # cached by content
        # otherwise one random draw per shape and estimator, shared by its pairs
        return self._per_shape(("fps", n_sub, id(self)), shape,
                               lambda: subsample_shape(shape, n_sub, seed))

    def fmap(self, shape_s: Shape, shape_t: Shape, feat_s: Optional[np.ndarray] = None,
             feat_t: Optional[np.ndarray] = None, *, ops_s=None, ops_t=None) -> np.ndarray:
        """The functional map ``C_ts`` of shape ``(n_fmap, n_fmap)`` behind ``p2p_st``.

        ``C_ts`` maps spectral coefficients of ``shape_t`` to those of ``shape_s``, so that
        ``fmap_to_p2p(C_ts, evecs_t, evecs_s)`` is the map from ``s`` to ``t``.
        """
        feat_s, feat_t = self._pair_features(shape_s, shape_t, feat_s, feat_t)
        shape_s, shape_t = unit_area([shape_s, shape_t])
        ops_s = self._ops(shape_s) if ops_s is None else ops_s
        ops_t = self._ops(shape_t) if ops_t is None else ops_t
        k = min(int(self.n_fmap), ops_s.k, ops_t.k)
        F_s = self._fmap_descr(feat_s, ops_s)
        F_t = self._fmap_descr(feat_t, ops_t)
        A = spectral_descriptors(F_t, ops_t.evecs_trans, k=k)
        B = spectral_descriptors(F_s, ops_s.evecs_trans, k=k)
        lam, mask, lam_dc = self._weights()
        kw: dict = {}
        if lam_dc > 0:
            kw.update(lam_desc_comm=lam_dc, descr_ops=(
                self._descr_ops(shape_t, F_t, ops_t, k), self._descr_ops(shape_s, F_s, ops_s, k)))
        if self.solver == "closed_form":
            return solve_fmap(A, B, ops_t.evals, ops_s.evals, lam_lap=lam, mask=mask, **kw)
        if self.lam_orient > 0:
            R_t = self._orient_ops(shape_t, F_t, ops_t, k)
            R_s = self._orient_ops(shape_s, F_s, ops_s, k)
            kw.update(lam_orient=float(self.lam_orient),
                      orient_ops=(R_t, -R_s if self.orient_reversing else R_s))
        cc = constant_coefficient(ops_t.evecs, ops_s.evecs, float(np.sum(ops_t.mass)),
                                  float(np.sum(ops_s.mass)))
        return solve_fmap(A, B, ops_t.evals, ops_s.evals, lam_lap=lam, mask=mask,
                          normalize_weights=True, constant_coef=cc, optimizer=self.optimizer,
                          init="zeros", **kw)

    def _fmap_descr(self, feat: np.ndarray, ops) -> np.ndarray:
        """Descriptor channels of the fmap solve: subsampled, L2-normalised on the surface."""
        F = np.asarray(feat, dtype=float)[:, ::int(self.descr_step)]
        if self.normalize_descr:
            norms = np.sqrt(np.einsum("nd,n,nd->d", F, ops.mass, F))
            F = F / np.where(norms > 0, norms, 1.0)
        return F

    def _descr_ops(self, shape: Shape, F: np.ndarray, ops, k: int) -> np.ndarray:
        """Descriptor-multiplication operators of one shape, computed once per shape."""
        key = ("dops", k, _array_key(F))
        return self._per_shape(key, shape, lambda: descriptor_operators(
            F, ops.evecs[:, :k], ops.evecs_trans[:k]))

    def _orient_ops(self, shape: Shape, F: np.ndarray, ops, k: int) -> np.ndarray:
        if shape.faces is None:
            raise ValueError(f"shape {shape.name!r}: lam_orient > 0 needs a triangle mesh "
                             "(faces is None)")
        key = ("oops", k, _array_key(F))
        return self._per_shape(key, shape, lambda: orientation_operators(
            shape.vertices, shape.faces, F, ops.evecs[:, :k]))


def _array_key(a: np.ndarray) -> str:
    """Content key of an array (memo keys for per-shape operators)."""
    a = np.ascontiguousarray(a)
    return hashlib.blake2b(a.view(np.uint8).ravel(), digest_size=16).hexdigest() + str(a.shape)
