"""Mesh decimation and point-cloud subsampling, with maps back to the original.

Networks are trained on ~2k-vertex copies of 5k-20k-vertex shapes; the maps
``to_original`` / ``from_original`` carry per-vertex results between the two.
"""

from __future__ import annotations

import warnings
from typing import Optional, Tuple, Union

import numpy as np
from scipy.spatial import cKDTree

from .._cache import lru
from ..shape import Shape, ShapeError, ShapeWarning

__all__ = ["simplify", "farthest_point_sampling", "subsample_shape"]


def farthest_point_sampling(points: np.ndarray, n_samples: int, *,
                            random_state: Union[None, int, np.random.Generator] = None
                            ) -> np.ndarray:
    """Indices of ``n_samples`` points chosen by farthest point sampling.

    The first point is drawn with ``random_state``; each next one is the point farthest
    (Euclidean) from those chosen so far. ``O(n_samples * n)`` time, ``O(n)`` memory.
    """
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    n_samples = int(n_samples)
    if not 1 <= n_samples <= n:
        raise ValueError(f"n_samples must be in [1, {n}], got {n_samples}")
    rng = np.random.default_rng(random_state)
    chosen = np.empty(n_samples, dtype=np.int64)
    chosen[0] = rng.integers(n)
    dist = np.sum((points - points[chosen[0]]) ** 2, axis=1)
    for i in range(1, n_samples):  # loop over samples; each step is vectorised over points
        chosen[i] = int(np.argmax(dist))
        np.minimum(dist, np.sum((points - points[chosen[i]]) ** 2, axis=1), out=dist)
    return chosen


_SUBSAMPLES = lru("subsamples", max_items=256)


def subsample_shape(shape: Shape, n_samples: int, random_state: Union[None, int] = 0
                    ) -> np.ndarray:
    """Sorted farthest-point sample indices of a shape's vertices (all when ``n_samples``
    reaches the vertex count).

    With an int ``random_state`` the result is cached by the shape's content (256 most
    recent), so every pair of a collection reuses its shapes' samples: re-sampling was
    about 1 s of a 5 s subsampled ZoomOut at 5k vertices. The returned array is read-only.
    """
    n_samples = int(n_samples)
    if n_samples < 1:
        raise ValueError(f"n_samples must be >= 1, got {n_samples}")
    def compute() -> np.ndarray:
        if n_samples >= shape.n_vertices:
            idx = np.arange(shape.n_vertices)
        else:
            idx = np.sort(farthest_point_sampling(shape.vertices, n_samples,
                                                  random_state=random_state))
        idx.setflags(write=False)
        return idx

    if not isinstance(random_state, (int, np.integer)):
        return compute()
    return _SUBSAMPLES.get_or_compute((shape.content_hash(), n_samples, int(random_state)),
                                      compute)


def _decimate(v: np.ndarray, f: np.ndarray, target_faces: int):
    try:
        import fast_simplification
    except ImportError:
        fast_simplification = None
    if fast_simplification is not None:
        # copies: the extension rejects read-only arrays
        return fast_simplification.simplify(np.array(v, dtype=np.float64, order="C"),
                                            np.array(f, dtype=np.int32, order="C"),
                                            target_count=target_faces)
    import trimesh  # older trimesh versions decimate without fast_simplification

    try:
        m = trimesh.Trimesh(v, f, process=False).simplify_quadric_decimation(
            face_count=target_faces)
    except ImportError:
        raise ImportError("simplify() of a mesh needs the fast-simplification package: "
                          "pip install fast-simplification") from None
    return np.asarray(m.vertices), np.asarray(m.faces)


def _clean(v: np.ndarray, f: np.ndarray):
    """Drop degenerate and duplicate faces, then unreferenced vertices."""
    f = np.asarray(f, dtype=np.int64)
    rep = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    area2 = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    scale = max(np.ptp(v, axis=0).max(), np.finfo(float).tiny) ** 2
    f = f[~rep & (area2 > 1e-12 * scale)]
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    f = f[np.sort(first)]
    used = np.zeros(len(v), dtype=bool)
    used[f.ravel()] = True
    new_index = np.cumsum(used) - 1
    return v[used], new_index[f]


