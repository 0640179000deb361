"""Vertex normals, tangent frames and per-vertex gradient operators.

The gradient operators follow DiffusionNet (Sharp et al., "DiffusionNet:
Discretization Agnostic Learning on Surfaces", ACM TOG 2022): at every vertex ``i`` the
gradient of a scalar function ``f`` is the least-squares 2D vector ``g_i`` in the
vertex's tangent frame that best explains the differences ``f_j - f_i`` along the
edges ``(i, j)`` projected onto the tangent plane. Neighbourhoods are the 1-ring edges
for meshes and the ``n_neighbors`` nearest neighbours for point clouds.

Everything is vectorised over edges (no Python loop over vertices): the 2x2 normal
equations of all vertices are accumulated with ``np.bincount`` and inverted in closed
form.
"""

from __future__ import annotations

from typing import Optional, Tuple

import numpy as np
import scipy.sparse as sp

from ..shape import Shape, ShapeError

__all__ = ["vertex_normals", "tangent_frames", "gradient_operators"]


def _knn(points: np.ndarray, k: int) -> np.ndarray:
    """Indices ``(n, k)`` of the ``k`` nearest other points of each point."""
    from scipy.spatial import cKDTree

    k = min(int(k), len(points) - 1)
    _, idx = cKDTree(points).query(points, k=k + 1)
    return np.asarray(idx[:, 1:], dtype=np.int64)


def vertex_normals(shape: Shape, *, n_neighbors: int = 30) -> np.ndarray:
    """Unit vertex normals ``(n, 3)``.

    Meshes: area-weighted average of the incident face normals. Point clouds: the
    direction of least variance of the ``n_neighbors`` nearest neighbours (PCA),
    oriented away from the centroid so that the result is deterministic. Vertices
    whose mesh normal vanishes (e.g. isolated vertices) fall back to PCA.
    """
    v = shape.vertices
    n = shape.n_vertices
    normals = np.zeros((n, 3))
    if shape.is_mesh:
        f = shape.faces
        fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # |fn| = 2 area
        for c in range(3):
            normals[:, c] = np.bincount(f.ravel(), weights=np.repeat(fn[:, c], 3),
                                        minlength=n)
        norm = np.linalg.norm(normals, axis=1)
        bad = norm <= 1e-12 * max(norm.max(), np.finfo(float).tiny)
    else:
        bad = np.ones(n, dtype=bool)
    if bad.any():
        if n < 4:
            raise ShapeError(f"shape {shape.name!r}: normals need at least 4 points")
        nbr = _knn(v, n_neighbors)[bad]
        rel = v[nbr] - v[bad][:, None, :]
        rel = rel - rel.mean(axis=1, keepdims=True)
        cov = np.einsum("nki,nkj->nij", rel, rel)
        _, vecs = np.linalg.eigh(cov)  # ascending: column 0 is the least variance
        pca = vecs[:, :, 0]
        outward = v[bad] - v.mean(axis=0)
        flip = np.einsum("ni,ni->n", pca, outward) < 0
        pca[flip] *= -1
        normals[bad] = pca
        norm = np.linalg.norm(normals, axis=1)
    return normals / norm[:, None]


def tangent_frames(shape: Shape, normals: Optional[np.ndarray] = None, *,
                   n_neighbors: int = 30) -> np.ndarray:
    """Orthonormal tangent frames ``(n, 3, 3)`` at every vertex.

    Parameters
    ----------
    shape : Shape
        A mesh or point cloud.
    normals : ndarray of shape (n, 3), optional
        Vertex normals (normalised here); default :func:`vertex_normals`.
    n_neighbors : int, default=30
        Neighbourhood of the PCA normals of point clouds.

    Returns
    -------
    frames : ndarray of shape (n, 3, 3)
        ``frames[:, 0]`` is the tangent basis x, ``frames[:, 1]`` the basis y and
        ``frames[:, 2]`` the unit normal; ``(x, y, normal)`` is right-handed. The basis x
        is the projection of the world x axis onto the tangent plane (the world y axis
        where the normal is nearly parallel to x).
    """
    n = shape.n_vertices
    if normals is None:
        normals = vertex_normals(shape, n_neighbors=n_neighbors)
    normals = np.asarray(normals, dtype=np.float64)
    if normals.shape != (n, 3):
        raise ShapeError(f"shape {shape.name!r}: normals must have shape ({n}, 3), got "
                         f"{normals.shape}")
    nn = np.linalg.norm(normals, axis=1)
    if not np.all(np.isfinite(nn)) or np.any(nn <= 0):
        raise ShapeError(f"shape {shape.name!r}: normals must be finite and non-zero")
    normals = normals / nn[:, None]
    cand = np.zeros((n, 3))
    use_y = np.abs(normals[:, 0]) > 0.9
    cand[~use_y, 0] = 1.0
    cand[use_y, 1] = 1.0
    bx = cand - np.einsum("ni,ni->n", cand, normals)[:, None] * normals
    bx /= np.linalg.norm(bx, axis=1)[:, None]
    by = np.cross(normals, bx)
    return np.stack([bx, by, normals], axis=1)


