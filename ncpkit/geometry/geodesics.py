"""Geodesic distances on meshes and point clouds.

Three methods, one interface (:class:`GeodesicSolver`):

``"heat"`` (default)
    The heat method of Crane et al. (2013) through :mod:`potpourri3d`
    (``MeshHeatMethodDistanceSolver`` on the intrinsic Delaunay "robust" Laplacian for
    meshes, ``PointCloudHeatSolver`` for clouds). One sparse factorisation per shape,
    then two back-substitutions per source. On a unit icosphere with 2562 vertices the
    median relative error against great-circle distances is about 0.2 % (see
    ``benchmarks/operators.py`` and ``doc/operators.md``). Not exactly symmetric:
    :meth:`GeodesicSolver.matrix` symmetrises.
``"dijkstra"``
    Shortest paths along mesh edges (``scipy.sparse.csgraph.dijkstra``; kNN graph for
    clouds). Exact on the graph, an over-estimate of the surface distance (a few %
    on regular meshes).
``"exact"``
    The exact polyhedral geodesics of Mitchell-Mount-Papadimitriou through the optional
    ``tvb-gdist`` package (``pip install tvb-gdist``); meshes only, slowest.

Memory is bounded: :meth:`GeodesicSolver.pairwise` only keeps ``chunk_size`` distance
rows at a time, and :meth:`GeodesicSolver.matrix` refuses shapes above
``max_matrix_vertices`` vertices. :class:`GeodesicCache` keeps rows across calls (many
pairs with one target) within ``max_bytes`` and solves them ``block_bytes`` at a time.
"""

from __future__ import annotations

from typing import Any, Callable, Iterator, Optional, Tuple

import numpy as np
import scipy.sparse as sp

from .._lru import LRUCache
from ..shape import Shape, ShapeError
from ..validation import check_indices

__all__ = ["GeodesicSolver", "GeodesicCache", "geodesic_distances", "paired_distances",
           "GEODESIC_METHODS"]

GEODESIC_METHODS = ("heat", "dijkstra", "exact")


