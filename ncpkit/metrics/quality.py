"""Quality of point-to-point maps without ground truth: smoothness, coverage,
bijectivity and cycle error.

Convention (``DEVELOPERS.md``): ``p2p_st`` has length ``n_s`` with values in ``[0, n_t)``.
:func:`cycle_error` reports x100 on unit-area units, like the geodesic errors.
"""

from __future__ import annotations

from typing import Any, Union

import numpy as np

from ..geometry.laplacian import laplacian_and_mass
from ..shape import Shape
from ._common import _check_index_array, _check_map, _check_shape, _distances, _sqrt_area

__all__ = ["map_smoothness", "coverage", "bijectivity", "cycle_error"]


def map_smoothness(p2p_st: Any, shape_s: Shape, shape_t: Shape) -> float:
    """Dirichlet energy of the map (supplement, E_smoothness).

    The target coordinates pulled back to the source, ``psi = X_t[p2p_st]``, have energy
    ``trace(psi^T W_s psi)`` with ``W_s`` the cotangent stiffness of ``shape_s``. For the
    identity map of a mesh onto itself this is twice its area; jumpy maps score higher.
    Compare maps on normalised (unit-area) shapes: the value scales with ``area_t``.

    Returns
    -------
    float
    """
    _check_shape(shape_s, "shape_s")
    _check_shape(shape_t, "shape_t")
    p2p = _check_map(p2p_st, shape_s, shape_t)
    W, _ = laplacian_and_mass(shape_s)
    psi = shape_t.vertices[p2p]
    return float(np.einsum("ij,ij->", psi, W @ psi))


def coverage(p2p_st: Any, n_t: Union[int, Shape]) -> float:
    """Fraction of the target's vertices hit by the map.

    Parameters
    ----------
    p2p_st : array-like of int
    n_t : int or Shape
        Number of target vertices (or the target shape).
    """
    n = n_t.n_vertices if isinstance(n_t, Shape) else int(n_t)
    if n < 1:
        raise ValueError(f"n_t must be >= 1, got {n}")
    p2p = _check_index_array(p2p_st, n, "p2p_st", "target")
    hit = np.zeros(n, dtype=bool)
    hit[p2p] = True
    return float(hit.mean())


def bijectivity(p2p_st: Any, p2p_ts: Any) -> float:
    """Fraction of source vertices sent back to themselves by ``p2p_ts o p2p_st``.

    Parameters
    ----------
    p2p_st : array-like of int, shape (n_s,)
        Map from s to t.
    p2p_ts : array-like of int, shape (n_t,)
        Map from t to s.
    """
    a = np.asarray(p2p_ts)
    if a.ndim != 1 or a.size == 0:
        raise ValueError(f"p2p_ts must be a non-empty 1-D map, got shape {a.shape}")
    n_s = len(np.asarray(p2p_st))
    fwd = _check_index_array(p2p_st, len(a), "p2p_st", "t")
    back = _check_index_array(a, n_s, "p2p_ts", "s")
    return float(np.mean(back[fwd] == np.arange(n_s)))


def cycle_error(p2p_st: Any, p2p_ts: Any, shape_s: Shape, *, metric: str = "euclidean",
                solver: Any = None) -> float:
    """Mean distance between each source vertex and its round trip ``s -> t -> s``.

    An unsupervised quality measure (no ground truth): 0 for a bijection and its inverse.

    Parameters
    ----------
    p2p_st : array-like of int, shape (n_s,)
    p2p_ts : array-like of int, shape (n_t,)
    shape_s : Shape
    metric : {"euclidean", "geodesic"}, default="euclidean"
        Geodesic needs one distance solve per distinct round-trip end point.
    solver : GeodesicSolver of ``shape_s`` or GeodesicCache, optional

    Returns
    -------
    float
        Mean distance / ``sqrt(area_s)`` x100 (the unit of :func:`mean_geodesic_error`).
    """
    _check_shape(shape_s, "shape_s")
    a = np.asarray(p2p_ts)
    if a.ndim != 1 or a.size == 0:
        raise ValueError(f"p2p_ts must be a non-empty 1-D map, got shape {a.shape}")
    fwd = np.asarray(p2p_st)
    if fwd.ndim != 1 or len(fwd) != shape_s.n_vertices:
        raise ValueError(f"p2p_st must have one entry per vertex of shape {shape_s.name!r} "
                         f"({shape_s.n_vertices}), got shape {fwd.shape}")
    fwd = _check_index_array(fwd, len(a), "p2p_st", "t")
    back = _check_index_array(a, shape_s.n_vertices, "p2p_ts", shape_s.name)
    end = back[fwd]
    start = np.arange(shape_s.n_vertices)
    if metric == "euclidean":
        d = np.linalg.norm(shape_s.vertices[end] - shape_s.vertices[start], axis=1)
    elif metric == "geodesic":
        moved = end != start
        d = np.zeros(len(start))
        if moved.any():
            d[moved] = _distances(shape_s, end[moved], start[moved], solver, "heat")
    else:
        raise ValueError(f"metric must be 'euclidean' or 'geodesic', got {metric!r}")
    return float(100.0 * d.mean() / _sqrt_area(shape_s))
