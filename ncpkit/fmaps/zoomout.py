"""ZoomOut: spectral upsampling of a functional map (Melzi et al., SIGGRAPH Asia 2019).

Starting from a small ``C_12`` (or a point-to-point map), alternate a conversion to a
point-to-point map and a projection back on a basis larger by ``step`` functions, until
``k_final``; ``n_final_iter`` more iterations at ``k_final`` then iterate the projection
(with ``k_init == k_final`` that is all there is: iterated projections); ``sizes=`` gives
the size of every projection instead (any schedule, coarse to fine or fixed). Optionally
the iterations run on a vertex subsample of both shapes (the projection is then a
least-squares fit, since the subsampled basis is no longer M-orthonormal), and one final
dense conversion gives the full map.
"""

from __future__ import annotations

from numbers import Integral
from typing import Any, Optional, Sequence, Union

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.operators import compute_operators
from ..geometry.simplify import farthest_point_sampling, subsample_shape
from ..shape import Shape
from ..validation import check_p2p
from .convert import fmap_to_p2p, p2p_to_fmap

__all__ = ["check_sizes", "sample_areas", "zoomout", "zoomout_refine"]


def check_sizes(sizes: Sequence[int], name: str = "sizes") -> list[int]:
    """A projection schedule as a list of ints >= 1, or a ``ValueError`` naming ``name``.

    Examples
    --------
    >>> check_sizes((128, 128, 256))
    [128, 128, 256]
    """
    if isinstance(sizes, (str, bytes)) or not hasattr(sizes, "__len__") or len(sizes) == 0:
        raise ValueError(f"{name} must be a non-empty sequence of ints >= 1, got {sizes!r}")
    bad = [s for s in sizes if isinstance(s, (bool, np.bool_))
           or not isinstance(s, (Integral, np.integer)) or s < 1]
    if bad:
        raise ValueError(f"{name} must hold ints >= 1, got {bad[0]!r} in {list(sizes)!r}")
    return [int(s) for s in sizes]


def _subsample(n: int, n_sub: int, method: str, points, rng) -> np.ndarray:
    if n_sub >= n:
        return np.arange(n)
    if method == "fps":
        if points is None:
            raise ValueError("subsample='fps' needs the vertex positions (points1, points2)")
        return np.sort(farthest_point_sampling(points, n_sub, random_state=rng))
    if method == "random":
        return np.sort(rng.choice(n, n_sub, replace=False))
    raise ValueError(f"subsample must be 'fps' or 'random', got {method!r}")