class GeodesicSolver:
    """Geodesic distances from vertices of one shape.

    Parameters
    ----------
    shape : Shape
        A mesh, or a point cloud (``"heat"`` and ``"dijkstra"`` only).
    method : {"heat", "dijkstra", "exact"}, default="heat"
        See the module docstring.
    t_coef : float, default=1.0
        Heat-method time step as a multiple of the squared mean edge length.
    n_neighbors : int, default=10
        Graph degree for ``"dijkstra"`` on point clouds.
    chunk_size : int, default=256
        Number of distance rows held at once by :meth:`pairwise`.
    max_matrix_vertices : int, default=15000
        Size above which :meth:`matrix` refuses to build a dense n x n matrix.

    Attributes
    ----------
    method : str
    shape : Shape
    n_vertices : int

    Examples
    --------
    >>> import trimesh
    >>> from ncpkit import Shape
    >>> m = trimesh.creation.icosphere(3)
    >>> solver = GeodesicSolver(Shape(m.vertices, m.faces, name="sphere"))
    >>> solver.rows([0, 1]).shape
    (2, 642)
    """

    def __init__(self, shape: Shape, method: str = "heat", *, t_coef: float = 1.0,
                 n_neighbors: int = 10, chunk_size: int = 256,
                 max_matrix_vertices: int = 15000) -> None:
        if not isinstance(shape, Shape):
            raise TypeError(f"GeodesicSolver expects a Shape, got {type(shape).__name__}")
        if method not in GEODESIC_METHODS:
            raise ValueError(f"method must be one of {GEODESIC_METHODS}, got {method!r}")
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        self.shape = shape
        self.method = method
        self.n_vertices = shape.n_vertices
        self.t_coef = float(t_coef)
        self.n_neighbors = int(n_neighbors)
        self.chunk_size = int(chunk_size)
        self.max_matrix_vertices = int(max_matrix_vertices)
        self._solver = None
        self._graph = None
        if method == "exact":
            if not shape.is_mesh:
                raise ShapeError(f"shape {shape.name!r} is a point cloud: method='exact' "
                                 "needs a mesh (use 'heat' or 'dijkstra')")
            try:
                import gdist  # noqa: F401
            except ImportError:
                raise ImportError("method='exact' needs the optional package tvb-gdist: "
                                  "pip install tvb-gdist") from None

    def __repr__(self) -> str:
        return f"GeodesicSolver({self.shape.name!r}, method={self.method!r})"

    # ------------------------------------------------------------------ backends
    def _heat_solver(self):
        if self._solver is None:
            import potpourri3d as pp3d

            v = np.ascontiguousarray(self.shape.vertices, dtype=np.float64)
            if self.shape.is_mesh:
                f = np.ascontiguousarray(self.shape.faces, dtype=np.int64)
                self._solver = pp3d.MeshHeatMethodDistanceSolver(v, f, t_coef=self.t_coef)
            else:
                self._solver = pp3d.PointCloudHeatSolver(v, t_coef=self.t_coef)
        return self._solver

    def _edge_graph(self) -> sp.csr_matrix:
        if self._graph is None:
            v = self.shape.vertices
            n = self.n_vertices
            if self.shape.is_mesh:
                e = self.shape.edges
            else:
                from scipy.spatial import cKDTree

                k = min(self.n_neighbors, n - 1)
                _, idx = cKDTree(v).query(v, k=k + 1)
                e = np.stack([np.repeat(np.arange(n), k), idx[:, 1:].ravel()], axis=1)
            w = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
            g = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
            self._graph = g.maximum(g.T).tocsr()  # symmetric, duplicates collapsed
        return self._graph

    def _rows_block(self, sources: np.ndarray) -> np.ndarray:
        """Distances ``(len(sources), n)`` for one block of sources."""
        n = self.n_vertices
        if self.method == "dijkstra":
            from scipy.sparse.csgraph import dijkstra

            out = dijkstra(self._edge_graph(), directed=False, indices=sources)
            out = np.atleast_2d(out)
        elif self.method == "heat":
            solver = self._heat_solver()
            out = np.empty((len(sources), n))
            for r, s in enumerate(sources):  # one back-substitution per source
                out[r] = solver.compute_distance(int(s))
        else:
            import gdist

            v = np.ascontiguousarray(self.shape.vertices, dtype=np.float64)
            f = np.ascontiguousarray(self.shape.faces, dtype=np.int32)
            out = np.empty((len(sources), n))
            for r, s in enumerate(sources):
                out[r] = gdist.compute_gdist(v, f, source_indices=np.array([s], np.int32))
        out = np.maximum(out, 0.0)
        out[np.arange(len(sources)), sources] = 0.0
        return out

    def _check_indices(self, idx, what: str) -> np.ndarray:
        return check_indices(idx, self.n_vertices, name=what, shape_name=self.shape.name)

    def _iter_rows(self, sources: np.ndarray) -> Iterator[Tuple[int, np.ndarray]]:
        for start in range(0, len(sources), self.chunk_size):
            yield start, self._rows_block(sources[start:start + self.chunk_size])

    # ------------------------------------------------------------------ public
    def rows(self, sources) -> np.ndarray:
        """Distances from each source to every vertex.

        Parameters
        ----------
        sources : array-like of int, shape (s,)

        Returns
        -------
        ndarray of shape (s, n_vertices), float64
        """
        src = self._check_indices(sources, "sources")
        out = np.empty((len(src), self.n_vertices))
        for start, block in self._iter_rows(src):
            out[start:start + len(block)] = block
        return out

    def pairwise(self, a, b) -> np.ndarray:
        """Distances ``d(a[k], b[k])`` between paired vertices.

        Distances are computed from the side with fewer distinct vertices (one row per
        distinct vertex, ``chunk_size`` rows in memory at a time), so the cost is
        ``min(#unique(a), #unique(b))`` solves and never an ``n x n`` matrix.

        Parameters
        ----------
        a, b : array-like of int, shape (m,)

        Returns
        -------
        ndarray of shape (m,), float64
        """
        a = self._check_indices(a, "a")
        b = self._check_indices(b, "b")
        if a.shape != b.shape:
            raise ValueError(f"a and b must have the same length, got {len(a)} and {len(b)}")
        ua, inv_a = np.unique(a, return_inverse=True)
        ub, inv_b = np.unique(b, return_inverse=True)
        if len(ub) < len(ua):  # symmetric distance: solve from the smaller side
            a, b, ua, inv_a = b, a, ub, inv_b
        out = np.empty(len(a))
        order = np.argsort(inv_a, kind="stable")
        bounds = np.searchsorted(inv_a[order], np.arange(len(ua) + 1))
        for start, block in self._iter_rows(ua):
            lo, hi = bounds[start], bounds[start + len(block)]
            sel = order[lo:hi]
            out[sel] = block[inv_a[sel] - start, b[sel]]
        return out

    def matrix(self, dtype=np.float32) -> np.ndarray:
        """The full symmetric ``(n, n)`` distance matrix.

        ``"heat"`` distances are symmetrised as ``(D + D.T) / 2``. Refused above
        ``max_matrix_vertices`` vertices (use :meth:`rows` or :meth:`pairwise`).
        """
        n = self.n_vertices
        if n > self.max_matrix_vertices:
            raise ValueError(
                f"shape {self.shape.name!r} has {n} vertices: a dense geodesic matrix "
                f"would need {n * n * np.dtype(dtype).itemsize / 2**30:.1f} GiB; the "
                f"limit is max_matrix_vertices={self.max_matrix_vertices}. Use rows() or "
                "pairwise() instead")
        out = np.empty((n, n), dtype=dtype)
        for start, block in self._iter_rows(np.arange(n)):
            out[start:start + len(block)] = block
        if self.method != "dijkstra":
            # in-place symmetrisation by row blocks keeps the peak at one matrix
            for start in range(0, n, self.chunk_size):
                stop = min(start + self.chunk_size, n)
                upper = out[start:stop, start:]
                lower = out[start:, start:stop].T
                avg = 0.5 * (upper + lower)
                out[start:stop, start:] = avg
                out[start:, start:stop] = avg.T
        np.fill_diagonal(out, 0)
        return out


