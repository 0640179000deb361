"""Input validation shared by every estimator and function that takes shapes or maps.

One helper per kind of input, each raising an error that names the shape and the field,
so that users never see a NumPy traceback from deep inside.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Iterable, Optional

import numpy as np

from .shape import Shape, ShapeError

__all__ = ["check_shapes", "check_indices", "check_p2p", "check_pairs", "check_maps",
           "check_features"]


def check_shapes(shapes: Any, *, min_shapes: int = 1, what: str = "shapes",
                 allow_point_clouds: bool = True) -> list[Shape]:
    """Return ``shapes`` as a list of :class:`Shape`, or raise a clear error.

    Parameters
    ----------
    shapes : sequence of Shape
        A collection; a single Shape is refused (wrap it in a list).
    min_shapes : int, default=1
        Fewest shapes accepted (matching needs 2).
    what : str
        Name of the argument, for the message.
    allow_point_clouds : bool, default=True
        Refuse shapes without faces when False.
    """
    if isinstance(shapes, Shape):
        raise TypeError(f"{what} must be a sequence of Shape objects, got a single Shape; "
                        "wrap it in a list")
    if isinstance(shapes, (str, bytes)) or not isinstance(shapes, (Sequence, np.ndarray)):
        if hasattr(shapes, "__iter__"):
            shapes = list(shapes)
        else:
            raise TypeError(f"{what} must be a sequence of Shape objects, got "
                            f"{type(shapes).__name__}")
    out = list(shapes)
    if len(out) < min_shapes:
        raise ValueError(f"{what}: expected at least {min_shapes} shape(s), got {len(out)}"
                         + (" (empty collection)" if not out else ""))
    for i, s in enumerate(out):
        if not isinstance(s, Shape):
            raise TypeError(f"{what}[{i}] is a {type(s).__name__}, not an ncpkit.Shape "
                            "(build one with ncpkit.Shape(vertices, faces))")
        if not allow_point_clouds and not s.is_mesh:
            raise ShapeError(f"{what}[{i}] (shape {s.name!r}) is a point cloud; this "
                             "method needs triangle meshes")
    return out


def check_indices(idx: Any, n: int, *, name: str = "indices",
                  shape_name: Optional[str] = None) -> np.ndarray:
    """Validate vertex indices into a shape with ``n`` vertices; returns 1-D int64.

    A scalar is accepted as one index. Raises ValueError naming ``name`` (and the shape).
    """
    a = np.asarray(idx)
    if a.ndim == 0:
        a = a.reshape(1)
    of = f" of shape {shape_name!r}" if shape_name else ""
    if a.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array of vertex indices{of}, got shape "
                         f"{a.shape}")
    if a.size and not np.issubdtype(a.dtype, np.integer):
        if a.dtype == object or not np.all(np.isfinite(a)) or np.any(a != np.round(a)):
            raise ValueError(f"{name}: entries must be integer vertex indices")
    a = a.astype(np.int64)
    if a.size and (a.min() < 0 or a.max() >= n):
        raise ValueError(f"{name}: entries must lie in [0, {n}) (vertex indices{of}), got "
                         f"[{a.min()}, {a.max()}]")
    return a


def check_p2p(p2p: Any, n_source: int, n_target: int, *, name: str = "map") -> np.ndarray:
    """Validate a point-to-point map from a source with ``n_source`` vertices to a target
    with ``n_target`` vertices (an int array of length ``n_source`` in ``[0, n_target)``)."""
    a = np.asarray(p2p)
    if a.ndim != 1:
        raise ValueError(f"{name}: a point-to-point map must be 1-D, got shape {a.shape}")
    if a.shape[0] != n_source:
        raise ValueError(f"{name}: has {a.shape[0]} entries but the source shape has "
                         f"{n_source} vertices")
    return check_indices(a, n_target, name=name, shape_name=None)


def check_pairs(pairs: Optional[Iterable[Any]], n_shapes: int, *,
                ordered: bool = True) -> list[tuple[int, int]]:
    """Return a list of ``(s, t)`` index pairs, all of them valid for ``n_shapes`` shapes.

    ``None`` means all ordered pairs ``s != t`` (``ordered=True``) or all ``s < t``.
    """
    if pairs is None:
        if ordered:
            return [(s, t) for s in range(n_shapes) for t in range(n_shapes) if s != t]
        return [(s, t) for s in range(n_shapes) for t in range(s + 1, n_shapes)]
    out = []
    for p in pairs:
        try:
            s, t = (int(x) for x in p)
        except (TypeError, ValueError):
            raise ValueError(f"pairs: each pair must be two shape indices, got {p!r}") from None
        for x in (s, t):
            if not 0 <= x < n_shapes:
                raise ValueError(f"pairs: {p!r} names shape {x}, but the collection has "
                                 f"{n_shapes} shapes (indices 0..{n_shapes - 1})")
        out.append((s, t))
    return out


def check_maps(maps: Any, shapes: Sequence[Shape]) -> dict[tuple[int, int], np.ndarray]:
    """Normalise the ``maps`` given to a stage-2 fit into ``{(s, t): p2p_st}``.

    Parameters
    ----------
    maps : Mapping or iterable
        A Mapping ``{(s, t): p2p_st}`` (e.g. :class:`ncpkit.maps.PairMaps`), or an iterable
        of ``(s, t, p2p_st)`` triples. Each map is checked against the shapes it joins: a
        length of ``shapes[s].n_vertices``, values in ``[0, shapes[t].n_vertices)``.
    shapes : sequence of Shape
        The collection the indices refer to. A :class:`ncpkit.maps.MatchedShapes` counts
        as its own shapes.

    Returns
    -------
    dict
        ``{(s, t): p2p_st}`` with int64 arrays.

    Raises
    ------
    ValueError
        For a map of the wrong length or range, a bad pair, no maps, or a
        :class:`~ncpkit.maps.PairMaps` computed on another collection than ``shapes``
        (the message names the first index whose shapes differ, and both names).
    """
    if maps is None:
        raise ValueError("maps is None: pass the (noisy) maps to fit on, or put a stage-1 "
                         "matcher before this estimator in a Pipeline")
    shapes = list(shapes)
    _check_same_collection(maps, shapes)
    items = maps.items() if isinstance(maps, Mapping) else (((m[0], m[1]), m[2]) for m in maps)
    out: dict[tuple[int, int], np.ndarray] = {}
    for key, p2p in items:
        (s, t), = check_pairs([key], len(shapes))
        if s == t:
            raise ValueError(f"maps: pair {key!r} maps a shape to itself")
        src, tgt = shapes[s], shapes[t]
        out[(s, t)] = check_p2p(p2p, src.n_vertices, tgt.n_vertices,
                                name=f"maps[({s}, {t})] ({src.name!r} -> {tgt.name!r})")
    if not out:
        raise ValueError("maps: no maps given")
    return out


def _check_same_collection(maps: Any, shapes: list[Shape]) -> None:
    """Refuse maps that know their collection (``maps.shapes``) when it is not ``shapes``.

    Shapes compare by identity first, then by :meth:`Shape.content_hash` (cached on each
    shape, so a second check costs nothing): a pickled and reloaded collection still
    matches, a normalised or different one does not.
    """
    theirs = getattr(maps, "shapes", None)  # PairMaps has it (maps.py imports this module)
    if theirs is None:
        return
    theirs = list(theirs)
    if len(theirs) != len(shapes):
        raise ValueError(f"maps: computed on a collection of {len(theirs)} shapes, but "
                         f"{len(shapes)} shapes were given (pass the shapes the maps were "
                         "computed on)")
    for i, (a, b) in enumerate(zip(theirs, shapes)):
        if a is not b and a.content_hash() != b.content_hash():
            same = " (same name, other geometry)" if a.name == b.name else ""
            raise ValueError(f"maps: computed on another collection: shape {i} is "
                             f"{a.name!r} in the maps but {b.name!r} here{same} (pass the "
                             "shapes the maps were computed on)")


def check_features(features: Any, shape: Shape, *, name: str = "features") -> np.ndarray:
    """Validate per-vertex features ``(n_vertices, d)`` for ``shape``."""
    a = np.asarray(features, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] != shape.n_vertices:
        raise ValueError(f"{name} for shape {shape.name!r}: expected ({shape.n_vertices}, d), "
                         f"got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} for shape {shape.name!r}: contains NaN or infinite values")
    return a