def zoomout(init: np.ndarray, evecs1: np.ndarray, evecs2: np.ndarray, *,
            k_final: Optional[int] = None, k_init: Optional[int] = None, step: int = 1,
            mass2: Optional[np.ndarray] = None, n_subsample: Optional[int] = None,
            subsample: str = "fps", points1: Optional[np.ndarray] = None,
            points2: Optional[np.ndarray] = None,
            random_state: Union[None, int, np.random.Generator] = None,
            return_history: bool = False, n_jobs: int = 1,
            descr1: Optional[np.ndarray] = None, descr2: Optional[np.ndarray] = None,
            bijective: bool = False, mass1: Optional[np.ndarray] = None,
            sampling: str = "both", n_final_iter: int = 0,
            sizes: Optional[Sequence[int]] = None):
    """Refine a map by ZoomOut; returns ``(C_12, p2p_21)``.

    Parameters
    ----------
    init : ndarray
        Either a functional map ``C_12`` of shape ``(k, k)`` (``k_init`` is then its size)
        or a point-to-point map ``p2p_21`` of shape ``(n2,)`` (converted with ``k_init``
        basis functions, default 20).
    evecs1 : ndarray of shape (n1, >= k_final)
        M-orthonormal eigenvectors of shape 1.
    evecs2 : ndarray of shape (n2, >= k_final)
    k_final : int, optional
        Size of the final functional map (required unless ``sizes`` is given).
    k_init : int, optional
        Starting size (only for a ``p2p_21`` start; for a ``C_12`` start it must agree with
        ``C_12.shape`` when given).
    step : int, default=1
        Basis functions added per iteration.
    mass2 : ndarray of shape (n2,), optional
        Vertex areas of shape 2 for the projection ``Phi2^T M2 Pi Phi1`` on dense
        iterations; least squares without it.
    n_subsample : int or pair of index arrays, optional
        Iterate on this many vertices of each shape (much faster on large shapes); the
        last conversion is always dense. A pair ``(idx1, idx2)`` gives the subsamples
        directly (e.g. farthest-point samples computed once per shape and reused across
        pairs, which saves most of the cost of a subsampled ZoomOut).
    subsample : {"fps", "random"}, default="fps"
        How to choose the subsample; ``"fps"`` needs ``points1`` and ``points2``.
    points1, points2 : ndarray of shape (n, 3), optional
        Vertex positions for farthest-point sampling.
    random_state : int or Generator, optional
        Seed of the subsampling.
    return_history : bool, default=False
        Also return the list of intermediate ``C_12``.
    n_jobs : int, default=1
        Passed to the nearest-neighbour searches.
    descr1, descr2 : ndarray of shape (n1, d) and (n2, d), optional
        Per-vertex descriptors (e.g. learned features, already weighted) appended to the
        spectral embeddings of every conversion: ``p2p_21[y] = argmin_x ||[Phi2[y],
        descr2[y]] - [(Phi1 C_12^T)[x], descr1[x]]||``. The spectral block's norm grows
        like ``sqrt(k)`` on unit-area shapes, so fixed descriptors steer the coarse
        iterations most. ``None``: plain ZoomOut.
    bijective : bool, default=False
        Refine both directions together: a second map ``C_21`` (fitted from ``p2p_12``,
        started as ``C_12^T``) and every conversion of either direction pulls back through
        the mean of its map and the other's adjoint, ``(Phi1 (C_12^T + C_21) / 2)[x]``
        against ``Phi2[y]`` (the bijectivity term of Ren et al. 2021, *Discrete
        optimization for shape matching*, in ZoomOut's iteration: ``p2p_21`` and
        ``p2p_12`` are pushed towards inverses of each other). About twice the cost.
        Not with ``descr1``/``descr2``.
    mass1 : ndarray of shape (n1,), optional
        Vertex areas of shape 1, for the dense projections of ``C_21`` (``bijective``).
    sampling : {"both", "source"}, default="both"
        How ``n_subsample`` iterates. ``"both"``: samples of both shapes, each sample of
        shape 2 sent to the nearest *sample* of shape 1, ``C_12`` fitted by plain least
        squares. ``"source"``: samples of shape 2 only (the vertices the map sends), each
        sent to the nearest of *all* vertices of shape 1 (no quantisation to shape 1's
        samples), and the least squares weighted by the area each sample stands for (the
        ``mass2`` of the vertices nearest to it: the discrete counterpart of the dense
        projection ``Phi2^T M2``). Needs ``mass2`` and ``points2``; an ``idx1`` given in
        the pair form is ignored. On 10 FAUST_r training pairs of stage-2 maps (1.87),
        ZoomOut to 128: ``"both"`` (2000 samples) 1.74, ``"source"`` (1000) 1.56, dense
        1.57 in about twice the time; on 190 test pairs 1.80 / 1.76 (``doc/
        functional_maps.md``). Not with ``bijective`` or
        descriptors.
    n_final_iter : int, default=0
        Iterations at ``k_final`` after the ladder has reached it, each a conversion to a
        point map and a projection back on ``k_final`` functions. ZoomOut's result is set
        by its small start (from the true map, 20 -> 128 ends near 1.34 on FAUST_r pairs,
        128 -> 256 near 1.06); a projection at a fixed size keeps what the map knew, and
        repeating it still denoises: with a ``p2p_21`` start and ``k_init == k_final``,
        ``n_final_iter=7`` is eight projections. Chosen on 200 training pairs of NCP-UN's
        maps, with ``bijective``: FAUST_r eight at 128, 1.84 -> 1.64 on its 190 test pairs
        (ZoomOut 1.75); SMAL_r two at 200, 3.51 -> 3.00 (ZoomOut 4.97;
        ``doc/functional_maps.md``). The best count and size depend on the maps: choose
        them on training pairs.
    sizes : sequence of int, optional
        The size of every projection, in order, instead of the ladder ``k_init`` ->
        ``k_final`` by ``step`` and ``n_final_iter``: a ``p2p_21`` start is first projected
        on ``sizes[0]`` functions, then each iteration converts the map at the current size
        and projects it on the next (a ``C_12`` start: every entry is an iteration). ZoomOut
        is ``range(20, 101)``, eight projections at 128 ``[128] * 8``, and a coarse-to-fine
        schedule ``[128] * 4 + [256] * 2`` keeps both directions of a ``bijective`` refinement
        throughout (where two refiners in a row restart the second from a point map).

    Returns
    -------
    C_12 : ndarray of shape (k_final, k_final)
    p2p_21 : ndarray of shape (n2,), int64
    history : list of ndarray, only if ``return_history``
    """
    evecs1, evecs2 = np.asarray(evecs1), np.asarray(evecs2)
    init = np.asarray(init)
    if sizes is not None:
        sizes = check_sizes(sizes)
        if init.ndim == 1:
            if k_init is not None and k_init != sizes[0]:
                raise ValueError(f"k_init={k_init} disagrees with sizes[0]={sizes[0]}")
            k_init, sizes = sizes[0], sizes[1:]
        k_final = max([k_init or init.shape[0], *sizes])
    elif k_final is None:
        raise ValueError("zoomout needs k_final or sizes")
    if step < 1:
        raise ValueError(f"step must be >= 1, got {step}")
    if evecs1.shape[1] < k_final or evecs2.shape[1] < k_final:
        raise ValueError(f"k_final={k_final} but evecs1 has {evecs1.shape[1]} and evecs2 "
                         f"{evecs2.shape[1]} eigenvectors")
    if init.ndim == 2:
        if init.shape[0] != init.shape[1]:
            raise ValueError(f"zoomout needs a square C_12 to start, got {init.shape}")
        if k_init is not None and k_init != init.shape[0]:
            raise ValueError(f"k_init={k_init} disagrees with C_12 of shape {init.shape}")
        C = init.astype(float)
    elif init.ndim == 1:
        k0 = 20 if k_init is None else int(k_init)
        C = p2p_to_fmap(init.astype(np.int64), evecs1[:, :k0], evecs2[:, :k0], mass2=mass2)
    else:
        raise ValueError(f"init must be C_12 (k, k) or p2p_21 (n2,), got shape {init.shape}")
    k = C.shape[0]
    if sizes is None:
        if k > k_final:
            raise ValueError(f"the starting map has size {k} > k_final={k_final}")
        if n_final_iter < 0:
            raise ValueError(f"n_final_iter must be >= 0, got {n_final_iter}")
        # the size each iteration projects onto: the ladder, then n_final_iter at k_final
        sizes = list(range(k + step, k_final, step)) + [k_final] * (k < k_final)
        sizes += [k_final] * int(n_final_iter)

    rng = np.random.default_rng(random_state)
    if sampling not in ("both", "source"):
        raise ValueError(f"sampling must be 'both' or 'source', got {sampling!r}")
    weights2 = None
    if isinstance(n_subsample, (tuple, list)):
        if len(n_subsample) != 2:
            raise ValueError("n_subsample must be an int or a pair (idx1, idx2)")
        if sampling == "source":  # shape 1 is searched whole
            n_subsample = (np.arange(len(evecs1)), n_subsample[1])
        sub1, sub2 = (np.asarray(i, dtype=np.int64) for i in n_subsample)
        for name, sub, n in (("idx1", sub1, len(evecs1)), ("idx2", sub2, len(evecs2))):
            if sub.ndim != 1 or len(sub) == 0 or sub.min() < 0 or sub.max() >= n:
                raise ValueError(f"n_subsample {name} must be a non-empty 1-d array of "
                                 f"vertex indices in [0, {n})")
        E1, E2, m2 = evecs1[sub1], evecs2[sub2], None
    elif n_subsample is not None:
        sub1 = (np.arange(len(evecs1)) if sampling == "source" else
                _subsample(len(evecs1), int(n_subsample), subsample, points1, rng))
        sub2 = _subsample(len(evecs2), int(n_subsample), subsample, points2, rng)
        E1, E2, m2 = evecs1[sub1], evecs2[sub2], None  # subsampled basis: least squares
    else:
        E1, E2, m2 = evecs1, evecs2, mass2
        sub1 = sub2 = None
    if (descr1 is None) != (descr2 is None):
        raise ValueError("give both descr1 and descr2, or neither")
    if descr1 is not None:
        descr1, descr2 = np.asarray(descr1, dtype=float), np.asarray(descr2, dtype=float)
        if (descr1.shape[0] != len(evecs1) or descr2.shape[0] != len(evecs2)
                or descr1.ndim != 2 or descr1.shape[1:] != descr2.shape[1:]):
            raise ValueError(f"descr1 {descr1.shape} and descr2 {descr2.shape} must be (n1, d) "
                             f"and (n2, d) with n1={len(evecs1)}, n2={len(evecs2)}")
        D1, D2 = (descr1, descr2) if sub1 is None else (descr1[sub1], descr2[sub2])
    else:
        D1 = D2 = None
    if sampling == "source" and sub2 is not None:
        if bijective or descr1 is not None:
            raise ValueError("sampling='source' does not take bijective=True or descriptors")
        if mass2 is None or points2 is None:
            raise ValueError("sampling='source' needs mass2 and points2 (the areas the "
                             "samples of shape 2 stand for)")
        weights2 = sample_areas(points2, mass2, sub2)
    if bijective:
        if descr1 is not None:
            raise ValueError("bijective=True does not take descr1/descr2")
        return _zoomout_bijective(C, k, sizes, E1, E2, evecs1, evecs2, m2,
                                  None if sub1 is not None else mass1, n_jobs, return_history)
    history = [C]
    for new_k in sizes:
        p2p = fmap_to_p2p(C, E1[:, :k], E2[:, :k], n_jobs=n_jobs, descr1=D1, descr2=D2)
        if weights2 is None:
            C = p2p_to_fmap(p2p, E1[:, :new_k], E2[:, :new_k], mass2=m2)
        else:  # area-weighted least squares on the samples of shape 2
            root = np.sqrt(weights2)[:, None]
            C = np.linalg.lstsq(root * E2[:, :new_k], root * E1[p2p, :new_k], rcond=None)[0]
        k = new_k
        if return_history:
            history.append(C)
    p2p_21 = fmap_to_p2p(C, evecs1, evecs2, n_jobs=n_jobs, descr1=descr1, descr2=descr2)
    return (C, p2p_21, history) if return_history else (C, p2p_21)


