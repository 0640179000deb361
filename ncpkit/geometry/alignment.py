"""Rigid alignment of a collection about a known up axis, from point-to-point maps (and
the same in SO(3), for shapes that share no axis: :func:`estimate_rotation`,
:func:`synchronize_rotations`, used by :class:`~ncpkit.estimators.RotationAligner`).

Real collections are often upright but face different ways: every SMAL_r animal has its
own heading about ``+y``. A network fed ``xyz`` coordinates then sees unrelated inputs for
similar shapes (the untrained network's fmap error on SMAL_r's test pairs drops from 45.3
to 23.3 once they are aligned). The heading can be read off *any* rough dense maps, such
as WKS + fmap, without labels:

1. for each matched pair, the rotation about the axis that best carries one shape onto
   the other through its map (:func:`estimate_axis_rotation`, 2-D Procrustes);
2. one angle per shape that agrees with all the pairwise ones at once
   (:func:`synchronize_axis_rotations`: spectral angular synchronisation, then a
   per-shape vote; a map that swaps front and back gives a pair 180 degrees off, and the
   other pairs outvote it);
3. each shape rotated by its angle (:func:`align_about_axis` does 1-3).

Convention: ``theta_st`` is the rotation (radians, right-handed about the axis) that
carries shape ``s`` onto shape ``t``; absolute angles ``phi`` carry each shape into the
common frame, so ``theta_st = phi_s - phi_t`` and the reference shape has ``phi = 0``.
A front-back flipped map turns the estimate by about 180 degrees. So does a left-right
flipped one on a shape wider than it is deep (a standing human: mirroring across the
sagittal plane differs from a half turn only by the thin front-back extent); on a long
shape such as a quadruped it barely moves the estimate. The estimate can test whether a
reflection fits better (``return_mirror=True``), but on humans that test catches only
part of the flips: the vote over many pairs is what makes the angles robust.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple, Optional, Union

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from sklearn.utils import check_random_state

from ..shape import Shape

__all__ = ["axis_index", "axis_rotation", "estimate_axis_rotation", "axis_rotation_fit",
           "synchronize_axis_rotations", "synchronize_components", "agreement",
           "SynchronizationCheck", "check_synchronization", "proper_pairs", "vote_angle",
           "axis_angles_from_maps", "align_about_axis", "rotate_about_axis", "wrap_angle",
           "rotation_angle", "project_to_rotation", "estimate_rotation", "trimmed_rotation",
           "synchronize_rotations", "vote_rotation", "rotate_shape", "matched_vertices"]

_AXES = {"x": 0, "y": 1, "z": 2}


def axis_index(axis: Union[str, int]) -> int:
    """The coordinate index (0, 1, 2) of an axis given as ``"x"``/``"y"``/``"z"`` or an int."""
    if isinstance(axis, str) and axis.lower() in _AXES:
        return _AXES[axis.lower()]
    if isinstance(axis, (int, np.integer)) and 0 <= int(axis) < 3:
        return int(axis)
    raise ValueError(f"axis must be 'x', 'y', 'z' or 0-2, got {axis!r}")


def _plane(axis: int) -> tuple[int, int]:
    # (u, v) with u x v = axis in a right-handed frame: a rotation by +theta about the
    # axis is the planar rotation by +theta in (u, v)
    return (axis + 1) % 3, (axis + 2) % 3


def axis_rotation(angle: float, axis: Union[str, int] = "y") -> np.ndarray:
    """The 3x3 right-handed rotation by ``angle`` radians about a coordinate axis.

    Examples
    --------
    >>> import numpy as np
    >>> np.round(axis_rotation(np.pi / 2, "z") @ [1.0, 0.0, 0.0], 6)
    array([0., 1., 0.])
    """
    a = axis_index(axis)
    u, v = _plane(a)
    c, s = np.cos(angle), np.sin(angle)
    R = np.eye(3)
    R[u, u], R[u, v], R[v, u], R[v, v] = c, -s, s, c
    return R


def _matched_points(source, target, weights) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Matched ``(n, 3)`` point sets as float arrays and their weights (ones by default)."""
    source = np.asarray(source, dtype=float)
    target = np.asarray(target, dtype=float)
    if source.ndim != 2 or source.shape[1] != 3 or source.shape != target.shape:
        raise ValueError(f"source and target must be matching (n, 3) arrays, got "
                         f"{source.shape} and {target.shape}")
    w = np.ones(len(source)) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != (len(source),) or np.any(w < 0) or not w.sum() > 0:
        raise ValueError(f"weights must be {len(source)} non-negative values, not all 0")
    return source, target, w