def geodesic_distances(shape: Shape, sources, method: str = "heat", **kwargs) -> np.ndarray:
    """Geodesic distances ``(len(sources), n)`` from ``sources`` to every vertex.

    Shorthand for ``GeodesicSolver(shape, method, **kwargs).rows(sources)``.
    """
    return GeodesicSolver(shape, method, **kwargs).rows(sources)


def paired_distances(sources: np.ndarray, targets: np.ndarray,
                     rows_of: Callable[[np.ndarray], np.ndarray], step: int) -> np.ndarray:
    """``d(sources[k], targets[k])`` from distance rows of the distinct sources, ``step``
    rows at a time.

    Parameters
    ----------
    sources, targets : ndarray of int, shape (m,)
        Checked vertex indices.
    rows_of : callable
        ``rows_of(u)`` gives the distances ``(len(u), n)`` from the vertices ``u``.
    step : int
        Most rows requested (and held) at once.

    Returns
    -------
    ndarray of shape (m,), float64
    """
    step = max(1, int(step))
    u, inv = np.unique(sources, return_inverse=True)
    order = np.argsort(inv, kind="stable")
    bounds = np.searchsorted(inv[order], np.arange(len(u) + 1))
    out = np.empty(len(sources))
    for start in range(0, len(u), step):
        block = rows_of(u[start:start + step])
        sel = order[bounds[start]:bounds[min(start + step, len(u))]]
        out[sel] = block[inv[sel] - start, targets[sel]]
    return out


