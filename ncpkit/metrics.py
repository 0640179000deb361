"""Evaluation of point-to-point maps: geodesic error, Princeton curves, smoothness, scorers.

Convention (``DEVELOPERS.md``): a map from shape ``s`` to shape ``t`` is ``p2p_st``, an
int array of length ``n_s`` with values in ``[0, n_t)``. Ground truth comes from
``Shape.correspondence`` (template rows): template point ``k`` sits at vertex
``shape_s.correspondence[k]`` of ``s`` and ``shape_t.correspondence[k]`` of ``t``.

Units: :func:`geodesic_errors` returns per-point errors divided by ``sqrt(area_t)``
(unit-area units, *not* x100), the unit of :func:`princeton_curve` thresholds.
:func:`mean_geodesic_error`, :func:`cycle_error` and the scorers report x100, the unit of
the paper's tables.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping, Optional, Sequence, Union

import numpy as np

from ._lru import LRUCache
from .shape import Shape, ShapeError

__all__ = [
    "GeodesicCache",
    "ground_truth_pairs",
    "geodesic_errors",
    "mean_geodesic_error",
    "geodesic_errors_from_gt",
    "princeton_curve",
    "princeton_auc",
    "map_smoothness",
    "coverage",
    "bijectivity",
    "cycle_error",
    "keypoint_errors",
    "pck",
    "label_transfer_iou",
    "geodesic_error_scorer",
    "evaluate_maps",
    "pair_errors",
    "cycle_consistency_scorer",
]

DEFAULT_THRESHOLDS = np.linspace(0.0, 0.25, 101)


# ---------------------------------------------------------------------- validation
def _check_shape(shape: Any, what: str) -> Shape:
    if not isinstance(shape, Shape):
        raise TypeError(f"{what} must be a Shape, got {type(shape).__name__}")
    return shape


def _check_map(p2p: Any, shape_s: Shape, shape_t: Shape) -> np.ndarray:
    from .validation import check_p2p

    return check_p2p(p2p, shape_s.n_vertices, shape_t.n_vertices,
                     name=f"map from shape {shape_s.name!r} to shape {shape_t.name!r}")


def _check_index_array(idx: Any, n: int, what: str, shape_name: str) -> np.ndarray:
    from .validation import check_indices

    return check_indices(idx, n, name=what, shape_name=shape_name)


# ---------------------------------------------------------------------- geodesics
class GeodesicCache:
    """Geodesic distance rows kept across many pairs, keyed by shape content.

    Evaluating a collection calls for the distances from the same ground-truth vertices
    of a target shape again and again (one target, many sources). The cache keeps one
    :class:`ncpkit.geometry.GeodesicSolver` per shape and the distance rows already
    computed (``float32``), and drops the least recently used shapes beyond ``max_bytes``.

    Parameters
    ----------
    method : {"heat", "dijkstra", "exact"}, default="heat"
        Passed to :class:`~ncpkit.geometry.GeodesicSolver`.
    max_bytes : int, default=512 MiB
        Bound on the memory of the stored rows (a shape whose rows alone exceed it is
        computed but not kept).
    max_solvers : int, default=32
        Number of per-shape solvers (with their factorisations) kept.

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> s, t = make_creatures(2, 300, random_state=0)
    >>> cache = GeodesicCache()
    >>> d = cache.pairwise(t, t.correspondence[:5], t.correspondence[:5])
    >>> float(abs(d).max())
    0.0
    """

    def __init__(self, method: str = "heat", *, max_bytes: int = 512 * 2**20,
                 max_solvers: int = 32) -> None:
        from .geometry import GEODESIC_METHODS

        if method not in GEODESIC_METHODS:
            raise ValueError(f"method must be one of {GEODESIC_METHODS}, got {method!r}")
        self.method = method
        self._solvers = LRUCache(max_items=int(max_solvers))
        # content hash -> (sorted sources, float32 rows)
        self._rows = LRUCache(max_bytes=int(max_bytes), sizeof=_rows_nbytes)
        self.n_solves = 0  # distance rows computed so far (for tests and benchmarks)

    # the budgets live in the two LRUs; these keep them settable after construction
    @property
    def max_bytes(self) -> int:
        return self._rows.max_bytes

    @max_bytes.setter
    def max_bytes(self, value: int) -> None:
        self._rows.max_bytes = int(value)

    @property
    def max_solvers(self) -> int:
        return self._solvers.max_items

    @max_solvers.setter
    def max_solvers(self, value: int) -> None:
        self._solvers.max_items = int(value)

    def __repr__(self) -> str:
        return (f"GeodesicCache(method={self.method!r}, shapes={len(self._rows)}, "
                f"{self.nbytes / 2**20:.1f} MiB)")

    @property
    def nbytes(self) -> int:
        """Memory held by the stored distance rows."""
        return self._rows.nbytes

    def clear(self) -> None:
        """Forget every solver and distance row."""
        self._solvers.clear()
        self._rows.clear()

    def solver(self, shape: Shape):
        """The (cached) :class:`~ncpkit.geometry.GeodesicSolver` of ``shape``."""
        from .geometry import GeodesicSolver

        return self._solvers.get_or_compute(shape.content_hash(),
                                            lambda: GeodesicSolver(shape, method=self.method))

    def rows(self, shape: Shape, sources: Any) -> np.ndarray:
        """Distances ``(len(sources), n)`` (float32) from ``sources``, computing only the
        rows not already stored."""
        src = _check_index_array(sources, shape.n_vertices, "sources", shape.name)
        if src.size == 0:
            return np.empty((0, shape.n_vertices), dtype=np.float32)
        key = shape.content_hash()
        have_src, have_d = self._rows.get(key, (np.empty(0, np.int64), None))
        need = np.setdiff1d(src, have_src)
        if need.size:
            new_d = self.solver(shape).rows(need).astype(np.float32)
            self.n_solves += len(need)
            all_src = np.concatenate([have_src, need])
            all_d = new_d if have_d is None else np.concatenate([have_d, new_d])
            order = np.argsort(all_src)
            have_src, have_d = all_src[order], all_d[order]
            if have_d.nbytes <= self.max_bytes:
                self._rows.put(key, (have_src, have_d))
            else:  # one shape's rows over the whole budget: not stored
                self._rows.pop(key)
        return have_d[np.searchsorted(have_src, src)]

    def pairwise(self, shape: Shape, sources: Any, targets: Any) -> np.ndarray:
        """Distances ``d(sources[k], targets[k])`` on ``shape``; rows are solved (and
        stored) from ``sources``, so pass the side that repeats across calls there."""
        src = _check_index_array(sources, shape.n_vertices, "sources", shape.name)
        tgt = _check_index_array(targets, shape.n_vertices, "targets", shape.name)
        if src.shape != tgt.shape:
            raise ValueError(f"sources and targets must have the same length, got "
                             f"{len(src)} and {len(tgt)}")
        u, inv = np.unique(src, return_inverse=True)
        d = self.rows(shape, u)
        return d[inv, tgt].astype(np.float64)


_DEFAULT_CACHES: dict[str, GeodesicCache] = {}


def _rows_nbytes(entry: tuple) -> int:
    return int(entry[1].nbytes)


def _default_cache(method: str) -> GeodesicCache:
    if method not in _DEFAULT_CACHES:
        _DEFAULT_CACHES[method] = GeodesicCache(method)
    return _DEFAULT_CACHES[method]


def _distances(shape: Shape, sources: np.ndarray, targets: np.ndarray, solver: Any,
               method: str) -> np.ndarray:
    """``d(sources[k], targets[k])`` with a GeodesicCache, a GeodesicSolver, or a new one."""
    if isinstance(solver, GeodesicCache):
        return solver.pairwise(shape, sources, targets)
    if solver is None:
        from .geometry import GeodesicSolver

        solver = GeodesicSolver(shape, method=method)
    elif getattr(solver, "n_vertices", shape.n_vertices) != shape.n_vertices:
        raise ValueError(f"solver is for a shape with {solver.n_vertices} vertices, but "
                         f"shape {shape.name!r} has {shape.n_vertices}")
    # Solve from ``sources`` (the ground-truth side) rather than letting the solver pick
    # the smaller side: heat distances are not exactly symmetric, and this way results
    # do not depend on whether a cache is used.
    u, inv = np.unique(sources, return_inverse=True)
    order = np.argsort(inv, kind="stable")
    bounds = np.searchsorted(inv[order], np.arange(len(u) + 1))
    out = np.empty(len(sources))
    chunk = int(getattr(solver, "chunk_size", 256))
    for start in range(0, len(u), chunk):
        block = solver.rows(u[start:start + chunk])
        sel = order[bounds[start]:bounds[min(start + chunk, len(u))]]
        out[sel] = block[inv[sel] - start, targets[sel]]
    return out


def _sqrt_area(shape: Shape) -> float:
    a = shape.area
    if not np.isfinite(a) or a <= 0:
        raise ShapeError(f"shape {shape.name!r}: area is {a}; cannot normalise errors")
    return float(np.sqrt(a))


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


# ---------------------------------------------------------------------- map quality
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
    from .geometry import laplacian_and_mass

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


# ---------------------------------------------------------------------- scorers
def _scoring_pairs(shapes: Sequence[Shape], pairs: Optional[Iterable], ordered: bool,
                   max_pairs: Optional[int], require_gt: bool) -> list[tuple[int, int]]:
    from .validation import check_pairs, check_shapes

    shapes = check_shapes(shapes, min_shapes=2)
    if pairs is None:
        idx = range(len(shapes))
        if require_gt:
            missing = [s.name for s in shapes if s.correspondence is None]
            idx = [i for i in idx if shapes[i].correspondence is not None]
            if len(idx) < 2:
                raise ValueError("geodesic_error_scorer needs at least two shapes with a "
                                 "ground-truth correspondence; shapes without one: "
                                 f"{missing[:5]}")
        idx = list(idx)
        pairs = [(s, t) for s in idx for t in idx if s != t and (ordered or s < t)]
    else:
        pairs = check_pairs(pairs, len(shapes))
        if require_gt:
            for s, t in pairs:
                for i in (s, t):
                    if shapes[i].correspondence is None:
                        raise ValueError(f"pair {(s, t)}: shape {shapes[i].name!r} has no "
                                         "ground-truth correspondence")
    if not pairs:
        raise ValueError("no pairs to score")
    if max_pairs is not None and len(pairs) > max_pairs:
        if max_pairs < 1:
            raise ValueError(f"max_pairs must be >= 1, got {max_pairs}")
        # evenly spread, deterministic subset (covers more shapes than the first ones)
        keep = np.unique(np.linspace(0, len(pairs) - 1, int(max_pairs)).round().astype(int))
        pairs = [pairs[i] for i in keep]
    return pairs


def geodesic_error_scorer(estimator: Any, X: Sequence[Shape], y: Any = None, *,
                          pairs: Optional[Iterable] = None, ordered: bool = False,
                          max_pairs: Optional[int] = None, method: str = "heat",
                          cache: Optional[GeodesicCache] = None) -> float:
    """scikit-learn scorer: minus the mean geodesic error (x100) of ``estimator``'s maps.

    Parameters
    ----------
    estimator : fitted matcher
        Anything with ``match(shapes, pairs) -> Mapping {(s, t): p2p_st}``.
    X : sequence of Shape
        Shapes; pairs between shapes with a ground-truth ``correspondence`` are scored.
    y : ignored
    pairs : iterable of (s, t), optional
        Default: all pairs ``s < t`` (all ordered pairs with ``ordered=True``) of the
        shapes with ground truth.
    ordered : bool, default=False
    max_pairs : int, optional
        Score an evenly spread, deterministic subset of at most this many pairs.
    method : str, default="heat"
        Geodesic method.
    cache : GeodesicCache, optional
        Default: a process-wide cache per method, so repeated scoring (cross-validation,
        grid search) solves each target's geodesics once.

    Returns
    -------
    float
        ``-mean`` over pairs of :func:`mean_geodesic_error` (greater is better).
    """
    shapes = list(X)
    pairs = _scoring_pairs(shapes, pairs, ordered, max_pairs, require_gt=True)
    maps = estimator.match(shapes, pairs)
    return -evaluate_maps(maps, shapes, pairs=pairs, method=method, cache=cache)


def pair_errors(maps: Any, shapes: Sequence[Shape], *, pairs: Optional[Iterable] = None,
                method: str = "heat", cache: Optional[GeodesicCache] = None
                ) -> dict[tuple[int, int], float]:
    """Mean geodesic error (x100 on unit-area shapes) of each map against the ground truth.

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

    Returns
    -------
    dict {(s, t): float}
        In the order of ``pairs``; :func:`mean_geodesic_error` of each map.
    """
    from .validation import check_pairs

    shapes = list(shapes)
    pairs = check_pairs(list(maps) if pairs is None else pairs, len(shapes))
    if not pairs:
        raise ValueError("no pairs to evaluate")
    cache = _default_cache(method) if cache is None else cache
    # group by target so each target's rows are solved while they are hot in the cache
    errs = {(s, t): mean_geodesic_error(maps[(s, t)], shapes[s], shapes[t], solver=cache)
            for s, t in sorted(pairs, key=lambda p: (p[1], p[0]))}
    return {p: errs[p] for p in pairs}


def evaluate_maps(maps: Any, shapes: Sequence[Shape], *, pairs: Optional[Iterable] = None,
                  method: str = "heat", cache: Optional[GeodesicCache] = None) -> float:
    """Mean geodesic error (x100 on unit-area shapes) of maps against the ground truth.

    The mean over pairs of :func:`pair_errors` (same parameters).

    Returns
    -------
    float
    """
    return float(np.mean(list(pair_errors(maps, shapes, pairs=pairs, method=method,
                                          cache=cache).values())))


def cycle_consistency_scorer(estimator: Any, X: Sequence[Shape], y: Any = None, *,
                             pairs: Optional[Iterable] = None,
                             max_pairs: Optional[int] = None,
                             metric: str = "euclidean") -> float:
    """scikit-learn scorer needing no ground truth: minus the mean cycle error (x100).

    For each pair ``(s, t)`` (default all ``s < t``), the maps ``s -> t`` and ``t -> s``
    are composed and :func:`cycle_error` on ``s`` is averaged.

    Parameters
    ----------
    estimator : fitted matcher with ``match(shapes, pairs)``
    X : sequence of Shape
    y : ignored
    pairs : iterable of (s, t), optional
    max_pairs : int, optional
        Evenly spread subset of at most this many pairs.
    metric : {"euclidean", "geodesic"}, default="euclidean"

    Returns
    -------
    float
        Greater is better (0 for perfectly cycle-consistent maps).
    """
    shapes = list(X)
    pairs = _scoring_pairs(shapes, pairs, False, max_pairs, require_gt=False)
    both = list(dict.fromkeys([p for s, t in pairs for p in ((s, t), (t, s))]))
    maps = estimator.match(shapes, both)
    errs = [cycle_error(maps[(s, t)], maps[(t, s)], shapes[s], metric=metric)
            for s, t in pairs]
    return -float(np.mean(errs))
