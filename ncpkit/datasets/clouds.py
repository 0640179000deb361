"""Point clouds drawn from meshes with template ground truth (FAUST_r, SCAPE_r, SMAL_r).

A cloud is a set of ``n_points`` vertices of a mesh, taken among the vertices that carry
ground truth (``Shape.correspondence``, the ``.vts`` rows): only those have an exact image
on every other shape of the dataset (the meshes were remeshed independently).

**The same template rows on every shape.** One seeded set of ``n_points`` template rows
(``template_rows``) is drawn for a whole collection, and cloud point ``i`` of every shape
is the vertex standing for row ``template_rows[i]``. Rows are drawn first from a
*conflict-free* set (rows that fall on distinct vertices on every shape of the
collection, a maximal independent set of the conflict graph, built greedily by fewest
conflicts): as long as ``n_points`` fits in it, every cloud has ``correspondence ==
arange(n_points)`` and cloud ``i`` of shape A corresponds exactly to cloud ``i`` of shape
B (``one_to_one`` is True). Conflict-free sizes of :func:`load_clouds` (over each whole
dataset, all splits, template keypoints included, seed 0): FAUST_r 1582, SCAPE_r 1776,
SMAL_r 1091, so the default 1024 points are one to one everywhere. Beyond that (2048
points), a vertex that two drawn rows fall on is kept once, the correspondence is
many-to-one (as in the ``.vts`` files), and the cloud is topped up with further
ground-truth vertices of that shape (next rows of the seeded order) to exactly
``n_points``.

**Errors are measured on the source mesh.** Each cloud keeps the mesh vertex of each of
its points (``mesh_vertices``): a cloud-to-cloud map ``p2p_st`` is scored by the geodesic
distance on mesh ``t`` between ``mesh_vertices[t][p2p_st[i]]`` and the true image,
divided by ``sqrt(area)`` of mesh ``t`` (the mesh convention; x100 in tables), at the
``n_points`` template rows: :func:`ncpkit.metrics.cloud_geodesic_errors`, or
``metrics.point_errors(maps, clouds, meshes=..., mesh_vertices=...)``. Geodesics on the
cloud itself are not used for mesh-derived clouds; real clouds without a mesh
(KeypointNet) use Euclidean (L2) distances, see :mod:`ncpkit.metrics.keypoints`.
"""

from __future__ import annotations

from typing import Any, Optional, Sequence, Union

import numpy as np
import scipy.sparse as sp
from sklearn.utils import Bunch, check_random_state

from ..shape import Shape
from ..validation import check_shapes
from .loaders import (PathLike, _dataset_root, _template_files, load_faust_r, load_scape_r,
                      load_smal_r, read_vts)
from .templates import TEMPLATE_ANNOTATIONS

__all__ = ["sample_clouds", "load_clouds", "CLOUD_DATASETS"]

#: The datasets of :func:`load_clouds`: loader and the marker of their folder.
CLOUD_DATASETS = {"FAUST_r": (load_faust_r, "vtx_5k"), "SCAPE_r": (load_scape_r, "corres"),
                  "SMAL_r": (load_smal_r, "corres")}

RandomStateLike = Union[None, int, np.random.RandomState]


def _conflict_graph(corrs: np.ndarray) -> sp.csr_matrix:
    """Rows ``k1 != k2`` conflict when some shape puts them on the same vertex."""
    n_shapes, n_rows = corrs.shape
    n_v = int(corrs.max()) + 1
    cols = (np.arange(n_shapes)[:, None] * n_v + corrs).ravel()
    inc = sp.csr_matrix((np.ones(cols.size), (np.tile(np.arange(n_rows), n_shapes), cols)),
                        shape=(n_rows, n_shapes * n_v))
    adj = (inc @ inc.T).tocsr()
    adj.setdiag(0)
    adj.eliminate_zeros()
    return adj


def _row_order(corrs: np.ndarray, rng: np.random.RandomState,
               first: np.ndarray) -> tuple[np.ndarray, int]:
    """All template rows in drawing order, and how many of them are conflict-free.

    ``first`` rows come first (they must be conflict-free), then the rest of a maximal
    conflict-free set (greedy by fewest conflicts, ties broken by ``rng``) in random
    order, then every other row in random order.
    """
    n_rows = corrs.shape[1]
    adj = _conflict_graph(corrs)
    indptr, indices = adj.indptr, adj.indices
    free = np.ones(n_rows, dtype=bool)
    for k in first:
        if not free[k]:
            raise ValueError(f"the template rows to include fall on one vertex of some "
                             f"shape (row {k} conflicts with another): they cannot all be "
                             "cloud points")
        free[indices[indptr[k]:indptr[k + 1]]] = False
        free[k] = False
    degree = np.diff(indptr)
    accepted = []
    for k in np.lexsort((rng.rand(n_rows), degree)):  # fewest conflicts first
        if free[k]:
            accepted.append(k)
            free[indices[indptr[k]:indptr[k + 1]]] = False
            free[k] = False
    mis = np.asarray(accepted, dtype=np.int64)
    in_set = np.zeros(n_rows, dtype=bool)
    in_set[first] = True
    in_set[mis] = True
    rest = np.flatnonzero(~in_set)
    order = np.concatenate([first, rng.permutation(mis), rng.permutation(rest)])
    return order.astype(np.int64), len(first) + len(mis)


