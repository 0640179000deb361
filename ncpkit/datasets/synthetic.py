"""Generated default data: collections of non-isometric "creatures" with exact ground truth.

Every creature is a closed genus-0 triangle mesh built on a common parameter domain, the
unit sphere:

1. A set of *template points* on the sphere is shared by the whole collection. Each shape
   adds its own random, well-spaced points, so the triangulations (the convex hull of the
   points, i.e. the spherical Delaunay triangulation) differ from shape to shape.
2. The sphere is deformed into a torso (an ellipsoid) with limbs: smooth protrusions
   around fixed template directions whose length, thickness, bend and twist are drawn per
   shape, followed by a mild global anisotropic scaling. Shapes are therefore clearly
   non-isometric to each other.
3. Vertex order is shuffled per shape, and ``Shape.correspondence[k]`` records the vertex
   standing for template point ``k``: the ground truth is exact (the two vertices come
   from the same point of the parameter domain).
"""

from __future__ import annotations

from typing import Optional, Union

import numpy as np
from scipy.spatial import ConvexHull, cKDTree
from sklearn.utils import check_random_state

from ..shape import Shape

__all__ = ["make_creatures", "make_creature_pair", "as_point_clouds", "LIMB_DIRECTIONS"]

RandomStateLike = Union[None, int, np.random.RandomState]

#: Directions (before the torso's anisotropy) of the limbs, in the order they are used:
#: head, four legs, tail, then two "arms/ears" on top. ``n_limbs`` takes the first ones.
LIMB_DIRECTIONS = np.array([
    [0.90, 0.00, 0.45],    # head
    [0.55, 0.45, -0.70],   # front left leg
    [0.55, -0.45, -0.70],  # front right leg
    [-0.55, 0.45, -0.70],  # back left leg
    [-0.55, -0.45, -0.70],  # back right leg
    [-0.95, 0.00, 0.30],   # tail
    [0.15, 0.60, 0.80],    # left ear / arm
    [0.15, -0.60, 0.80],   # right ear / arm
])
LIMB_DIRECTIONS = LIMB_DIRECTIONS / np.linalg.norm(LIMB_DIRECTIONS, axis=1, keepdims=True)
# Half-angle (radians) of the sphere cap a limb grows from. Caps of neighbouring limbs are
# at least 0.94 rad apart, so widths below 0.47 never overlap.
_WIDTH_RANGE = (0.34, 0.44)
_CAP = 0.35  # fraction of a limb's cap (in angle) that becomes its rounded tip
_BASE_LENGTH = np.array([0.45, 0.7, 0.7, 0.7, 0.7, 0.75, 0.4, 0.4])


