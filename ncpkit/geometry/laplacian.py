"""Laplace-Beltrami operator, lumped mass and the generalised eigenproblem.

Conventions (see ``DEVELOPERS.md``): ``L`` is the positive semi-definite stiffness
matrix and ``M = diag(mass)`` the lumped mass, both from :mod:`robust_laplacian`
(the intrinsic "tufted" Laplacian of Sharp & Crane 2020 for meshes, its point-cloud
variant for clouds). Eigenpairs solve ``L phi = lambda M phi``, are sorted ascending and
are ``M``-orthonormal: ``Phi.T @ M @ Phi = I``.
"""

from __future__ import annotations

import warnings
from typing import Optional, Tuple

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from .._laplacian import cached_laplacian_and_mass, clear_laplacian_cache
from ..shape import Shape

__all__ = ["laplacian_and_mass", "eigendecomposition", "shift_invert_factor",
           "spectral_projection", "clear_laplacian_cache"]

# ---------------------------------------------------------------------- Laplacian
def laplacian_and_mass(
    shape: Shape, *, mollify_factor: float = 1e-5, n_neighbors: int = 30
) -> Tuple[sp.csr_matrix, np.ndarray]:
    """Stiffness matrix and lumped mass of a mesh or point cloud.

    Parameters
    ----------
    shape : Shape
        A triangle mesh, or a point cloud (``shape.faces is None``).
    mollify_factor : float, default=1e-5
        Intrinsic mollification of :mod:`robust_laplacian` (relative to the mean edge
        length); makes the operator robust to near-degenerate triangles.
    n_neighbors : int, default=30
        Neighbourhood size of the point-cloud Laplacian (ignored for meshes).

    Returns
    -------
    L : scipy.sparse.csr_matrix of shape (n, n)
        Positive semi-definite stiffness (cotangent-like) matrix; rows sum to zero.
    mass : ndarray of shape (n,)
        Lumped (diagonal) mass: vertex areas (meshes) or point areas (clouds).

    Notes
    -----
    Results are memoised in-process by ``(shape.content_hash(), parameters)`` in a
    small LRU (:func:`clear_laplacian_cache` empties it); each call returns fresh copies, so
    callers may modify them.
    """
    if not isinstance(shape, Shape):
        raise TypeError(f"laplacian_and_mass expects a Shape, got {type(shape).__name__}")
    L, mass = cached_laplacian_and_mass(shape, mollify_factor, n_neighbors)
    return L.copy(), mass.copy()


# ---------------------------------------------------------------------- spectrum
_DENSE_MAX_N = 400  # below this, a dense generalised eigh is both faster and safer
_DENSE_FALLBACK_MAX_N = 6000  # when eigsh fails: dense up to here, LOBPCG above


