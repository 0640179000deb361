"""Spectral point descriptors: Heat Kernel Signature and Wave Kernel Signature.

Both are built from the eigenpairs of ``L phi = lambda M phi`` (see
:func:`ncpkit.geometry.eigendecomposition`). The zero eigenvalue(s) (constant functions
on each connected component) carry no geometric information and are skipped: an
eigenvalue counts as zero when it is at most ``1e-8 * max(evals)``.

Sampling
--------
* HKS (Sun, Ovsjanikov & Guibas 2009): ``hks(x, t) = sum_i exp(-lambda_i t) phi_i(x)^2``
  at ``n_times`` times log-spaced in ``[4 ln 10 / lambda_max, 4 ln 10 / lambda_1]``
  (``lambda_1`` the smallest non-zero eigenvalue): at the shortest time the highest
  frequency used has decayed by ``1e-4``, at the longest time so has the first.
* WKS (Aubry, Schlickewei & Cremers 2011): ``wks(x, e) = sum_i exp(-(e - log
  lambda_i)^2 / (2 sigma^2)) phi_i(x)^2`` at ``n_energies`` log-energies ``e`` evenly
  spaced in ``[log lambda_1, log lambda_max]`` with ``sigma = sigma_factor * delta``,
  ``delta = (log lambda_max - log lambda_1) / n_energies``.

With ``scaled=True`` each column is divided by its filter's total weight
(``sum_i exp(-lambda_i t)`` resp. ``sum_i exp(-(e - log lambda_i)^2 / 2 sigma^2)``), as
in pyFM, so that columns have comparable ranges.
"""

from __future__ import annotations

from typing import Optional, Tuple

import numpy as np

__all__ = ["hks", "wks", "hks_times", "wks_energies", "shape_dna"]


def _nonzero_mask(evals: np.ndarray) -> np.ndarray:
    """Which of the (finite, float64, 1-d) ``evals`` count as non-zero."""
    if not np.all(np.isfinite(evals)):
        raise ValueError("evals must be finite")
    if evals.size == 0 or evals.max() <= 0:
        raise ValueError("need at least one positive eigenvalue")
    keep = evals > 1e-8 * evals.max()
    if keep.sum() < 1:
        raise ValueError("need at least one non-zero eigenvalue")
    return keep


def _nonzero_spectrum(evals, evecs) -> Tuple[np.ndarray, np.ndarray]:
    evals = np.asarray(evals, dtype=np.float64).ravel()
    evecs = np.asarray(evecs, dtype=np.float64)
    if evecs.ndim != 2 or evecs.shape[1] != evals.shape[0]:
        raise ValueError(f"evecs must have shape (n, {evals.shape[0]}) to match evals, "
                         f"got {evecs.shape}")
    keep = _nonzero_mask(evals)
    return evals[keep], evecs[:, keep]


def hks_times(evals: np.ndarray, n_times: int = 100) -> np.ndarray:
    """The default HKS times: log-spaced in ``[4 ln10 / lambda_max, 4 ln10 / lambda_1]``."""
    ev, _ = _nonzero_spectrum(evals, np.zeros((1, len(np.ravel(evals)))))
    if int(n_times) < 1:
        raise ValueError(f"n_times must be >= 1, got {n_times}")
    c = 4.0 * np.log(10.0)
    return np.geomspace(c / ev.max(), c / ev.min(), int(n_times))


def hks(
    evals: np.ndarray,
    evecs: np.ndarray,
    n_times: int = 100,
    times: Optional[np.ndarray] = None,
    scaled: bool = True,
) -> np.ndarray:
    """Heat Kernel Signature.

    Parameters
    ----------
    evals : ndarray of shape (k,)
        Eigenvalues (ascending or not); zero ones are skipped.
    evecs : ndarray of shape (n, k)
        ``M``-orthonormal eigenvectors.
    n_times : int, default=100
        Number of times when ``times`` is not given (see :func:`hks_times`).
    times : ndarray of shape (n_times,), optional
        Explicit diffusion times (positive).
    scaled : bool, default=True
        Divide each column by ``sum_i exp(-lambda_i t)``.

    Returns
    -------
    ndarray of shape (n, n_times)
    """
    ev, phi = _nonzero_spectrum(evals, evecs)
    if times is None:
        t = hks_times(evals, n_times)
    else:
        t = np.asarray(times, dtype=np.float64).ravel()
        if t.size == 0 or np.any(~np.isfinite(t)) or np.any(t <= 0):
            raise ValueError("times must be a non-empty array of positive numbers")
    coefs = np.exp(-np.outer(t, ev))  # (T, k)
    out = (phi * phi) @ coefs.T  # (n, T)
    if scaled:
        out /= coefs.sum(axis=1)[None, :]
    return out