def _correspondence_matrix(items: Sequence[Any], what: str) -> np.ndarray:
    rows = []
    for i, item in enumerate(items):
        corr = item.correspondence if isinstance(item, Shape) else item
        if corr is None:
            name = item.name if isinstance(item, Shape) else i
            raise ValueError(f"{what}[{i}] (shape {name!r}) has no template correspondence:"
                             " clouds are drawn from the vertices that carry ground truth")
        rows.append(np.asarray(corr, dtype=np.int64).ravel())
    lengths = {len(r) for r in rows}
    if len(lengths) != 1:
        raise ValueError(f"{what}: correspondences of different lengths {sorted(lengths)}: "
                         "the shapes do not share one template")
    return np.stack(rows)


def sample_clouds(shapes: Sequence[Shape], n_points: int = 1024, *,
                  random_state: RandomStateLike = None, reference: Optional[Sequence] = None,
                  include_rows: Optional[Any] = None) -> Bunch:
    """Point clouds of ``n_points`` ground-truth vertices, the same template rows on every
    shape (see the module docstring).

    Parameters
    ----------
    shapes : sequence of Shape
        Meshes (or clouds) with correspondences to one template.
    n_points : int, default=1024
        Points per cloud (1024 and 2048 are the usual sizes).
    random_state : int, RandomState or None, default=None
        Seeds the rows drawn.
    reference : sequence of Shape or of correspondence arrays, optional
        The collection whose conflicts decide the conflict-free rows (default ``shapes``).
        :func:`load_clouds` passes the whole dataset, so that its train and test clouds
        share their rows.
    include_rows : array-like of int, optional
        Template rows always drawn (e.g. template keypoints), so that they are cloud points.

    Returns
    -------
    Bunch
        ``shapes``: the clouds (``faces=None``, same names, the coordinates and
        ``normalization`` of their meshes; ``correspondence`` of length ``n_points``:
        ``correspondence[i]`` is the cloud point standing for ``template_rows[i]``);
        ``meshes``: the input shapes; ``mesh_vertices``: per cloud, the mesh vertex of each
        point (``cloud.vertices == mesh.vertices[mesh_vertices]``); ``template_rows``
        (``n_points``,); ``one_to_one``: True when every correspondence is
        ``arange(n_points)``; ``n_conflict_free``: size of the conflict-free row set.

    Raises
    ------
    ValueError
        A shape without correspondence, correspondences of different lengths, or
        ``n_points`` above the template rows or a shape's distinct ground-truth vertices.

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> meshes = make_creatures(2, 400, random_state=0)
    >>> b = sample_clouds(meshes, 100, random_state=0)
    >>> b.shapes[0]
    Shape('creature_000', point cloud, 100 vertices, correspondence[100])
    >>> b.one_to_one, bool((b.shapes[1].vertices == meshes[1].vertices[b.mesh_vertices[1]]).all())
    (True, True)
    """
    shapes = check_shapes(shapes, what="shapes")
    corrs = _correspondence_matrix(shapes, "shapes")
    ref = corrs if reference is None else _correspondence_matrix(list(reference), "reference")
    n_rows = corrs.shape[1]
    if ref.shape[1] != n_rows:
        raise ValueError(f"reference has {ref.shape[1]} template rows but the shapes have "
                         f"{n_rows}: they do not share one template")
    n_points = int(n_points)
    if not 1 <= n_points <= n_rows:
        raise ValueError(f"n_points must be in [1, {n_rows}] (the template rows), got "
                         f"{n_points}")
    first = (np.zeros(0, dtype=np.int64) if include_rows is None
             else np.unique(np.asarray(include_rows, dtype=np.int64)))
    if first.size and (first.min() < 0 or first.max() >= n_rows):
        raise ValueError(f"include_rows must lie in [0, {n_rows}) (template rows)")
    if first.size > n_points:
        raise ValueError(f"include_rows holds {first.size} rows, more than n_points={n_points}")
    rng = check_random_state(random_state)
    order, n_free = _row_order(ref, rng, first)
    template_rows = rng.permutation(order[:n_points])
    extra = order[n_points:]
    clouds, mesh_vertices, one_to_one = [], [], True
    for shape, corr in zip(shapes, corrs):
        drawn = corr[template_rows]
        _, pos = np.unique(drawn, return_index=True)
        points = drawn[np.sort(pos)]  # the drawn vertices once each, in row order
        if len(points) < n_points:
            one_to_one = False
            more = corr[extra]
            more = more[~np.isin(more, points)]
            _, pos = np.unique(more, return_index=True)
            more = more[np.sort(pos)][:n_points - len(points)]
            if len(points) + len(more) < n_points:
                raise ValueError(f"shape {shape.name!r} has only "
                                 f"{len(np.unique(corr))} distinct ground-truth vertices: "
                                 f"n_points={n_points} is too many")
            points = np.concatenate([points, more])
        where = np.full(shape.n_vertices, -1, dtype=np.int64)
        where[points] = np.arange(n_points)
        cloud = Shape(shape.vertices[points], None, name=shape.name,
                      correspondence=where[drawn])
        cloud.normalization = shape.normalization
        clouds.append(cloud)
        points.setflags(write=False)
        mesh_vertices.append(points)
    return Bunch(shapes=clouds, meshes=list(shapes), mesh_vertices=mesh_vertices,
                 template_rows=template_rows, one_to_one=one_to_one, n_conflict_free=n_free)


