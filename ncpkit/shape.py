"""The :class:`Shape` data model: a triangle mesh or a point cloud.

A shape is an immutable pair ``(vertices, faces)``; ``faces is None`` means a point
cloud. Shapes never modify the caller's arrays: they keep read-only copies. Everything
expensive that is derived from a shape (Laplacian, spectrum, gradients, geodesics) lives
in :mod:`ncpkit.geometry` and is cached by the shape's :meth:`Shape.content_hash`; this
module imports no part of :mod:`ncpkit.geometry` (the point-cloud mass it needs comes
from :mod:`ncpkit._laplacian`, below both).

Collections of shapes are plain Python sequences (``list[Shape]``) so that
scikit-learn can index and split them (cross-validation, ``GridSearchCV``).
"""

from __future__ import annotations

import hashlib
import os
import warnings
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ._errors import ShapeError, ShapeWarning
from ._laplacian import cached_laplacian_and_mass

__all__ = [
    "Shape",
    "ShapeError",
    "ShapeWarning",
    "Similarity",
    "load_shape",
    "shape_problems",
]


@dataclass(frozen=True)
class Similarity:
    """A similarity transform ``x -> scale * (x - center)``, with its inverse.

    Attributes
    ----------
    center : ndarray of shape (3,)
        Translation removed before scaling.
    scale : float
        Isotropic scale factor applied after centring.
    """

    center: np.ndarray
    scale: float

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map points of the original shape to the normalised frame."""
        return (np.asarray(points, dtype=float) - self.center) * self.scale

    def inverse(self, points: np.ndarray) -> np.ndarray:
        """Map points of the normalised frame back to the original coordinates."""
        return np.asarray(points, dtype=float) / self.scale + self.center

    def compose(self, other: "Similarity") -> "Similarity":
        """Return the transform ``other`` followed by ``self``."""
        # self(other(x)) = s1 * (s2 * (x - c2) - c1) = s1 s2 (x - (c2 + c1 / s2))
        return Similarity(center=other.center + self.center / other.scale,
                          scale=self.scale * other.scale)


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


class Shape:
    """A triangle mesh (``faces`` given) or a point cloud (``faces=None``).

    Parameters
    ----------
    vertices : array-like of shape (n_vertices, 3)
        Vertex (or point) coordinates. Copied; the caller's array is never modified.
    faces : array-like of shape (n_faces, 3), optional
        Triangle vertex indices, 0-based. ``None`` for a point cloud.
    name : str, optional
        Used in every error message and in results tables.
    correspondence : array-like of int, optional
        Ground truth to a common template (as in the ``.vts`` files of FAUST_r, SMAL_r...):
        ``correspondence[k]`` is the vertex of this shape that stands for template point
        ``k``. Two shapes with correspondences of the same length define a ground-truth
        map between them (see :func:`ncpkit.metrics.ground_truth_pairs`). Estimators never
        read it: it travels with the shape for evaluation and scoring only.
    unreferenced : {"error", "drop", "keep"}, default="error"
        What to do with mesh vertices used by no face. ``"drop"`` removes them and
        re-indexes faces and ``correspondence`` (entries pointing at a dropped vertex
        raise); ``"keep"`` keeps them (their Laplacian rows are empty: avoid for spectra).
    validate : bool, default=True
        Check the arrays (finite, faces in range, no degenerate faces, no duplicate points
        in clouds) and raise :class:`ShapeError` naming the shape and the problem.

    Attributes
    ----------
    vertices : ndarray of shape (n_vertices, 3), float64, read-only
    faces : ndarray of shape (n_faces, 3), int64, read-only, or None
    normalization : Similarity
        The transform from the coordinates the shape was loaded with to the current ones
        (identity unless :meth:`normalized` made this shape).

    Examples
    --------
    >>> import numpy as np
    >>> from ncpkit import Shape
    >>> tet = Shape([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]],
    ...             [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], name="tet")
    >>> tet
    Shape('tet', mesh, 4 vertices, 4 faces)
    >>> round(tet.normalized().area, 6)
    1.0
    """

    def __init__(
        self,
        vertices: Any,
        faces: Any = None,
        *,
        name: Optional[str] = None,
        correspondence: Any = None,
        unreferenced: str = "error",
        validate: bool = True,
    ) -> None:
        self.name = str(name) if name is not None else "shape"
        try:
            v = np.array(vertices, dtype=np.float64, copy=True)
        except (TypeError, ValueError) as exc:
            raise ShapeError(f"shape {self.name!r}: vertices are not numeric ({exc})") from None
        if v.ndim != 2 or v.shape[1] != 3:
            raise ShapeError(
                f"shape {self.name!r}: vertices must have shape (n, 3), got {v.shape}")
        if v.shape[0] == 0:
            raise ShapeError(f"shape {self.name!r}: no vertices (empty shape)")
        f = None
        if faces is not None:
            f_in = np.asarray(faces)
            if f_in.size == 0:
                raise ShapeError(f"shape {self.name!r}: faces given but empty; pass "
                                 "faces=None for a point cloud")
            if f_in.ndim != 2 or f_in.shape[1] != 3:
                raise ShapeError(f"shape {self.name!r}: faces must be triangles of shape "
                                 f"(m, 3), got {f_in.shape}")
            if not np.issubdtype(f_in.dtype, np.integer):
                if not np.all(np.isfinite(f_in)) or np.any(f_in != np.round(f_in)):
                    raise ShapeError(f"shape {self.name!r}: face indices must be integers")
            f = np.array(f_in, dtype=np.int64, copy=True)
        corr = None
        if correspondence is not None:
            corr = np.array(correspondence, copy=True).ravel()
            if not np.issubdtype(corr.dtype, np.integer):
                raise ShapeError(f"shape {self.name!r}: correspondence must hold integer "
                                 "vertex indices")
            corr = corr.astype(np.int64)
            if corr.size and (corr.min() < 0 or corr.max() >= v.shape[0]):
                raise ShapeError(
                    f"shape {self.name!r}: correspondence indices must lie in "
                    f"[0, {v.shape[0]}), got [{corr.min()}, {corr.max()}]")
        if unreferenced not in ("error", "drop", "keep"):
            raise ValueError("unreferenced must be 'error', 'drop' or 'keep', "
                             f"got {unreferenced!r}")
        if validate:
            _check_arrays(self.name, v, f, unreferenced)
        if f is not None and unreferenced == "drop":
            v, f, corr = _drop_unreferenced(self.name, v, f, corr)
        self.vertices = _readonly(v)
        self.faces = None if f is None else _readonly(f)
        self.correspondence = None if corr is None else _readonly(corr)
        self.normalization = Similarity(center=np.zeros(3), scale=1.0)
        self._hash: Optional[str] = None
        if validate:
            n_comp = self.n_components
            if n_comp > 1:
                warnings.warn(
                    f"shape {self.name!r} has {n_comp} connected components: its Laplacian "
                    f"has {n_comp} zero eigenvalues and spectral methods need care",
                    ShapeWarning, stacklevel=2)

    # ------------------------------------------------------------------ basic facts
    @property
    def is_mesh(self) -> bool:
        """True for a triangle mesh, False for a point cloud."""
        return self.faces is not None

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return 0 if self.faces is None else int(self.faces.shape[0])

    def __len__(self) -> int:
        return self.n_vertices

    @property
    def face_areas(self) -> np.ndarray:
        """Area of each triangle (meshes only)."""
        self._require_mesh("face_areas")
        v, f = self.vertices, self.faces
        return 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]),
                                    axis=1)

    @property
    def area(self) -> float:
        """Total surface area of a mesh; for a point cloud, the total point-cloud mass."""
        if self.is_mesh:
            return float(self.face_areas.sum())
        return float(cached_laplacian_and_mass(self)[1].sum())

    @property
    def vertex_areas(self) -> np.ndarray:
        """The area each vertex stands for: a third of its faces' areas (barycentric
        lumping) on a mesh, the point-cloud Laplacian's lumped mass on a point cloud. They
        sum to :attr:`area`; their weighted mean of the vertices is the shape's centroid."""
        if not self.is_mesh:
            return cached_laplacian_and_mass(self)[1].copy()
        weights = np.zeros(self.n_vertices)
        np.add.at(weights, self.faces.ravel(), np.repeat(self.face_areas / 3.0, 3))
        return weights

    @property
    def edges(self) -> np.ndarray:
        """Unique undirected edges ``(e, 2)`` with ``e[:, 0] < e[:, 1]`` (meshes only)."""
        self._require_mesh("edges")
        f = self.faces
        e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        e.sort(axis=1)
        n = np.int64(self.n_vertices)
        key = np.unique(e[:, 0] * n + e[:, 1])  # 1-D unique: ~10x faster than axis=0
        return np.column_stack([key // n, key % n])

    @property
    def n_components(self) -> int:
        """Number of connected components (edge graph; a point cloud counts as one)."""
        if not self.is_mesh:
            return 1
        e = self.edges
        n = self.n_vertices
        adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
        used = np.zeros(n, dtype=bool)
        used[self.faces.ravel()] = True
        n_comp, _ = connected_components(adj, directed=False)
        return int(n_comp - np.count_nonzero(~used))  # isolated vertices are not components

    def content_hash(self) -> str:
        """A hex digest of the geometry (vertices and faces), used as a cache key."""
        if self._hash is None:
            h = hashlib.sha1()
            h.update(np.ascontiguousarray(self.vertices).tobytes())
            if self.faces is not None:
                h.update(b"faces")
                h.update(np.ascontiguousarray(self.faces).tobytes())
            self._hash = h.hexdigest()
        return self._hash

    def _require_mesh(self, what: str) -> None:
        if not self.is_mesh:
            raise ShapeError(f"shape {self.name!r} is a point cloud: {what} needs a mesh")

    # ------------------------------------------------------------------ new shapes
    def with_vertices(self, vertices: Any, *, name: Optional[str] = None) -> "Shape":
        """A shape with the same faces, correspondence and name but new vertex positions."""
        out = Shape(vertices, self.faces, name=name or self.name,
                    correspondence=self.correspondence, unreferenced="keep", validate=False)
        if out.vertices.shape != self.vertices.shape:
            raise ShapeError(f"shape {self.name!r}: new vertices must have shape "
                             f"{self.vertices.shape}, got {out.vertices.shape}")
        return out

    def normalized(self, center: bool = True, scale: Optional[str] = "area") -> "Shape":
        """Return a centred and rescaled copy; ``normalization`` records the transform.

        Parameters
        ----------
        center : bool, default=True
            Remove the area-weighted centroid (meshes) or the mass-weighted one
            (point clouds).
        scale : {"area", "mass", None}, default="area"
            ``"area"``: unit total surface area (meshes); ``"mass"``: unit total mass of
            the point-cloud Laplacian (the point-cloud analogue, also accepted for meshes,
            where it equals the area); ``None``: no rescaling. Errors "x100 on unit-area
            shapes" in the paper are measured on ``scale="area"`` shapes.

        Returns
        -------
        Shape
            A new shape; ``shape.normalization.inverse(new.vertices)`` recovers the
            original coordinates.
        """
        if scale not in ("area", "mass", None):
            raise ValueError(f"scale must be 'area', 'mass' or None, got {scale!r}")
        if scale == "area" and not self.is_mesh:
            raise ShapeError(f"shape {self.name!r} is a point cloud: use scale='mass'")
        # a mesh rescaled by "mass" takes the Laplacian's lumped mass, as a point cloud does
        weights = (cached_laplacian_and_mass(self)[1].copy() if scale == "mass"
                   else self.vertex_areas)
        total = float(weights.sum())
        c = (weights @ self.vertices) / total if center else np.zeros(3)
        s = 1.0 / np.sqrt(total) if scale is not None else 1.0
        step = Similarity(center=c, scale=s)
        out = self.with_vertices(step.apply(self.vertices))
        out.normalization = step.compose(self.normalization)
        return out

    def copy(self) -> "Shape":
        out = self.with_vertices(self.vertices)
        out.normalization = self.normalization
        return out

    # ------------------------------------------------------------------ io
    @classmethod
    def from_file(cls, path: "str | os.PathLike[str]", **kwargs: Any) -> "Shape":
        """Load a mesh or point cloud (OFF, PLY, OBJ, STL, ... through trimesh)."""
        return load_shape(path, **kwargs)

    def to_trimesh(self):
        """A :class:`trimesh.Trimesh` (or ``PointCloud``) of this shape."""
        import trimesh

        if self.is_mesh:
            return trimesh.Trimesh(self.vertices.copy(), self.faces.copy(), process=False)
        return trimesh.PointCloud(self.vertices.copy())

    def save(self, path: "str | os.PathLike[str]", overwrite: bool = False) -> None:
        """Write the shape with trimesh (format from the extension); never overwrites
        an existing file unless ``overwrite=True``."""
        if os.path.exists(path) and not overwrite:
            raise FileExistsError(f"{os.fspath(path)} exists; pass overwrite=True to replace it")
        self.to_trimesh().export(os.fspath(path))

    # ------------------------------------------------------------------ dunder
    def __repr__(self) -> str:
        kind = "mesh" if self.is_mesh else "point cloud"
        faces = f", {self.n_faces} faces" if self.is_mesh else ""
        corr = f", correspondence[{len(self.correspondence)}]" if self.correspondence is not None else ""
        return f"Shape({self.name!r}, {kind}, {self.n_vertices} vertices{faces}{corr})"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Shape):
            return NotImplemented
        return self.content_hash() == other.content_hash()

    def __hash__(self) -> int:
        return hash(self.content_hash())

    def __getstate__(self) -> dict:
        return dict(self.__dict__)

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        for key in ("vertices", "faces", "correspondence"):
            a = state.get(key)
            if a is not None:
                a = np.array(a, copy=True)
                a.setflags(write=False)
                self.__dict__[key] = a


# ---------------------------------------------------------------------- validation
def shape_problems(vertices: np.ndarray, faces: Optional[np.ndarray]) -> list[str]:
    """List the problems of raw arrays, as human-readable strings (empty when fine).

    Checked: finiteness, face index range, degenerate (zero-area) faces, repeated
    indices in a face, unreferenced vertices (meshes) and duplicate points (clouds).
    """
    probs = []
    v = np.asarray(vertices, dtype=float)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        idx = np.flatnonzero(bad)
        probs.append(f"{bad.sum()} vertices are NaN or infinite (first: {idx[:5].tolist()})")
    n = len(v)
    if faces is None:
        if not bad.any():
            _, counts = np.unique(v, axis=0, return_counts=True)
            n_dup = int((counts - 1).sum())
            if n_dup:
                probs.append(f"{n_dup} duplicate points (a point-cloud Laplacian needs "
                             "distinct points)")
        return probs
    f = np.asarray(faces)
    if f.min() < 0 or f.max() >= n:
        probs.append(f"face indices out of range [0, {n}): min {f.min()}, max {f.max()}")
        return probs
    rep = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    if rep.any():
        probs.append(f"{rep.sum()} faces repeat a vertex (first: {np.flatnonzero(rep)[:5].tolist()})")
    if not bad.any():
        area2 = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
        scale = max(np.ptp(v, axis=0).max(), np.finfo(float).tiny) ** 2
        degen = (area2 <= 1e-14 * scale) & ~rep
        if degen.any():
            probs.append(f"{degen.sum()} degenerate (zero-area) faces "
                         f"(first: {np.flatnonzero(degen)[:5].tolist()})")
    used = np.zeros(n, dtype=bool)
    used[f.ravel()] = True
    if not used.all():
        probs.append(f"{(~used).sum()} unreferenced vertices (used by no face; first: "
                     f"{np.flatnonzero(~used)[:5].tolist()})")
    return probs


def _check_arrays(name: str, v: np.ndarray, f: Optional[np.ndarray], unreferenced: str) -> None:
    probs = shape_problems(v, f)
    if unreferenced != "error":
        probs = [p for p in probs if "unreferenced" not in p]
    if probs:
        hint = ""
        if any("unreferenced" in p for p in probs):
            hint = " (pass unreferenced='drop' to remove unreferenced vertices)"
        raise ShapeError(f"shape {name!r}: " + "; ".join(probs) + hint)


def _drop_unreferenced(name, v, f, corr):
    used = np.zeros(len(v), dtype=bool)
    used[f.ravel()] = True
    if used.all():
        return v, f, corr
    new_index = np.cumsum(used) - 1
    if corr is not None:
        if not used[corr].all():
            raise ShapeError(f"shape {name!r}: correspondence points at unreferenced vertices "
                             "that unreferenced='drop' would remove")
        corr = new_index[corr]
    return v[used], new_index[f], corr


# ---------------------------------------------------------------------- io
def load_shape(path: "str | os.PathLike[str]", *, name: Optional[str] = None,
               **kwargs: Any) -> Shape:
    """Read a mesh or point cloud from a file through trimesh.

    Parameters
    ----------
    path : path-like
        OFF, PLY, OBJ, STL, ... (any format trimesh reads). A file with vertices and no
        faces gives a point cloud.
    name : str, optional
        Defaults to the file's stem.
    **kwargs
        Passed to :class:`Shape` (``correspondence``, ``unreferenced``, ``validate``).
    """
    import trimesh

    path = os.fspath(path)
    name = name or os.path.splitext(os.path.basename(path))[0]
    if not os.path.isfile(path):
        raise FileNotFoundError(f"shape file not found: {path}")
    try:
        obj = trimesh.load(path, process=False, force=None)
    except (ImportError, UnicodeDecodeError):
        # binary garbage: trimesh tries text decoders (and optional modules) and fails there
        raise ShapeError(f"{path}: not a readable mesh or point cloud (neither text nor a "
                         "known binary mesh format)") from None
    except Exception as exc:  # trimesh raises many types on malformed files
        raise ShapeError(f"{path}: not a readable mesh or point cloud "
                         f"({type(exc).__name__}: {exc})") from None
    if isinstance(obj, trimesh.Scene):
        geoms = list(obj.geometry.values())
        if len(geoms) != 1:
            raise ShapeError(f"{path} holds {len(geoms)} geometries; expected one shape")
        obj = geoms[0]
    if path.lower().endswith(".stl") and hasattr(obj, "merge_vertices"):
        obj.merge_vertices()  # STL stores a triangle soup: weld coincident corners
    vertices = np.asarray(getattr(obj, "vertices", np.empty((0, 3))))
    faces = getattr(obj, "faces", None)
    faces = None if faces is None or len(faces) == 0 else np.asarray(faces)
    if len(vertices) == 0:
        raise ShapeError(f"{path}: no vertices found")
    try:
        return Shape(vertices, faces, name=name, **kwargs)
    except ShapeError as exc:
        raise ShapeError(f"{path}: {exc}") from None
