"""Helpers shared by the metric modules: argument checks, geodesic distances through a
solver or a cache, and the process-wide default caches (owned by :mod:`ncpkit._cache`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from .._cache import held
from ..geometry.geodesics import GeodesicCache, GeodesicSolver, paired_distances
from ..shape import Shape, ShapeError
from ..validation import check_indices, check_p2p

DEFAULT_THRESHOLDS = np.linspace(0.0, 0.25, 101)


def _check_shape(shape: Any, what: str) -> Shape:
    if not isinstance(shape, Shape):
        raise TypeError(f"{what} must be a Shape, got {type(shape).__name__}")
    return shape


def _check_map(p2p: Any, shape_s: Shape, shape_t: Shape) -> np.ndarray:
    return check_p2p(p2p, shape_s.n_vertices, shape_t.n_vertices,
                     name=f"map from shape {shape_s.name!r} to shape {shape_t.name!r}")


def _check_index_array(idx: Any, n: int, what: str, shape_name: str) -> np.ndarray:
    return check_indices(idx, n, name=what, shape_name=shape_name)


def _default_cache(method: str) -> GeodesicCache:
    """The process-wide :class:`GeodesicCache` of ``method`` (emptied by
    :func:`ncpkit.clear_caches`)."""
    return held(f"geodesics:{method}", lambda: GeodesicCache(method))


def _distances(shape: Shape, sources: np.ndarray, targets: np.ndarray, solver: Any,
               method: str) -> np.ndarray:
    """``d(sources[k], targets[k])`` with a GeodesicCache, a GeodesicSolver, or a new one."""
    if isinstance(solver, GeodesicCache):
        return solver.pairwise(shape, sources, targets)
    if solver is None:
        solver = GeodesicSolver(shape, method=method)
    elif getattr(solver, "n_vertices", shape.n_vertices) != shape.n_vertices:
        raise ValueError(f"solver is for a shape with {solver.n_vertices} vertices, but "
                         f"shape {shape.name!r} has {shape.n_vertices}")
    # Solve from ``sources`` (the ground-truth side) rather than letting the solver pick
    # the smaller side: heat distances are not exactly symmetric, and this way results
    # do not depend on whether a cache is used.
    return paired_distances(sources, targets, solver.rows,
                            int(getattr(solver, "chunk_size", 256)))


def _sqrt_area(shape: Shape) -> float:
    a = shape.area
    if not np.isfinite(a) or a <= 0:
        raise ShapeError(f"shape {shape.name!r}: area is {a}; cannot normalise errors")
    return float(np.sqrt(a))