def load_clouds(dataset: str = "FAUST_r", split: str = "test", n_points: int = 1024, *,
                root: Optional[PathLike] = None, random_state: RandomStateLike = 0,
                keypoints: bool = False, parts: bool = False,
                normalize: bool = True) -> Bunch:
    """Point clouds of FAUST_r, SCAPE_r or SMAL_r: :func:`sample_clouds` on a loaded split.

    The template rows are drawn once per dataset over **all** its shapes (every split), with
    the template keypoint rows always among them: the train and test clouds of one
    ``(n_points, random_state)`` share their rows, and keypoints are cloud points, whether
    or not ``keypoints`` is asked for.

    Parameters
    ----------
    dataset : {"FAUST_r", "SCAPE_r", "SMAL_r"}, default="FAUST_r"
    split : {"test", "train", "all"}, default="test"
        The mesh dataset's split (FAUST_r train 000-079 / test 080-099, SCAPE_r
        mesh000-050 / mesh052-071, SMAL_r the DUO-FM 32 / 17).
    n_points : int, default=1024
        Points per cloud (1024: one to one on all three datasets; 2048: many-to-one).
    root : path-like, optional
        The dataset folder or the data folder above it; default ``default_data_dir()``.
    random_state : int, RandomState or None, default=0
    keypoints, parts : bool, default=False
        Add the template keypoints (``{id: cloud point}`` per cloud) / part labels (one
        per cloud point), see :mod:`ncpkit.datasets.templates`.
    normalize : bool, default=True
        Meshes at unit area and centred (clouds keep their meshes' coordinates).

    Returns
    -------
    Bunch
        As :func:`sample_clouds` (``shapes`` are the clouds, ``meshes``, ``mesh_vertices``,
        ``template_rows``, ``one_to_one``), plus ``pairs`` (all ``i < j``), ``names``,
        ``name``, ``description``, the mesh loader's ``split_of`` / ``subjects``, and with
        ``keypoints`` / ``parts``: ``keypoints``, ``labels``, ``mesh_keypoints``,
        ``mesh_labels``, ``n_parts``.

    Examples
    --------
    >>> b = load_clouds("SMAL_r", "test", 1024)  # doctest: +SKIP
    >>> b.shapes[0], b.one_to_one  # doctest: +SKIP
    (Shape('00028740_ferrari', point cloud, 1024 vertices, correspondence[1024]), True)
    """
    if dataset not in CLOUD_DATASETS:
        raise ValueError(f"dataset must be one of {sorted(CLOUD_DATASETS)}, got {dataset!r}")
    loader, marker = CLOUD_DATASETS[dataset]
    base = _dataset_root(root, dataset, marker)
    mesh = loader(base, split, normalize=normalize, keypoints=keypoints, parts=parts)
    _, vts = _template_files(dataset, base)
    reference = [read_vts(f) for f in vts]
    ann = TEMPLATE_ANNOTATIONS[dataset]
    out = sample_clouds(mesh.shapes, n_points, random_state=random_state,
                        reference=reference, include_rows=ann.keypoint_rows)
    n = len(out.shapes)
    out.pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    out.names = mesh.names
    out.name = f"{dataset}-{split}-clouds{n_points}"
    out.description = (f"{n_points}-point clouds of {mesh.name}'s ground-truth vertices, the "
                       f"same {n_points} template rows on every shape (seed {random_state!r}, "
                       f"{'one to one' if out.one_to_one else 'many-to-one'}); errors "
                       "geodesic on the source meshes. " + mesh.description)
    for key in ("split_of", "subjects"):
        if key in mesh:
            out[key] = mesh[key]
    if keypoints:
        out.keypoint_rows = mesh.keypoint_rows
        out.mesh_keypoints = mesh.keypoints
        pos = {int(r): i for i, r in enumerate(out.template_rows)}
        out.keypoints = [{kid: int(cloud.correspondence[pos[int(row)]])
                          for kid, row in enumerate(ann.keypoint_rows)}
                         for cloud in out.shapes]
    if parts:
        out.n_parts = mesh.n_parts
        out.row_labels = mesh.row_labels
        out.mesh_labels = mesh.labels
        out.labels = [lab[v] for lab, v in zip(mesh.labels, out.mesh_vertices)]
    return out
