"""Keypoint metrics on point clouds: UKPGAN's detection IoU and the L2 keypoint-transfer
error of the KeypointNet correspondence benchmark.

**Detection IoU** (few-shot keypoint detection, NCP App. C, following UKPGAN's
``eval_iou.py``). Distances are geodesics on a cloud's 20-nearest-neighbour graph
(Euclidean edge weights, symmetrised; shortest paths with :mod:`scipy.sparse.csgraph`,
through :class:`~ncpkit.geometry.GeodesicSolver` ``method="dijkstra", n_neighbors=20``),
in the cloud's own coordinates (KeypointNet: ShapeNetCore.v2's, unit bounding-box
diagonal). At a threshold ``r``, a predicted keypoint is a false positive when every
ground-truth keypoint is farther than ``r``, a ground-truth keypoint is a false negative
when every prediction is farther than ``r`` (so a distance equal to ``r`` matches, as in
UKPGAN's code; the NCP paper words it "less than"), and, **pooled over the shapes** of a
category as UKPGAN does::

    IoU(r) = (sum n_gt - sum FN) / (sum n_gt + sum FP)

Keypoint ids are not used: the metric scores detection, not labelling. The thresholds
are ``0.00, 0.01, ..., 0.10`` (:data:`KEYPOINT_IOU_THRESHOLDS`). UKPGAN's scikit-learn
shortest paths gave 0 between disconnected parts of the graph; here they are infinite
(never matched). The 14 staged KeypointNet clouds have connected 20-NN graphs.

**Keypoint transfer** (correspondence benchmark, NCP Sec. 5.1.1, following CPAE): a
source keypoint goes through the map, and its error is the L2 distance to the target's
keypoint of the same id, in the target's coordinates; curves over thresholds come from
:func:`~ncpkit.metrics.princeton_curve` / :func:`~ncpkit.metrics.pck` of the errors.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping, Optional, Sequence

import numpy as np

from ..geometry.geodesics import GeodesicSolver
from ..shape import Shape
from ..transfer import bounding_diagonal
from ..validation import check_indices
from ._common import _check_map, _check_shape

__all__ = [
    "KEYPOINT_IOU_THRESHOLDS",
    "keypoint_iou",
    "keypoint_id_matches",
    "keypoint_iou_curve",
    "keypoint_transfer_errors",
]

#: UKPGAN's thresholds: 0.00 to 0.10 in steps of 0.01.
KEYPOINT_IOU_THRESHOLDS = np.round(np.arange(11) * 0.01, 2)


def _keypoint_indices(keypoints: Any, shape: Shape, what: str) -> np.ndarray:
    """Vertex indices of ``{id: vertex}`` or a sequence of vertices, checked."""
    if isinstance(keypoints, Mapping):
        for kid, v in keypoints.items():
            a = np.asarray(v)
            if a.ndim != 0 or not np.issubdtype(a.dtype, np.integer):
                raise ValueError(f"{what}: keypoint {kid!r} of shape {shape.name!r} must be "
                                 f"one integer vertex index, got {v!r}")
            if not 0 <= int(a) < shape.n_vertices:
                raise ValueError(f"{what}: keypoint {kid!r} is vertex {int(a)}, but shape "
                                 f"{shape.name!r} has {shape.n_vertices} vertices")
        values = list(keypoints.values())
    else:
        values = keypoints
    return check_indices(values, shape.n_vertices, name=what, shape_name=shape.name)


def _knn_solver(shape: Shape, n_neighbors: int) -> GeodesicSolver:
    cloud = shape if not shape.is_mesh else Shape(shape.vertices, None, name=shape.name,
                                                  validate=False)
    return GeodesicSolver(cloud, method="dijkstra", n_neighbors=n_neighbors)


def _nearest_distances(pred: np.ndarray, gt: np.ndarray, shape: Shape,
                       n_neighbors: int) -> tuple[np.ndarray, np.ndarray]:
    """Distance of each prediction to its nearest ground truth, and the converse."""
    if pred.size == 0 or gt.size == 0:
        return np.full(pred.size, np.inf), np.full(gt.size, np.inf)
    sources, inverse = np.unique(gt, return_inverse=True)
    d = _knn_solver(shape, n_neighbors).rows(sources)[inverse][:, pred]  # (n_gt, n_pred)
    return d.min(axis=0), d.min(axis=1)


def _check_collections(pred: Any, true: Any, shapes: Any) -> tuple[list, list, list]:
    if isinstance(shapes, Shape):
        shapes, pred, true = [shapes], [pred], [true]
    shapes, pred, true = list(shapes), list(pred), list(true)
    if not (len(shapes) == len(pred) == len(true)) or not shapes:
        raise ValueError(f"give one prediction and one ground truth per shape: got "
                         f"{len(pred)} predictions, {len(true)} ground truths and "
                         f"{len(shapes)} shapes")
    for i, s in enumerate(shapes):
        _check_shape(s, f"shapes[{i}]")
    return pred, true, shapes


def keypoint_iou_curve(pred_keypoints: Any, true_keypoints: Any, shapes: Any, *,
                       thresholds: Optional[Iterable[float]] = None,
                       n_neighbors: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """UKPGAN's keypoint IoU against the distance threshold, pooled over shapes.

    Parameters
    ----------
    pred_keypoints, true_keypoints : sequence, one entry per shape
        Each entry ``{keypoint id: vertex}`` or a sequence of vertex indices (ids are
        ignored). A single shape may be given unwrapped.
    shapes : Shape or sequence of Shape
        The clouds (meshes are used as their vertex clouds).
    thresholds : iterable of float, optional
        Default :data:`KEYPOINT_IOU_THRESHOLDS` (0.00-0.10), in the shapes' units.
    n_neighbors : int, default=20
        Degree of the nearest-neighbour graph.

    Returns
    -------
    thresholds, iou : ndarray
        ``iou[i] = (sum n_gt - sum FN) / (sum n_gt + sum FP)`` at ``thresholds[i]`` (see
        the module docstring); in ``[0, 1]``, non-decreasing.

    Examples
    --------
    >>> import numpy as np
    >>> from ncpkit import Shape
    >>> line = Shape(np.c_[np.arange(30) * 0.01, np.zeros((30, 2))])
    >>> thr, iou = keypoint_iou_curve([[0, 10, 29]], [[1, 10]], [line],
    ...                               thresholds=[0.0, 0.01, 0.1])
    >>> iou.round(3).tolist()       # exact hit only; both matched; 29 stays a false positive
    [0.25, 0.667, 0.667]
    """
    pred, true, shapes = _check_collections(pred_keypoints, true_keypoints, shapes)
    thr = (KEYPOINT_IOU_THRESHOLDS if thresholds is None
           else np.asarray(list(thresholds), dtype=np.float64).ravel())
    if thr.size == 0 or not np.all(np.isfinite(thr)) or thr.min() < 0:
        raise ValueError("thresholds must be a non-empty sequence of non-negative numbers")
    n_gt, fp, fn = 0, np.zeros(thr.size), np.zeros(thr.size)
    for i, (p, t, s) in enumerate(zip(pred, true, shapes)):
        p_idx = _keypoint_indices(p, s, f"pred_keypoints[{i}]")
        t_idx = _keypoint_indices(t, s, f"true_keypoints[{i}]")
        d_pred, d_true = _nearest_distances(p_idx, t_idx, s, n_neighbors)
        n_gt += t_idx.size
        fp += (d_pred[None, :] > thr[:, None]).sum(axis=1)
        fn += (d_true[None, :] > thr[:, None]).sum(axis=1)
    iou = (n_gt - fn) / np.maximum(n_gt + fp, np.finfo(np.float64).eps)
    return thr.copy(), iou


def keypoint_iou(pred_keypoints: Any, true_keypoints: Any, shapes: Any, *,
                 threshold: float = 0.05, n_neighbors: int = 20) -> float:
    """UKPGAN's keypoint IoU at one threshold (see :func:`keypoint_iou_curve`).

    Examples
    --------
    >>> import numpy as np
    >>> from ncpkit import Shape
    >>> line = Shape(np.c_[np.arange(30) * 0.01, np.zeros((30, 2))])
    >>> keypoint_iou({3: 5, 4: 20}, {3: 5, 4: 20}, line)   # perfect
    1.0
    >>> keypoint_iou([0], [29], line)                      # disjoint: 0.29 apart
    0.0
    """
    return float(keypoint_iou_curve(pred_keypoints, true_keypoints, shapes,
                                    thresholds=[threshold], n_neighbors=n_neighbors)[1][0])


def keypoint_transfer_errors(p2p_st: Any, keypoints_s: Mapping[int, int],
                             keypoints_t: Mapping[int, int], shape_s: Shape, shape_t: Shape,
                             *, ids: Optional[Sequence[int]] = None) -> np.ndarray:
    """L2 errors of keypoints transferred by a map (the KeypointNet correspondence metric).

    Parameters
    ----------
    p2p_st : array-like of int, shape (n_s,)
        Map from ``shape_s`` to ``shape_t``.
    keypoints_s, keypoints_t : mapping {keypoint id: vertex}
    shape_s, shape_t : Shape
    ids : sequence of int, optional
        Keypoints to score; default all of them, which must be the same ids on both shapes
        (the benchmark's pair rule: :func:`ncpkit.datasets.keypointnet_pairs`).

    Returns
    -------
    ndarray of shape (n_ids,)
        ``|X_t[p2p_st[kp_s[id]]] - X_t[kp_t[id]]|`` for ``id`` in ``ids`` (sorted), in
        ``shape_t``'s units.

    Raises
    ------
    ValueError
        Different id sets without ``ids``, an id of ``ids`` missing on a shape, or a
        keypoint vertex out of range.

    Examples
    --------
    >>> import numpy as np
    >>> from ncpkit import Shape
    >>> s = Shape(np.c_[np.arange(5.0), np.zeros((5, 2))], name="s")
    >>> keypoint_transfer_errors(np.arange(5), {0: 1, 1: 4}, {0: 1, 1: 2}, s, s).tolist()
    [0.0, 2.0]
    """
    _check_shape(shape_s, "shape_s")
    _check_shape(shape_t, "shape_t")
    p2p = _check_map(p2p_st, shape_s, shape_t)
    for kp, shape, what in ((keypoints_s, shape_s, "keypoints_s"),
                            (keypoints_t, shape_t, "keypoints_t")):
        if not isinstance(kp, Mapping):
            raise TypeError(f"{what} must be a mapping {{keypoint id: vertex}}, got "
                            f"{type(kp).__name__}")
        _keypoint_indices(kp, shape, what)
    if ids is None:
        only_s = sorted(set(keypoints_s) - set(keypoints_t))
        only_t = sorted(set(keypoints_t) - set(keypoints_s))
        if only_s or only_t:
            raise ValueError(f"keypoint ids differ: {only_s} only on {shape_s.name!r}, "
                             f"{only_t} only on {shape_t.name!r}; pass ids= to score the "
                             "ids both have")
        ids = sorted(keypoints_s)
    else:
        ids = sorted(int(i) for i in ids)
        for kp, shape in ((keypoints_s, shape_s), (keypoints_t, shape_t)):
            missing = [i for i in ids if i not in kp]
            if missing:
                raise ValueError(f"keypoint ids {missing} are missing on shape "
                                 f"{shape.name!r}")
    if not ids:
        raise ValueError("no keypoints to score")
    src = np.array([keypoints_s[i] for i in ids], dtype=np.int64)
    dst = np.array([keypoints_t[i] for i in ids], dtype=np.int64)
    x = shape_t.vertices
    return np.linalg.norm(x[p2p[src]] - x[dst], axis=1)


def keypoint_id_matches(pred: Mapping[Any, int], true: Mapping[Any, int], vertices: Any, *,
                        threshold: float = 0.05) -> tuple[int, int, int]:
    """Counts of the id-aware keypoint IoU on one shape: ``(tp, n_pred, n_true)``.

    A predicted id is a true positive when the shape has that id within ``threshold``
    bounding-box diagonals (Euclidean, :func:`ncpkit.transfer.bounding_diagonal`) of the
    prediction; the IoU is ``tp / (n_pred + n_true - tp)``, per shape or pooled over
    shapes by summing the counts. Unlike UKPGAN's :func:`keypoint_iou` it scores the
    labelling too: a keypoint predicted under the wrong id is a miss.

    Parameters
    ----------
    pred, true : mapping {keypoint id: vertex}
    vertices : array-like, shape (n, 3)
        The shape's vertices (both mappings index them).
    threshold : float, default=0.05

    Returns
    -------
    tp, n_pred, n_true : int

    Examples
    --------
    >>> X = [[0.0, 0, 0], [1.0, 0, 0], [0.02, 0, 0]]
    >>> keypoint_id_matches({0: 2, 1: 0}, {0: 0, 1: 1, 2: 2}, X)
    (1, 2, 3)
    """
    X = np.asarray(vertices, dtype=float)
    both = [k for k in pred if k in true]
    tp = 0
    if both:
        d = np.linalg.norm(X[[pred[k] for k in both]] - X[[true[k] for k in both]], axis=1)
        tp = int(np.sum(d / bounding_diagonal(X) <= threshold))
    return tp, len(pred), len(true)
