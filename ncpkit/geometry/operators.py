"""Per-shape operators (mass, Laplacian, spectrum, gradients) and their cache.

:func:`compute_operators` is the one entry point the rest of ncpkit uses. Results are
cached twice:

* on disk with :func:`ncpkit._cache.get_memory` (a :class:`joblib.Memory` on
  :func:`ncpkit.get_cache_dir`), keyed by the shape's :meth:`~ncpkit.Shape.content_hash`
  and the parameters, so the name of a shape never matters, only its geometry;
* in-process, in a small LRU (at most 32 entries and about 1 GiB of arrays), so that a
  second call in the same process costs a dictionary look-up.

The returned :class:`ShapeOperators` is shared between callers: its arrays are
read-only.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any, Iterable, List, Optional

import numpy as np
import scipy.sparse as sp

from .. import _config
from .._cache import clear_cache, get_memory, lru
from ..shape import Shape, ShapeError
from .descriptors import hks, wks
from .gradients import gradient_operators, tangent_frames
from .laplacian import eigendecomposition, laplacian_and_mass, spectral_projection

__all__ = ["ShapeOperators", "compute_operators", "precompute_operators",
           "shape_descriptors", "clear_operator_cache"]

# Bump when the computation changes, so that stale disk-cache entries are not reused.
_CACHE_VERSION = 1


@dataclass(frozen=True, eq=False)
class ShapeOperators:
    """The operators of one shape.

    Attributes
    ----------
    mass : ndarray of shape (n,)
        Lumped mass (vertex areas).
    L : scipy.sparse.csr_matrix of shape (n, n)
        Positive semi-definite stiffness matrix.
    evals : ndarray of shape (k,)
        Ascending eigenvalues of ``L phi = lambda M phi``.
    evecs : ndarray of shape (n, k)
        ``M``-orthonormal eigenvectors.
    grad_x, grad_y : scipy.sparse.csr_matrix of shape (n, n) or None
        Gradient components in the tangent frames (see
        :func:`ncpkit.geometry.gradient_operators`); None when computed with
        ``gradients=False``.
    frames : ndarray of shape (n, 3, 3) or None
        Tangent frames (x, y, normal) used by the gradients.
    """

    mass: np.ndarray
    L: sp.csr_matrix
    evals: np.ndarray
    evecs: np.ndarray
    grad_x: Optional[sp.csr_matrix] = None
    grad_y: Optional[sp.csr_matrix] = None
    frames: Optional[np.ndarray] = None

    @cached_property
    def evecs_trans(self) -> np.ndarray:
        """``Phi^+ = Phi^T M`` of shape (k, n), computed once."""
        out = spectral_projection(self.evecs, self.mass)
        out.setflags(write=False)
        return out

    @property
    def k(self) -> int:
        """Number of eigenpairs."""
        return int(self.evals.shape[0])

    @property
    def n_vertices(self) -> int:
        return int(self.mass.shape[0])

    @property
    def has_gradients(self) -> bool:
        return self.grad_x is not None

    def __repr__(self) -> str:
        return (f"ShapeOperators(n_vertices={self.n_vertices}, k={self.k}, "
                f"gradients={self.has_gradients})")


# ---------------------------------------------------------------------- computation
def _operators_arrays(content_hash: str, version: int, vertices: np.ndarray,
                      faces: Optional[np.ndarray], name: str, k: int, gradients: bool,
                      mollify_factor: float, n_neighbors: int) -> dict:
    """Compute the operators as a plain dict (what the disk cache stores).

    ``vertices``, ``faces`` and ``name`` are excluded from the disk-cache key: the
    content hash stands for the geometry.
    """
    shape = Shape(vertices, faces, name=name, unreferenced="keep", validate=False)
    L, mass = laplacian_and_mass(shape, mollify_factor=mollify_factor,
                                 n_neighbors=n_neighbors)
    if np.any(mass <= 0) or not np.all(np.isfinite(mass)):
        bad = np.flatnonzero(~(mass > 0))
        raise ShapeError(f"shape {name!r}: {len(bad)} vertices have zero mass (first: "
                         f"{bad[:5].tolist()}); unreferenced or isolated vertices make "
                         "the eigenproblem singular (load with unreferenced='drop')")
    try:
        evals, evecs = eigendecomposition(L, mass, k)
    except ValueError as exc:
        raise ShapeError(f"shape {name!r}: {exc}") from None
    out = {"mass": mass, "L": L, "evals": evals, "evecs": evecs,
           "grad_x": None, "grad_y": None, "frames": None}
    if gradients:
        frames = tangent_frames(shape, n_neighbors=n_neighbors)
        gx, gy = gradient_operators(shape, frames, n_neighbors=n_neighbors)
        out.update(grad_x=gx, grad_y=gy, frames=frames)
    return out


def _freeze(arrays: dict) -> ShapeOperators:
    for key in ("mass", "evals", "evecs", "frames"):
        a = arrays.get(key)
        if a is not None:
            a.setflags(write=False)
    return ShapeOperators(**arrays)


def _nbytes(ops: ShapeOperators) -> int:
    total = ops.mass.nbytes + ops.evals.nbytes + ops.evecs.nbytes
    for m in (ops.L, ops.grad_x, ops.grad_y):
        if m is not None:
            total += m.data.nbytes + m.indices.nbytes + m.indptr.nbytes
    if ops.frames is not None:
        total += ops.frames.nbytes
    return total


_CACHE_NAME = "operators"
_MEMORY_CACHE = lru(_CACHE_NAME, max_items=32, max_bytes=2**30, sizeof=_nbytes)


def clear_operator_cache() -> None:
    """Forget the in-process operator cache (the disk cache is left alone)."""
    clear_cache(_CACHE_NAME)


def compute_operators(
    shape: Shape,
    k: int = 128,
    *,
    gradients: bool = True,
    cache: bool = True,
    mollify_factor: float = 1e-5,
    n_neighbors: int = 30,
) -> ShapeOperators:
    """Mass, Laplacian, ``k`` eigenpairs and (optionally) gradients of a shape.

    Parameters
    ----------
    shape : Shape
        A mesh or a point cloud.
    k : int, default=128
        Number of eigenpairs; must be smaller than the number of vertices.
    gradients : bool, default=True
        Also compute tangent frames and gradient operators (DiffusionNet needs them).
    cache : bool, default=True
        Use (and fill) the in-process LRU and the on-disk cache
        (:func:`ncpkit.get_cache_dir`; a no-op when disk caching is off).
    mollify_factor : float, default=1e-5
        See :func:`ncpkit.geometry.laplacian_and_mass`.
    n_neighbors : int, default=30
        Neighbourhood size of the point-cloud Laplacian, normals and gradients.

    Returns
    -------
    ShapeOperators
        Shared, read-only arrays; repeated calls with the same geometry and
        parameters return the cached object.

    Raises
    ------
    ShapeError
        If ``k >= n_vertices`` or the shape's operators cannot be built; the message
        names the shape.
    """
    if not isinstance(shape, Shape):
        raise TypeError(f"compute_operators expects a Shape, got {type(shape).__name__}")
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
        raise TypeError(f"k must be an int, got {type(k).__name__}")
    k = int(k)
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    if k >= shape.n_vertices:
        raise ShapeError(f"shape {shape.name!r} has {shape.n_vertices} vertices: cannot "
                         f"compute k={k} eigenpairs (need k < n_vertices)")
    gradients = bool(gradients)
    mollify_factor = float(mollify_factor)
    n_neighbors = int(n_neighbors)
    h = shape.content_hash()
    key = (h, k, mollify_factor, n_neighbors)
    if cache:
        hit = _MEMORY_CACHE.get(key + (gradients,))
        if hit is not None:
            return hit
        if not gradients:  # operators with gradients serve a request without them
            full = _MEMORY_CACHE.get(key + (True,))
            if full is not None:
                hit = replace(full, grad_x=None, grad_y=None, frames=None)
                _MEMORY_CACHE.put(key + (False,), hit)
                return hit
    args = (h, _CACHE_VERSION, shape.vertices, shape.faces, shape.name, k, gradients,
            mollify_factor, n_neighbors)
    if cache:
        func = get_memory().cache(_operators_arrays, ignore=["vertices", "faces", "name"])
        arrays = func(*args)
    else:
        arrays = _operators_arrays(*args)
    ops = _freeze(dict(arrays))
    if cache:
        _MEMORY_CACHE.put(key + (gradients,), ops)
    return ops


def _precompute_worker(shape: Shape, k: int, cache_dir: Any, kw: dict) -> ShapeOperators:
    # joblib workers are fresh processes: hand them the parent's cache folder.
    _config.set_cache_dir(cache_dir)
    return compute_operators(shape, k, **kw)


def precompute_operators(
    shapes: Iterable[Shape],
    k: int = 128,
    *,
    n_jobs: Optional[int] = None,
    verbose: bool = False,
    **kw: Any,
) -> List[ShapeOperators]:
    """:func:`compute_operators` for many shapes, in parallel.

    Parameters
    ----------
    shapes : iterable of Shape
    k : int, default=128
    n_jobs : int, optional
        Number of joblib worker processes (None or 1: in this process; -1: all cores).
    verbose : bool, default=False
        Show a tqdm progress bar.
    **kw
        Passed to :func:`compute_operators` (``gradients``, ``cache``, ...).

    Returns
    -------
    list of ShapeOperators, in the order of ``shapes``.
    """
    from tqdm.auto import tqdm

    shapes = list(shapes)
    for i, s in enumerate(shapes):
        if not isinstance(s, Shape):
            raise TypeError(f"shapes[{i}] is a {type(s).__name__}, not a Shape")
    bar = tqdm(total=len(shapes), desc="operators", disable=not verbose)
    out: List[ShapeOperators] = []
    try:
        if n_jobs is None or n_jobs == 1 or len(shapes) <= 1:
            for s in shapes:
                out.append(compute_operators(s, k, **kw))
                bar.update(1)
        else:
            from joblib import Parallel, delayed

            cache_dir = _config.get_cache_dir()
            jobs = (delayed(_precompute_worker)(s, k, cache_dir, kw) for s in shapes)
            try:  # results as they come (joblib >= 1.3), so that the bar moves
                todo = Parallel(n_jobs=n_jobs, return_as="generator")(jobs)
            except TypeError:
                todo = Parallel(n_jobs=n_jobs)(
                    delayed(_precompute_worker)(s, k, cache_dir, kw) for s in shapes)
            for s, ops in zip(shapes, todo):
                if kw.get("cache", True):
                    key = (s.content_hash(), int(k), float(kw.get("mollify_factor", 1e-5)),
                           int(kw.get("n_neighbors", 30)), bool(kw.get("gradients", True)))
                    _MEMORY_CACHE.put(key, ops)
                out.append(ops)
                bar.update(1)
    finally:
        bar.close()
    return out


def shape_descriptors(shape: Shape, kind: str = "hks", k: int = 128, n: int = 100,
                      **kw: Any) -> np.ndarray:
    """Per-vertex descriptors of a shape.

    Parameters
    ----------
    shape : Shape
    kind : {"hks", "wks", "xyz"}, default="hks"
        Heat or wave kernel signature from ``k`` eigenpairs (see
        :mod:`ncpkit.geometry.descriptors`), or the vertex coordinates.
    k : int, default=128
        Eigenpairs used (capped at ``n_vertices - 1``).
    n : int, default=100
        Number of descriptor channels (times / energies); ignored for ``"xyz"``.
    **kw
        Passed to :func:`compute_operators`.

    Returns
    -------
    ndarray of shape (n_vertices, n) (or (n_vertices, 3) for ``"xyz"``), float64
    """
    if kind == "xyz":
        return np.array(shape.vertices, dtype=np.float64)
    if kind not in ("hks", "wks"):
        raise ValueError(f"kind must be 'hks', 'wks' or 'xyz', got {kind!r}")
    ops = compute_operators(shape, min(int(k), shape.n_vertices - 1),
                            gradients=kw.pop("gradients", False), **kw)
    if kind == "hks":
        return hks(ops.evals, ops.evecs, n_times=n)
    return wks(ops.evals, ops.evecs, n_energies=n)