def simplify(
    shape: Shape,
    n_vertices: int,
    *,
    random_state: Union[None, int, np.random.Generator] = None,
    return_from_original: bool = False,
) -> Union[Tuple[Shape, np.ndarray], Tuple[Shape, np.ndarray, np.ndarray]]:
    """A coarser copy of a shape, with nearest-vertex maps to and from the original.

    Meshes are decimated with quadric edge collapses (``fast-simplification``, or
    trimesh's ``simplify_quadric_decimation``), aiming at ``n_vertices`` vertices (the
    result is within a few percent: decimation counts faces); degenerate and duplicate
    faces and unreferenced vertices are removed afterwards. Point clouds are subsampled
    by farthest point sampling (exactly ``n_vertices`` points).

    Parameters
    ----------
    shape : Shape
    n_vertices : int
        Target number of vertices; a shape already that small is returned as a copy
        with identity maps.
    random_state : int or Generator, optional
        Seed of the first farthest-point sample (point clouds; decimation is
        deterministic).
    return_from_original : bool, default=False
        Also return ``from_original``.

    Returns
    -------
    small : Shape
        Same name and normalisation; its ``correspondence`` (if the original had one)
        is ``from_original[shape.correspondence]``.
    to_original : ndarray of shape (small.n_vertices,), int64
        ``to_original[i]`` is the vertex of ``shape`` nearest to vertex ``i`` of
        ``small`` (a map in the ``p2p`` sense from ``small`` to ``shape``).
    from_original : ndarray of shape (shape.n_vertices,), int64
        Only with ``return_from_original``: the vertex of ``small`` nearest to each
        original vertex (KD-tree), e.g. to upsample per-vertex results.
    """
    if not isinstance(shape, Shape):
        raise TypeError(f"simplify expects a Shape, got {type(shape).__name__}")
    n_target = int(n_vertices)
    if n_target < 4:
        raise ValueError(f"shape {shape.name!r}: n_vertices must be >= 4, got {n_vertices}")
    n = shape.n_vertices
    v = shape.vertices
    if n_target >= n:
        small = shape.copy()
        ident = np.arange(n, dtype=np.int64)
        return (small, ident, ident.copy()) if return_from_original else (small, ident)
    if shape.is_mesh:
        ratio = shape.n_faces / n
        target_faces = max(4, int(round(n_target * ratio)))
        best = None
        for _ in range(4):  # a few corrections of the face budget towards n_target
            sv, sf = _decimate(v, shape.faces, min(target_faces, shape.n_faces))
            sv, sf = _clean(np.asarray(sv, dtype=np.float64), sf)
            if best is None or abs(len(sv) - n_target) < abs(len(best[0]) - n_target):
                best = (sv, sf)
            if abs(len(sv) - n_target) <= 0.02 * n_target or len(sv) == 0:
                break
            target_faces = max(4, int(round(target_faces * n_target / max(len(sv), 1))))
        sv, sf = best
        if len(sf) == 0:
            raise ShapeError(f"shape {shape.name!r}: decimation to {n_target} vertices "
                             "left no valid faces")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ShapeWarning)  # reported below, with context
            small = Shape(sv, sf, name=shape.name, unreferenced="drop")
        if small.n_components > shape.n_components:
            warnings.warn(f"shape {shape.name!r}: decimation to {small.n_vertices} vertices "
                          f"split it into {small.n_components} components", ShapeWarning,
                          stacklevel=2)
        to_original = cKDTree(v).query(small.vertices)[1].astype(np.int64)
    else:
        idx = farthest_point_sampling(v, n_target, random_state=random_state)
        idx.sort()
        small = Shape(v[idx], None, name=shape.name)
        to_original = idx
    from_original = cKDTree(small.vertices).query(v)[1].astype(np.int64)
    if shape.correspondence is not None:
        small = Shape(small.vertices, small.faces, name=small.name,
                      correspondence=from_original[shape.correspondence], validate=False)
    small.normalization = shape.normalization
    if return_from_original:
        return small, to_original, from_original
    return small, to_original
