"""Errors of point-to-point maps against the ground truth: geodesic errors (on meshes, and
for clouds drawn from meshes on their source meshes), Princeton curves and their AUC,
keypoint errors and PCK, label-transfer IoU, per-pair and mean errors of a collection's
maps.

Convention (``DEVELOPERS.md``): a map from shape ``s`` to shape ``t`` is ``p2p_st``, an
int array of length ``n_s`` with values in ``[0, n_t)``. Ground truth comes from
``Shape.correspondence`` (template rows): template point ``k`` sits at vertex
``shape_s.correspondence[k]`` of ``s`` and ``shape_t.correspondence[k]`` of ``t``.

Units: :func:`geodesic_errors` returns per-point errors divided by ``sqrt(area_t)``
(unit-area units, *not* x100), the unit of :func:`princeton_curve` thresholds.
:func:`mean_geodesic_error` and :func:`evaluate_maps` report x100, the unit of the
paper's tables.
"""

from __future__ import annotations

from typing import Any, Iterable, Optional, Sequence

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.geodesics import GeodesicCache
from ..shape import Shape
from ..validation import check_pairs
from ._common import (DEFAULT_THRESHOLDS, _check_index_array, _check_map, _check_shape,
                      _default_cache, _distances, _sqrt_area)

__all__ = [
    "ground_truth_pairs",
    "ground_truth_map",
    "geodesic_errors",
    "mean_geodesic_error",
    "geodesic_errors_from_gt",
    "cloud_geodesic_errors",
    "point_errors",
    "princeton_curve",
    "princeton_auc",
    "keypoint_errors",
    "pck",
    "label_transfer_iou",
    "mean_iou",
    "pair_errors",
    "evaluate_maps",
]


# ---------------------------------------------------------------------- ground truth
def ground_truth_pairs(shape_s: Shape, shape_t: Shape) -> tuple[np.ndarray, np.ndarray]:
    """Vertex pairs in ground-truth correspondence between two shapes.

    Parameters
    ----------
    shape_s, shape_t : Shape
        Both with a ``correspondence`` to the same template (same number of rows).

    Returns
    -------
    idx_s, idx_t : ndarray of int64, shape (K,)
        ``idx_s[k]`` on ``s`` corresponds to ``idx_t[k]`` on ``t`` (template row ``k``).

    Raises
    ------
    ValueError
        A shape has no correspondence, or the two have different template lengths.
    """
    for s, what in ((shape_s, "shape_s"), (shape_t, "shape_t")):
        _check_shape(s, what)
        if s.correspondence is None:
            raise ValueError(f"shape {s.name!r} has no ground-truth correspondence "
                             "(Shape.correspondence is None)")
    cs, ct = shape_s.correspondence, shape_t.correspondence
    if len(cs) != len(ct):
        raise ValueError(f"shapes {shape_s.name!r} and {shape_t.name!r} have "
                         f"correspondences of different lengths ({len(cs)} and {len(ct)}): "
                         "they do not refer to the same template")
    return np.asarray(cs, dtype=np.int64), np.asarray(ct, dtype=np.int64)


def ground_truth_map(shape_s: Shape, shape_t: Shape) -> np.ndarray:
    """A dense map ``p2p_st`` built from the ground truth, for oracle studies.

    Each vertex of ``s`` goes where its nearest (Euclidean, on ``s``) ground-truth vertex
    goes (the first template row of that vertex). It reads the labels: use it for upper
    bounds (what a refinement does to the true map), never as a method.

    Parameters
    ----------
    shape_s, shape_t : Shape
        Both with a ``correspondence`` to the same template.

    Returns
    -------
    ndarray of int64, shape (n_s,)

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> s, t = make_creatures(2, 300, random_state=0)
    >>> p2p = ground_truth_map(s, t)
    >>> bool((p2p[s.correspondence] == t.correspondence).all())
    True
    """
    idx_s, idx_t = ground_truth_pairs(shape_s, shape_t)
    first = np.unique(idx_s, return_index=True)[1]  # one template row per vertex of s
    idx_s, idx_t = idx_s[first], idx_t[first]
    _, nearest = cKDTree(shape_s.vertices[idx_s]).query(shape_s.vertices)
    return idx_t[nearest].astype(np.int64)