def estimate_axis_rotation(source: np.ndarray, target: np.ndarray,
                           axis: Union[str, int] = "y",
                           weights: Optional[np.ndarray] = None, *,
                           return_mirror: bool = False):
    """The rotation about ``axis`` that best carries matched ``source`` points onto
    ``target`` points (each centred on its weighted mean), in radians.

    Parameters
    ----------
    source, target : (n, 3) arrays
        Row ``i`` of ``source`` corresponds to row ``i`` of ``target``; e.g.
        ``shape_s.vertices`` and ``shape_t.vertices[p2p_st]``.
    axis : {"x", "y", "z"} or int, default="y"
    weights : (n,) array, optional
        Non-negative weights (e.g. vertex areas of the source).
    return_mirror : bool, default=False
        Also return whether a reflection in the plane fits the matches better than any
        rotation: the sign of a left-right flipped map, whose rotation is unreliable.

    Returns
    -------
    theta : float
        In ``(-pi, pi]``, minimising
        ``sum_i w_i ||R(theta) (source_i - c_s) - (target_i - c_t)||^2`` (2-D Procrustes in
        the plane orthogonal to the axis).
    mirrored : bool
        Only with ``return_mirror``.
    """
    theta, mirrored, _ = axis_rotation_fit(source, target, axis, weights)
    return (theta, mirrored) if return_mirror else theta


def axis_rotation_fit(source: np.ndarray, target: np.ndarray, axis: Union[str, int] = "y",
                      weights: Optional[np.ndarray] = None) -> tuple[float, bool, float]:
    """:func:`estimate_axis_rotation` with how well the rotation explains the matches.

    Returns
    -------
    theta : float
        As :func:`estimate_axis_rotation`.
    mirrored : bool
        Whether a reflection in the plane fits better than any rotation.
    coherence : float
        In ``[0, 1]``: the planar Procrustes correlation
        ``|sum_i w_i conj(s_i) t_i| / sqrt(sum_i w_i |s_i|^2 sum_i w_i |t_i|^2)`` of the
        centred points written as complex numbers in the plane. 1 when ``target`` is
        ``source`` rotated (and scaled); near 0 for matches unrelated to the geometry (a
        map between shapes of different classes). A label-free quality of the map as far
        as its heading goes.

    Examples
    --------
    >>> rng = np.random.RandomState(0)
    >>> X = rng.randn(50, 3)
    >>> theta, _, rho = axis_rotation_fit(X, X @ axis_rotation(0.5, "y").T)
    >>> round(theta, 6), round(rho, 6)
    (0.5, 1.0)
    >>> round(axis_rotation_fit(X, rng.randn(50, 3))[2], 1) < 0.5
    True
    """
    source, target, w = _matched_points(source, target, weights)
    u, v = _plane(axis_index(axis))
    w = w / w.sum()
    S = source - w @ source
    T = target - w @ target
    sin = np.sum(w * (S[:, u] * T[:, v] - S[:, v] * T[:, u]))
    cos = np.sum(w * (S[:, u] * T[:, u] + S[:, v] * T[:, v]))
    # best reflection [[c, s], [s, -c]]: the same fit with one coordinate's sign flipped
    c_ref = np.sum(w * (S[:, u] * T[:, u] - S[:, v] * T[:, v]))
    s_ref = np.sum(w * (S[:, u] * T[:, v] + S[:, v] * T[:, u]))
    norm = np.sqrt(np.sum(w * (S[:, u] ** 2 + S[:, v] ** 2))
                   * np.sum(w * (T[:, u] ** 2 + T[:, v] ** 2)))
    coherence = float(np.hypot(sin, cos) / norm) if norm > 0 else 0.0
    return (float(np.arctan2(sin, cos)), bool(np.hypot(c_ref, s_ref) > np.hypot(sin, cos)),
            coherence)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles (radians) wrapped to ``[-pi, pi)``.

    >>> float(wrap_angle(3 * np.pi / 2)) == -np.pi / 2
    True
    """
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def vote_angle(proposals: np.ndarray, outlier_angle: float = np.pi / 6) -> float:
    """The consensus of several proposals for one angle.

    The proposal with the most others within ``outlier_angle`` of it (radians) is the
    centre; the result is the circular mean of the proposals near the centre. Unlike a
    plain circular mean, a minority that is 180 degrees off (a front-back flipped map)
    does not pull the result.

    Parameters
    ----------
    proposals : (m,) array
        Angles in radians, ``m >= 1``.
    outlier_angle : float, default=pi/6

    Returns
    -------
    float
        An angle in ``[-pi, pi)``.
    """
    prop = np.asarray(proposals, dtype=float).ravel()
    if prop.size == 0:
        raise ValueError("vote_angle needs at least one proposal")
    agree = np.abs(wrap_angle(prop[:, None] - prop[None, :])) <= outlier_angle
    centre = prop[np.argmax(agree.sum(1))]
    near = np.abs(wrap_angle(prop - centre)) <= outlier_angle
    return float(wrap_angle(centre + np.mean(wrap_angle(prop[near] - centre))))


def synchronize_axis_rotations(n: int, relative: Mapping[tuple[int, int], float], *,
                               reference: int = 0, outlier_angle: float = np.pi / 6,
                               n_refine: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Absolute angles ``phi`` (one per shape) from pairwise ones, ``theta_st ~ phi_s - phi_t``.

    Spectral angular synchronisation (Singer 2011): the leading eigenvector of the
    degree-normalised Hermitian matrix ``H_st = exp(i theta_st)``. It is then refined by
    ``n_refine`` sweeps of a per-shape vote: each pair proposes an angle for the shape
    from its partner's, and the shape takes the mean of the largest group of proposals
    that agree within ``outlier_angle``. The vote is what makes the result robust: the
    spectral solution alone can be pulled half-way by pairs that are 180 degrees off.

    Parameters
    ----------
    n : int
        Number of shapes.
    relative : Mapping {(s, t): theta_st}
        Pairwise rotations in radians; the pairs must connect all ``n`` shapes.
    reference : int, default=0
        The shape whose frame is kept (``phi[reference] = 0``).
    outlier_angle : float, default=pi/6
        Radians: proposals closer than this to each other count as agreeing.
    n_refine : int, default=5

    Returns
    -------
    phi : (n,) array
        Angles in ``(-pi, pi]``; rotating shape ``i`` by ``phi[i]`` brings it to the frame
        of ``reference``.
    residual : (n,) array
        Per shape, the median absolute residual (radians) over its pairs: a shape that
        disagrees with most of its partners has a large one.
    """
    if not 0 <= reference < n:
        raise ValueError(f"reference={reference} is not a shape index in [0, {n})")
    pairs = np.array([(s, t) for (s, t) in relative if s != t], dtype=int).reshape(-1, 2)
    if len(pairs) == 0 or pairs.min() < 0 or pairs.max() >= n:
        raise ValueError(f"relative must name pairs of shapes in [0, {n})")
    if not _connected(n, pairs):
        raise ValueError("the pairs do not connect all shapes: cannot synchronise")
    theta = np.array([relative[(s, t)] for s, t in pairs], dtype=float)
    s, t = pairs[:, 0], pairs[:, 1]
    H = np.zeros((n, n), dtype=complex)
    np.add.at(H, (s, t), np.exp(1j * theta))
    np.add.at(H, (t, s), np.exp(-1j * theta))
    d = 1.0 / np.sqrt(np.abs(H).sum(1))  # so that shapes with more pairs do not dominate
    z = d * np.linalg.eigh(d[:, None] * H * d[None, :])[1][:, -1]
    phi = wrap_angle(np.angle(z) - np.angle(z[reference]))
    for _ in range(n_refine):
        new = phi.copy()
        for i in range(n):
            if i == reference:
                continue
            # phi_i = theta_it + phi_t for pairs (i, t); phi_i = phi_s - theta_si for (s, i)
            prop = np.concatenate([theta[s == i] + phi[t[s == i]],
                                   phi[s[t == i]] - theta[t == i]])
            new[i] = vote_angle(prop, outlier_angle)
        done = np.allclose(new, phi, atol=1e-9)
        phi = new
        if done:
            break
    res = np.abs(wrap_angle(theta - (phi[s] - phi[t])))
    per_shape = np.array([np.median(res[(s == i) | (t == i)]) for i in range(n)])
    return phi, per_shape


