"""Functional-map solvers: the regularised least-squares energy of the NCP supplement.

Conventions (see ``DEVELOPERS.md``): ``C_12`` has shape ``(k2, k1)`` and maps spectral
coefficients of shape 1 to shape 2, ``a2 = C_12 @ a1``. Spectral descriptors are
``A = Phi1^+ F`` of shape ``(k1, d)`` and ``B = Phi2^+ G`` of shape ``(k2, d)``.

The energy (supplement, eq. ``fmap_energy``) is::

    E(C) = ||C A - B||^2 + lam * sum_ij mask_ij C_ij^2

where ``mask_ij`` is a Laplacian-commutativity mask (:func:`~.energy.laplacian_mask`). Both
terms are diagonal in the rows of ``C``, so the energy separates over the rows: row ``i``
solves the ``k1 x k1`` system ``(A A^T + lam diag(mask_i)) c_i = A b_i``.

:func:`solve_fmap` assembles the terms of :mod:`.energy` (with the classical extra terms:
descriptor commutativity, orientation preservation, as in pyFM) and solves in closed form
when only the Laplacian term is used, with L-BFGS or one exact solve otherwise. The
differentiable torch solve is :func:`ncpkit.nn.solve_fmap_torch`.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from .energy import (LaplacianCommutativity, MaskLike, Term, energy_normalizers,
                     energy_terms, quadratic_form, resolve_mask, total_energy_grad)

__all__ = ["solve_fmap", "constant_coefficient"]

# L-BFGS evaluates the energy from its dense Hessian up to this many unknowns (k1 k2):
# 4096 unknowns = 134 MB; beyond, from the operators directly
_MAX_HESSIAN_UNKNOWNS = 4096
_RIDGES = (0.0, 1e-10, 1e-8, 1e-6, 1e-4, 1e-2)


def constant_coefficient(evecs1: np.ndarray, evecs2: np.ndarray, area1: float,
                         area2: float) -> float:
    """``C_12[0, 0]`` of any area-preserving map: ``sign * sqrt(area2 / area1)``.

    The constant function 1 has coefficient ``<1, phi_0>_M = +-sqrt(area)`` on each shape
    (the sign is that of the computed first eigenvector), and every point-to-point map sends
    it to the constant 1; pass the value as ``constant_coef`` of :func:`solve_fmap`.
    """
    s = np.sign(float(np.asarray(evecs1)[0, 0]) * float(np.asarray(evecs2)[0, 0])) or 1.0
    return float(s * np.sqrt(float(area2) / float(area1)))



def solve_fmap(A: np.ndarray, B: np.ndarray, evals1: Optional[np.ndarray] = None,
               evals2: Optional[np.ndarray] = None, *, lam_lap: float = 1e-3,
               mask: MaskLike = "squared_difference", gamma: float = 0.5,
               w_descr: float = 1.0,
               lam_desc_comm: float = 0.0, descr_ops: Optional[Sequence[np.ndarray]] = None,
               lam_orient: float = 0.0, orient_ops: Optional[Sequence[np.ndarray]] = None,
               normalize_weights: bool = False, constant_coef: Optional[float] = None,
               optimizer: str = "lbfgs", init: str = "closed_form",
               C0: Optional[np.ndarray] = None, maxiter: int = 15000,
               factr: float = 1e7, pgtol: Optional[float] = None,
               ridge: Optional[float] = None) -> np.ndarray:
    """Functional map ``C_12`` (k2, k1) from spectral descriptors (numpy, pyFM-style).

    Minimises ``w_descr/2 ||C A - B||^2 + lam_lap/2 sum mask * C^2
    + lam_desc_comm/2 sum_p ||C O1_p - O2_p C||^2 + lam_orient/2 sum_p ||C R1_p - R2_p C||^2``.
    With only the first two terms the solution is exact and row-separable (one batched
    ``k1 x k1`` Cholesky solve per row). With commutativity terms (or a fixed first
    column) the energy is still quadratic but couples all entries; it is minimised with
    ``scipy.optimize.fmin_l_bfgs_b`` and the analytic gradient (``optimizer="lbfgs"``,
    as pyFM) or exactly by one ``k1 k2`` Cholesky solve of the normal equations
    (``optimizer="exact"``, for small maps: the Hessian has ``(k1 k2)^2`` entries).

    To reproduce pyFM's ``FunctionalMapping.fit`` (pyFM >= 1.3): ``normalize_weights=True``,
    ``mask="resolvent"``, the weights of pyFM as ``w_descr, lam_lap, lam_desc_comm,
    lam_orient``, ``constant_coef=constant_coefficient(...)``, ``init="zeros"`` and the
    default ``factr=1e7`` / ``pgtol=1e-5``; ``A``, ``B`` and the operators built from
    descriptors L2-normalised on the surface.

    Parameters
    ----------
    A : ndarray of shape (k1, d)
        ``Phi1^+ F``.
    B : ndarray of shape (k2, d)
        ``Phi2^+ G``.
    evals1, evals2 : ndarray of shape (>= k1,) and (>= k2,), optional
        Eigenvalues; needed for a named ``mask`` with ``lam_lap > 0``.
    lam_lap : float, default=1e-3
        Laplacian-commutativity weight (its meaning depends on ``mask``).
    mask : {"squared_difference", "resolvent"} or ndarray of shape (k2, k1)
        See :func:`~.energy.laplacian_mask`.
    gamma : float, default=0.5
        Resolvent exponent.
    w_descr : float, default=1.0
        Weight of the descriptor-preservation term.
    lam_desc_comm : float, default=0.0
        Weight of descriptor commutativity; needs ``descr_ops = (O1, O2)``, arrays of shape
        (p, k1, k1) and (p, k2, k2) from :func:`~.energy.descriptor_operators`.
    lam_orient : float, default=0.0
        Weight of the orientation term; needs ``orient_ops = (R1, R2)`` from
        :func:`~.energy.orientation_operators`.
    normalize_weights : bool, default=False
        Make the weights relative: divide each by the sum of the four weights and by its
        term's scale ``tau`` (:func:`~.energy.energy_normalizers`). Only the ratios of the weights
        then matter, and they keep their meaning across basis sizes, descriptor counts
        and shapes. ``False`` uses the weights as absolute factors.
    constant_coef : float, optional
        Fix the first column of ``C`` to ``(constant_coef, 0, ..., 0)``: the constant
        function is mapped to the constant function (see :func:`constant_coefficient`).
        pyFM does this. The closed form is then not used.
    optimizer : {"lbfgs", "exact"}, default="lbfgs"
        How the coupled quadratic energy is minimised. ``"lbfgs"`` stops on ``factr`` /
        ``pgtol`` like pyFM (an early-stopped minimiser); ``"exact"`` is the true
        minimiser (needs ``(k1 k2)^2`` floats: 6.5 MB at ``k = 30``).
    init : {"closed_form", "zeros"}, default="closed_form"
        L-BFGS start when ``C0`` is not given: the closed-form map of the first two terms,
        or zeros (pyFM's ``optinit="zeros"``); either way with the fixed column applied.
    C0 : ndarray of shape (k2, k1), optional
        L-BFGS initialisation (overrides ``init``).
    maxiter : int, default=15000
        L-BFGS iteration cap.
    factr : float, default=1e7
        L-BFGS relative tolerance on the energy decrease (scipy's and pyFM's default).
    pgtol : float, optional
        L-BFGS tolerance on the largest gradient entry; default ``1e-5`` (pyFM's) with
        ``normalize_weights=True``, else ``1e-14`` (an absolute gradient test would depend
        on the descriptors' scale: scipy's default often stops at ``x0``).
    ridge : float, optional
        Relative ridge for singular closed-form systems (see :func:`ncpkit.nn.solve_fmap_torch`).

    Returns
    -------
    C_12 : ndarray of shape (k2, k1)
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if A.ndim != 2 or B.ndim != 2 or A.shape[1] != B.shape[1]:
        raise ValueError(f"A must be (k1, d) and B (k2, d) with the same d, got {A.shape} and "
                         f"{B.shape}")
    if optimizer not in ("lbfgs", "exact"):
        raise ValueError(f"optimizer must be 'lbfgs' or 'exact', got {optimizer!r}")
    if init not in ("closed_form", "zeros"):
        raise ValueError(f"init must be 'closed_form' or 'zeros', got {init!r}")
    weights = [float(w_descr), float(lam_lap), float(lam_desc_comm), float(lam_orient)]
    if min(weights) < 0:
        raise ValueError("solve_fmap: weights must be >= 0")
    k1, k2 = A.shape[0], B.shape[0]
    D = resolve_mask(mask, evals1, evals2, k1, k2, gamma) if lam_lap else None
    dc = _operator_pair(descr_ops, lam_desc_comm, k1, k2, "descr_ops", "lam_desc_comm", "O")
    orient = _operator_pair(orient_ops, lam_orient, k1, k2, "orient_ops", "lam_orient", "R")
    if normalize_weights:
        total = sum(weights)
        if total <= 0:
            raise ValueError("normalize_weights=True needs at least one positive weight")
        taus = energy_normalizers(A, B, D, dc, orient)
        weights = [w / total / t for w, t in zip(weights, taus)]
        if pgtol is None:
            pgtol = 1e-5
    if pgtol is None:
        pgtol = 1e-14
    w_d, w_l, w_dc, w_or = weights
    terms = energy_terms(A, B, D, w_l, *(dc or (None, None)), w_dc, *(orient or (None, None)),
                         w_or, w_d)
    coupled = dc is not None or orient is not None or constant_coef is not None
    C = None
    if not coupled or (init == "closed_form" and C0 is None and optimizer == "lbfgs"):
        C = _closed_form(terms, ridge)
        if not coupled:
            return C
    fixed = np.zeros(k2 * k1, dtype=bool)
    fixed_val = np.zeros(0)
    if constant_coef is not None:
        fixed.reshape(k2, k1)[:, 0] = True
        fixed_val = np.zeros(k2)  # row-major order of the fixed entries: C[0, 0], C[1, 0], ...
        fixed_val[0] = float(constant_coef)
    if optimizer == "exact":
        return _exact_solve(terms, k1, k2, fixed, fixed_val, ridge)
    if C0 is not None:
        x0 = np.array(C0, dtype=float)
        if x0.shape != (k2, k1):
            raise ValueError(f"C0 must have shape ({k2}, {k1}), got {x0.shape}")
    elif init == "zeros":
        x0 = np.zeros((k2, k1))
    else:
        x0 = np.array(C)
    return _lbfgs_solve(terms, k1, k2, x0, fixed, fixed_val, maxiter=maxiter, factr=factr,
                        pgtol=pgtol)


def _operator_pair(ops: Optional[Sequence[np.ndarray]], weight: float, k1: int, k2: int,
                   name: str, weight_name: str, letter: str
                   ) -> Optional[tuple[np.ndarray, np.ndarray]]:
    """The checked operator stacks of a commutativity term, or ``None`` when unweighted."""
    if not weight > 0:
        return None
    if ops is None:
        raise ValueError(f"{weight_name} > 0 needs {name}=({letter}1, {letter}2)")
    o1, o2 = (np.asarray(o, float) for o in ops)
    _check_ops(o1, o2, k1, k2, name)
    return o1, o2


def _closed_form(terms: Sequence[Term], ridge: Optional[float]) -> np.ndarray:
    """Row-separable minimiser of the descriptor and Laplacian terms:
    ``(w A A^T + lam diag(D_i)) c_i = w A B_i`` (other terms are left out)."""
    descr = terms[0]
    A, B, w = descr.A, descr.B, descr.weight
    k1, k2 = A.shape[0], B.shape[0]
    systems = np.broadcast_to(w * (A @ A.T), (k2, k1, k1)).copy()
    for t in terms:
        if isinstance(t, LaplacianCommutativity):
            idx = np.arange(k1)
            systems[:, idx, idx] += t.weight * t.mask
    return _batched_spd_solve(systems, w * (B @ A.T), ridge)


def _exact_solve(terms: Sequence[Term], k1: int, k2: int, fixed: np.ndarray,
                 fixed_val: np.ndarray, ridge: Optional[float]) -> np.ndarray:
    """True minimiser over the free entries: one Cholesky solve of the normal equations."""
    H, b = quadratic_form(terms, k1, k2)
    x = np.zeros(k2 * k1)
    x[fixed] = fixed_val
    free = ~fixed
    rhs = b[free] - H[np.ix_(free, fixed)] @ x[fixed]
    x[free] = _batched_spd_solve(H[np.ix_(free, free)][None], rhs[None], ridge)[0]
    return x.reshape(k2, k1)


def _lbfgs_solve(terms: Sequence[Term], k1: int, k2: int, x0: np.ndarray,
                 fixed: np.ndarray, fixed_val: np.ndarray, *, maxiter: int, factr: float,
                 pgtol: float) -> np.ndarray:
    """``scipy.optimize.fmin_l_bfgs_b`` from ``x0`` with the fixed entries held."""
    from scipy.optimize import fmin_l_bfgs_b

    x0 = x0.ravel()
    x0[fixed] = fixed_val
    if k1 * k2 <= _MAX_HESSIAN_UNKNOWNS:
        # the energy is quadratic: evaluate it from its Hessian (one (k1 k2)^2 mat-vec per
        # call instead of 4 p matrix products); same values up to rounding
        H, b = quadratic_form(terms, k1, k2)
        E0 = float(total_energy_grad(terms, np.zeros((k2, k1)))[0])

        def fun(x):
            Hx = H @ x
            G = Hx - b
            E = 0.5 * float(x @ Hx) - float(b @ x) + E0
            G[fixed] = 0.0  # fixed entries never move (pyFM zeroes the same gradient column)
            return E, G
    else:
        def fun(x):
            E, G = total_energy_grad(terms, x.reshape(k2, k1))
            G = G.ravel()
            G[fixed] = 0.0
            return E, G

    x, _, _ = fmin_l_bfgs_b(fun, x0, maxiter=maxiter, factr=factr, pgtol=pgtol)
    return x.reshape(k2, k1)


def _check_ops(o1, o2, k1, k2, name):
    if o1.ndim == 2:
        raise ValueError(f"{name} must be stacks of operators (p, k, k)")
    if o1.shape[1:] != (k1, k1) or o2.shape[1:] != (k2, k2) or len(o1) != len(o2):
        raise ValueError(f"{name}: expected shapes (p, {k1}, {k1}) and (p, {k2}, {k2}), got "
                         f"{o1.shape} and {o2.shape}")


def _batched_spd_solve(systems: np.ndarray, rhs: np.ndarray, ridge: Optional[float]):
    """Solve ``systems[i] x_i = rhs[i]`` for SPD systems, adding a ridge when singular."""
    from scipy.linalg import cho_solve

    k1 = systems.shape[-1]
    scale = max(float(np.trace(systems[0])) / k1, np.finfo(float).tiny)
    tries = [ridge] if ridge is not None else list(_RIDGES)
    for r in tries:
        S = systems + (r * scale) * np.eye(k1) if r else systems
        try:
            Lc = np.linalg.cholesky(S)  # batched; raises on any non-PD system
        except np.linalg.LinAlgError:
            continue
        out = np.empty_like(rhs)
        for i in range(len(S)):  # k2 triangular solves of size k1 (not a per-vertex loop)
            out[i] = cho_solve((Lc[i], True), rhs[i])
        return out
    raise np.linalg.LinAlgError("solve_fmap: normal equations are not positive definite even "
                                f"with a ridge of {tries[-1]:g}; check the descriptors")