def _neighbour_edges(shape: Shape, n_neighbors: int) -> Tuple[np.ndarray, np.ndarray]:
    """Directed edges ``(i, j)``: both directions of mesh edges, or kNN for clouds."""
    if shape.is_mesh:
        e = shape.edges
        src = np.concatenate([e[:, 0], e[:, 1]])
        dst = np.concatenate([e[:, 1], e[:, 0]])
        return src, dst
    nbr = _knn(shape.vertices, n_neighbors)
    src = np.repeat(np.arange(shape.n_vertices, dtype=np.int64), nbr.shape[1])
    return src, nbr.ravel()


def gradient_operators(
    shape: Shape,
    frames: Optional[np.ndarray] = None,
    *,
    n_neighbors: int = 30,
    regularization: float = 1e-5,
) -> Tuple[sp.csr_matrix, sp.csr_matrix]:
    """Sparse gradient operators in each vertex's tangent frame.

    Parameters
    ----------
    shape : Shape
        A mesh (1-ring neighbourhoods) or a point cloud (kNN neighbourhoods).
    frames : ndarray of shape (n, 3, 3), optional
        Tangent frames as returned by :func:`tangent_frames` (default: computed).
    n_neighbors : int, default=30
        Neighbourhood size for point clouds (ignored for meshes).
    regularization : float, default=1e-5
        Tikhonov term added to each vertex's 2x2 normal matrix, relative to its trace
        (keeps nearly collinear neighbourhoods well posed).

    Returns
    -------
    grad_x, grad_y : scipy.sparse.csr_matrix of shape (n, n)
        ``(grad_x @ f)[i]`` and ``(grad_y @ f)[i]`` are the components of the gradient
        of the per-vertex function ``f`` along ``frames[i, 0]`` and ``frames[i, 1]``.
        Rows sum to zero (constants have no gradient); a linear function is
        differentiated exactly on a plane.
    """
    n = shape.n_vertices
    if frames is None:
        frames = tangent_frames(shape, n_neighbors=n_neighbors)
    frames = np.asarray(frames, dtype=np.float64)
    if frames.shape != (n, 3, 3):
        raise ShapeError(f"shape {shape.name!r}: frames must have shape ({n}, 3, 3), got "
                         f"{frames.shape}")
    v = shape.vertices
    src, dst = _neighbour_edges(shape, n_neighbors)
    vec = v[dst] - v[src]
    # Edge vectors in the tangent frame of their source vertex (projection implicit).
    ax = np.einsum("ei,ei->e", vec, frames[src, 0])
    ay = np.einsum("ei,ei->e", vec, frames[src, 1])
    # Per-vertex normal equations A^T A = [[sxx, sxy], [sxy, syy]].
    sxx = np.bincount(src, weights=ax * ax, minlength=n)
    sxy = np.bincount(src, weights=ax * ay, minlength=n)
    syy = np.bincount(src, weights=ay * ay, minlength=n)
    reg = regularization * 0.5 * (sxx + syy) + np.finfo(float).tiny
    sxx = sxx + reg
    syy = syy + reg
    det = sxx * syy - sxy * sxy
    if np.any(det <= 0) or not np.all(np.isfinite(det)):
        bad = np.flatnonzero(~(det > 0))
        raise ShapeError(f"shape {shape.name!r}: {len(bad)} vertices have no usable "
                         f"neighbourhood for the gradient (first: {bad[:5].tolist()})")
    inv_det = 1.0 / det
    # Row of (A^T A)^-1 A^T for this edge: least-squares weight of f_j - f_i.
    cx = (syy[src] * ax - sxy[src] * ay) * inv_det[src]
    cy = (sxx[src] * ay - sxy[src] * ax) * inv_det[src]
    rows = np.concatenate([src, src])
    cols = np.concatenate([dst, src])
    gx = sp.csr_matrix((np.concatenate([cx, -cx]), (rows, cols)), shape=(n, n))
    gy = sp.csr_matrix((np.concatenate([cy, -cy]), (rows, cols)), shape=(n, n))
    gx.sum_duplicates()
    gy.sum_duplicates()
    return gx, gy