def sample_areas(points: np.ndarray, mass: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """The area each sample stands for: the summed ``mass`` of the vertices nearest to it.

    Parameters
    ----------
    points : ndarray of shape (n, 3)
    mass : ndarray of shape (n,)
        Vertex areas.
    samples : ndarray of int, shape (m,)
        Vertex indices of the samples.

    Returns
    -------
    ndarray of shape (m,)
        Sums to ``mass.sum()``.

    Examples
    --------
    >>> pts = np.array([[0., 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    >>> sample_areas(pts, np.ones(4), np.array([0, 3])).tolist()
    [2.0, 2.0]
    """
    samples = np.asarray(samples, dtype=np.int64)
    nearest = cKDTree(np.asarray(points, dtype=float)[samples]).query(
        np.asarray(points, dtype=float))[1]
    return np.bincount(nearest, weights=np.asarray(mass, dtype=float).ravel(),
                       minlength=len(samples))


def _zoomout_bijective(C_12, k, sizes, E1, E2, evecs1, evecs2, m2, m1, n_jobs,
                       return_history):
    """:func:`zoomout` with ``bijective=True`` (both directions, each pulled back through
    the mean of its map and the other's adjoint)."""
    C_21 = C_12.T.copy()
    history = [C_12]

    def both(C_12, C_21, k, A1, A2):
        mean_12 = (C_12 + C_21.T) / 2  # (k2, k1): pull-back of shape 1 onto shape 2
        p2p_21 = fmap_to_p2p(mean_12, A1[:, :k], A2[:, :k], n_jobs=n_jobs)
        p2p_12 = fmap_to_p2p(mean_12.T, A2[:, :k], A1[:, :k], n_jobs=n_jobs)
        return p2p_21, p2p_12

    for new_k in sizes:
        p2p_21, p2p_12 = both(C_12, C_21, k, E1, E2)
        C_12 = p2p_to_fmap(p2p_21, E1[:, :new_k], E2[:, :new_k], mass2=m2)
        C_21 = p2p_to_fmap(p2p_12, E2[:, :new_k], E1[:, :new_k], mass2=m1)
        k = new_k
        if return_history:
            history.append(C_12)
    p2p_21 = fmap_to_p2p((C_12 + C_21.T) / 2, evecs1[:, :k], evecs2[:, :k], n_jobs=n_jobs)
    return (C_12, p2p_21, history) if return_history else (C_12, p2p_21)


def zoomout_refine(shape_s: Shape, shape_t: Shape, p2p_st: Any, *, k_init: int = 20,
                   k_final: int = 100, step: int = 1, n_subsample: Optional[int] = None,
                   random_state: Any = 0, k: Optional[int] = None,
                   features: Optional[tuple[np.ndarray, np.ndarray]] = None,
                   feature_weight: float = 1.0, bijective: bool = False,
                   sampling: str = "both", n_final_iter: int = 0,
                   sizes: Optional[Sequence[int]] = None) -> np.ndarray:
    """Refine a map from ``shape_s`` to ``shape_t`` with ZoomOut.

    Parameters
    ----------
    shape_s, shape_t : Shape
    p2p_st : array-like of int, shape (n_s,)
        The map to refine (values in ``[0, n_t)``).
    k_init : int, default=20
        Size of the functional map the map is first converted to.
    k_final : int, default=100
        Final spectral size.
    step : int, default=1
        Basis functions added per iteration.
    n_subsample : int, optional
        Iterate on this many farthest-point samples of each shape (cached per shape
        content when ``random_state`` is an int, so a collection's pairs share them).
    random_state : int or None, default=0
        Seed of the subsampling.
    k : int, optional
        Eigenpairs to compute (default ``k_final``; a larger ``k`` reuses operators that
        another estimator cached with that ``k``).
    features : pair of ndarray, optional
        Per-vertex features ``(feat_s, feat_t)`` (e.g. a network's): every conversion then
        matches spectral embeddings and features together (``descr1``/``descr2`` of
        :func:`zoomout`), which keeps the features' say where the spectrum is ambiguous.
    feature_weight : float, default=1.0
        Scale of the features in that search: both are divided by their joint RMS row norm,
        then multiplied by this (the spectral rows' RMS norm is about ``sqrt(k)``).
    bijective : bool, default=False
        Refine both directions together (:func:`zoomout`'s ``bijective``).
    sampling : {"both", "source"}, default="both"
        With ``n_subsample``: :func:`zoomout`'s ``sampling`` (``"source"``: samples of
        ``shape_s`` only, searched against every vertex of ``shape_t``, area-weighted; close
        to a dense ZoomOut at a fraction of its cost).
    n_final_iter : int, default=0
        More iterations at ``k_final`` (:func:`zoomout`'s ``n_final_iter``): with
        ``k_init == k_final``, ``n_final_iter + 1`` projections of the map on that basis.
    sizes : sequence of int, optional
        The size of every projection in order (:func:`zoomout`'s ``sizes``), instead of
        ``k_init``, ``k_final``, ``step`` and ``n_final_iter``: ``[128] * 4 + [256] * 2``
        projects four times on 128 functions, then twice on 256.

    Returns
    -------
    p2p_st : ndarray of shape (n_s,), int64

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> a, b = make_creatures(2, 400, random_state=0)
    >>> start = np.arange(a.n_vertices) % b.n_vertices     # a poor map
    >>> zoomout_refine(a, b, start, k_final=30, k=40).shape
    (400,)
    """
    p2p = check_p2p(p2p_st, shape_s.n_vertices, shape_t.n_vertices,
                    name=f"map {shape_s.name!r} -> {shape_t.name!r}")
    if sizes is not None:  # the schedule replaces the ladder's parameters
        sizes = check_sizes(sizes)
        k_init, k_final, step, n_final_iter = sizes[0], max(sizes), 1, 0
    if not 1 <= k_init <= k_final:
        raise ValueError(f"need 1 <= k_init <= k_final, got k_init={k_init}, k_final={k_final}")
    kk = int(k_final if k is None else k)
    if kk < k_final:
        raise ValueError(f"k={kk} eigenpairs cannot support k_final={k_final}")
    ops_s = compute_operators(shape_s, k=min(kk, shape_s.n_vertices - 1), gradients=False)
    ops_t = compute_operators(shape_t, k=min(kk, shape_t.n_vertices - 1), gradients=False)
    if min(ops_s.k, ops_t.k) < k_final:
        raise ValueError(f"k_final={k_final} is more than the shapes' eigenpairs "
                         f"({shape_s.name!r}: {ops_s.k}, {shape_t.name!r}: {ops_t.k})")
    if n_subsample is not None and isinstance(random_state, (int, np.integer)):
        n_subsample = (np.arange(shape_t.n_vertices) if sampling == "source" else
                       subsample_shape(shape_t, n_subsample, random_state),
                       subsample_shape(shape_s, n_subsample, random_state))
    descr = {}
    if features is not None:
        feat_s, feat_t = (np.asarray(f, dtype=float) for f in features)
        for name, f, sh in (("feat_s", feat_s, shape_s), ("feat_t", feat_t, shape_t)):
            if f.ndim != 2 or len(f) != sh.n_vertices:
                raise ValueError(f"features: {name} must be ({sh.n_vertices}, d) for shape "
                                 f"{sh.name!r}, got {f.shape}")
        if feat_s.shape[1] != feat_t.shape[1]:
            raise ValueError(f"features: feat_s has {feat_s.shape[1]} channels, feat_t "
                             f"{feat_t.shape[1]}")
        rms = np.sqrt(np.mean(np.concatenate([(feat_s ** 2).sum(1), (feat_t ** 2).sum(1)])))
        scale = float(feature_weight) / max(float(rms), 1e-12)
        descr = {"descr1": feat_t * scale, "descr2": feat_s * scale}
    # p2p_st plays p2p_21 with 1 = t, 2 = s
    _, out = zoomout(p2p, ops_t.evecs, ops_s.evecs, k_init=int(k_init), k_final=int(k_final),
                     step=int(step), mass2=ops_s.mass, n_subsample=n_subsample,
                     points1=shape_t.vertices, points2=shape_s.vertices,
                     random_state=random_state, bijective=bijective, mass1=ops_t.mass,
                     sampling=sampling, n_final_iter=int(n_final_iter), sizes=sizes,
                     **descr)
    return out