def synchronize_components(n: int, relative: Mapping[tuple[int, int], float], *,
                           outlier_angle: float = np.pi / 6
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`synchronize_axis_rotations` on each connected component of the pairs.

    Parameters
    ----------
    n : int
    relative : Mapping {(s, t): theta_st}
        Pairwise rotations (radians); need not connect all shapes.
    outlier_angle : float, default=pi/6

    Returns
    -------
    phi : (n,) array
        Each component in the frame of its first shape; shapes in no pair get 0.
    residual : (n,) array
        As :func:`synchronize_axis_rotations`; NaN for shapes in no pair.
    labels : (n,) int array
        The component of each shape (numbered in order of first shape).

    Examples
    --------
    >>> phi, _, labels = synchronize_components(4, {(0, 1): 0.5, (2, 3): -1.0})
    >>> np.round(phi, 3), labels
    (array([ 0. , -0.5,  0. ,  1. ]), array([0, 0, 1, 1]))
    """
    labels = _components(n, np.array(list(relative), dtype=int).reshape(-1, 2))
    phi, residual = np.zeros(n), np.full(n, np.nan)
    for c in np.unique(labels):
        members = np.flatnonzero(labels == c)
        if len(members) < 2:
            continue
        local = {int(i): k for k, i in enumerate(members)}
        sub = {(local[a], local[b]): th for (a, b), th in relative.items() if a in local}
        phi[members], residual[members] = synchronize_axis_rotations(
            len(members), sub, outlier_angle=outlier_angle)
    return phi, residual, labels


def agreement(angles: np.ndarray, tol: float = np.radians(20)) -> float:
    """Share of ``angles`` (radians, wrapped) within ``tol`` of 0; NaN when there are none.

    >>> agreement(np.radians([5.0, -15.0, 90.0, 350.0]))
    0.75
    """
    a = np.abs(wrap_angle(np.asarray(angles, dtype=float).ravel()))
    return float(np.mean(a <= tol)) if a.size else float("nan")


class SynchronizationCheck(NamedTuple):
    """What :func:`check_synchronization` returns (per component ``c`` of the pairs)."""

    phi: np.ndarray
    """(n,) synchronised angles, each component in the frame of its first shape."""
    residual: np.ndarray
    """(n,) per-shape median residual of the synchronisation (NaN outside any pair)."""
    labels: np.ndarray
    """(n,) component of each shape."""
    before: np.ndarray
    """(n_components,) agreement of the checked pairs as loaded: share of ``|theta_st|``
    within ``tol``."""
    after: np.ndarray
    """(n_components,) agreement of the same pairs' held-out residuals
    ``theta_st - (phi_s - phi_t)``, ``phi`` synchronised without them."""
    n_checked: np.ndarray
    """(n_components,) how many pairs could be held out (their shapes stay connected)."""
    gained: np.ndarray
    """(n_components,) checked pairs that agree held out but not as loaded."""
    lost: np.ndarray
    """(n_components,) checked pairs that agree as loaded but not held out."""


def check_synchronization(n: int, relative: Mapping[tuple[int, int], float], *,
                          tol: float = np.radians(20), n_folds: int = 5,
                          outlier_angle: float = np.pi / 6,
                          random_state: Union[int, np.random.RandomState, None] = 0
                          ) -> SynchronizationCheck:
    """Synchronise, and measure without labels whether it beats leaving shapes as loaded.

    The pairs are split into ``n_folds`` seeded folds; each fold is held out, the rest
    synchronised (:func:`synchronize_components`), and every held-out pair whose shapes the
    rest still connects is predicted by ``phi_s - phi_t``. Leaving the shapes as loaded
    predicts ``0`` for every pair. Both predictions are scored by :func:`agreement` on the
    same pairs, per component of the full pair graph. Held-out residuals, not the fitted
    ones, because the synchronisation also fits maps that carry no heading (between
    shapes of different classes): fitted residuals would reward that, held-out ones do
    not.

    Parameters
    ----------
    n : int
    relative : Mapping {(s, t): theta_st}
    tol : float, default=radians(20)
    n_folds : int, default=5
    outlier_angle : float, default=pi/6
    random_state : int, RandomState or None, default=0
        Seeds the folds.

    Returns
    -------
    SynchronizationCheck

    Examples
    --------
    >>> rng = np.random.RandomState(0)
    >>> phi = rng.uniform(-np.pi, np.pi, 8)
    >>> rel = {(s, t): phi[s] - phi[t] for s in range(8) for t in range(s + 1, 8)}
    >>> check = check_synchronization(8, rel)
    >>> float(check.before[0]) < 0.5, float(check.after[0])
    (True, 1.0)
    >>> int(check.gained[0] - check.lost[0]) == round(28 * (check.after[0] - check.before[0]))
    True
    """
    pairs = list(relative)
    theta = np.array([relative[p] for p in pairs], dtype=float)
    phi, residual, labels = synchronize_components(n, relative, outlier_angle=outlier_angle)
    fold = check_random_state(random_state).permutation(len(pairs)) % max(1, int(n_folds))
    held = np.full(len(pairs), np.nan)
    for f in range(int(n_folds)):
        out = np.flatnonzero(fold == f)
        rest = {p: a for p, a, k in zip(pairs, theta, fold) if k != f}
        if not len(out) or not rest:
            continue
        phi_r, _, lab_r = synchronize_components(n, rest, outlier_angle=outlier_angle)
        for j in out:
            s, t = pairs[j]
            if lab_r[s] == lab_r[t]:
                held[j] = wrap_angle(theta[j] - (phi_r[s] - phi_r[t]))
    comp = labels[np.array([s for s, _ in pairs], dtype=int)] if pairs else np.zeros(0, int)
    n_comp = int(labels.max()) + 1 if n else 0
    ok = ~np.isnan(held)
    before = np.array([agreement(theta[ok & (comp == c)], tol) for c in range(n_comp)])
    after = np.array([agreement(held[ok & (comp == c)], tol) for c in range(n_comp)])
    n_checked = np.array([int(np.sum(ok & (comp == c))) for c in range(n_comp)])
    tol = float(tol)
    agree_before = np.abs(wrap_angle(theta)) <= tol
    agree_after = ok & (np.abs(wrap_angle(np.nan_to_num(held))) <= tol)
    gained = np.array([int(np.sum(ok & (comp == c) & agree_after & ~agree_before))
                       for c in range(n_comp)])
    lost = np.array([int(np.sum(ok & (comp == c) & agree_before & ~agree_after))
                     for c in range(n_comp)])
    return SynchronizationCheck(phi, residual, labels, before, after, n_checked, gained, lost)


def proper_pairs(relative: Mapping[tuple[int, int], float], mirrored: set, n: int
                 ) -> dict[tuple[int, int], float]:
    """``relative`` without the pairs whose maps fit a reflection better than a rotation
    (left-right flips: for a body wider than deep, such a map reads as a half turn), as
    long as the rest still connects all ``n`` shapes; else all of ``relative``."""
    kept = {p: a for p, a in relative.items() if p not in mirrored}
    if kept and _connected(n, np.array(list(kept), dtype=int).reshape(-1, 2)):
        return kept
    return dict(relative)


def _components(n: int, pairs: np.ndarray) -> np.ndarray:
    """Connected-component label of each of ``n`` shapes under ``pairs`` (k, 2)."""
    A = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(A, directed=False)[1].astype(np.int64)


def _connected(n: int, pairs: np.ndarray) -> bool:
    return n > 0 and bool(np.all(_components(n, pairs) == 0))


def rotate_about_axis(shape: Shape, angle: float, axis: Union[str, int],
                      center: str = "vertices") -> Shape:
    """A copy of ``shape`` turned by ``angle`` (radians) about ``axis`` through its vertex
    centroid (``center="vertices"``) or its area-weighted centroid (``"area"``, the centre
    :meth:`Shape.normalized` uses: a centred shape stays centred, so that a network
    reading xyz sees a turn and no shift); faces, name, ground truth and normalisation
    kept."""
    if center == "vertices":
        c = shape.vertices.mean(0)
    elif center == "area":
        w = shape.vertex_areas
        c = w @ shape.vertices / max(float(w.sum()), np.finfo(float).tiny)
    else:
        raise ValueError(f"center must be 'vertices' or 'area', got {center!r}")
    return rotate_shape(shape, axis_rotation(angle, axis), center=c)


def align_about_axis(shapes: Sequence[Shape], maps: Mapping[tuple[int, int], np.ndarray],
                     axis: Union[str, int] = "y", *, reference: int = 0,
                     outlier_angle: float = np.pi / 6) -> tuple[list[Shape], np.ndarray]:
    """Rotate every shape about ``axis`` into the frame of ``shapes[reference]``.

    Parameters
    ----------
    shapes : sequence of Shape
    maps : Mapping {(s, t): p2p_st}
        Rough maps between some pairs (``p2p_st[i]`` is the vertex of ``t`` matched to
        vertex ``i`` of ``s``); they must connect all shapes.
    axis : {"x", "y", "z"}, default="y"
        The shared up axis.
    reference : int, default=0
    outlier_angle : float, default=pi/6
        See :func:`synchronize_axis_rotations`.

    Returns
    -------
    aligned : list of Shape
        Rotated copies (about each shape's vertex mean; faces, names, ground truth kept).
    phi : (n,) array
        The angle each shape was rotated by (radians).

    Examples
    --------
    >>> import numpy as np
    >>> from ncpkit.datasets import make_creatures
    >>> a = make_creatures(1, 300, random_state=0)[0]
    >>> b = a.with_vertices(a.vertices @ axis_rotation(1.0, "y").T)
    >>> identity = np.arange(a.n_vertices)
    >>> _, phi = align_about_axis([a, b], {(0, 1): identity, (1, 0): identity})
    >>> np.round(phi, 3)
    array([ 0., -1.])
    """
    phi, _, _ = axis_angles_from_maps(shapes, maps, axis, reference=reference,
                                      outlier_angle=outlier_angle)
    return [rotate_about_axis(sh, a, axis) for sh, a in zip(shapes, phi)], phi


def matched_vertices(shapes: Sequence[Shape], s: int, t: int, p2p_st: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The matches a map gives: ``shapes[s].vertices`` and the vertices of ``shapes[t]``
    that ``p2p_st`` sends them to, the input of the rotation fits of this module.

    Raises
    ------
    ValueError
        When ``p2p_st`` does not have one entry per vertex of ``shapes[s]`` (named).
    """
    p2p = np.asarray(p2p_st)
    if p2p.shape != (shapes[s].n_vertices,):
        raise ValueError(f"map ({s}, {t}) has shape {p2p.shape}; expected "
                         f"({shapes[s].n_vertices},), one entry per vertex of shape "
                         f"{shapes[s].name!r}")
    return shapes[s].vertices, shapes[t].vertices[p2p]


def axis_angles_from_maps(shapes: Sequence[Shape], maps: Mapping[tuple[int, int], np.ndarray],
                          axis: Union[str, int] = "y", *, reference: int = 0,
                          outlier_angle: float = np.pi / 6
                          ) -> tuple[np.ndarray, np.ndarray, int]:
    """Steps 1-2 of the module: one angle per shape from maps between some pairs.

    Each map gives a pairwise rotation (:func:`estimate_axis_rotation`); pairs whose
    matches fit a reflection better are left out (:func:`proper_pairs`); the rest are
    synchronised (:func:`synchronize_axis_rotations`).

    Returns
    -------
    phi, residual : (n,) arrays
        As :func:`synchronize_axis_rotations` returns them.
    n_mirrored : int
        How many pairs fitted a reflection better than a rotation.
    """
    relative, mirrored = {}, set()
    for (s, t), p2p in maps.items():
        relative[(s, t)], flip = estimate_axis_rotation(
            *matched_vertices(shapes, s, t, p2p), axis, return_mirror=True)
        if flip:
            mirrored.add((s, t))
    phi, residual = synchronize_axis_rotations(
        len(shapes), proper_pairs(relative, mirrored, len(shapes)), reference=reference,
        outlier_angle=outlier_angle)
    return phi, residual, len(mirrored)


# ---------------------------------------------------------------------- full rotations
# The same steps in SO(3), for collections that do not share an up axis. Convention:
# ``R_st`` carries shape ``s`` onto shape ``t`` (``t ~ R_st s``, both centred); absolute
# rotations ``R_i`` carry each shape into the common frame (``x = R_i x_i``), so
# ``R_st = R_t^T R_s`` and the reference shape has ``R = I``.

def rotation_angle(R: np.ndarray, other: Optional[np.ndarray] = None) -> np.ndarray:
    """The angle (radians, in ``[0, pi]``) of rotations ``R``, or between ``R`` and ``other``.

    Parameters
    ----------
    R : (..., 3, 3) array
        Rotation matrices.
    other : (..., 3, 3) array, optional
        Broadcast against ``R``; the result is then the angle of ``R other^T``, the geodesic
        distance between the two rotations.

    Returns
    -------
    ndarray of shape (...)
        Computed from ``||R - other||_F = 2 sqrt(2) sin(angle / 2)``, which stays accurate
        near 0 (unlike ``arccos`` of the trace).

    Examples
    --------
    >>> round(float(np.degrees(rotation_angle(axis_rotation(0.3, "x")))), 6)
    17.188734
    >>> rotation_angle(np.stack([np.eye(3), axis_rotation(np.pi, "z")])).round(6)
    array([0.      , 3.141593])
    """
    R = np.asarray(R, dtype=float)
    other = np.eye(3) if other is None else np.asarray(other, dtype=float)
    d = np.linalg.norm(R - other, axis=(-2, -1)) / (2 * np.sqrt(2))
    return 2 * np.arcsin(np.clip(d, 0.0, 1.0))


def project_to_rotation(M: np.ndarray) -> np.ndarray:
    """The nearest proper rotations (Frobenius norm) to 3x3 matrices ``M`` (..., 3, 3).

    >>> R = project_to_rotation(2.0 * axis_rotation(0.4, "y"))
    >>> bool(np.allclose(R, axis_rotation(0.4, "y")))
    True
    """
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=float))
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0, 1.0, d)
    return (U * np.stack([np.ones_like(d), np.ones_like(d), d], -1)[..., None, :]) @ Vt


