"""Template keypoints and part labels for datasets that have none (FAUST_r, SCAPE_r, SMAL_r).

The benchmark meshes carry a dense correspondence to a common template (the ``.vts``
rows, ``Shape.correspondence``) but no keypoints or parts. Both are defined here **once,
on the template**, as template rows, and carried to every shape through its
correspondence, so that template row ``k`` has the same keypoint id / part label on every
shape of a dataset:

Keypoints
    20 template rows per dataset, ids ``0..19`` in their order of choice, listed in
    :data:`TEMPLATE_ANNOTATIONS` (fixed numbers, so they never depend on a geodesic
    solver's version). They were chosen by :func:`farthest_template_rows`: farthest-point
    sampling in the geodesic metric (Dijkstra along mesh edges) of a reference shape of
    the dataset, over the vertices that carry ground truth, starting from the vertex
    farthest from template row 0. Geodesic farthest points land on the extremities first
    (hands, feet, head, then torso, elbows, knees; tail, nose and paws for the animals),
    then spread evenly; the choice needs no anatomical judgement and is re-derivable.
Parts
    Geodesic Voronoi cells, on the same reference shape, around the first ``n_parts``
    keypoints (humans: 6, two hands, two feet, head, torso; animals: 7, nose, tail, four
    paws, torso): :func:`template_row_labels` gives one label per template row, and
    :func:`carry_labels` gives every vertex of a shape a label (the rows' majority on the
    vertices they fall on, the nearest such vertex along mesh edges elsewhere).

``load_faust_r(keypoints=True, parts=True)`` (and ``load_scape_r``, ``load_smal_r``,
``load_clouds``) add them to the returned Bunch; ``doc/data.md`` lists the definition.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence, Union

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from ..shape import Shape
from ..validation import check_indices

__all__ = [
    "TEMPLATE_ANNOTATIONS",
    "TemplateAnnotation",
    "farthest_template_rows",
    "template_row_labels",
    "carry_keypoints",
    "carry_labels",
]


@dataclass(frozen=True)
class TemplateAnnotation:
    """Keypoints and parts of one dataset's template.

    Attributes
    ----------
    reference : str
        The shape of the dataset whose geometry defined them (its file stem).
    keypoint_rows : tuple of int
        Template rows of keypoints ``0, 1, ...`` (the position is the keypoint id).
    n_parts : int
        Parts are the geodesic Voronoi cells of the first ``n_parts`` keypoints on the
        reference shape; part ``p`` is the cell of keypoint ``p``.
    """

    reference: str
    keypoint_rows: tuple
    n_parts: int

    @property
    def part_seed_rows(self) -> np.ndarray:
        """Template rows of the part seeds (the first ``n_parts`` keypoints)."""
        return np.asarray(self.keypoint_rows[:self.n_parts], dtype=np.int64)


#: Per dataset: reference shape, 20 keypoint rows (ids 0..19), number of parts. Derived with
#: ``farthest_template_rows(reference, 20)`` on the reference as read from its file
#: (``normalize=False``); ``tests/test_keypoint_data.py`` re-derives them.
TEMPLATE_ANNOTATIONS = {
    "FAUST_r": TemplateAnnotation(
        reference="tr_reg_000",
        keypoint_rows=(1, 0, 4958, 3, 4, 5, 1257, 1914, 2167, 1317,
                       10, 927, 720, 3780, 1048, 2413, 1608, 1296, 3713, 4076),
        n_parts=6),
    "SCAPE_r": TemplateAnnotation(
        reference="mesh000",
        keypoint_rows=(5256, 174, 368, 4931, 12469, 4600, 8316, 2300, 2307, 9451,
                       9194, 8352, 4679, 4186, 10931, 1317, 1360, 10407, 6960, 3221),
        n_parts=6),
    "SMAL_r": TemplateAnnotation(
        reference="cougar",
        keypoint_rows=(2707, 28, 3470, 1517, 820, 1402, 3329, 1823, 2365, 397,
                       2068, 832, 2013, 2697, 2776, 2691, 2109, 443, 180, 2085),
        n_parts=7),
}


def _edge_graph(shape: Shape) -> sp.csr_matrix:
    """Symmetric sparse graph of a mesh's edges weighted by their lengths."""
    e = shape.edges
    w = np.linalg.norm(shape.vertices[e[:, 0]] - shape.vertices[e[:, 1]], axis=1)
    n = shape.n_vertices
    g = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    return g.maximum(g.T).tocsr()


