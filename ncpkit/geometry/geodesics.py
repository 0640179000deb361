"""Geodesic distances on meshes and point clouds.

Four methods, one interface (:class:`GeodesicSolver`):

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
``"exact_near"``
    Exact (MMP) distances up to ``near_radius * sqrt(area)`` from every vertex, heat
    distances beyond; meshes only, ``tvb-gdist`` as for ``"exact"``. For scoring maps,
    whose errors are mostly a few edge lengths: there the heat method under-estimates
    (by 7-13 % below 0.02 * sqrt(area), about 1.4 mean edge lengths, on FAUST_r; see
    ``doc/operators.md``), while beyond a tenth of ``sqrt(area)`` it is within 1-2 % of
    exact. One local MMP sweep per shape (``gdist.local_gdist_matrix``: about 12 s at 5k
    vertices), then rows cost what heat rows cost.

Memory is bounded: :meth:`GeodesicSolver.pairwise` only keeps ``chunk_size`` distance
rows at a time, and :meth:`GeodesicSolver.matrix` refuses shapes above
``max_matrix_vertices`` vertices. :class:`GeodesicCache` keeps rows across calls (many
pairs with one target) within ``max_bytes`` and solves them ``block_bytes`` at a time;
with ``disk=True`` it also keeps them on disk, shared by processes (see
:class:`GeodesicCache`).
"""

from __future__ import annotations

import functools
import hashlib
import os
import tempfile
import warnings
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Iterator, Optional, Tuple

import numpy as np
import scipy.sparse as sp

from .. import _cache
from .._lru import LRUCache
from ..shape import Shape, ShapeError
from ..validation import check_indices

__all__ = ["GeodesicSolver", "GeodesicCache", "geodesic_distances", "paired_distances",
           "GEODESIC_METHODS"]

GEODESIC_METHODS = ("heat", "dijkstra", "exact", "exact_near")
_DISK_FOLDER = "geodesics"
_DISK_FORMAT = 1  # bump when the layout or the stored values change
_BACKENDS = {"heat": ("potpourri3d",), "dijkstra": ("scipy",), "exact": ("tvb-gdist",),
             "exact_near": ("tvb-gdist", "potpourri3d")}
_cache.register_disk_folder(_DISK_FOLDER)