def eigendecomposition(
    L: sp.spmatrix,
    mass: np.ndarray,
    k: int,
    *,
    sigma: Optional[float] = None,
    tol: float = 0,
) -> Tuple[np.ndarray, np.ndarray]:
    """The ``k`` smallest eigenpairs of ``L phi = lambda M phi``, ``M = diag(mass)``.

    Parameters
    ----------
    L : sparse matrix of shape (n, n)
        Symmetric positive semi-definite stiffness matrix.
    mass : ndarray of shape (n,)
        Strictly positive lumped mass.
    k : int
        Number of eigenpairs, ``1 <= k < n``.
    sigma : float, optional
        Shift of the shift-invert Lanczos iteration (``scipy.sparse.linalg.eigsh``).
        Default: a small negative shift, ``-1e-8`` times the typical diagonal
        ``L_ii / m_i``, so that ``L - sigma M`` is positive definite even though ``L`` is
        singular. On failure the shift is enlarged (x100, twice), then a dense solver
        (``n <= 6000``) or LOBPCG is used.
    tol : float, default=0
        Relative accuracy for ``eigsh`` (0 means machine precision).

    Returns
    -------
    evals : ndarray of shape (k,)
        Ascending eigenvalues; tiny negative values (round-off) are clipped to 0.
    evecs : ndarray of shape (n, k)
        ``M``-orthonormal eigenvectors (``evecs.T @ (mass[:, None] * evecs) = I``). The
        sign of each column is fixed so that its largest-magnitude entry is positive,
        which makes results reproducible across runs and solvers (up to rotations inside
        repeated eigenvalues, e.g. on a sphere, and up to sign where an intrinsic
        symmetry makes two entries of opposite signs tie for the largest magnitude).

    Raises
    ------
    ValueError
        If ``k >= n``, shapes mismatch, or the mass has non-positive or non-finite
        entries.
    """
    L = sp.csr_matrix(L, dtype=np.float64)
    mass = np.asarray(mass, dtype=np.float64).ravel()
    n = L.shape[0]
    if L.shape != (n, n):
        raise ValueError(f"L must be square, got shape {L.shape}")
    if mass.shape != (n,):
        raise ValueError(f"mass must have shape ({n},) to match L, got {mass.shape}")
    if not np.all(np.isfinite(mass)) or np.any(mass <= 0):
        bad = np.flatnonzero(~(mass > 0) | ~np.isfinite(mass))
        raise ValueError(f"mass must be finite and > 0; {len(bad)} vertices have mass "
                         f"<= 0 or non-finite (first: {bad[:5].tolist()}); unreferenced "
                         "vertices have zero mass")
    if not np.all(np.isfinite(L.data)):
        raise ValueError("L has non-finite entries")
    k = int(k)
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    if k >= n:
        raise ValueError(f"k={k} eigenpairs requested but the operator has only {n} "
                         f"vertices: need k < n_vertices")

    if n <= _DENSE_MAX_N:
        evals, evecs = _dense_eigh(L, mass, k)
    else:
        scale = float(np.median(L.diagonal() / mass))
        scale = scale if np.isfinite(scale) and scale > 0 else 1.0
        shifts = [sigma] if sigma is not None else [-1e-8 * scale, -1e-6 * scale,
                                                    -1e-4 * scale]
        result = None
        errors = []
        for s in shifts:
            try:
                result = _shift_invert(L, mass, k, float(s), tol)
                break
            except (RuntimeError, sla.ArpackError, sla.ArpackNoConvergence,
                    np.linalg.LinAlgError) as exc:
                errors.append(f"sigma={s:.3g}: {type(exc).__name__}: {exc}")
        if result is None:
            warnings.warn("shift-invert eigsh failed (" + "; ".join(errors)
                          + "); falling back to a slower solver", RuntimeWarning,
                          stacklevel=2)
            if n <= _DENSE_FALLBACK_MAX_N:
                result = _dense_eigh(L, mass, k)
            else:
                result = _lobpcg(L, mass, k, scale, tol)
        evals, evecs = result
    return _finalize(evals, evecs, mass)


def shift_invert_factor(L: sp.spmatrix, mass: np.ndarray, sigma: float) -> sla.SuperLU:
    """The sparse LU factorisation of ``L - sigma M`` whose solve :func:`eigendecomposition`
    hands ARPACK (``M = diag(mass)``).

    ``L - sigma M`` is symmetric positive definite for ``sigma < 0``: a symmetric
    fill-reducing ordering (minimum degree on ``A + A^T``, diagonal pivots) gives sparser
    factors than the COLAMD that ``eigsh``'s own factorisation uses (a quarter fewer
    nonzeros on a 5k FAUST_r mesh, about 20 % less time for the whole solve; eigenpairs
    equal to 1e-11).

    Parameters
    ----------
    L : sparse matrix of shape (n, n)
    mass : ndarray of shape (n,)
    sigma : float
        The shift (negative: ``L`` itself is singular).

    Returns
    -------
    scipy.sparse.linalg.SuperLU
        Its ``solve`` applies ``(L - sigma M)^-1``.

    Examples
    --------
    >>> import numpy as np
    >>> from ncpkit.datasets import make_creatures
    >>> L, mass = laplacian_and_mass(make_creatures(1, 300, random_state=0)[0])
    >>> lu = shift_invert_factor(L, mass, -1e-3)
    >>> b = np.ones(300)
    >>> bool(np.allclose((L + 1e-3 * np.diag(mass)) @ lu.solve(b), b))
    True
    """
    M = sp.diags(np.asarray(mass, dtype=np.float64), format="csc")
    return sla.splu((L - sigma * M).tocsc(), permc_spec="MMD_AT_PLUS_A",
                    options={"SymmetricMode": True})