def geodesic_errors(p2p_st: Any, shape_s: Shape, shape_t: Shape, *,
                    solver: Any = None, method: str = "heat") -> np.ndarray:
    """Geodesic error of a map at the ground-truth template points.

    Parameters
    ----------
    p2p_st : array-like of int, shape (n_s,)
        Map from ``shape_s`` to ``shape_t`` (values in ``[0, n_t)``).
    shape_s, shape_t : Shape
        With correspondences to a common template.
    solver : GeodesicSolver of ``shape_t`` or GeodesicCache, optional
        Reuse distances across calls; a new solver is built when omitted.
    method : {"heat", "dijkstra", "exact"}, default="heat"
        Used when a new solver is built.

    Returns
    -------
    ndarray of shape (K,)
        ``d_t(p2p_st[idx_s[k]], idx_t[k]) / sqrt(area_t)`` (not x100).
    """
    idx_s, idx_t = ground_truth_pairs(shape_s, shape_t)
    p2p = _check_map(p2p_st, shape_s, shape_t)
    d = _distances(shape_t, idx_t, p2p[idx_s], solver, method)
    return d / _sqrt_area(shape_t)


def mean_geodesic_error(p2p_st: Any, shape_s: Shape, shape_t: Shape, *,
                        solver: Any = None, method: str = "heat") -> float:
    """Mean geodesic error x100 on unit-area units (the unit of the paper's tables).

    Same parameters as :func:`geodesic_errors`.
    """
    return float(100.0 * geodesic_errors(p2p_st, shape_s, shape_t, solver=solver,
                                         method=method).mean())


def geodesic_errors_from_gt(p2p_st: Any, gt_p2p_st: Any, shape_t: Shape, *,
                            at: Any = None, solver: Any = None,
                            method: str = "heat") -> np.ndarray:
    """Geodesic errors of a map against a dense ground-truth map (SHREC'19, cat/lion).

    Parameters
    ----------
    p2p_st, gt_p2p_st : array-like of int, shape (n_s,)
        Predicted and ground-truth maps from a source shape to ``shape_t``.
    shape_t : Shape
        The target shape.
    at : array-like of int, optional
        Source vertices to evaluate (e.g. SHREC'19's ``smpl_matches``:
        ``shape_s.correspondence``); all source vertices by default.
    solver, method
        As in :func:`geodesic_errors`.

    Returns
    -------
    ndarray
        ``d_t(p2p_st[i], gt_p2p_st[i]) / sqrt(area_t)`` for ``i`` in ``at``.
    """
    _check_shape(shape_t, "shape_t")
    gt = np.asarray(gt_p2p_st)
    if gt.ndim != 1:
        raise ValueError(f"gt_p2p_st must be 1-D, got shape {gt.shape}")
    n_s = len(gt)
    gt = _check_index_array(gt, shape_t.n_vertices, "gt_p2p_st", shape_t.name)
    p2p = _check_index_array(p2p_st, shape_t.n_vertices, "p2p_st", shape_t.name)
    if len(p2p) != n_s:
        raise ValueError(f"p2p_st has {len(p2p)} entries but gt_p2p_st has {n_s} (both "
                         "are maps from the same source shape)")
    if at is not None:
        at = _check_index_array(at, n_s, "at", "source")
        p2p, gt = p2p[at], gt[at]
    d = _distances(shape_t, gt, p2p, solver, method)
    return d / _sqrt_area(shape_t)


