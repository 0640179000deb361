"""Quality of point-to-point maps without ground truth: smoothness, coverage,
bijectivity and cycle error; and of per-vertex embeddings (features): their Dirichlet
energy and how far apart their points are (supplement, "smoothness of the embeddings").

Convention (``DEVELOPERS.md``): ``p2p_st`` has length ``n_s`` with values in ``[0, n_t)``.
:func:`cycle_error` reports x100 on unit-area units, like the geodesic errors;
:func:`cycle_distances` gives its per-vertex distances (unit-area units).
"""

from __future__ import annotations

from typing import Any, Optional, Union

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.geodesics import GeodesicCache
from ..geometry.laplacian import laplacian_and_mass
from ..geometry.simplify import subsample_shape
from ..shape import Shape
from ._common import (_check_index_array, _check_map, _check_shape, _default_cache, _distances,
                      _sqrt_area)

__all__ = ["map_smoothness", "coverage", "bijectivity", "cycle_distances", "cycle_error",
           "map_disagreement", "disagreeing_shapes", "geodesic_distortion", "map_tears",
           "torn_shapes", "embedding_dirichlet",
           "embedding_min_distance"]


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


def cycle_distances(p2p_st: Any, p2p_ts: Any, shape_s: Shape, *,
                    metric: str = "euclidean", solver: Any = None) -> np.ndarray:
    """Distance between each source vertex and its round trip ``s -> t -> s``.

    A per-vertex, label-free reliability of a pair of maps: a vertex whose round trip
    lands far from it is mapped wrongly in at least one direction (the converse does not
    hold: a map and its reverse can agree on a wrong, e.g. symmetric, match).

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
    ndarray of shape (n_s,)
        Distances over ``sqrt(area_s)`` (unit-area units; :func:`cycle_error` is their
        mean x100).

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> shape = make_creatures(1, 200, random_state=0)[0]
    >>> ident = np.arange(shape.n_vertices)
    >>> float(cycle_distances(ident, ident, shape).max())
    0.0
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
    return d / _sqrt_area(shape_s)


def cycle_error(p2p_st: Any, p2p_ts: Any, shape_s: Shape, *, metric: str = "euclidean",
                solver: Any = None) -> float:
    """Mean distance between each source vertex and its round trip ``s -> t -> s``.

    An unsupervised quality measure (no ground truth): 0 for a bijection and its inverse.
    The parameters are those of :func:`cycle_distances`.

    Returns
    -------
    float
        The mean of :func:`cycle_distances` x100: mean distance / ``sqrt(area_s)`` x100,
        the unit of :func:`mean_geodesic_error`.
    """
    d = cycle_distances(p2p_st, p2p_ts, shape_s, metric=metric, solver=solver)
    return float(100.0 * d.mean())


def map_disagreement(p2p_st_a: Any, p2p_st_b: Any, shape_s: Shape, shape_t: Shape) -> float:
    """Mean distance x100 between where two maps of the same pair send each vertex.

    ``mean_i ||X_t[a[i]] - X_t[b[i]]|| / sqrt(area_t) x100``, Euclidean on the target: the
    unit of :func:`mean_geodesic_error`, with no ground truth. Two maps that are both
    right agree to within a few edge lengths; a large value says that at least one of
    them is wrong on this pair, not which.

    Parameters
    ----------
    p2p_st_a, p2p_st_b : array-like of int, shape (n_s,)
        Two maps from ``shape_s`` to ``shape_t`` (say stage 2's and its input's).
    shape_s, shape_t : Shape

    Returns
    -------
    float

    Examples
    --------
    >>> import numpy as np
    >>> from ncpkit.datasets import make_creature_pair
    >>> s, t = make_creature_pair(random_state=0)
    >>> p2p = np.arange(s.n_vertices) % t.n_vertices
    >>> map_disagreement(p2p, p2p, s, t)
    0.0
    """
    a = _check_map(p2p_st_a, shape_s, shape_t)
    b = _check_map(p2p_st_b, shape_s, shape_t)
    X = shape_t.vertices
    return float(100.0 * np.linalg.norm(X[a] - X[b], axis=1).mean() / _sqrt_area(shape_t))


def disagreeing_shapes(maps_a: Any, maps_b: Any, shapes: Any, pairs: Any = None, *,
                       factor: float = 3.0, floor: float = 2.0) -> dict:
    """The shapes on which two sets of maps disagree far more than on the others.

    Each shape's disagreement is the median of :func:`map_disagreement` over the pairs
    it is in (as source or as target); a shape is returned when that exceeds ``factor``
    times the median shape's and ``floor``. Label-free: neither set is taken as right.
    Read with stage 2 and its input (the maps it was trained on, or the previous stage's
    maps of new shapes), these are the shapes where one of the two went wrong: a part
    swapped consistently (crossed legs, a pose far from the training shapes') leaves the
    cycle error low, so :func:`cycle_error` does not see it, but it moves the maps.

    Parameters
    ----------
    maps_a, maps_b : mapping (s, t) -> p2p_st
        Two sets of maps between ``shapes`` (:class:`~ncpkit.maps.PairMaps` or dicts).
    shapes : sequence of Shape
    pairs : iterable of (s, t), optional
        The pairs to compare; default every pair in both sets.
    factor : float, default=3.0
        How many times the median shape's disagreement a shape must pass.
    floor : float, default=2.0
        ... and this (x100 units), so that maps agreeing almost everywhere flag nothing.

    Returns
    -------
    dict
        ``{shape index: its median disagreement}``, largest first; empty when none.

    Examples
    --------
    >>> import numpy as np
    >>> from ncpkit.datasets import make_creatures
    >>> shapes = make_creatures(4, 300, random_state=0)
    >>> rng = np.random.default_rng(0)
    >>> a = {(s, t): rng.integers(0, shapes[t].n_vertices, shapes[s].n_vertices)
    ...      for s in range(4) for t in range(4) if s != t}
    >>> b = {(s, t): m if 2 not in (s, t) else np.zeros_like(m)  # shape 2's maps differ
    ...      for (s, t), m in a.items()}
    >>> list(disagreeing_shapes(a, b, shapes))
    [2]
    """
    _check_outlier_rule(factor, floor)
    pairs = ([p for p in maps_a if p in maps_b] if pairs is None
             else [tuple(int(i) for i in p) for p in pairs])
    return _outlier_shapes({(s, t): map_disagreement(maps_a[(s, t)], maps_b[(s, t)], shapes[s],
                                                     shapes[t]) for s, t in pairs},
                           factor, floor)


def _check_outlier_rule(factor: float, floor: float) -> None:
    if factor <= 0 or floor < 0:
        raise ValueError(f"factor must be > 0 and floor >= 0, got {factor} and {floor}")


def _outlier_shapes(per_pair: dict, factor: float, floor: float) -> dict:
    """``{shape: median of its pairs' values}`` of the shapes whose median exceeds
    ``factor`` times the median shape's and ``floor``, largest first."""
    per: dict = {}
    for (s, t), v in per_pair.items():
        per.setdefault(s, []).append(v)
        per.setdefault(t, []).append(v)
    if not per:
        return {}
    median = {i: float(np.median(v)) for i, v in per.items()}
    typical = float(np.median(list(median.values())))
    out = {i: v for i, v in median.items() if v > factor * typical and v > floor}
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def geodesic_distortion(p2p_st: Any, shape_s: Shape, shape_t: Shape, *, n_samples: int = 50,
                        cache: Optional[GeodesicCache] = None) -> float:
    """How far a map is from an isometry: mean change x100 of geodesic distances.

    ``mean_{i<j} |d_s(x_i, x_j) / sqrt(area_s) - d_t(p(x_i), p(x_j)) / sqrt(area_t)| x100``
    over ``n_samples`` farthest-point samples ``x_i`` of ``shape_s`` (the same samples for
    every pair of a shape), ``p = p2p_st``: the unit of :func:`mean_geodesic_error`, with
    no ground truth. Between near-isometric shapes a right map scores low, and a map that
    sends a part to its twin (crossed legs swapped) scores higher, since the distances
    tear where the part joins the rest, even when the swap is consistent over the
    collection (the cycle error cannot see it, and the maps' disagreement cannot say
    which of two maps is wrong); a noisy map scores higher too. Read it to choose
    between two maps of the same pair (:func:`~ncpkit.consensus.less_distorted`), not as
    an accuracy: on non-isometric pairs (two animals) part of it is the shapes' own
    difference.

    Parameters
    ----------
    p2p_st : array-like of int, shape (n_s,)
    shape_s, shape_t : Shape
    n_samples : int, default=50
        Sample points (``n_samples`` geodesic solves on each shape; capped at ``n_s``).
    cache : GeodesicCache, optional
        Where the distance rows are kept (default: the process-wide heat-method cache,
        emptied by :func:`ncpkit.clear_caches`); pass one to reuse the source rows over
        many pairs, or another geodesic method.

    Returns
    -------
    float

    Examples
    --------
    >>> import numpy as np
    >>> from ncpkit.datasets import make_creatures
    >>> from ncpkit.metrics import ground_truth_map
    >>> s, t = make_creatures(2, 300, random_state=0)
    >>> right = geodesic_distortion(ground_truth_map(s, t), s, t)
    >>> shuffled = geodesic_distortion(np.random.default_rng(0).permutation(300), s, t)
    >>> bool(right < shuffled)
    True
    """
    _check_shape(shape_s, "shape_s")
    _check_shape(shape_t, "shape_t")
    p2p = _check_map(p2p_st, shape_s, shape_t)
    if int(n_samples) < 2:
        raise ValueError(f"n_samples must be >= 2, got {n_samples}")
    cache = _default_cache("heat") if cache is None else cache
    idx = subsample_shape(shape_s, min(int(n_samples), shape_s.n_vertices), random_state=0)
    image = p2p[idx]
    d_s = cache.rows(shape_s, idx)[:, idx] / _sqrt_area(shape_s)
    d_t = cache.rows(shape_t, image)[:, image] / _sqrt_area(shape_t)
    upper = np.triu_indices(len(idx), 1)
    return float(100.0 * np.abs(d_s[upper] - d_t[upper]).mean())


#: neighbours per point of the graph :func:`map_tears` reads on a point cloud
_CLOUD_NEIGHBOURS = 6


def _neighbour_pairs(shape: Shape) -> np.ndarray:
    """The pairs of neighbouring vertices: a mesh's edges, a cloud's k-nearest-neighbour
    pairs (``_CLOUD_NEIGHBOURS`` per point)."""
    if shape.is_mesh:
        return shape.edges
    k = min(_CLOUD_NEIGHBOURS, shape.n_vertices - 1)
    _, idx = cKDTree(shape.vertices).query(shape.vertices, k=k + 1)
    return np.column_stack([np.repeat(np.arange(shape.n_vertices), k), idx[:, 1:].ravel()])


def map_tears(p2p_st: Any, shape_s: Shape, shape_t: Shape, *, threshold: float = 0.1
              ) -> float:
    """Where a map tears the surface: the percentage of neighbouring vertices of
    ``shape_s`` whose images on ``shape_t`` are more than ``threshold`` farther apart than
    they are (no labels).

    A right map of two near-isometric shapes is continuous: neighbours land near each
    other, and a noisy map only scatters them a little. A part sent to its twin (crossed
    legs swapped) rips the surface along the seam where the part joins the rest, however
    consistently the swap is made over the collection, and even where it leaves the
    geodesic distances almost unchanged (:func:`geodesic_distortion` is blind to a leg
    swap in a symmetric stance). Neighbours are a mesh's edges or a point cloud's
    6 nearest neighbours; distances are Euclidean, each shape at unit area, so the
    identity map tears nothing however coarse the mesh (two touching parts are close in
    space, so a tear between them is missed, never invented on a mesh; on a cloud the
    nearest neighbours of a hand resting on a hip include hip points, which count as torn
    wherever the target's pose parts them).

    Parameters
    ----------
    p2p_st : array-like of int, shape (n_s,)
    shape_s, shape_t : Shape
    threshold : float, default=0.1
        How much longer than their edge (unit-area units: a tenth of the side of a unit
        square) two neighbours' images must be apart to count as a tear: several edges
        on 5000-vertex humans (an edge is about 0.02 there). Non-isometric pairs stretch
        some edges that much everywhere, which :func:`torn_shapes` (relative) allows for.

    Returns
    -------
    float
        Percent of the neighbouring pairs, in ``[0, 100]``.

    Examples
    --------
    >>> import numpy as np
    >>> from ncpkit.datasets import make_creatures
    >>> shape = make_creatures(1, 300, random_state=0)[0]
    >>> map_tears(np.arange(300), shape, shape)  # the identity stretches no edge
    0.0
    >>> bool(map_tears(np.random.default_rng(0).permutation(300), shape, shape) > 50)
    True
    """
    _check_shape(shape_s, "shape_s")
    _check_shape(shape_t, "shape_t")
    p2p = _check_map(p2p_st, shape_s, shape_t)
    if not threshold > 0:
        raise ValueError(f"threshold must be > 0, got {threshold}")
    nb = _neighbour_pairs(shape_s)
    if not len(nb):
        return 0.0
    v = shape_t.vertices
    image = np.linalg.norm(v[p2p[nb[:, 0]]] - v[p2p[nb[:, 1]]], axis=1) / _sqrt_area(shape_t)
    edge = np.linalg.norm(shape_s.vertices[nb[:, 0]] - shape_s.vertices[nb[:, 1]], axis=1)
    return float(100.0 * np.mean(image - edge / _sqrt_area(shape_s) > threshold))


def torn_shapes(maps: Any, shapes: Any, pairs: Any = None, *, factor: float = 3.0,
                floor: float = 0.5, threshold: float = 0.1, input_maps: Any = None) -> dict:
    """The shapes whose maps tear the surface far more than the other shapes' do.

    Each shape's tears are the median of :func:`map_tears` over the pairs it is in (as
    source or as target); a shape is returned when that exceeds ``factor`` times the
    median shape's and ``floor``: the outlier rule of :func:`disagreeing_shapes`, on one
    set of maps. It sees a part swapped the same way in every pair of a shape even where
    two stages agree on the swap (so :func:`disagreeing_shapes` cannot see it) and the
    distances hardly change (so :func:`geodesic_distortion` cannot either).

    Parameters
    ----------
    maps : mapping (s, t) -> p2p_st
    shapes : sequence of Shape
    pairs : iterable of (s, t), optional
        The pairs to read; default every pair of ``maps``.
    factor : float, default=3.0
    floor : float, default=0.5
        Percent of torn neighbours a shape must also pass, so that maps that hardly tear
        anywhere flag nothing.
    threshold : float, default=0.1
        See :func:`map_tears`.
    input_maps : mapping (s, t) -> p2p_st, optional
        Another set of maps of the same pairs (a stage's input): keep only the shapes
        whose median tears under ``maps`` exceed their median under ``input_maps``, over
        the same pairs. A shape both sets tear (a part both swap, a shape whose maps
        stretch everywhere) is then not blamed on ``maps``.

    Returns
    -------
    dict
        ``{shape index: its median tears (percent)}``, largest first; empty when none.

    Examples
    --------
    >>> import numpy as np
    >>> from ncpkit.datasets import make_creatures
    >>> from ncpkit.metrics import ground_truth_map
    >>> shapes = make_creatures(4, 300, random_state=0)
    >>> maps = {(s, t): ground_truth_map(shapes[s], shapes[t])
    ...         for s in range(4) for t in range(4) if s != t}
    >>> rng = np.random.default_rng(0)
    >>> maps = {(s, t): m if s != 1 else rng.permutation(m) for (s, t), m in maps.items()}
    >>> read = [(1, 0), (1, 2), (1, 3), (0, 2), (2, 3), (3, 0)]
    >>> list(torn_shapes(maps, shapes, read))
    [1]
    >>> torn_shapes(maps, shapes, read, input_maps=maps)  # as torn under its input
    {}
    """
    _check_outlier_rule(factor, floor)
    pairs = list(maps) if pairs is None else [tuple(int(i) for i in p) for p in pairs]

    def tears(maps_: Any, s: int, t: int) -> float:
        return map_tears(maps_[(s, t)], shapes[s], shapes[t], threshold=threshold)

    if input_maps is not None:
        missing = [p for p in pairs if p not in input_maps]
        if missing:
            raise KeyError(f"input_maps holds no map for pairs {missing[:3]}")
    out = _outlier_shapes({(s, t): tears(maps, s, t) for s, t in pairs}, factor, floor)
    if input_maps is not None and out:
        before = {(s, t): tears(input_maps, s, t) for s, t in pairs if s in out or t in out}
        out = {i: v for i, v in out.items()
               if v > np.median([b for p, b in before.items() if i in p])}
    return out


def _check_embedding(G: Any, n: int, name: str) -> np.ndarray:
    G = np.asarray(G, dtype=np.float64)
    if G.ndim == 1:
        G = G[:, None]
    if G.ndim != 2 or G.shape[0] != n:
        raise ValueError(f"the embedding must have one row per vertex of {name!r} ({n}), "
                         f"got shape {G.shape}")
    if not np.isfinite(G).all():
        raise ValueError(f"the embedding of {name!r} has non-finite values")
    return G


def embedding_dirichlet(G: Any, shape: Shape) -> float:
    """Mean per-channel Rayleigh quotient of an embedding (supplement, E_Dirichlet).

    ``E(G) = 1/d sum_i (G_i^T W G_i) / (G_i^T A G_i)`` over the ``d`` channels ``G_i``, with
    ``W`` the cotangent stiffness and ``A`` the lumped mass of ``shape`` (robust-laplacian's,
    the project's Laplacian). Smooth channels score low: a channel proportional to the
    ``j``-th eigenfunction scores ``lambda_j``. The value is scale-free per channel but not
    translation-free (a constant offset adds mass, not energy), so compare embeddings of
    shapes normalised the same way (the loaders' shapes are centred and unit-area).
    Channels that are zero everywhere are skipped.

    Parameters
    ----------
    G : array-like, shape (n_vertices, d)
        Per-vertex embedding: the coordinates, or a network's features.
    shape : Shape

    Returns
    -------
    float

    Examples
    --------
    >>> from ncpkit.datasets import make_creature_pair
    >>> from ncpkit.geometry import compute_operators
    >>> s, _ = make_creature_pair(random_state=0)
    >>> ops = compute_operators(s, k=6)
    >>> bool(abs(embedding_dirichlet(ops.evecs[:, 3], s) - ops.evals[3]) < 1e-6)
    True
    """
    _check_shape(shape, "shape")
    G = _check_embedding(G, shape.n_vertices, shape.name)
    W, mass = laplacian_and_mass(shape)
    den = np.einsum("ij,ij->j", G, mass[:, None] * G)
    keep = den > 0
    if not keep.any():
        raise ValueError(f"the embedding of {shape.name!r} is zero everywhere")
    num = np.einsum("ij,ij->j", G[:, keep], W @ G[:, keep])
    return float(np.mean(num / den[keep]))


def embedding_min_distance(G: Any) -> float:
    """Smallest distance between two points of an embedding scaled into the unit sphere.

    The supplement's injectivity measure: centre the embedding at its mean, divide by the
    largest norm, and take the minimum over points of the distance to their nearest
    neighbour. ``0`` means two vertices share an embedding (the nearest-neighbour map
    cannot separate them).

    Parameters
    ----------
    G : array-like, shape (n_points, d)

    Returns
    -------
    float

    Examples
    --------
    >>> embedding_min_distance([[0.0, 0.0], [1.0, 0.0], [0.0, 3.0]])
    0.5
    """
    from scipy.spatial import cKDTree

    G = np.asarray(G, dtype=np.float64)
    if G.ndim != 2 or len(G) < 2:
        raise ValueError(f"the embedding must be 2-D with at least 2 points, got shape "
                         f"{G.shape}")
    if not np.isfinite(G).all():
        raise ValueError("the embedding has non-finite values")
    G = G - G.mean(axis=0)
    radius = np.linalg.norm(G, axis=1).max()
    if radius == 0:
        return 0.0
    d, _ = cKDTree(G / radius).query(G / radius, k=2)
    return float(d[:, 1].min())