def estimate_rotation(source: np.ndarray, target: np.ndarray,
                      weights: Optional[np.ndarray] = None) -> tuple[np.ndarray, bool, float]:
    """The proper rotation that best carries matched ``source`` points onto ``target``.

    Weighted Kabsch: each point set is centred on its weighted mean ``c``, and ``R_st``
    minimises ``sum_i w_i ||R (s_i - c_s) - (t_i - c_t)||^2`` over rotations (det +1).
    Convention: ``R_st`` carries shape ``s`` onto shape ``t`` (``t ~ R_st s``, centred).

    Parameters
    ----------
    source, target : (n, 3) arrays
        Row ``i`` of ``source`` corresponds to row ``i`` of ``target``; e.g.
        ``shape_s.vertices`` and ``shape_t.vertices[p2p_st]``.
    weights : (n,) array, optional
        Non-negative weights (e.g. vertex areas of the source).

    Returns
    -------
    R : (3, 3) array
        The rotation, ``det(R) = +1``.
    mirrored : bool
        Whether an improper orthogonal map (a rotation times a reflection) fits the
        matches better than any rotation: the sign of a left-right flipped map.
    coherence : float
        In ``[0, 1]``: the Procrustes correlation
        ``sum_i w_i <R s_i, t_i> / sqrt(sum_i w_i |s_i|^2 sum_i w_i |t_i|^2)`` (centred).
        1 when ``target`` is ``source`` rotated (and scaled); low for matches unrelated
        to the geometry, as :func:`axis_rotation_fit`'s.

    Examples
    --------
    >>> from scipy.spatial.transform import Rotation
    >>> rng = np.random.RandomState(0)
    >>> X = rng.randn(50, 3)
    >>> Q = Rotation.random(random_state=0).as_matrix()
    >>> R, mirrored, rho = estimate_rotation(X, X @ Q.T + 1.0)
    >>> bool(np.allclose(R, Q)), mirrored, round(rho, 6)
    (True, False, 1.0)
    >>> estimate_rotation(X, X * [1, 1, -1])[1]
    True
    >>> estimate_rotation(X, rng.randn(50, 3))[2] < 0.5
    True
    """
    source, target, w = _matched_points(source, target, weights)
    w = w / w.sum()
    S = source - w @ source
    T = target - w @ target
    U, sig, Vt = np.linalg.svd((T * w[:, None]).T @ S)  # sum_i w_i t_i s_i^T
    d = 1.0 if np.linalg.det(U @ Vt) >= 0 else -1.0
    R = (U * [1.0, 1.0, d]) @ Vt
    fit = sig[0] + sig[1] + d * sig[2]
    norm = np.sqrt(np.sum(w * np.sum(S ** 2, 1)) * np.sum(w * np.sum(T ** 2, 1)))
    # a reflection fits strictly better only if the smallest singular value is not 0
    mirrored = bool(d < 0 and sig[2] > 1e-12 * max(sig[0], 1e-300))
    coherence = float(np.clip(fit / norm, 0.0, 1.0)) if norm > 0 else 0.0
    return R, mirrored, coherence