class GeodesicSolver:
    """Geodesic distances from vertices of one shape.

    Parameters
    ----------
    shape : Shape
        A mesh, or a point cloud (``"heat"`` and ``"dijkstra"`` only).
    method : {"heat", "dijkstra", "exact", "exact_near"}, default="heat"
        See the module docstring.
    t_coef : float, default=1.0
        Heat-method time step as a multiple of the squared mean edge length.
    near_radius : float, default=0.1
        ``"exact_near"``: the radius of the exact distances, in units of
        ``sqrt(shape.area)`` (ignored by the other methods).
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
                 near_radius: float = 0.1, n_neighbors: int = 10, chunk_size: int = 256,
                 max_matrix_vertices: int = 15000) -> None:
        if not isinstance(shape, Shape):
            raise TypeError(f"GeodesicSolver expects a Shape, got {type(shape).__name__}")
        if method not in GEODESIC_METHODS:
            raise ValueError(f"method must be one of {GEODESIC_METHODS}, got {method!r}")
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        if not (np.isfinite(near_radius) and near_radius > 0):
            raise ValueError(f"near_radius must be a positive number, got {near_radius!r}")
        self.shape = shape
        self.method = method
        self.n_vertices = shape.n_vertices
        self.t_coef = float(t_coef)
        self.near_radius = float(near_radius)
        self.n_neighbors = int(n_neighbors)
        self.chunk_size = int(chunk_size)
        self.max_matrix_vertices = int(max_matrix_vertices)
        self._solver = None
        self._graph = None
        self._near = None
        if method in ("exact", "exact_near"):
            if not shape.is_mesh:
                raise ShapeError(f"shape {shape.name!r} is a point cloud: method={method!r} "
                                 "needs a mesh (use 'heat' or 'dijkstra')")
            try:
                import gdist  # noqa: F401
            except ImportError:
                raise ImportError(f"method={method!r} needs the optional package tvb-gdist: "
                                  "pip install tvb-gdist") from None

    def __repr__(self) -> str:
        return f"GeodesicSolver({self.shape.name!r}, method={self.method!r})"

    def options_key(self) -> str:
        """A file-name-safe key of everything but the shape that the rows depend on: the
        method, its options and the version of its backend package.

        Examples
        --------
        >>> import trimesh
        >>> from ncpkit import Shape
        >>> m = trimesh.creation.icosphere(1)
        >>> GeodesicSolver(Shape(m.vertices, m.faces)).options_key()
        'heat-...'
        """
        version = _backend_version(self.method)
        opts = f"{self.method}|t={self.t_coef!r}|k={self.n_neighbors}|{version}|{_DISK_FORMAT}"
        if self.method == "exact_near":
            opts += f"|r={self.near_radius!r}"
        return f"{self.method}-{hashlib.sha1(opts.encode()).hexdigest()[:16]}"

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

    def _near_matrix(self) -> sp.csr_matrix:
        """Exact distances within ``near_radius * sqrt(area)`` of every vertex (sparse,
        symmetric; the diagonal and everything farther are not stored)."""
        if self._near is None:
            import gdist

            v = np.ascontiguousarray(self.shape.vertices, dtype=np.float64)
            f = np.ascontiguousarray(self.shape.faces, dtype=np.int32)
            radius = self.near_radius * float(np.sqrt(self.shape.area))
            self._near = sp.csr_matrix(gdist.local_gdist_matrix(v, f, max_distance=radius))
        return self._near

    def _rows_block(self, sources: np.ndarray) -> np.ndarray:
        """Distances ``(len(sources), n)`` for one block of sources."""
        n = self.n_vertices
        if self.method == "dijkstra":
            from scipy.sparse.csgraph import dijkstra

            out = dijkstra(self._edge_graph(), directed=False, indices=sources)
            out = np.atleast_2d(out)
        elif self.method in ("heat", "exact_near"):
            solver = self._heat_solver()
            out = np.empty((len(sources), n))
            for r, s in enumerate(sources):  # one back-substitution per source
                out[r] = solver.compute_distance(int(s))
            if self.method == "exact_near":  # exact where the sweep reached
                near = self._near_matrix()[sources].tocoo()
                out[near.row, near.col] = near.data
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
    """Geodesic distance rows kept across many pairs (and, optionally, processes), keyed
    by shape content.

    Evaluating a collection calls for the distances from the same ground-truth vertices
    of a target shape again and again (one target, many sources). The cache keeps one
    :class:`GeodesicSolver` per shape and the distance rows already computed
    (``float32``), and drops the least recently used shapes beyond ``max_bytes``.

    Memory is bounded whatever the number of ground-truth points: :meth:`pairwise` solves
    and holds at most ``block_bytes`` of new rows at a time (at least one row, plus the
    float64 block while it is solved), and a shape's rows are stored only while its total
    stays within ``max_bytes`` (the rest are solved again when asked for).

    With ``disk=True`` every solved block of rows is also written to
    ``<cache folder>/geodesics/<method-options>/<content hash>/`` (the cache folder is
    :func:`ncpkit.get_cache_dir`; nothing is written when it is ``None``), as a float32
    ``<block>.rows.npy`` and its sorted source vertices ``<block>.src.npy``; rows missing
    from memory are read from there (memory-mapped, only the rows asked for) before any
    is solved, and only the rows found nowhere are solved, as a new block. Each file is
    written to a temporary file and moved into place with :func:`os.replace`, the index
    (``.src.npy``) after the rows, so a process never sees half a block; a block whose
    files are missing or unreadable is a miss. The stored values are exactly those the
    in-memory cache returns (float32), so results are bit-identical with and without the
    disk layer. ``ncpkit.clear_caches(disk=True)`` deletes the folder.

    Parameters
    ----------
    method : {"heat", "dijkstra", "exact", "exact_near"}, default="heat"
        Passed to :class:`GeodesicSolver`.
    max_bytes : int, default=512 MiB
        Bound on the memory of the stored rows.
    max_solvers : int, default=32
        Number of per-shape solvers (with their factorisations) kept.
    block_bytes : int, default=64 MiB
        Bound on the rows solved and held at once by :meth:`pairwise` (also bounded by
        ``max_bytes``).
    disk : bool, default=False
        Keep the rows on disk too. Off by default for users: the ground truth of one
        5k-vertex target takes about 70 MiB (FAUST_r, SMAL_r and SCAPE_r together several
        GiB, see ``DEVELOPERS.md``), which should not fill a home folder unasked, and a
        few evaluations of one's own shapes gain little from it. The benchmarks, which
        evaluate the same targets run after run, turn it on.

    Attributes
    ----------
    n_solves : int
        Distance rows solved so far.
    n_disk_reads : int
        Distance rows read from disk so far.

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> s, t = make_creatures(2, 300, random_state=0)
    >>> cache = GeodesicCache()
    >>> d = cache.pairwise(t, t.correspondence[:5], t.correspondence[:5])
    >>> float(abs(d).max())
    0.0

    On disk, a second cache (another process, say) reads the rows instead of solving:

    >>> d1 = GeodesicCache(disk=True).rows(t, [0, 7])
    >>> other = GeodesicCache(disk=True)
    >>> bool((other.rows(t, [7, 0]) == d1[::-1]).all()), other.n_solves, other.n_disk_reads
    (True, 0, 2)
    """

    def __init__(self, method: str = "heat", *, max_bytes: int = 512 * 2**20,
                 max_solvers: int = 32, block_bytes: int = 64 * 2**20,
                 disk: bool = False) -> None:
        if method not in GEODESIC_METHODS:
            raise ValueError(f"method must be one of {GEODESIC_METHODS}, got {method!r}")
        self.method = method
        self.block_bytes = int(block_bytes)
        self.disk = bool(disk)
        self._solvers = LRUCache(max_items=int(max_solvers))
        # content hash -> tuple of blocks (sorted sources, float32 rows)
        self._rows = LRUCache(max_bytes=int(max_bytes), sizeof=_blocks_nbytes)
        self.n_solves = 0  # distance rows computed so far (for tests and benchmarks)
        self.n_disk_reads = 0  # distance rows read from disk so far
        self._warned = False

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
                f"{self.nbytes / 2**20:.1f} MiB{', disk' if self.disk else ''})")

    @property
    def nbytes(self) -> int:
        """Memory held by the stored distance rows."""
        return self._rows.nbytes

    def clear(self) -> None:
        """Forget every solver and distance row held in memory (the disk layer stays:
        ``ncpkit.clear_caches(disk=True)`` deletes it)."""
        self._solvers.clear()
        self._rows.clear()

    def solver(self, shape: Shape) -> GeodesicSolver:
        """The (cached) :class:`GeodesicSolver` of ``shape``."""
        return self._solvers.get_or_compute(shape.content_hash(),
                                            lambda: GeodesicSolver(shape, method=self.method))

    def disk_path(self, shape: Shape) -> Optional[Path]:
        """The folder of ``shape``'s rows on disk, or ``None`` when ``disk`` is off or
        disk caching is off (:func:`ncpkit.set_cache_dir`)."""
        root = _cache.disk_folder(_DISK_FOLDER) if self.disk else None
        if root is None:
            return None
        return root / self.solver(shape).options_key() / shape.content_hash()

    def block_rows(self, n_vertices: int) -> int:
        """Rows of ``n_vertices`` float32 distances solved at once by :meth:`pairwise`."""
        budget = min(self.block_bytes, self.max_bytes)
        return max(1, int(budget // (4 * max(int(n_vertices), 1))))

    def rows(self, shape: Shape, sources: Any) -> np.ndarray:
        """Distances ``(len(sources), n)`` (float32) from ``sources``: from memory, then
        from disk (``disk=True``), solving only the rows found in neither (all at once:
        pass a block, or use :meth:`pairwise`)."""
        src = check_indices(sources, shape.n_vertices, name="sources", shape_name=shape.name)
        n = shape.n_vertices
        out = np.empty((len(src), n), dtype=np.float32)
        if src.size == 0:
            return out
        key = shape.content_hash()
        blocks = self._rows.get(key, ())
        found = np.zeros(len(src), dtype=bool)
        for b_src, b_d in blocks:
            _fill_from_block(out, found, src, b_src, b_d)
        if found.all():
            return out
        folder = self.disk_path(shape)
        if folder is not None:
            before = found.copy()
            for b_src, b_d in _disk_blocks(folder, n):
                _fill_from_block(out, found, src, b_src, b_d)
                if found.all():
                    break
            got = found & ~before
            if got.any():
                u = np.unique(src[got])
                self.n_disk_reads += len(u)
                blocks = self._store(key, blocks, u, out[got][_first_of(src[got], u)])
        if not found.all():
            need = np.unique(src[~found])
            new_d = self.solver(shape).rows(need).astype(np.float32)
            self.n_solves += len(need)
            out[~found] = new_d[np.searchsorted(need, src[~found])]
            self._store(key, blocks, need, new_d)
            if folder is not None:
                self._write_block(folder, need, new_d)
        return out

    def _store(self, key: str, blocks: tuple, b_src: np.ndarray, b_d: np.ndarray) -> tuple:
        """Add a block to the in-memory rows of ``key`` if it fits; the blocks now held."""
        if _blocks_nbytes(blocks) + b_d.nbytes <= self.max_bytes:
            blocks = tuple(blocks) + ((b_src, b_d),)
            self._rows.put(key, blocks)
        return blocks

    def _write_block(self, folder: Path, b_src: np.ndarray, b_d: np.ndarray) -> None:
        name = hashlib.sha1(np.ascontiguousarray(b_src, dtype=np.int64).tobytes()
                            ).hexdigest()[:20]
        try:
            folder.mkdir(parents=True, exist_ok=True)
            _atomic_save(folder / f"{name}.rows.npy", b_d)
            _atomic_save(folder / f"{name}.src.npy", b_src.astype(np.int64))  # index last
        except OSError as exc:  # a read-only or full cache folder: keep going, in memory
            if not self._warned:
                warnings.warn(f"GeodesicCache: cannot write geodesic rows to {folder}: "
                              f"{exc}", RuntimeWarning, stacklevel=3)
                self._warned = True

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


@functools.lru_cache(maxsize=None)
def _backend_version(method: str) -> str:
    versions = []
    for package in _BACKENDS[method]:
        try:
            versions.append(metadata.version(package))
        except metadata.PackageNotFoundError:
            versions.append("unknown")
    return "+".join(versions)


def _fill_from_block(out: np.ndarray, found: np.ndarray, src: np.ndarray,
                     b_src: np.ndarray, b_d: np.ndarray) -> None:
    """Copy into ``out`` the rows of ``src`` not yet ``found`` that the block holds."""
    pos = np.minimum(np.searchsorted(b_src, src), len(b_src) - 1)
    hit = ~found & (b_src[pos] == src)
    if hit.any():
        out[hit] = b_d[pos[hit]]
        found |= hit


def _first_of(values: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Index in ``values`` of the first occurrence of each of the sorted ``u``."""
    order = np.argsort(values, kind="stable")
    return order[np.searchsorted(values[order], u)]


def _disk_blocks(folder: Path, n: int) -> Iterator[Tuple[np.ndarray, np.ndarray]]:
    """The complete blocks in ``folder`` (sorted sources, memory-mapped float32 rows);
    temporary, missing, unreadable or mis-shaped files are skipped."""
    try:
        names = sorted(p.name[:-len(".src.npy")] for p in folder.glob("*.src.npy"))
    except OSError:
        return
    for name in names:
        try:
            b_src = np.load(folder / f"{name}.src.npy")
            b_d = np.load(folder / f"{name}.rows.npy", mmap_mode="r")
        except (OSError, ValueError, EOFError):
            continue
        if (b_src.ndim == 1 and len(b_src) > 0 and b_d.dtype == np.float32
                and b_d.shape == (len(b_src), n)):
            yield b_src, b_d


def _atomic_save(path: Path, arr: np.ndarray) -> None:
    """``np.save`` to a temporary file beside ``path``, then :func:`os.replace`."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".npy")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.save(fh, arr)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _blocks_nbytes(blocks: tuple) -> int:
    return int(sum(d.nbytes for _, d in blocks))
