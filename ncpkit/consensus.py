"""Label-free ways to combine maps of a collection: each map voted on by its compositions
(consensus), and, between candidate maps of the same pair, the less distorted one.

A map ``p2p_st`` of a collection has a second opinion in every other shape ``u``: the
composition ``s -> u -> t``, ``p2p_ut[p2p_su]``. Where the maps' errors differ from pair to
pair, the direct map and its compositions scatter around the true target of each vertex,
and the *medoid* of those candidates (the candidate nearest to all the others, Euclidean
on the target) is a better guess than any one of them. This is the simplest form of map
synchronisation: label-free, training-free, and it keeps every map's fine detail (unlike
a spectral refinement such as ZoomOut, whose own fixed point costs accuracy). It needs the
maps of all ordered pairs through the intermediates, e.g. a matcher's
:class:`~ncpkit.maps.MatchedShapes` ``.maps``.

**It only helps where the maps' errors are independent from pair to pair** (the tests'
randomly corrupted maps). The project's maps are not such: on FAUST_r and SMAL_r the errors
of stage 1, stage 2 and the axiomatic WKS + fmap maps follow the shapes (a region of ``u``
mapped wrongly is wrong in every composition through ``u``), and the vote makes them
slightly worse (``doc/functional_maps.md``, "Consensus over a collection"). It stays a
function, not an estimator.

For vertex ``v`` of ``s`` with candidates ``c_0 = p2p_st[v]`` and ``c_u = p2p_ut[p2p_su[v]]``,

    p2p_st'[v] = argmin_{c_i} sum_j w_j ||x^t_{c_i} - x^t_{c_j}||,

with ``w_0 = self_weight`` (the direct map's votes) and ``w_u = 1``; ties go to the direct
map. ``n_rounds > 1`` repeats it on the previous round's maps of every ordered pair.

:func:`less_distorted` keeps, pair by pair, whichever of several candidate maps (stage 2's
and its input's, or several runs') has the lowest :func:`~ncpkit.metrics.geodesic_distortion`;
:func:`fallback_maps` makes that choice only on the pairs of the shapes where two sets of
maps disagree far more than elsewhere (:func:`~ncpkit.metrics.disagreeing_shapes`), as
``NCPRefiner(fallback="distortion")`` does with stage 2's maps and its input's (optionally
also where the first set tears the surface far more: :func:`~ncpkit.metrics.torn_shapes`).

Conventions (``DEVELOPERS.md``): ``maps[(s, t)]`` is ``p2p_st``, sending each vertex of
``s`` to a vertex of ``t``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Optional, Union

import numpy as np

from .geometry.geodesics import GeodesicCache
from .maps import covering_pairs, evenly_spread
from .metrics.quality import disagreeing_shapes, geodesic_distortion, torn_shapes
from .shape import Shape
from .validation import check_pairs

__all__ = ["DISAGREEMENT_PAIRS_PER_SHAPE", "consensus_map", "consensus_maps", "fallback_maps",
           "intermediates", "less_distorted"]

_BLOCK = 4096  # vertices per block of the (block, U, U) distance tensor

#: pairs per shape the shape-by-shape disagreement check reads (as source or target):
#: ``NCPRefiner.match``'s check and :func:`fallback_maps`' default. A median over 4 pairs
#: moved with the pairs read (SCAPE_a, seed 0: ``mesh059`` flagged over 8, 12 or all of its
#: pairs, not over 4); 8, 12 and all pairs flag the same shapes on 12 of 13 saved runs.
DISAGREEMENT_PAIRS_PER_SHAPE = 8


def intermediates(maps: Mapping, n_shapes: int, s: int, t: int,
                  max_via: Optional[int] = None) -> list[int]:
    """The shapes ``u`` through which ``maps`` compose ``s -> u -> t``.

    Parameters
    ----------
    maps : Mapping {(s, t): p2p_st}
    n_shapes : int
    s, t : int
    max_via : int, optional
        Keep at most this many, evenly spread over the eligible indices (deterministic).

    Returns
    -------
    list of int

    Examples
    --------
    >>> maps = {(0, 1): None, (0, 2): None, (2, 1): None, (0, 3): None}
    >>> intermediates(maps, 4, 0, 1)
    [2]
    """
    via = [u for u in range(n_shapes)
           if u not in (s, t) and (s, u) in maps and (u, t) in maps]
    return via if max_via is None else evenly_spread(via, int(max_via))


def consensus_map(maps: Mapping, shapes: Sequence[Shape], s: int, t: int, *,
                  max_via: Optional[int] = None, self_weight: float = 1.0) -> np.ndarray:
    """One map ``p2p_st`` voted on by its compositions through the other shapes.

    Parameters
    ----------
    maps : Mapping {(s, t): p2p_st}
        Must hold ``(s, t)``; every ``u`` with both ``(s, u)`` and ``(u, t)`` votes.
    shapes : sequence of Shape
        The collection the indices refer to (only the target's vertices are read).
    s, t : int
    max_via : int, optional
        At most this many intermediates (:func:`intermediates`); all by default.
    self_weight : float, default=1.0
        Votes of the direct map (each composition has one).

    Returns
    -------
    p2p_st : ndarray of shape (n_s,), int64
        The direct map itself when no shape composes.

    Examples
    --------
    Four copies of a shape with exact maps, one of them corrupted on vertex 0: the
    compositions outvote it.

    >>> from ncpkit.datasets import make_creatures
    >>> shapes = make_creatures(1, 200, random_state=0) * 4
    >>> ident = np.arange(shapes[0].n_vertices)
    >>> maps = {(s, t): ident.copy() for s in range(4) for t in range(4) if s != t}
    >>> maps[(0, 1)][0] = 150
    >>> int(consensus_map(maps, shapes, 0, 1)[0])
    0
    """
    direct = np.asarray(maps[(s, t)], dtype=np.int64)
    via = intermediates(maps, len(shapes), s, t, max_via)
    if not via:
        return direct.copy()
    cands = np.stack([direct] + [np.asarray(maps[(u, t)], dtype=np.int64)[
        np.asarray(maps[(s, u)], dtype=np.int64)] for u in via], axis=1)   # (n_s, 1 + U)
    weights = np.ones(cands.shape[1])
    weights[0] = float(self_weight)
    points = np.asarray(shapes[t].vertices, dtype=float)
    out = np.empty(len(direct), dtype=np.int64)
    for lo in range(0, len(direct), _BLOCK):
        c = cands[lo:lo + _BLOCK]
        p = points[c]                                                        # (b, U, 3)
        dist = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=-1)  # (b, U, U)
        out[lo:lo + _BLOCK] = c[np.arange(len(c)), (dist @ weights).argmin(axis=1)]
    return out


def consensus_maps(maps: Mapping, shapes: Sequence[Shape], pairs: Any = None, *,
                   n_rounds: int = 1, max_via: Optional[int] = None,
                   self_weight: float = 1.0) -> dict[tuple[int, int], np.ndarray]:
    """:func:`consensus_map` of many pairs, optionally repeated.

    Parameters
    ----------
    maps : Mapping {(s, t): p2p_st}
        Ideally all ordered pairs ``s != t`` (every missing map is a missing vote).
    shapes : sequence of Shape
    pairs : iterable of (s, t), optional
        The pairs to return (default: those of ``maps``).
    n_rounds : int, default=1
        Rounds of consensus; each round after the first votes with the previous round's
        maps of every pair of ``maps`` (so it costs ``len(maps)`` consensus maps).
    max_via, self_weight
        See :func:`consensus_map`.

    Returns
    -------
    dict {(s, t): p2p_st}

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> shapes = make_creatures(1, 100, random_state=0) * 3
    >>> n = shapes[0].n_vertices
    >>> maps = {(s, t): np.arange(n) for s in range(3) for t in range(3) if s != t}
    >>> sorted(consensus_maps(maps, shapes, [(0, 1)], n_rounds=2))
    [(0, 1)]
    """
    if int(n_rounds) < 1:
        raise ValueError(f"n_rounds must be >= 1, got {n_rounds}")
    wanted = list(maps) if pairs is None else check_pairs(pairs, len(shapes))
    missing = [p for p in wanted if p not in maps]
    if missing:
        raise KeyError(f"no input map for pairs {missing[:3]}")
    current: Mapping = maps
    for r in range(int(n_rounds)):
        todo = wanted if r == int(n_rounds) - 1 else list(maps)
        current = {p: consensus_map(current, shapes, *p, max_via=max_via,
                                    self_weight=self_weight) for p in todo}
    return dict(current)


def less_distorted(candidates: Sequence[Mapping], shapes: Sequence[Shape], pairs: Any = None,
                   *, n_samples: int = 50, cache: Optional[GeodesicCache] = None
                   ) -> tuple[dict[tuple[int, int], np.ndarray], dict[tuple[int, int], int]]:
    """Pair by pair, the candidate map with the lowest geodesic distortion (no labels).

    Parameters
    ----------
    candidates : sequence of Mapping {(s, t): p2p_st}
        Two or more sets of maps of the same collection (stage 2's and its input's,
        several seeds'); ties go to the earlier set.
    shapes : sequence of Shape
    pairs : iterable of (s, t), optional
        The pairs to choose on (default: those of the first set); every set must hold them.
    n_samples, cache
        See :func:`~ncpkit.metrics.geodesic_distortion` (one ``cache`` for all pairs, so
        each source's distance rows are computed once; default: a fresh in-memory one).

    Returns
    -------
    maps : dict {(s, t): p2p_st}
        The chosen map of each pair.
    chosen : dict {(s, t): int}
        The index in ``candidates`` of the set each map comes from.

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> from ncpkit.metrics import ground_truth_map
    >>> shapes = make_creatures(2, 300, random_state=0)
    >>> right = {(0, 1): ground_truth_map(*shapes)}
    >>> noisy = {(0, 1): np.random.default_rng(0).permutation(300)}
    >>> less_distorted([noisy, right], shapes)[1]
    {(0, 1): 1}
    """
    if len(candidates) < 2:
        raise ValueError(f"less_distorted needs at least two sets of maps, got {len(candidates)}")
    wanted = list(candidates[0]) if pairs is None else check_pairs(pairs, len(shapes))
    for k, maps in enumerate(candidates):
        missing = [p for p in wanted if p not in maps]
        if missing:
            raise KeyError(f"candidates[{k}] holds no map for pairs {missing[:3]}")
    cache = GeodesicCache() if cache is None else cache
    out, chosen = {}, {}
    for s, t in wanted:
        scores = [geodesic_distortion(maps[(s, t)], shapes[s], shapes[t], n_samples=n_samples,
                                      cache=cache) for maps in candidates]
        best = int(np.argmin(scores))  # first of equal scores
        out[(s, t)], chosen[(s, t)] = candidates[best][(s, t)], best
    return out, chosen


def fallback_maps(maps: Mapping, input_maps: Mapping, shapes: Sequence[Shape],
                  pairs: Any = None, *, per_shape: Optional[int] = DISAGREEMENT_PAIRS_PER_SHAPE,
                  factor: float = 3.0, floor: float = 2.0, tears: Union[bool, str] = False,
                  tears_threshold: float = 0.1, n_samples: int = 50,
                  cache: Optional[GeodesicCache] = None
                  ) -> tuple[dict[tuple[int, int], np.ndarray], dict[int, float]]:
    """``maps``, with the less distorted of the two maps on the pairs of the shapes where
    they disagree with ``input_maps`` far more than elsewhere (no labels).

    What ``NCPRefiner(fallback="distortion").match`` does on new shapes, here on maps
    already computed (saved runs, any two stages): the shapes
    :func:`~ncpkit.metrics.disagreeing_shapes` flags over the pairs that put every shape
    in about ``per_shape`` of them (:func:`~ncpkit.maps.covering_pairs`, as the estimator
    reads them), then :func:`less_distorted` on each of ``pairs`` that touches one of
    them; every other pair keeps its map of ``maps``.

    Parameters
    ----------
    maps, input_maps : Mapping {(s, t): p2p_st}
        Stage 2's maps and those of its input (or any two sets of maps of ``shapes``).
    shapes : sequence of Shape
    pairs : iterable of (s, t), optional
        Default: the pairs of ``maps``; both sets must hold them.
    per_shape : int or None, default=8
        Pairs per shape the check reads (``None``: every pair, steadier medians at the
        cost of comparing every map).
    factor, floor
        See :func:`~ncpkit.metrics.disagreeing_shapes`.
    tears : {False, True, "more"}, default=False
        Also choose on the shapes where ``maps`` tear the surface far more than elsewhere
        (:func:`~ncpkit.metrics.torn_shapes` over the same pairs, its defaults): a part
        swapped by both sets of maps leaves them agreeing. ``"more"``: only those torn
        shapes that ``maps`` tear more than ``input_maps`` do (``torn_shapes(...,
        input_maps=input_maps)``). Off by default: over three human runs ``True`` lowered
        the result (7.59 -> 7.23, 7.06 -> 6.52, 5.33 -> 5.31), over two SMAL_r runs, where
        stage 2 is the better, it raised it (4.04 -> 4.16, 4.02 -> 4.10). ``"more"`` was
        never worse than ``False`` on five runs, two of them read after it was set
        (``doc/estimators.md``). ``NCPRefiner.match`` only warns about such shapes
        (:class:`~ncpkit.estimators.TornMapWarning`).
    tears_threshold : float, default=0.1
        With ``tears``, the ``threshold`` of :func:`~ncpkit.metrics.map_tears`.
    n_samples, cache
        See :func:`~ncpkit.metrics.geodesic_distortion`.

    Returns
    -------
    maps : dict {(s, t): p2p_st}
    flagged : dict {shape index: median disagreement, or median tears (percent)}
        The shapes whose pairs were chosen on (empty: ``maps`` unchanged).

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> from ncpkit.metrics import ground_truth_map
    >>> shapes = make_creatures(4, 300, random_state=0)
    >>> true = {(s, t): ground_truth_map(shapes[s], shapes[t])
    ...         for s in range(4) for t in range(4) if s != t}
    >>> rng = np.random.default_rng(0)
    >>> wrong = {p: rng.permutation(300) if 2 in p else m for p, m in true.items()}
    >>> out, flagged = fallback_maps(wrong, true, shapes)
    >>> list(flagged), bool((out[(2, 0)] == true[(2, 0)]).all())
    ([2], True)
    """
    if not (isinstance(tears, (bool, np.bool_)) or tears == "more"):
        raise ValueError(f"tears must be False, True or 'more', got {tears!r}")
    wanted = list(maps) if pairs is None else check_pairs(pairs, len(shapes))
    read = wanted if per_shape is None else covering_pairs(wanted, per_shape)
    flagged = disagreeing_shapes(maps, input_maps, shapes, read, factor=factor, floor=floor)
    if tears:
        torn = torn_shapes(maps, shapes, read, threshold=tears_threshold,
                           input_maps=input_maps if tears == "more" else None)
        flagged = {**torn, **flagged}
    touching = [p for p in wanted if p[0] in flagged or p[1] in flagged]
    out = {p: maps[p] for p in wanted}
    if touching:
        cache = GeodesicCache() if cache is None else cache
        out.update(less_distorted([maps, input_maps], shapes, touching, n_samples=n_samples,
                                  cache=cache)[0])
    return out, flagged