def _require_correspondence(shape: Any, what: str = "shape") -> np.ndarray:
    if not isinstance(shape, Shape):
        raise TypeError(f"{what} must be a Shape, got {type(shape).__name__}")
    if shape.correspondence is None:
        raise ValueError(f"shape {shape.name!r} has no template correspondence "
                         "(Shape.correspondence is None): template rows cannot be carried")
    return np.asarray(shape.correspondence, dtype=np.int64)


def farthest_template_rows(shape: Shape, n_rows: int) -> np.ndarray:
    """Template rows spread by farthest-point sampling in a mesh's geodesic metric.

    The candidates are the vertices that carry ground truth (``shape.correspondence``);
    distances are shortest paths along mesh edges (deterministic). The first row is the
    vertex farthest from template row 0's vertex, each next one the vertex farthest from
    those chosen; a vertex stands for its smallest template row.

    Parameters
    ----------
    shape : Shape
        A mesh with a ``correspondence`` (the reference shape of a dataset).
    n_rows : int
        How many rows; at most the number of distinct ground-truth vertices.

    Returns
    -------
    ndarray of int64, shape (n_rows,)
        Template rows in their order of choice.

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> s = make_creatures(1, 300, random_state=0)[0]
    >>> rows = farthest_template_rows(s, 5)
    >>> rows.shape, len(set(s.correspondence[rows].tolist()))
    ((5,), 5)
    """
    corr = _require_correspondence(shape)
    if not shape.is_mesh:
        raise ValueError(f"shape {shape.name!r} is a point cloud: farthest_template_rows "
                         "measures geodesics along mesh edges")
    candidates, first_row = np.unique(corr, return_index=True)
    n_rows = int(n_rows)
    if not 1 <= n_rows <= len(candidates):
        raise ValueError(f"n_rows must be in [1, {len(candidates)}] (the distinct "
                         f"ground-truth vertices of shape {shape.name!r}), got {n_rows}")
    g = _edge_graph(shape)
    d = dijkstra(g, directed=False, indices=int(corr[0]))
    chosen = np.empty(n_rows, dtype=np.int64)
    chosen[0] = candidates[np.argmax(d[candidates])]
    dmin = dijkstra(g, directed=False, indices=int(chosen[0]))
    for i in range(1, n_rows):  # one Dijkstra per chosen row
        chosen[i] = candidates[np.argmax(dmin[candidates])]
        np.minimum(dmin, dijkstra(g, directed=False, indices=int(chosen[i])), out=dmin)
    return first_row[np.searchsorted(candidates, chosen)].astype(np.int64)


def template_row_labels(reference: Shape, seed_rows: Any) -> np.ndarray:
    """One part label per template row: geodesic Voronoi cells around seed rows.

    Parameters
    ----------
    reference : Shape
        A mesh with a ``correspondence``; distances are shortest paths along its edges.
    seed_rows : array-like of int, shape (n_parts,)
        Template rows of the seeds; part ``p`` is the cell of ``seed_rows[p]``.

    Returns
    -------
    ndarray of int64, shape (n_template_rows,)
        ``labels[k]`` is the part of the reference vertex standing for row ``k``.

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> s = make_creatures(1, 300, random_state=0)[0]
    >>> lab = template_row_labels(s, farthest_template_rows(s, 3))
    >>> lab.shape == s.correspondence.shape, sorted(set(lab.tolist()))
    (True, [0, 1, 2])
    """
    corr = _require_correspondence(reference, "reference")
    if not reference.is_mesh:
        raise ValueError(f"reference {reference.name!r} is a point cloud: parts are "
                         "geodesic cells along mesh edges")
    seeds = check_indices(seed_rows, len(corr), name="seed_rows",
                          shape_name=f"{reference.name} template rows")
    seed_vertices = corr[seeds]
    if len(np.unique(seed_vertices)) != len(seeds):
        raise ValueError(f"seed_rows fall on the same vertex of reference "
                         f"{reference.name!r}: parts need distinct seeds")
    dist = dijkstra(_edge_graph(reference), directed=False, indices=seed_vertices)
    return np.argmin(np.atleast_2d(dist), axis=0)[corr].astype(np.int64)