class GeodesicCache:
    """Geodesic distance rows kept across many pairs, keyed by shape content.

    Evaluating a collection calls for the distances from the same ground-truth vertices
    of a target shape again and again (one target, many sources). The cache keeps one
    :class:`GeodesicSolver` per shape and the distance rows already computed
    (``float32``), and drops the least recently used shapes beyond ``max_bytes``.

    Memory is bounded whatever the number of ground-truth points: :meth:`pairwise` solves
    and holds at most ``block_bytes`` of new rows at a time (at least one row, plus the
    float64 block while it is solved), and a shape's rows are stored only while its total
    stays within ``max_bytes`` (the rest are solved again when asked for).

    Parameters
    ----------
    method : {"heat", "dijkstra", "exact"}, default="heat"
        Passed to :class:`GeodesicSolver`.
    max_bytes : int, default=512 MiB
        Bound on the memory of the stored rows.
    max_solvers : int, default=32
        Number of per-shape solvers (with their factorisations) kept.
    block_bytes : int, default=64 MiB
        Bound on the rows solved and held at once by :meth:`pairwise` (also bounded by
        ``max_bytes``).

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
                 max_solvers: int = 32, block_bytes: int = 64 * 2**20) -> None:
        if method not in GEODESIC_METHODS:
            raise ValueError(f"method must be one of {GEODESIC_METHODS}, got {method!r}")
        self.method = method
        self.block_bytes = int(block_bytes)
        self._solvers = LRUCache(max_items=int(max_solvers))
        # content hash -> tuple of blocks (sorted sources, float32 rows)
        self._rows = LRUCache(max_bytes=int(max_bytes), sizeof=_blocks_nbytes)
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

    def solver(self, shape: Shape) -> GeodesicSolver:
        """The (cached) :class:`GeodesicSolver` of ``shape``."""
        return self._solvers.get_or_compute(shape.content_hash(),
                                            lambda: GeodesicSolver(shape, method=self.method))

    def block_rows(self, n_vertices: int) -> int:
        """Rows of ``n_vertices`` float32 distances solved at once by :meth:`pairwise`."""
        budget = min(self.block_bytes, self.max_bytes)
        return max(1, int(budget // (4 * max(int(n_vertices), 1))))

    def rows(self, shape: Shape, sources: Any) -> np.ndarray:
        """Distances ``(len(sources), n)`` (float32) from ``sources``, computing only the
        rows not already stored (all at once: pass a block, or use :meth:`pairwise`)."""
        src = check_indices(sources, shape.n_vertices, name="sources", shape_name=shape.name)
        n = shape.n_vertices
        out = np.empty((len(src), n), dtype=np.float32)
        if src.size == 0:
            return out
        key = shape.content_hash()
        blocks = self._rows.get(key, ())
        found = np.zeros(len(src), dtype=bool)
        for b_src, b_d in blocks:
            pos = np.minimum(np.searchsorted(b_src, src), len(b_src) - 1)
            hit = ~found & (b_src[pos] == src)
            out[hit] = b_d[pos[hit]]
            found |= hit
        if not found.all():
            need = np.unique(src[~found])
            new_d = self.solver(shape).rows(need).astype(np.float32)
            self.n_solves += len(need)
            out[~found] = new_d[np.searchsorted(need, src[~found])]
            if _blocks_nbytes(blocks) + new_d.nbytes <= self.max_bytes:
                self._rows.put(key, tuple(blocks) + ((need, new_d),))
        return out

    def pairwise(self, shape: Shape, sources: Any, targets: Any) -> np.ndarray:
        """Distances ``d(sources[k], targets[k])`` on ``shape``; rows are solved (and
        stored) from ``sources``, so pass the side that repeats across calls there.
        At most :meth:`block_rows` new rows are held at a time."""
        src = check_indices(sources, shape.n_vertices, name="sources", shape_name=shape.name)
        tgt = check_indices(targets, shape.n_vertices, name="targets", shape_name=shape.name)
        if src.shape != tgt.shape:
            raise ValueError(f"sources and targets must have the same length, got "
                             f"{len(src)} and {len(tgt)}")
        return paired_distances(src, tgt, lambda u: self.rows(shape, u),
                                self.block_rows(shape.n_vertices))


def _blocks_nbytes(blocks: tuple) -> int:
    return int(sum(d.nbytes for _, d in blocks))