def _shift_invert(L, mass, k, sigma, tol):
    n = L.shape[0]
    M = sp.diags(mass, format="csc")
    lu = shift_invert_factor(L, mass, sigma)
    op_inv = sla.LinearOperator((n, n), matvec=lu.solve, dtype=np.float64)
    # A fixed start vector makes ARPACK (and so every result downstream) reproducible.
    v0 = np.random.default_rng(0).uniform(0.5, 1.5, size=n)
    evals, evecs = sla.eigsh(L.tocsc(), k=k, M=M, sigma=sigma, which="LM", tol=tol, v0=v0,
                             OPinv=op_inv)
    if not (np.all(np.isfinite(evals)) and np.all(np.isfinite(evecs))):
        raise RuntimeError("eigsh returned non-finite values")
    return evals, evecs


def _dense_eigh(L, mass, k):
    # Symmetric standard form: M^-1/2 L M^-1/2 psi = lambda psi, phi = M^-1/2 psi.
    inv_sqrt = 1.0 / np.sqrt(mass)
    A = L.toarray()
    A = 0.5 * (A + A.T) * inv_sqrt[:, None] * inv_sqrt[None, :]
    evals, psi = scipy.linalg.eigh(A, subset_by_index=[0, k - 1])
    return evals, psi * inv_sqrt[:, None]


def _lobpcg(L, mass, k, scale, tol):
    n = L.shape[0]
    M = sp.diags(mass, format="csr")
    lu = sla.splu((L + 1e-6 * scale * M).tocsc())
    precond = sla.LinearOperator((n, n), matvec=lu.solve, matmat=lu.solve,
                                 dtype=np.float64)
    # A few extra block vectors keep LOBPCG's Rayleigh-Ritz step well conditioned.
    block = min(k + 10, n - 1)
    X = np.random.default_rng(0).standard_normal((n, block))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "not reaching tolerance"
            evals, evecs = sla.lobpcg(L, X, B=M, M=precond, largest=False,
                                      tol=(tol or 1e-7) * np.sqrt(scale), maxiter=1000)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise RuntimeError(f"every eigen solver failed (last: LOBPCG: {exc}); check the "
                           "shape for degenerate geometry") from None
    order = np.argsort(evals)[:k]
    return evals[order], evecs[:, order]


def _finalize(evals, evecs, mass):
    order = np.argsort(evals)
    evals = np.asarray(evals[order], dtype=np.float64)
    evecs = np.asarray(evecs[:, order], dtype=np.float64)
    # Re-orthonormalise in the M inner product: eigsh's vectors inside a repeated
    # eigenvalue are only approximately M-orthogonal.
    gram = evecs.T @ (mass[:, None] * evecs)
    if not np.allclose(gram, np.eye(len(evals)), atol=1e-10):
        try:
            R = np.linalg.cholesky(0.5 * (gram + gram.T))
            evecs = scipy.linalg.solve_triangular(R, evecs.T, lower=True).T
        except np.linalg.LinAlgError:
            evecs = evecs / np.sqrt(np.maximum(np.diag(gram), 1e-300))[None, :]
    # Round-off makes the zero eigenvalue(s) slightly negative.
    evals = np.where(evals < 0, 0.0, evals)
    # Deterministic sign: the largest-|.| entry of each column is positive.
    idx = np.argmax(np.abs(evecs), axis=0)
    signs = np.sign(evecs[idx, np.arange(evecs.shape[1])])
    signs[signs == 0] = 1.0
    evecs = evecs * signs[None, :]
    return evals, np.ascontiguousarray(evecs)


def spectral_projection(evecs: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """The projection ``Phi^+ = Phi^T M`` onto the spectral basis.

    Parameters
    ----------
    evecs : ndarray of shape (n, k)
        ``M``-orthonormal eigenvectors.
    mass : ndarray of shape (n,)
        Lumped mass.

    Returns
    -------
    ndarray of shape (k, n)
        ``Phi^+`` such that ``Phi^+ @ f`` are the spectral coefficients of ``f`` and
        ``Phi^+ @ Phi = I``.
    """
    evecs = np.asarray(evecs, dtype=np.float64)
    mass = np.asarray(mass, dtype=np.float64).ravel()
    if evecs.ndim != 2 or evecs.shape[0] != mass.shape[0]:
        raise ValueError(f"evecs must have shape (n, k) with n = len(mass) = "
                         f"{mass.shape[0]}, got {evecs.shape}")
    return np.ascontiguousarray((evecs * mass[:, None]).T)