def carry_keypoints(keypoint_rows: Union[Mapping[int, int], Sequence[int]],
                    shape: Shape) -> dict[int, int]:
    """Keypoints of a shape from template rows: ``{keypoint id: vertex}``.

    Parameters
    ----------
    keypoint_rows : mapping {id: row} or sequence of int
        Template rows of the keypoints; a sequence gives ids ``0, 1, ...``.
    shape : Shape
        With a ``correspondence`` to the template.

    Returns
    -------
    dict {int: int}
        ``{id: shape.correspondence[row]}``.

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> s = make_creatures(1, 200, random_state=0)[0]
    >>> kp = carry_keypoints({7: 0, 9: 5}, s)
    >>> kp == {7: int(s.correspondence[0]), 9: int(s.correspondence[5])}
    True
    """
    corr = _require_correspondence(shape)
    items = (keypoint_rows.items() if isinstance(keypoint_rows, Mapping)
             else enumerate(keypoint_rows))
    out = {}
    for kid, row in items:
        row_a = np.asarray(row)
        if row_a.ndim != 0 or not np.issubdtype(row_a.dtype, np.integer):
            raise ValueError(f"keypoint {kid!r}: the template row must be one integer, "
                             f"got {row!r}")
        if not 0 <= int(row_a) < len(corr):
            raise ValueError(f"keypoint {kid!r}: template row {int(row_a)} is out of range "
                             f"for shape {shape.name!r} ({len(corr)} template rows)")
        out[int(kid)] = int(corr[int(row_a)])
    return out


def carry_labels(row_labels: Any, shape: Shape) -> np.ndarray:
    """Per-vertex labels of a shape from per-template-row labels.

    A vertex that template rows fall on takes their most frequent label (the smaller on
    a tie); any other vertex takes the label of the nearest such vertex, along mesh
    edges (Euclidean for a point cloud, or a mesh component no row falls on).

    Parameters
    ----------
    row_labels : array-like of int, shape (n_template_rows,)
        Non-negative labels, one per row of ``shape.correspondence``.
    shape : Shape
        With a ``correspondence``.

    Returns
    -------
    ndarray of int64, shape (n_vertices,)

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> s = make_creatures(1, 200, random_state=0)[0]
    >>> rows = (s.vertices[s.correspondence, 0] > 0).astype(int)  # a split by x
    >>> lab = carry_labels(rows, s)
    >>> lab.shape == (s.n_vertices,), bool((lab[s.correspondence] == rows).all())
    (True, True)
    """
    corr = _require_correspondence(shape)
    lab = np.asarray(row_labels)
    if lab.ndim != 1 or len(lab) != len(corr):
        raise ValueError(f"row_labels has shape {lab.shape}, but shape {shape.name!r} has "
                         f"{len(corr)} template rows: give one label per row")
    if lab.size and (not np.issubdtype(lab.dtype, np.integer) or lab.min() < 0):
        raise ValueError("row_labels must be non-negative integers")
    lab = lab.astype(np.int64)
    n, n_lab = shape.n_vertices, int(lab.max()) + 1
    counts = np.bincount(corr * n_lab + lab, minlength=n * n_lab).reshape(n, n_lab)
    hit = counts.sum(axis=1) > 0
    out = np.argmax(counts, axis=1).astype(np.int64)
    if hit.all():
        return out
    hit_idx = np.flatnonzero(hit)
    miss = np.flatnonzero(~hit)
    nearest = np.full(n, -1, dtype=np.int64)
    if shape.is_mesh:
        _, _, src = dijkstra(_edge_graph(shape), directed=False, indices=hit_idx,
                             min_only=True, return_predecessors=True)
        nearest[miss] = src[miss]
    left = miss[nearest[miss] < 0]  # clouds, or components no row falls on
    if left.size:
        _, k = cKDTree(shape.vertices[hit_idx]).query(shape.vertices[left])
        nearest[left] = hit_idx[k]
    out[miss] = out[nearest[miss]]
    return out