def cloud_geodesic_errors(p2p_st: Any, cloud_s: Shape, cloud_t: Shape, mesh_t: Shape,
                          mesh_vertices_t: Any, *, solver: Any = None,
                          method: str = "heat") -> np.ndarray:
    """Geodesic errors of a map between clouds drawn from meshes, measured on the target's
    mesh (the fixed rule for :func:`ncpkit.datasets.sample_clouds` clouds).

    Parameters
    ----------
    p2p_st : array-like of int, shape (n_s,)
        Map from ``cloud_s`` to ``cloud_t`` (cloud point indices).
    cloud_s, cloud_t : Shape
        Clouds with correspondences to the same drawn template rows.
    mesh_t : Shape
        The mesh ``cloud_t`` was drawn from.
    mesh_vertices_t : array-like of int, shape (n_t,)
        The mesh vertex of each point of ``cloud_t`` (``sample_clouds(...).mesh_vertices``).
    solver : GeodesicSolver of ``mesh_t`` or GeodesicCache, optional
    method : {"heat", "dijkstra", "exact"}, default="heat"

    Returns
    -------
    ndarray of shape (n_rows,)
        At each drawn template row ``k``: the geodesic distance on ``mesh_t`` between the
        mesh vertices of the predicted and the true cloud points, / ``sqrt(area(mesh_t))``
        (unit-area units, not x100; 0 exactly where the map is right).

    Examples
    --------
    >>> import numpy as np
    >>> from ncpkit.datasets import make_creatures, sample_clouds
    >>> b = sample_clouds(make_creatures(2, 300, random_state=0), 50, random_state=0)
    >>> s, t = b.shapes
    >>> gt = np.empty(50, dtype=int); gt[s.correspondence] = t.correspondence
    >>> float(cloud_geodesic_errors(gt, s, t, b.meshes[1], b.mesh_vertices[1]).max())
    0.0
    """
    idx_s, idx_t = ground_truth_pairs(cloud_s, cloud_t)
    p2p = _check_map(p2p_st, cloud_s, cloud_t)
    _check_shape(mesh_t, "mesh_t")
    verts = np.asarray(mesh_vertices_t)
    if verts.shape != (cloud_t.n_vertices,):
        raise ValueError(f"mesh_vertices_t has shape {verts.shape}, but cloud "
                         f"{cloud_t.name!r} has {cloud_t.n_vertices} points: give the mesh "
                         "vertex of each cloud point")
    verts = _check_index_array(verts, mesh_t.n_vertices, "mesh_vertices_t", mesh_t.name)
    d = _distances(mesh_t, verts[idx_t], verts[p2p[idx_s]], solver, method)
    return d / _sqrt_area(mesh_t)


