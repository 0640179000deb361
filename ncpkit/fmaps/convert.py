"""Conversions between point-to-point maps, functional maps and features.

Conventions (``DEVELOPERS.md``): ``p2p_21[i]`` sends vertex ``i`` of shape 2 to a vertex
of shape 1; ``C_12`` is ``(k2, k1)`` with ``C_12 = Phi2^+ Pi_21 Phi1``.

Every nearest-neighbour search here is memory-bounded: a KD-tree in low dimension, and
blocked brute force (``||x||^2 - 2 x.y`` on blocks of rows, one float32 GEMM per block)
above. KD-trees on spectral embeddings (d = 30..100) were measured anywhere from 10x
faster to 6x slower than brute force depending on the map, so brute force, whose cost is
predictable, is the default there. No ``n x n`` matrix is ever formed, so 20k-vertex
shapes work in a few MB of scratch memory.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

__all__ = [
    "nearest_neighbors",
    "fmap_to_p2p",
    "p2p_to_fmap",
    "features_to_p2p",
    "concatenate_features",
    "check_weights",
]

_KDTREE_MAX_DIM = 8
_BLOCK_ELEMENTS = 1 << 18  # 256k distances (2 MB in float64, cache-sized) per block


def nearest_neighbors(X: np.ndarray, Y: np.ndarray, *, method: str = "auto",
                      return_distance: bool = False, n_jobs: int = 1):
    """For each row of ``Y``, the index of its nearest row of ``X`` (Euclidean).

    Parameters
    ----------
    X : ndarray of shape (n_x, d)
        Points searched in.
    Y : ndarray of shape (n_y, d)
        Query points.
    method : {"auto", "kdtree", "brute"}, default="auto"
        ``"kdtree"``: :class:`scipy.spatial.cKDTree` (exact in float64; fast in low
        dimension, erratic above ~20 dimensions: from 10x faster to 6x slower than brute
        force on 100-d spectral embeddings, depending on the map).
        ``"brute"``: blocked matrix products in float32 on centred data (one GEMM per
        block of ``Y`` rows, memory ``O(block * n_x)``); the winner can differ from the
        float64 one only between near-ties (relative distance gap ~1e-6).
        ``"auto"``: KD-tree for ``d <= 8``, brute force above.
    return_distance : bool, default=False
        Also return the distances (float64, recomputed exactly for the winners).
    n_jobs : int, default=1
        Workers of the KD-tree query (``-1``: all cores); BLAS threads for brute force.

    Returns
    -------
    idx : ndarray of shape (n_y,), int64
    dist : ndarray of shape (n_y,), only if ``return_distance``
    """
    X = np.asarray(X)
    Y = np.asarray(Y)
    if X.ndim != 2 or Y.ndim != 2 or X.shape[1] != Y.shape[1]:
        raise ValueError(f"nearest_neighbors: X (n, d) and Y (m, d) must share d, got "
                         f"{X.shape} and {Y.shape}")
    if len(X) == 0:
        raise ValueError("nearest_neighbors: X is empty")
    if method not in ("auto", "kdtree", "brute"):
        raise ValueError(f"method must be 'auto', 'kdtree' or 'brute', got {method!r}")
    if method == "auto":
        method = "kdtree" if X.shape[1] <= _KDTREE_MAX_DIM else "brute"
    if method == "kdtree":
        from scipy.spatial import cKDTree

        dist, idx = cKDTree(np.asarray(X, float)).query(np.asarray(Y, float), k=1,
                                                        workers=n_jobs)
        idx = idx.astype(np.int64)
        return (idx, dist) if return_distance else idx
    # argmin_j ||y - x_j||^2 = argmin_j (-2 y.x_j + ||x_j||^2): append a column so that
    # one GEMM gives the whole expression. Centring first keeps float32 accurate.
    center = X.mean(axis=0, dtype=float)
    Xc = np.asarray(X, float) - center
    Xa = np.empty((X.shape[1] + 1, len(X)), dtype=np.float32)
    Xa[:-1] = -2.0 * Xc.T
    Xa[-1] = np.einsum("ij,ij->i", Xc, Xc)
    block = max(1, _BLOCK_ELEMENTS // len(X))
    idx = np.empty(len(Y), dtype=np.int64)
    Ya = np.empty((min(block, len(Y)), X.shape[1] + 1), dtype=np.float32)
    Ya[:, -1] = 1.0
    for s in range(0, len(Y), block):
        yb = Y[s:s + block]
        nb = len(yb)
        Ya[:nb, :-1] = yb - center
        idx[s:s + nb] = np.argmin(Ya[:nb] @ Xa, axis=1)
    if return_distance:
        dist = np.linalg.norm(np.asarray(Y, float) - np.asarray(X, float)[idx], axis=1)
        return idx, dist
    return idx


def fmap_to_p2p(C_12: np.ndarray, evecs1: np.ndarray, evecs2: np.ndarray, *,
                method: str = "auto", n_jobs: int = 1, descr1: Optional[np.ndarray] = None,
                descr2: Optional[np.ndarray] = None) -> np.ndarray:
    """Point-to-point map ``p2p_21`` from a functional map ``C_12`` (supplement eq. p2p_fmap).

    ``p2p_21[y] = argmin_x || Phi2[y] - (Phi1 C_12^T)[x] ||``: each vertex of shape 2 is
    sent to the vertex of shape 1 whose spectral embedding, pushed through ``C_12``, is
    closest (the adjoint / pull-back formulation used by ZoomOut and pyFM).

    Parameters
    ----------
    C_12 : ndarray of shape (k2, k1)
    evecs1 : ndarray of shape (n1, >= k1)
        Eigenvectors of shape 1 (only the first ``k1`` columns are used).
    evecs2 : ndarray of shape (n2, >= k2)
    method, n_jobs
        See :func:`nearest_neighbors`.
    descr1, descr2 : ndarray of shape (n1, d) and (n2, d), optional
        Per-vertex descriptors appended to the embeddings, already weighted:
        ``argmin_x ||[Phi2[y], descr2[y]] - [(Phi1 C_12^T)[x], descr1[x]]||``.

    Returns
    -------
    p2p_21 : ndarray of shape (n2,), int64, values in ``[0, n1)``
    """
    C = np.asarray(C_12, dtype=float)
    if C.ndim != 2:
        raise ValueError(f"C_12 must be a (k2, k1) matrix, got shape {C.shape}")
    k2, k1 = C.shape
    evecs1, evecs2 = np.asarray(evecs1), np.asarray(evecs2)
    if evecs1.shape[1] < k1 or evecs2.shape[1] < k2:
        raise ValueError(f"C_12 is ({k2}, {k1}) but evecs1 has {evecs1.shape[1]} and evecs2 "
                         f"{evecs2.shape[1]} columns")
    emb1 = evecs1[:, :k1] @ C.T  # (n1, k2)
    emb2 = evecs2[:, :k2]
    if (descr1 is None) != (descr2 is None):
        raise ValueError("give both descr1 and descr2, or neither")
    if descr1 is not None:
        descr1, descr2 = np.asarray(descr1), np.asarray(descr2)
        if (descr1.ndim != 2 or descr2.ndim != 2 or len(descr1) != len(emb1)
                or len(descr2) != len(emb2) or descr1.shape[1] != descr2.shape[1]):
            raise ValueError(f"descr1 {descr1.shape} and descr2 {descr2.shape} must be "
                             f"(n1, d) and (n2, d) with n1={len(emb1)}, n2={len(emb2)}")
        emb1, emb2 = np.hstack([emb1, descr1]), np.hstack([emb2, descr2])
    return nearest_neighbors(emb1, emb2, method=method, n_jobs=n_jobs)


def p2p_to_fmap(p2p_21: np.ndarray, evecs1: np.ndarray, evecs2: np.ndarray,
                mass2: Optional[np.ndarray] = None) -> np.ndarray:
    """Functional map ``C_12 = Phi2^+ Pi_21 Phi1`` of a point-to-point map.

    Parameters
    ----------
    p2p_21 : array-like of int, shape (n2,)
        ``p2p_21[i]`` is the vertex of shape 1 matched to vertex ``i`` of shape 2.
    evecs1 : ndarray of shape (n1, k1)
        Basis of shape 1 (all its columns are used: slice it to choose ``k1``).
    evecs2 : ndarray of shape (n2, k2)
        Basis of shape 2.
    mass2 : ndarray of shape (n2,) or sparse diagonal matrix, optional
        Vertex areas of shape 2: ``Phi2^+ = Phi2^T M2`` (exact for M-orthonormal ``evecs2``).
        Without it, the least-squares solution ``argmin ||Phi2 C - Phi1[p2p_21]||``
        (needed on a vertex subsample, where ``Phi2`` is no longer M-orthonormal).

    Returns
    -------
    C_12 : ndarray of shape (k2, k1)
    """
    p2p = np.asarray(p2p_21)
    evecs1, evecs2 = np.asarray(evecs1), np.asarray(evecs2)
    if p2p.ndim != 1 or len(p2p) != len(evecs2):
        raise ValueError(f"p2p_21 must have one entry per vertex of shape 2 ({len(evecs2)}), "
                         f"got shape {p2p.shape}")
    if not np.issubdtype(p2p.dtype, np.integer):
        raise ValueError("p2p_21 must hold integer vertex indices")
    if len(p2p) and (p2p.min() < 0 or p2p.max() >= len(evecs1)):
        raise ValueError(f"p2p_21 values must lie in [0, {len(evecs1)}), got "
                         f"[{p2p.min()}, {p2p.max()}]")
    pulled = evecs1[p2p]  # Pi_21 Phi1, (n2, k1)
    if mass2 is None:
        return np.linalg.lstsq(evecs2, pulled, rcond=None)[0]
    if hasattr(mass2, "diagonal") and not isinstance(mass2, np.ndarray):
        mass2 = mass2.diagonal()
    m = np.asarray(mass2, dtype=float).ravel()
    if len(m) != len(evecs2):
        raise ValueError(f"mass2 has {len(m)} entries, shape 2 has {len(evecs2)} vertices")
    return evecs2.T @ (m[:, None] * pulled)


def features_to_p2p(feat1, feat2, *, method: str = "auto", n_jobs: int = 1) -> np.ndarray:
    """Nearest neighbours in feature space: ``p2p_21[i] = argmin_j ||feat2[i] - feat1[j]||``.

    Parameters
    ----------
    feat1 : array-like or torch.Tensor of shape (n1, d)
    feat2 : array-like or torch.Tensor of shape (n2, d)
    method, n_jobs
        See :func:`nearest_neighbors` (high-dimensional features use blocked brute force,
        so memory stays ``O(block * n1)``).

    Returns
    -------
    p2p_21 : ndarray of shape (n2,), int64
    """
    f1 = _to_numpy(feat1)
    f2 = _to_numpy(feat2)
    if f1.ndim == 1:
        f1, f2 = f1[:, None], np.asarray(f2).reshape(-1, 1)
    return nearest_neighbors(f1, f2, method=method, n_jobs=n_jobs)


def check_weights(weights: Optional[Sequence[float]], n: int, *, per: str = "model",
                  who: str = "") -> np.ndarray:
    """``n`` positive, finite weights (all 1 when ``weights`` is None), or a ``ValueError``
    naming the parameter (prefixed by ``who``, e.g. the estimator's name).

    Examples
    --------
    >>> check_weights(None, 2), check_weights([1, 3], 2)
    (array([1., 1.]), array([1., 3.]))
    """
    if weights is None:
        return np.ones(n)
    prefix = f"{who}: " if who else ""
    try:
        w = np.asarray(weights, dtype=float).ravel()
    except (TypeError, ValueError):
        w = np.full(0, np.nan)
    if w.shape != (n,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise ValueError(f"{prefix}weights must be {n} positive numbers (one per {per}), "
                         f"got {weights!r}")
    return w


def concatenate_features(feature_sets: Sequence[Sequence[np.ndarray]],
                         weights: Optional[Sequence[float]] = None) -> list[np.ndarray]:
    """Features of several models side by side, each scaled so that none dominates.

    For every shape, the features of model ``m`` are divided by their RMS row norm
    (``sqrt(mean_i ||f_i||^2)``, computed on that shape), multiplied by
    ``sqrt(weights[m])`` and the blocks concatenated. The squared distance between two
    rows of the result is then the weighted sum of the models' squared distances, each in
    units of its own typical norm: nearest neighbours in the result vote with every model.

    Parameters
    ----------
    feature_sets : sequence of sequences of ndarray
        ``feature_sets[m][i]``: the ``(n_i, d_m)`` features of shape ``i`` by model ``m``
        (for instance each model's ``predict(shapes)``). Every model must give the same
        number of shapes, and the same number of rows per shape.
    weights : sequence of float, optional
        One positive weight per model; default all 1.

    Returns
    -------
    list of ndarray
        Per shape, ``(n_i, sum_m d_m)`` float32.

    Examples
    --------
    >>> a = [np.array([[1.0, 0.0], [0.0, 1.0]])]
    >>> b = [np.array([[10.0], [-10.0]])]
    >>> concatenate_features([a, b])[0]
    array([[ 1.,  0.,  1.],
           [ 0.,  1., -1.]], dtype=float32)
    """
    sets = [list(fs) for fs in feature_sets]
    if not sets:
        raise ValueError("concatenate_features needs the features of at least one model")
    n_shapes = len(sets[0])
    if any(len(fs) != n_shapes for fs in sets):
        raise ValueError("every model must give features for the same shapes: got "
                         f"{[len(fs) for fs in sets]} shapes")
    w = check_weights(weights, len(sets))
    out = []
    for i in range(n_shapes):
        blocks = []
        for m, fs in enumerate(sets):
            f = _to_numpy(fs[i])
            f = f[:, None] if f.ndim == 1 else f
            if f.ndim != 2:
                raise ValueError(f"shape {i}: the features of model {m} must be 2-D "
                                 f"(n_vertices, d), got shape {f.shape}")
            if blocks and len(f) != len(blocks[0]):
                raise ValueError(f"shape {i}: the features of model {m} have shape "
                                 f"{f.shape}; model 0 gives {len(blocks[0])} rows")
            rms = float(np.sqrt(np.mean(np.einsum("ij,ij->i", f, f))))
            blocks.append(f * (np.sqrt(w[m]) / rms if rms > 0 else 0.0))
        out.append(np.concatenate(blocks, axis=1).astype(np.float32))
    return out


def _to_numpy(x) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=float)