def _fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` nearly uniform points on the unit sphere (golden-angle spiral)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _random_rotation(rng: np.random.RandomState) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _uniform_sphere(n: int, rng: np.random.RandomState) -> np.ndarray:
    x = rng.normal(size=(n, 3))
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def _relax(points: np.ndarray, n_fixed: int, n_iter: int = 12, k: int = 7) -> np.ndarray:
    """Spread the points ``points[n_fixed:]`` on the sphere by short-range repulsion.

    The first ``n_fixed`` points (the shared template) stay put. Each iteration pushes
    every free point away from its ``k`` nearest neighbours with a force that vanishes
    beyond the typical spacing, then projects back on the sphere.
    """
    p = points.copy()
    n = len(p)
    h = np.sqrt(4.0 * np.pi / n)  # typical spacing of n uniform points
    for _ in range(n_iter):
        tree = cKDTree(p)
        d, idx = tree.query(p[n_fixed:], k=k + 1)
        d, idx = d[:, 1:], idx[:, 1:]
        diff = p[n_fixed:, None, :] - p[idx]                      # (n_free, k, 3)
        w = np.clip(1.5 * h - d, 0.0, None) / np.maximum(d, 1e-12)  # push only close ones
        step = 0.25 * (w[..., None] * diff).sum(axis=1)
        q = p[n_fixed:] + step
        p[n_fixed:] = q / np.linalg.norm(q, axis=1, keepdims=True)
    return p


def _rotate(v: np.ndarray, axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues rotation of rows ``v`` about the unit ``axis`` by per-row ``angle``."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return v * c + np.cross(axis, v) * s + axis * (v @ axis)[:, None] * (1.0 - c)


def _deform(u: np.ndarray, params: dict) -> np.ndarray:
    """Map points ``u`` of the unit sphere to the creature described by ``params``."""
    axes = params["torso"]
    x = u * axes
    for j in range(len(params["length"])):
        d = LIMB_DIRECTIONS[j]
        w = params["width"][j]
        theta = np.arccos(np.clip(u @ d, -1.0, 1.0))
        t = theta / w
        inside = t < 1.0
        if not inside.any():
            continue
        ti = t[inside]
        # profile along the limb: a rounded cap (t < _CAP) and a side that widens into
        # the torso (tau = 0 at the cap's rim, 1 where the limb meets the torso)
        tau = np.clip((ti - _CAP) / (1.0 - _CAP), 0.0, 1.0)
        smooth = tau * tau * (3.0 - 2.0 * tau)
        base = d * axes                                     # where the limb leaves the torso
        e = base / np.linalg.norm(base)                     # limb axis in the torso frame
        rel = x[inside] - base
        axial = (rel @ e)[:, None] * e
        lateral = rel - axial
        kappa = params["thickness"][j]
        shrink = kappa + (1.0 - kappa) * smooth
        rho = kappa * np.sin(_CAP * w) * np.linalg.norm(base)  # radius of the cap
        lift = (params["length"][j] * (1.0 - tau) ** 2
                + rho * np.sqrt(np.clip(1.0 - (ti / _CAP) ** 2, 0.0, None)))
        rel = axial + lateral * shrink[:, None] + lift[:, None] * e
        si = 1.0 - smooth                                   # 1 on the limb, 0 on the torso
        # twist about the limb axis, then bend about a fixed perpendicular axis
        rel = _rotate(rel, e, params["twist"][j] * si)
        b = np.cross(e, params["bend_axis"][j])
        if np.linalg.norm(b) < 1e-6:  # bend axis drawn along the limb: any perpendicular
            b = np.cross(e, [0.0, 0.0, 1.0]) if abs(e[2]) < 0.9 else np.cross(e, [1.0, 0, 0])
        b /= np.linalg.norm(b)
        rel = _rotate(rel, b, params["bend"][j] * si)
        x[inside] = base + rel
    return x * params["scale"]


def _draw_params(rng: np.random.RandomState, n_limbs: int) -> dict:
    return {
        "torso": np.array([1.0, 0.55, 0.5]) * rng.uniform(0.85, 1.15, size=3),
        "width": rng.uniform(*_WIDTH_RANGE, size=n_limbs),
        "length": _BASE_LENGTH[:n_limbs] * rng.uniform(0.6, 1.5, size=n_limbs),
        "thickness": rng.uniform(0.6, 0.95, size=n_limbs),
        "twist": rng.uniform(-0.8, 0.8, size=n_limbs),
        "bend": rng.uniform(-0.5, 0.5, size=n_limbs),
        "bend_axis": _uniform_sphere(n_limbs, rng),
        "scale": rng.uniform(0.85, 1.2, size=3),
    }


def _check_int(name: str, value, low: int) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if value < low:
        raise ValueError(f"{name} must be >= {low}, got {value}")
    return int(value)


def make_creatures(
    n_shapes: int = 8,
    n_vertices: int = 1000,
    *,
    n_limbs: int = 5,
    n_template: Optional[int] = None,
    noise: float = 0.0,
    random_state: RandomStateLike = None,
    normalize: bool = True,
    return_sphere: bool = False,
):
    """Generate a collection of non-isometric creature meshes with exact ground truth.

    Parameters
    ----------
    n_shapes : int, default=8
        Number of shapes.
    n_vertices : int, default=1000
        Vertices per shape (at least 50).
    n_limbs : int, default=5
        Limbs per creature, 0 to 8, taken in the order of :data:`LIMB_DIRECTIONS`
        (head, four legs, tail, two ears). Every shape of a collection has the same limbs;
        their length, thickness, bend and twist differ per shape.
    n_template : int, optional
        Number of template points shared by all shapes (the ground-truth points). Defaults
        to ``n_vertices // 2``; at most ``n_vertices``. The other vertices are placed at
        random per shape, which gives every shape a different connectivity.
    noise : float, default=0.0
        Standard deviation of Gaussian noise added to vertex positions, as a fraction of
        the shape's mean edge length (before normalisation).
    random_state : int, RandomState instance or None, default=None
        Seed; the output is deterministic for a given int.
    normalize : bool, default=True
        Centre each shape (area-weighted centroid) and scale it to unit total area.
    return_sphere : bool, default=False
        Also return, per shape, the ``(n_vertices, 3)`` parameter-domain (unit sphere)
        position of every vertex, in the shape's vertex order.

    Returns
    -------
    shapes : list of Shape
        Closed, manifold, outward-oriented, one-component meshes named
        ``"creature_000"``, ...; ``shape.correspondence[k]`` is the vertex of the shape at
        template point ``k``, so ``(s.correspondence, t.correspondence)`` is an exact
        ground-truth map between any two shapes.
    spheres : list of ndarray
        Only when ``return_sphere=True``.

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> shapes = make_creatures(3, 500, random_state=0)
    >>> [s.n_vertices for s in shapes]
    [500, 500, 500]
    >>> len(shapes[0].correspondence)
    250
    """
    n_shapes = _check_int("n_shapes", n_shapes, 1)
    n_vertices = _check_int("n_vertices", n_vertices, 50)
    n_limbs = _check_int("n_limbs", n_limbs, 0)
    if n_limbs > len(LIMB_DIRECTIONS):
        raise ValueError(f"n_limbs must be <= {len(LIMB_DIRECTIONS)}, got {n_limbs}")
    if n_template is None:
        n_template = n_vertices // 2
    n_template = _check_int("n_template", n_template, 1)
    if n_template > n_vertices:
        raise ValueError(f"n_template ({n_template}) must be <= n_vertices ({n_vertices})")
    noise = float(noise)
    if not np.isfinite(noise) or noise < 0:
        raise ValueError(f"noise must be a finite number >= 0, got {noise}")
    rng = check_random_state(random_state)

    # Shared template: a Fibonacci lattice (well spaced at the coarser density) in a
    # random orientation.
    template = _fibonacci_sphere(n_template) @ _random_rotation(rng).T
    shapes, spheres = [], []
    for i in range(n_shapes):
        name = f"creature_{i:03d}"
        free = _uniform_sphere(n_vertices - n_template, rng)
        u = _relax(np.vstack([template, free]), n_template)
        hull = ConvexHull(u)
        faces = hull.simplices.astype(np.int64)
        if len(np.unique(faces)) != n_vertices:  # cannot happen for distinct sphere points
            raise RuntimeError(f"{name}: triangulation dropped vertices")
        # orient outward on the sphere (the deformation keeps the orientation)
        tri = u[faces]
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        flip = np.einsum("ij,ij->i", normal, tri.sum(axis=1)) < 0
        faces[flip] = faces[flip][:, [0, 2, 1]]
        x = _deform(u, _draw_params(rng, n_limbs))
        # always drawn, so that the noise level does not change the rest of the stream
        jitter = rng.normal(size=x.shape)
        if noise > 0:
            e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
            h = np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1).mean()
            x = x + noise * h * jitter
        # shuffle vertex order: new vertex perm_inv[v] is old vertex v
        perm = rng.permutation(n_vertices)        # new index -> old index
        perm_inv = np.empty_like(perm)
        perm_inv[perm] = np.arange(n_vertices)
        x, u, faces = x[perm], u[perm], perm_inv[faces]
        corr = perm_inv[:n_template]
        if normalize:
            x = _unit_area(x, faces)
        shapes.append(Shape(x, faces, name=name, correspondence=corr))
        spheres.append(u)
    return (shapes, spheres) if return_sphere else shapes


def _unit_area(x: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Centre on the area-weighted centroid and scale to unit area (as Shape.normalized)."""
    tri = x[faces]
    a = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = a.sum()
    c = (a[:, None] * tri.mean(axis=1)).sum(axis=0) / total
    return (x - c) / np.sqrt(total)


def make_creature_pair(
    n_vertices: int = 1000,
    *,
    n_limbs: int = 5,
    n_template: Optional[int] = None,
    noise: float = 0.0,
    random_state: RandomStateLike = None,
    normalize: bool = True,
) -> tuple[Shape, Shape]:
    """Two creatures with different connectivity and exact ground truth.

    Same parameters as :func:`make_creatures` with ``n_shapes=2``.

    Returns
    -------
    shape_1, shape_2 : Shape
    """
    s1, s2 = make_creatures(2, n_vertices, n_limbs=n_limbs, n_template=n_template,
                            noise=noise, random_state=random_state, normalize=normalize)
    return s1, s2


def as_point_clouds(shapes) -> list[Shape]:
    """Drop the faces of meshes: the same vertices, names and correspondence, as clouds.

    Parameters
    ----------
    shapes : Shape or sequence of Shape

    Returns
    -------
    list of Shape
        Point clouds (``faces is None``); a single shape gives a one-element list.
    """
    if isinstance(shapes, Shape):
        shapes = [shapes]
    out = []
    for s in shapes:
        if not isinstance(s, Shape):
            raise TypeError(f"as_point_clouds expects Shape objects, got {type(s).__name__}")
        out.append(Shape(s.vertices, None, name=s.name, correspondence=s.correspondence))
    return out