# ---------------------------------------------------------------------- curves
def princeton_curve(errors: Any, thresholds: Optional[Any] = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative error curve (Kim et al. 2011): fraction of points with error <= t.

    Parameters
    ----------
    errors : array-like
        Per-point errors in unit-area units (as from :func:`geodesic_errors`); several
        pairs' errors can be concatenated.
    thresholds : array-like, optional
        Increasing thresholds; default ``linspace(0, 0.25, 101)``.

    Returns
    -------
    thresholds, fraction : ndarray
        ``fraction[i] = mean(errors <= thresholds[i])``, non-decreasing in ``[0, 1]``.
    """
    e = np.sort(np.asarray(errors, dtype=np.float64).ravel())
    if e.size == 0:
        raise ValueError("princeton_curve: no errors given")
    if not np.all(np.isfinite(e)):
        raise ValueError("princeton_curve: errors contain NaN or infinite values")
    thr = DEFAULT_THRESHOLDS if thresholds is None else np.asarray(thresholds, float).ravel()
    if thr.size == 0 or np.any(np.diff(thr) < 0):
        raise ValueError("thresholds must be a non-empty increasing sequence")
    frac = np.searchsorted(e, thr, side="right") / e.size
    return thr.copy(), frac


def princeton_auc(errors_or_curve: Any, thresholds: Optional[Any] = None) -> float:
    """Normalised area under the Princeton curve, in ``[0, 1]`` (1: all errors are 0).

    Parameters
    ----------
    errors_or_curve : array-like or (thresholds, fraction)
        Per-point errors, or a curve from :func:`princeton_curve`.
    thresholds : array-like, optional
        For errors: as in :func:`princeton_curve`.
    """
    if isinstance(errors_or_curve, tuple) and len(errors_or_curve) == 2:
        thr, frac = (np.asarray(a, float) for a in errors_or_curve)
    else:
        thr, frac = princeton_curve(errors_or_curve, thresholds)
    span = thr[-1] - thr[0]
    if span <= 0:
        return float(frac[-1])
    area = np.sum(0.5 * (frac[1:] + frac[:-1]) * np.diff(thr))
    return float(area / span)


# ---------------------------------------------------------------------- keypoints, labels
def keypoint_errors(pred_idx: Any, gt_idx: Any, shape: Shape, *, solver: Any = None,
                    method: str = "heat") -> np.ndarray:
    """Geodesic distance between predicted and true keypoints, / sqrt(area).

    Parameters
    ----------
    pred_idx, gt_idx : array-like of int, shape (K,)
        Vertices of ``shape``.
    shape : Shape
    solver, method
        As in :func:`geodesic_errors`.

    Returns
    -------
    ndarray of shape (K,)
    """
    _check_shape(shape, "shape")
    pred = _check_index_array(pred_idx, shape.n_vertices, "pred_idx", shape.name)
    gt = _check_index_array(gt_idx, shape.n_vertices, "gt_idx", shape.name)
    if pred.shape != gt.shape:
        raise ValueError(f"pred_idx and gt_idx must have the same length, got {len(pred)} "
                         f"and {len(gt)}")
    return _distances(shape, gt, pred, solver, method) / _sqrt_area(shape)


def pck(errors: Any, threshold: float) -> float:
    """Percentage of correct keypoints: the fraction of ``errors <= threshold``."""
    e = np.asarray(errors, dtype=float).ravel()
    if e.size == 0:
        raise ValueError("pck: no errors given")
    return float(np.mean(e <= threshold))


def label_transfer_iou(pred_labels: Any, gt_labels: Any,
                       n_classes: Optional[int] = None) -> float:
    """Mean intersection-over-union of per-vertex labels (e.g. transferred through a map).

    Classes absent from both ``pred_labels`` and ``gt_labels`` are left out of the mean.

    Parameters
    ----------
    pred_labels, gt_labels : array-like of int, shape (n,)
        Non-negative class labels.
    n_classes : int, optional
        Number of classes; default ``1 + max label``.
    """
    p = np.asarray(pred_labels)
    g = np.asarray(gt_labels)
    if p.shape != g.shape or p.ndim != 1 or p.size == 0:
        raise ValueError(f"pred_labels and gt_labels must be non-empty 1-D arrays of the "
                         f"same length, got shapes {p.shape} and {g.shape}")
    for a, what in ((p, "pred_labels"), (g, "gt_labels")):
        if not np.issubdtype(a.dtype, np.integer) or a.min() < 0:
            raise ValueError(f"{what} must be non-negative integer labels")
    k = int(max(p.max(), g.max()) + 1) if n_classes is None else int(n_classes)
    if p.max() >= k or g.max() >= k:
        raise ValueError(f"labels must lie in [0, {k}) for n_classes={k}")
    inter = np.bincount(g[p == g], minlength=k)
    union = np.bincount(p, minlength=k) + np.bincount(g, minlength=k) - inter
    present = union > 0
    return float(np.mean(inter[present] / union[present]))


#: The same function as :func:`label_transfer_iou` (the name label-transfer code uses).
mean_iou = label_transfer_iou


# ---------------------------------------------------------------------- collections
def point_errors(maps: Any, shapes: Sequence[Shape], *, pairs: Optional[Iterable] = None,
                 method: str = "heat", cache: Optional[GeodesicCache] = None,
                 meshes: Optional[Sequence[Shape]] = None,
                 mesh_vertices: Optional[Sequence[Any]] = None
                 ) -> dict[tuple[int, int], np.ndarray]:
    """Per-point geodesic errors (unit-area units) of each map against the ground truth.

    Parameters
    ----------
    maps : Mapping {(s, t): p2p_st}
        E.g. the :class:`~ncpkit.maps.PairMaps` of a matcher's ``match``, or a dict.
    shapes : sequence of Shape
        The collection the pair indices refer to; shapes need a ``correspondence``.
    pairs : iterable of (s, t), optional
        Which maps to evaluate (default: all of ``maps``).
    method : str, default="heat"
        Geodesic method.
    cache : GeodesicCache, optional
        Default: the process-wide cache of ``method``.
    meshes, mesh_vertices : sequences, optional
        For clouds drawn from meshes (:func:`ncpkit.datasets.sample_clouds`,
        :func:`~ncpkit.datasets.load_clouds`): each cloud's source mesh and the mesh vertex
        of each of its points; errors are then measured on the target's mesh
        (:func:`cloud_geodesic_errors`), the fixed rule for such clouds.

    Returns
    -------
    dict {(s, t): ndarray}
        In the order of ``pairs``; :func:`geodesic_errors` (or
        :func:`cloud_geodesic_errors`) of each map (concatenated, the input of
        :func:`princeton_curve`).
    """
    shapes = list(shapes)
    pairs = check_pairs(list(maps) if pairs is None else pairs, len(shapes))
    if not pairs:
        raise ValueError("no pairs to evaluate")
    if (meshes is None) != (mesh_vertices is None):
        raise ValueError("give both meshes and mesh_vertices (clouds drawn from meshes), or "
                         "neither")
    if meshes is not None and not (len(meshes) == len(mesh_vertices) == len(shapes)):
        raise ValueError(f"meshes ({len(meshes)}) and mesh_vertices ({len(mesh_vertices)}) "
                         f"must have one entry per shape ({len(shapes)})")
    cache = _default_cache(method) if cache is None else cache

    def one(s: int, t: int) -> np.ndarray:
        if meshes is None:
            return geodesic_errors(maps[(s, t)], shapes[s], shapes[t], solver=cache)
        return cloud_geodesic_errors(maps[(s, t)], shapes[s], shapes[t], meshes[t],
                                     mesh_vertices[t], solver=cache)

    # group by target so each target's rows are solved while they are hot in the cache
    errs = {(s, t): one(s, t) for s, t in sorted(pairs, key=lambda p: (p[1], p[0]))}
    return {p: errs[p] for p in pairs}


def pair_errors(maps: Any, shapes: Sequence[Shape], *, pairs: Optional[Iterable] = None,
                method: str = "heat", cache: Optional[GeodesicCache] = None,
                meshes: Optional[Sequence[Shape]] = None,
                mesh_vertices: Optional[Sequence[Any]] = None
                ) -> dict[tuple[int, int], float]:
    """Mean geodesic error (x100 on unit-area shapes) of each map against the ground truth.

    The means of :func:`point_errors` (same parameters), x100.

    Returns
    -------
    dict {(s, t): float}
        In the order of ``pairs``; :func:`mean_geodesic_error` of each map.
    """
    return {p: float(100.0 * e.mean())
            for p, e in point_errors(maps, shapes, pairs=pairs, method=method, cache=cache,
                                     meshes=meshes, mesh_vertices=mesh_vertices).items()}


def evaluate_maps(maps: Any, shapes: Sequence[Shape], *, pairs: Optional[Iterable] = None,
                  method: str = "heat", cache: Optional[GeodesicCache] = None,
                  meshes: Optional[Sequence[Shape]] = None,
                  mesh_vertices: Optional[Sequence[Any]] = None) -> float:
    """Mean geodesic error (x100 on unit-area shapes) of maps against the ground truth.

    The mean over pairs of :func:`pair_errors` (same parameters).

    Returns
    -------
    float
    """
    return float(np.mean(list(pair_errors(maps, shapes, pairs=pairs, method=method,
                                          cache=cache, meshes=meshes,
                                          mesh_vertices=mesh_vertices).values())))