def trimmed_rotation(source: np.ndarray, target: np.ndarray, keep: float = 0.5,
                     n_iter: int = 3) -> tuple[np.ndarray, bool, float]:
    """:func:`estimate_rotation` refitted on the matches it explains best.

    Each of ``n_iter`` refits keeps the share ``keep`` of the matches with the smallest
    residual under the previous rotation. Rough maps send whole parts to the wrong place
    (a swapped limb); those matches pull plain Kabsch, not the trimmed fit. ``mirrored``
    and ``coherence`` are those of the untrimmed fit (a fit on its own best matches would
    flatter them). ``keep=1`` is plain :func:`estimate_rotation`.

    Examples
    --------
    >>> rng = np.random.RandomState(0)
    >>> X = rng.randn(100, 3)
    >>> Y = X @ axis_rotation(0.5, "x").T
    >>> Y[:30] = rng.randn(30, 3)  # 30 wrong matches
    >>> R, _, _ = trimmed_rotation(X, Y)
    >>> round(float(rotation_angle(R, axis_rotation(0.5, "x"))), 6)
    0.0
    """
    R, mirrored, coherence = estimate_rotation(source, target)
    if keep >= 1:
        return R, mirrored, coherence
    source = np.asarray(source, dtype=float)
    target = np.asarray(target, dtype=float)
    w = np.ones(len(source))
    for _ in range(int(n_iter)):
        cs, ct = w @ source / w.sum(), w @ target / w.sum()
        r = np.linalg.norm((source - cs) @ R.T - (target - ct), axis=1)
        w = (r <= np.quantile(r, keep)).astype(float)
        R = estimate_rotation(source, target, w)[0]
    return R, mirrored, coherence