def wks_energies(evals: np.ndarray, n_energies: int = 100,
                 sigma_factor: float = 7.0) -> Tuple[np.ndarray, float]:
    """The WKS log-energies and bandwidth ``sigma`` (see module docstring)."""
    ev, _ = _nonzero_spectrum(evals, np.zeros((1, len(np.ravel(evals)))))
    n_energies = int(n_energies)
    if n_energies < 1:
        raise ValueError(f"n_energies must be >= 1, got {n_energies}")
    if sigma_factor <= 0:
        raise ValueError(f"sigma_factor must be > 0, got {sigma_factor}")
    e_min, e_max = np.log(ev.min()), np.log(ev.max())
    span = e_max - e_min
    if span <= 0:  # a single distinct eigenvalue: any positive width will do
        span = 1.0
    sigma = sigma_factor * span / n_energies
    return np.linspace(e_min, e_max, n_energies), float(sigma)


def wks(
    evals: np.ndarray,
    evecs: np.ndarray,
    n_energies: int = 100,
    sigma_factor: float = 7.0,
    scaled: bool = True,
) -> np.ndarray:
    """Wave Kernel Signature.

    Parameters
    ----------
    evals : ndarray of shape (k,)
        Eigenvalues; zero ones are skipped.
    evecs : ndarray of shape (n, k)
        ``M``-orthonormal eigenvectors.
    n_energies : int, default=100
        Number of log-energies, evenly spaced in ``[log lambda_1, log lambda_max]``.
    sigma_factor : float, default=7
        Bandwidth in units of the energy spacing.
    scaled : bool, default=True
        Divide each column by its filter's total weight.

    Returns
    -------
    ndarray of shape (n, n_energies)
    """
    ev, phi = _nonzero_spectrum(evals, evecs)
    energies, sigma = wks_energies(evals, n_energies, sigma_factor)
    coefs = np.exp(-((energies[:, None] - np.log(ev)[None, :]) ** 2) / (2 * sigma ** 2))
    out = (phi * phi) @ coefs.T
    if scaled:
        out /= coefs.sum(axis=1)[None, :]
    return out


def shape_dna(evals: np.ndarray, n_eigenvalues: int = 30, area: float = 1.0) -> np.ndarray:
    """A shape's global spectral signature: the logs of its first non-zero eigenvalues.

    ShapeDNA (Reuter, Wolter & Peinecke 2006): the Laplace-Beltrami spectrum is an
    isometry invariant, and ``lambda_i * area`` a scale invariant. Its logs separate
    kinds of shapes (humans from quadrupeds) whatever their pose, which is what
    :class:`ncpkit.estimators.ClusterwiseMatcher` clusters by.

    Parameters
    ----------
    evals : ndarray of shape (k,)
        Eigenvalues of ``L phi = lambda M phi``, ascending (zero ones are skipped).
    n_eigenvalues : int, default=30
        How many non-zero eigenvalues to keep.
    area : float, default=1.0
        The shape's area: eigenvalues scale as ``1 / area``.

    Returns
    -------
    ndarray of shape (n_eigenvalues,)
        ``log(lambda_i * area)``, ``i = 1 .. n_eigenvalues``.

    Examples
    --------
    >>> ev = np.array([0.0, 2.0, 5.0, 9.0])
    >>> np.round(shape_dna(ev, n_eigenvalues=2, area=2.0), 3)
    array([1.386, 2.303])
    """
    if n_eigenvalues < 1:
        raise ValueError(f"n_eigenvalues must be >= 1, got {n_eigenvalues}")
    if not area > 0:
        raise ValueError(f"area must be positive, got {area}")
    ev = np.asarray(evals, dtype=np.float64).ravel()
    ev = ev[_nonzero_mask(ev)]
    if ev.size < n_eigenvalues:
        raise ValueError(f"shape_dna needs {n_eigenvalues} non-zero eigenvalues, got "
                         f"{ev.size}")
    return np.log(ev[:n_eigenvalues] * float(area))
