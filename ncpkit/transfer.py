"""Transfer sparse keypoints and per-vertex labels through point-to-point maps (numpy only).

The building blocks of the few-shot keypoint detector (FSKD, NCP paper Sec. 5.3 and
supplement "Implementation details on FSKD") and of part-label transfer (Sec. 5.2); the
estimators :class:`~ncpkit.estimators.FewShotKeypointDetector` and
:class:`~ncpkit.estimators.LabelTransfer` are thin layers over them.

FSKD, for one target shape ``t`` and labelled sources ``s``:

1. **transfer** (:func:`transfer_keypoints`): a keypoint on source vertex ``v`` lands on
   target vertex ``p2p_st[v]``; its *cycle error* is
   ``l = ||x_v - x_{p2p_ts[p2p_st[v]]}||^2 / diag_s^2`` on the source;
2. **filter** (:func:`merge_keypoints`): a candidate with ``l > nu`` is dropped (the
   keypoint probably does not exist on the target);
3. **merge**: the candidates of one keypoint id left by the sources are averaged with
   weights ``w_i = exp(-l_i / sigma) / sum_j exp(-l_j / sigma)`` and the mean is snapped
   to the nearest target vertex.

**Normalisation.** Cycle errors are squared distances in units of the source's
bounding-box diagonal (:func:`bounding_diagonal`), the units of the paper's KeypointNet
clouds (ShapeNetCore.v2 coordinates, whose bounding-box diagonal is 1): the paper's
``nu = 0.05`` and ``sigma = 0.01`` thus mean a cycle distance of ``sqrt(0.05) = 0.22`` and
``0.1`` diagonals, whatever the scale of the shapes (unit-area meshes included).

Conventions (``DEVELOPERS.md``): ``p2p_st`` sends each vertex of the source ``s`` to a
vertex of the target ``t`` (length ``n_s``), ``p2p_ts`` each vertex of ``t`` to ``s``;
labels are pulled back as ``labels_t = labels_s[p2p_ts]``.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from scipy.spatial import cKDTree
from sklearn.utils import check_random_state

from .validation import check_indices, check_p2p

__all__ = ["KeypointCandidates", "bounding_diagonal", "greedy_cover", "merge_keypoints",
           "transfer_keypoints", "transfer_labels", "vote_labels"]


def bounding_diagonal(vertices: Any) -> float:
    """Length of the diagonal of the axis-aligned bounding box: FSKD's unit of length.

    ShapeNetCore.v2 (and so KeypointNet) shapes are scaled to a unit diagonal; dividing
    by it makes the paper's thresholds (``nu``, ``sigma``) apply to shapes of any scale.

    Examples
    --------
    >>> bounding_diagonal([[0, 0, 0], [1, 2, 2], [0.5, 0.5, 0.5]])
    3.0
    """
    X = np.asarray(vertices, dtype=float)
    if X.ndim != 2 or X.shape[1] != 3 or not len(X):
        raise ValueError(f"vertices must be a non-empty (n, 3) array, got shape {X.shape}")
    d = float(np.linalg.norm(X.max(axis=0) - X.min(axis=0)))
    if not np.isfinite(d) or d <= 0:
        raise ValueError(f"the bounding-box diagonal is {d}: all vertices coincide (or are "
                         "not finite); keypoint cycle errors cannot be normalised")
    return d


@dataclass(frozen=True)
class KeypointCandidates:
    """Keypoints transferred to one target, one row per (source, keypoint id).

    Attributes
    ----------
    source : ndarray of int, shape (m,)
        Which source each candidate comes from (as numbered by the caller).
    keypoint_id : ndarray, shape (m,)
        The keypoint ids (ints or strings).
    source_vertex, target_vertex : ndarray of int64, shape (m,)
        The keypoint's vertex on its source and where the map sends it on the target.
    cycle_error : ndarray of float, shape (m,)
        ``l = ||x_v - x_cycle(v)||^2 / diag_s^2`` on the source (see the module docstring).
    kept : ndarray of bool, shape (m,)
        Passed the cycle filter (``l <= nu``); all True before :func:`merge_keypoints`.
    weight : ndarray of float, shape (m,)
        The candidate's share in its id's merged position (0 when dropped or not
        selected); NaN before :func:`merge_keypoints`.

    Examples
    --------
    ``pandas.DataFrame(vars(candidates))`` gives a table, one row per candidate.
    """

    source: np.ndarray
    keypoint_id: np.ndarray
    source_vertex: np.ndarray
    target_vertex: np.ndarray
    cycle_error: np.ndarray
    kept: np.ndarray
    weight: np.ndarray

    def __len__(self) -> int:
        return len(self.source)

    @classmethod
    def concatenate(cls, parts: Sequence[KeypointCandidates]) -> KeypointCandidates:
        """The candidates of several sources in one table (in the given order)."""
        parts = list(parts)
        if not parts:
            return _empty_candidates()
        return cls(**{f.name: np.concatenate([getattr(p, f.name) for p in parts])
                      for f in fields(cls)})

    def __repr__(self) -> str:
        kept = int(np.sum(self.kept))
        return (f"KeypointCandidates({len(self)} candidates from "
                f"{len(np.unique(self.source))} sources, {kept} kept)")


def _empty_candidates() -> KeypointCandidates:
    i = np.zeros(0, dtype=np.int64)
    return KeypointCandidates(i, np.zeros(0, dtype=np.int64), i, i, np.zeros(0),
                              np.zeros(0, dtype=bool), np.zeros(0))


def transfer_keypoints(keypoints: Mapping[Hashable, int], p2p_st: Any, p2p_ts: Any,
                       vertices_s: Any, *, source: int = 0) -> KeypointCandidates:
    """FSKD step 1: send a source's keypoints to the target and measure their cycle error.

    Parameters
    ----------
    keypoints : Mapping {keypoint id: vertex of the source}
    p2p_st : array-like of int, shape (n_s,)
        Hard map from the source to the target (``p2p_st[v]`` is the image of vertex ``v``).
    p2p_ts : array-like of int, shape (n_t,)
        Hard map from the target back to the source.
    vertices_s : array-like of shape (n_s, 3)
        The source's coordinates (the cycle error is measured there).
    source : int, default=0
        The number written in :attr:`KeypointCandidates.source`.

    Returns
    -------
    KeypointCandidates
        One row per keypoint, ``cycle_error = ||x_v - x_{p2p_ts[p2p_st[v]]}||^2 /
        diag_s^2`` (:func:`bounding_diagonal`), ``kept`` all True, ``weight`` NaN.

    Examples
    --------
    >>> import numpy as np
    >>> X = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    >>> c = transfer_keypoints({7: 1, 8: 2}, p2p_st=[2, 1, 0], p2p_ts=[2, 1, 1], vertices_s=X)
    >>> c.target_vertex.tolist(), c.cycle_error.round(3).tolist()   # 2 -> 0 -> 2, 1 -> 1 -> 1
    ([1, 0], [0.0, 0.0])
    >>> transfer_keypoints({7: 0}, [2, 1, 0], [2, 1, 1], X).cycle_error.tolist()  # 0 -> 2 -> 1
    [0.5]
    """
    X = np.asarray(vertices_s, dtype=float)
    n_s = X.shape[0] if X.ndim == 2 else -1
    p2p_ts_arr = np.asarray(p2p_ts)
    n_t = int(p2p_ts_arr.shape[0]) if p2p_ts_arr.ndim == 1 else 0
    st = check_p2p(p2p_st, n_s, n_t, name="p2p_st")
    ts = check_p2p(p2p_ts_arr, n_t, n_s, name="p2p_ts")  # n_t entries, values in [0, n_s)
    ids = list(keypoints)
    if not ids:
        return _empty_candidates()
    v = check_indices([keypoints[k] for k in ids], n_s, name="keypoint vertices")
    tgt = st[v]
    cycle = ts[tgt]
    err = np.sum((X[v] - X[cycle]) ** 2, axis=1) / bounding_diagonal(X) ** 2
    m = len(ids)
    return KeypointCandidates(np.full(m, int(source), dtype=np.int64), np.asarray(ids), v,
                              tgt, err, np.ones(m, dtype=bool), np.full(m, np.nan))


def merge_keypoints(candidates: Any, vertices_t: Any, *, nu: float = 0.05,
                    sigma: float = 0.01, cycle_filter: bool = True, merge: bool = True
                    ) -> tuple[dict, KeypointCandidates]:
    """FSKD steps 2 and 3: drop cycle-inconsistent candidates, merge the rest per id.

    Parameters
    ----------
    candidates : KeypointCandidates or sequence of them
        From :func:`transfer_keypoints`, one per source (concatenated here).
    vertices_t : array-like of shape (n_t, 3)
        The target's coordinates.
    nu : float, default=0.05
        Cycle-error threshold (squared bounding-box diagonals, see the module docstring):
        a candidate with ``cycle_error > nu`` is dropped.
    sigma : float, default=0.01
        Scale of the merge weights ``exp(-cycle_error / sigma)``.
    cycle_filter : bool, default=True
        ``False``: keep every candidate (the ablation without step 2).
    merge : bool, default=True
        ``False``: per id, keep the kept candidate of smallest cycle error (first source on
        ties) instead of the weighted mean (the ablation without step 3).

    Returns
    -------
    keypoints : dict {keypoint id: target vertex}
        Ids no candidate survives for are absent. Ordered as the ids first appear in
        ``candidates``.
    details : KeypointCandidates
        The candidates with ``kept`` and ``weight`` filled in.

    Examples
    --------
    Two sources agree on id 0 (errors 0 and 0.01); id 1 comes back far (0.5 > nu):

    >>> import numpy as np
    >>> from ncpkit.transfer import KeypointCandidates
    >>> Y = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    >>> c = KeypointCandidates(source=np.array([0, 1, 0]), keypoint_id=np.array([0, 0, 1]),
    ...                        source_vertex=np.zeros(3, int), target_vertex=np.array([0, 2, 1]),
    ...                        cycle_error=np.array([0.0, 0.01, 0.5]), kept=np.ones(3, bool),
    ...                        weight=np.full(3, np.nan))
    >>> kps, details = merge_keypoints(c, Y)
    >>> kps                     # mean 2 * e^-1 / (1 + e^-1) = 0.54, snapped to vertex 1
    {0: 1}
    >>> details.weight.round(3).tolist(), details.kept.tolist()
    ([0.731, 0.269, 0.0], [True, True, False])
    """
    c = (candidates if isinstance(candidates, KeypointCandidates)
         else KeypointCandidates.concatenate(candidates))
    Y = np.asarray(vertices_t, dtype=float)
    if Y.ndim != 2 or Y.shape[1] != 3:
        raise ValueError(f"vertices_t must be an (n, 3) array, got shape {Y.shape}")
    if not (np.isfinite(nu) and nu >= 0):
        raise ValueError(f"nu must be a finite number >= 0, got {nu}")
    if not (np.isfinite(sigma) and sigma > 0):
        raise ValueError(f"sigma must be a finite number > 0, got {sigma}")
    if not len(c):
        return {}, c
    tgt = check_indices(c.target_vertex, Y.shape[0], name="candidates.target_vertex")
    err = np.asarray(c.cycle_error, dtype=float)
    kept = err <= nu if cycle_filter else np.ones(len(c), dtype=bool)
    weight = np.zeros(len(c))
    ids, first, code = np.unique(c.keypoint_id, return_index=True, return_inverse=True)
    k = len(ids)
    out: dict = {}
    if kept.any():
        kc, ke = code[kept], err[kept]
        if merge:
            low = np.full(k, np.inf)
            np.minimum.at(low, kc, ke)
            d = np.exp(-(ke - low[kc]) / float(sigma))  # shifted: the best one has weight 1
            w = d / np.bincount(kc, weights=d, minlength=k)[kc]
        else:  # the smallest error of each id, first candidate on ties
            order = np.lexsort((np.flatnonzero(kept), ke, kc))
            best = order[np.r_[True, kc[order][1:] != kc[order][:-1]]]
            w = np.zeros(len(kc))
            w[best] = 1.0
        weight[kept] = w
        has = np.bincount(kc, minlength=k) > 0
        mean = np.stack([np.bincount(kc, weights=w * Y[tgt[kept], j], minlength=k)
                         for j in range(3)], axis=1)
        snapped = cKDTree(Y).query(mean[has])[1]
        found = np.flatnonzero(has)
        order = np.argsort(first[found], kind="stable")  # ids in order of appearance
        for i in order:
            out[_python_id(ids[found[i]])] = int(snapped[i])
    details = KeypointCandidates(c.source, c.keypoint_id, c.source_vertex, tgt, err, kept,
                                 weight)
    return out, details


def transfer_labels(labels_s: Any, p2p_ts: Any) -> np.ndarray:
    """Per-vertex labels of a source pulled back to a target: ``labels_s[p2p_ts]``.

    Parameters
    ----------
    labels_s : array-like of int, shape (n_s,)
    p2p_ts : array-like of int, shape (n_t,)
        Map from the target to the source.

    Examples
    --------
    >>> transfer_labels([5, 6, 7], [2, 2, 0, 1]).tolist()
    [7, 7, 5, 6]
    """
    lab = np.asarray(labels_s)
    if lab.ndim != 1:
        raise ValueError(f"labels_s must be 1-D, got shape {lab.shape}")
    ts = np.asarray(p2p_ts)
    ts = check_p2p(ts, int(ts.shape[0]) if ts.ndim == 1 else -1, len(lab), name="p2p_ts")
    return lab[ts]


def vote_labels(label_sets: Sequence[Any]) -> np.ndarray:
    """Per-vertex majority vote over several label arrays of one shape.

    Ties go to the label of the earliest array among those tied (so the first array is
    the most trusted one).

    Parameters
    ----------
    label_sets : sequence of array-like of int, each of shape (n,)

    Returns
    -------
    ndarray of shape (n,)

    Examples
    --------
    >>> vote_labels([[0, 1, 2, 5], [0, 2, 3, 5], [1, 2, 4, 6]]).tolist()
    [0, 2, 2, 5]
    """
    arrs = [np.asarray(a) for a in label_sets]
    if not arrs:
        raise ValueError("vote_labels: no label arrays given")
    if any(a.ndim != 1 or a.shape != arrs[0].shape for a in arrs):
        raise ValueError("vote_labels: the label arrays must be 1-D and of the same length, "
                         f"got shapes {[a.shape for a in arrs]}")
    L = np.stack(arrs)  # (S, n)
    if len(arrs) == 1:
        return L[0].copy()
    classes, code = np.unique(L, return_inverse=True)
    code = code.reshape(L.shape)
    S, n = L.shape
    counts = np.zeros((n, len(classes)))
    np.add.at(counts, (np.arange(n)[None, :].repeat(S, 0), code), 1.0)
    # ties go to the earliest array: a bonus below 1 (counts are whole) for an early vote
    first = np.full((n, len(classes)), S, dtype=float)
    np.minimum.at(first, (np.arange(n)[None, :].repeat(S, 0), code),
                  np.arange(S, dtype=float)[:, None].repeat(n, 1))
    score = counts + (S - first) / (S + 1)
    return classes[np.argmax(score, axis=1)]


def greedy_cover(sets: Sequence[Any], n_pick: int, *, random_state: Any = 0) -> list[int]:
    """Pick ``n_pick`` of ``sets`` covering the most elements (greedy maximum coverage).

    Each step takes the set that adds the most elements not yet covered, then, among
    those, the largest set; remaining ties go to a random order drawn from
    ``random_state`` (the NCP paper "randomly selects N shapes that cover the largest set
    of keypoints"). Greedy covers at least ``1 - 1/e`` of the optimum.

    Parameters
    ----------
    sets : sequence of collections of hashables
    n_pick : int
        At most ``len(sets)`` are returned.
    random_state : int, RandomState or None, default=0

    Returns
    -------
    list of int
        Indices into ``sets``, in the order picked.

    Examples
    --------
    >>> greedy_cover([{0, 1}, {0, 1, 2, 3}, {4, 5}, {2, 3, 4}], 2)
    [1, 2]
    """
    sets = [set(s) for s in sets]
    order = check_random_state(random_state).permutation(len(sets))
    rank = np.empty(len(sets), dtype=int)
    rank[order] = np.arange(len(sets))
    covered: set = set()
    picked: list[int] = []
    left = set(range(len(sets)))
    for _ in range(min(int(n_pick), len(sets))):
        best = max(left, key=lambda i: (len(sets[i] - covered), len(sets[i]), -rank[i]))
        picked.append(best)
        left.remove(best)
        covered |= sets[best]
    return picked


def _python_id(x: Any) -> Any:
    """A keypoint id as a Python int or str (numpy scalars unwrapped)."""
    return x.item() if isinstance(x, np.generic) else x
