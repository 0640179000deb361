"""The robust-laplacian stiffness and mass of a shape and their in-process memo.

This module sits below both :mod:`ncpkit.shape` and :mod:`ncpkit.geometry`: a
:class:`~ncpkit.Shape` needs the point-cloud mass for its ``area`` and ``normalized``,
and :func:`ncpkit.geometry.laplacian_and_mass` (the public entry point) needs the same
arrays. It takes any object with the geometry of a shape (``vertices``, ``faces``,
``is_mesh``, ``n_vertices``, ``name``, ``content_hash()``), so it imports neither.
"""

from __future__ import annotations

from typing import Any, Tuple

import numpy as np
import scipy.sparse as sp

from ._cache import clear_cache, lru
from ._errors import ShapeError

__all__ = ["cached_laplacian_and_mass", "clear_laplacian_cache"]

_CACHE_NAME = "laplacian"
_LAPLACIAN_CACHE = lru(_CACHE_NAME, max_items=16)  # key -> (L, mass)


def cached_laplacian_and_mass(shape: Any, mollify_factor: float = 1e-5,
                              n_neighbors: int = 30) -> Tuple[sp.csr_matrix, np.ndarray]:
    """Stiffness and lumped mass of a mesh or point cloud, memoised by content.

    The parameters are those of :func:`ncpkit.geometry.laplacian_and_mass`, which checks
    the shape's type and returns copies; the arrays returned here are the cached ones and
    must not be modified.
    """
    if mollify_factor < 0:
        raise ValueError(f"mollify_factor must be >= 0, got {mollify_factor}")
    if shape.is_mesh:
        key = (shape.content_hash(), "mesh", float(mollify_factor))
    else:
        n_neighbors = int(n_neighbors)
        if n_neighbors < 3:
            raise ValueError(f"n_neighbors must be >= 3, got {n_neighbors}")
        if shape.n_vertices <= n_neighbors:
            raise ShapeError(
                f"shape {shape.name!r}: point cloud has {shape.n_vertices} points, the "
                f"point-cloud Laplacian needs more than n_neighbors={n_neighbors}")
        key = (shape.content_hash(), "cloud", float(mollify_factor), n_neighbors)
    return _LAPLACIAN_CACHE.get_or_compute(
        key, lambda: _compute_laplacian(shape, mollify_factor, n_neighbors))


def _compute_laplacian(shape: Any, mollify_factor: float, n_neighbors: int):
    import robust_laplacian

    v = np.ascontiguousarray(shape.vertices, dtype=np.float64)
    try:
        if shape.is_mesh:
            L, M = robust_laplacian.mesh_laplacian(
                v, np.ascontiguousarray(shape.faces, dtype=np.int64),
                mollify_factor=mollify_factor)
        else:
            L, M = robust_laplacian.point_cloud_laplacian(
                v, mollify_factor=mollify_factor, n_neighbors=n_neighbors)
    except Exception as exc:  # the C++ extension raises RuntimeError on bad input
        raise ShapeError(f"shape {shape.name!r}: robust_laplacian failed on its "
                         f"vertices/faces: {type(exc).__name__}: {exc}") from None
    L = sp.csr_matrix(L, dtype=np.float64)
    L.sum_duplicates()
    L.sort_indices()
    mass = np.asarray(M.diagonal(), dtype=np.float64).copy()
    return L, mass


def clear_laplacian_cache() -> None:
    """Empty the in-process Laplacian memo (the operator cache is left alone)."""
    clear_cache(_CACHE_NAME)