def _spectral_rotations(n: int, s: np.ndarray, t: np.ndarray, rel: np.ndarray,
                        w: np.ndarray, reference: int) -> np.ndarray:
    """Spectral synchronisation of the pairs ``(s, t)`` with rotations ``rel`` (m, 3, 3)."""
    # Y_i = R_i^T stacked: Y Y^T has block (t, s) = R_t^T R_s = R_st, so its top-3
    # eigenvectors span Y up to a 3x3 orthogonal factor
    G = np.zeros((n, 3, n, 3))
    G[np.arange(n), :, np.arange(n), :] = np.eye(3)
    np.add.at(G, (t, slice(None), s, slice(None)), w[:, None, None] * rel)
    np.add.at(G, (s, slice(None), t, slice(None)), w[:, None, None] * rel.transpose(0, 2, 1))
    deg = 1.0 + np.bincount(s, w, n) + np.bincount(t, w, n)
    d = np.repeat(1.0 / np.sqrt(deg), 3)  # so that shapes with more pairs do not dominate
    G = G.reshape(3 * n, 3 * n)
    V = d[:, None] * np.linalg.eigh(d[:, None] * G * d[None, :])[1][:, -3:]
    blocks = V.reshape(n, 3, 3)
    if np.sum(np.linalg.det(blocks) < 0) > n / 2:  # the eigenvectors may span an O(3) gauge
        blocks = blocks * [1.0, 1.0, -1.0]
    A = project_to_rotation(blocks)  # A_i ~ R_i^T Q
    return A[reference] @ A.transpose(0, 2, 1)  # R_i = R_ref^T R_i, with R_ref = I


def synchronize_rotations(n: int, relative: Mapping[tuple[int, int], np.ndarray], *,
                          reference: int = 0,
                          weights: Optional[Mapping[tuple[int, int], float]] = None,
                          outlier_angle: float = np.pi / 6,
                          n_rounds: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Absolute rotations (one per shape) from pairwise ones, ``R_st ~ R_t^T R_s``.

    Spectral synchronisation: the top-3 eigenvectors of the degree-normalised symmetric
    ``3n x 3n`` matrix whose block ``(t, s)`` is ``R_st`` (block ``(s, t)`` its transpose,
    identity blocks on the diagonal), each 3x3 block projected to SO(3) (SVD with a
    determinant fix), the global gauge fixed by ``R[reference] = I``. Then ``n_rounds``
    rounds of outlier removal: pairs that disagree with the current solution by more than
    ``outlier_angle`` are dropped and the rest re-solved (a round that would disconnect
    a shape from the reference keeps the previous pairs). A map that flips a shape gives
    a pair far off; the other pairs outvote it when most maps are right.

    Parameters
    ----------
    n : int
        Number of shapes.
    relative : Mapping {(s, t): R_st}
        Pairwise rotations (3x3), ``R_st`` carrying shape ``s`` onto shape ``t`` (as
        :func:`estimate_rotation` returns it).
    reference : int, default=0
        The shape whose frame is kept (``R[reference] = I``).
    weights : Mapping {(s, t): float}, optional
        Non-negative confidence of each pair (e.g. squared coherence); default 1.
    outlier_angle : float, default=pi/6
        Radians.
    n_rounds : int, default=3

    Returns
    -------
    R : (n, 3, 3) array
        ``R[i]`` carries shape ``i`` (centred) into the frame of ``reference``.
    residual : (n,) array
        Per shape, the mean angle (radians) between its measured pairwise rotations
        (all given pairs, the dropped ones included) and those the solution predicts.

    Raises
    ------
    ValueError
        If the pairs do not connect every shape to ``reference``; the message names the
        shapes left out (synchronise each component on its own, or add pairs).

    Examples
    --------
    >>> from scipy.spatial.transform import Rotation
    >>> R = Rotation.random(4, random_state=0).as_matrix()
    >>> rel = {(s, t): R[t].T @ R[s] for s in range(4) for t in range(s + 1, 4)}
    >>> est, res = synchronize_rotations(4, rel)
    >>> bool(np.allclose(est, R[0].T @ R)), bool(res.max() < 1e-6)
    (True, True)
    """
    if not 0 <= reference < n:
        raise ValueError(f"reference={reference} is not a shape index in [0, {n})")
    pairs = np.array([p for p in relative if p[0] != p[1]], dtype=int).reshape(-1, 2)
    if len(pairs) == 0 or pairs.min() < 0 or pairs.max() >= n:
        raise ValueError(f"relative must name pairs of shapes in [0, {n})")
    labels = _components(n, pairs)
    lost = np.flatnonzero(labels != labels[reference])
    if len(lost):
        raise ValueError(f"the pairs do not connect shapes {lost.tolist()} to the reference "
                         f"shape {reference}: cannot synchronise them")
    rel = np.stack([np.asarray(relative[tuple(p)], dtype=float) for p in pairs])
    if rel.shape[1:] != (3, 3):
        raise ValueError(f"relative rotations must be 3x3 matrices, got {rel.shape[1:]}")
    w = (np.ones(len(pairs)) if weights is None
         else np.array([float(weights[tuple(p)]) for p in pairs]))
    if np.any(w < 0) or not np.all(np.isfinite(w)):
        raise ValueError("weights must be finite and non-negative")
    s, t = pairs[:, 0], pairs[:, 1]
    keep = w > 0
    R = _spectral_rotations(n, s[keep], t[keep], rel[keep], w[keep], reference)
    for _ in range(int(n_rounds)):
        err = rotation_angle(rel, R[t].transpose(0, 2, 1) @ R[s])
        new = (err <= outlier_angle) & (w > 0)
        if np.array_equal(new, keep) or not _connected(n, pairs[new]):
            break
        keep = new
        R = _spectral_rotations(n, s[keep], t[keep], rel[keep], w[keep], reference)
    err = rotation_angle(rel, R[t].transpose(0, 2, 1) @ R[s])
    count = np.bincount(s, minlength=n) + np.bincount(t, minlength=n)
    per_shape = (np.bincount(s, err, n) + np.bincount(t, err, n)) / np.maximum(count, 1)
    return R, per_shape


def vote_rotation(proposals: np.ndarray, outlier_angle: float = np.pi / 6) -> np.ndarray:
    """The consensus of several proposals (m, 3, 3) for one rotation.

    The proposal with the most others within ``outlier_angle`` (radians) of it is the
    centre; the result is the chordal L2 mean (the sum projected to SO(3)) of the
    proposals within ``outlier_angle`` of the centre. A minority that is far off (a
    flipped map) does not pull the result.

    Examples
    --------
    >>> from scipy.spatial.transform import Rotation
    >>> good = [axis_rotation(a, "z") for a in (0.49, 0.5, 0.51)]
    >>> bad = Rotation.random(2, random_state=0).as_matrix()
    >>> R = vote_rotation(np.concatenate([good, bad]))
    >>> round(float(rotation_angle(R, axis_rotation(0.5, "z"))), 6)
    0.0
    """
    prop = np.asarray(proposals, dtype=float).reshape(-1, 3, 3)
    if len(prop) == 0:
        raise ValueError("vote_rotation needs at least one proposal")
    agree = rotation_angle(prop[:, None], prop[None, :]) <= outlier_angle
    centre = prop[np.argmax(agree.sum(1))]
    near = rotation_angle(prop, centre) <= outlier_angle
    return project_to_rotation(prop[near].sum(0))


def rotate_shape(shape: Shape, R: np.ndarray, center: Optional[np.ndarray] = None) -> Shape:
    """A copy of ``shape`` rotated by ``R`` (3x3) about ``center`` (default: its
    area-weighted centroid); faces, name, ground truth and normalisation kept.

    >>> from ncpkit.datasets import make_creatures
    >>> a = make_creatures(1, 300, random_state=0)[0]
    >>> b = rotate_shape(a, axis_rotation(1.0, "x"))
    >>> bool(np.allclose(b.vertex_areas @ b.vertices, a.vertex_areas @ a.vertices))
    True
    """
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"shape {shape.name!r}: R must be a 3x3 matrix, got {R.shape}")
    if center is None:
        a = shape.vertex_areas
        center = a @ shape.vertices / a.sum()
    out = shape.with_vertices((shape.vertices - center) @ R.T + center)
    out.normalization = shape.normalization
    return out
