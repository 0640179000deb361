"""The network heading check: is a shape read better as it is, or turned half a turn?

A network that reads ``xyz`` learns the heading of most of its training collection. A
shape left facing backwards (``AxisAligner`` turns SMAL_r's hippos head to tail, since
every rough map between a hippo and another animal swaps its ends) gives maps to the other
shapes that are far from bijective; read turned by half a turn about the up axis it gives
maps as good as any. The round-trip (cycle) error of the maps to a few reference shapes
tells the two apart without labels: :func:`half_turn_scores` computes it for both
readings, :func:`half_turn_angles` decides.

On a new shape unlike the training set both readings can be poor, and which one is less
poor says little about the heading: a network trained on FAUST_r reads SCAPE_a's
``mesh071`` with a median cycle error of 17.7 as it is and 8.4 turned, against at most
3.3 for its training shapes, and the turned reading is the wrong one. So a new shape is
turned only into a reading as consistent as the training shapes' (``limit``: the largest
median cycle error among their chosen readings).

How far apart a network's two readings of its own training shapes are
(:func:`heading_separation`) says how decisive its check is: a network trained on
FAUST_r's humans reads them turned with a median cycle error only 1.09-1.33 times the
chosen reading's, one trained on SMAL_r's animals 2.7-3.1 times. It does not say whether
its verdict on a new shape can be trusted: the networks of the mixed collection's humans
separate as weakly (1.2-1.3) and turn its new SCAPE_r shapes rightly. Where the new shapes
already face the way they should (an aligner fitted on them jointly),
``heading_check="fitted"`` checks the fitted shapes only.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from ..fmaps import features_to_p2p

__all__ = ["HALF_TURN_RATIO", "half_turn_scores", "half_turn_angles", "heading_separation"]

#: A shape is turned when its half turn's median cycle error is below this share of its
#: own: a clear win, so that a shape the network reads alike both ways (a rotation-
#: invariant network, a front-back symmetric shape) is left as it is.
HALF_TURN_RATIO = 0.9


def _cycle(feat: np.ndarray, vertices: np.ndarray, ref: np.ndarray, idx: np.ndarray) -> float:
    """Mean round-trip distance x100 of ``vertices[idx]`` through the reference."""
    to_ref = features_to_p2p(ref, feat[idx])          # sample -> reference
    back = features_to_p2p(feat, ref[to_ref])         # -> back to the shape
    return float(100.0 * np.linalg.norm(vertices[back] - vertices[idx], axis=1).mean())


def half_turn_scores(features: Sequence[tuple[np.ndarray, np.ndarray]],
                     vertices: Sequence[np.ndarray], references: Sequence[np.ndarray], *,
                     skip: Optional[Sequence[Sequence[int]]] = None, n_samples: int = 1000,
                     random_state: int = 0) -> np.ndarray:
    """Median cycle error of each shape's maps to the references, as read and turned.

    Parameters
    ----------
    features : sequence of (ndarray, ndarray)
        Per shape, the network's features of the shape as it is and of its half turn
        (same vertices, so the same rows).
    vertices : sequence of ndarray of shape (n_i, 3)
        The shapes' vertices (unit area: the errors are then x100 of the usual unit).
    references : sequence of ndarray of shape (m_r, d)
        Features of the reference shapes, in their own heading.
    skip : sequence of sequence of int, optional
        Per shape, the references it must not be compared with (itself).
    n_samples : int, default=1000
        Round trips start from this many random vertices of each shape.
    random_state : int, default=0

    Returns
    -------
    ndarray of shape (n_shapes, 2)
        Column 0: as read; column 1: turned.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> F = rng.normal(size=(50, 4))
    >>> V = rng.normal(size=(50, 3))
    >>> s = half_turn_scores([(F, F[::-1])], [V], [F])   # as read: the identity round trip
    >>> float(s[0, 0])
    0.0
    """
    rng = np.random.default_rng(random_state)
    out = np.full((len(features), 2), np.nan)
    for i, (pair, V) in enumerate(zip(features, vertices)):
        V = np.asarray(V, dtype=float)
        idx = np.sort(rng.choice(len(V), min(int(n_samples), len(V)), replace=False))
        excluded = set() if skip is None else set(int(j) for j in skip[i])
        refs = [r for j, r in enumerate(references) if j not in excluded]
        if not refs:
            continue
        for h, feat in enumerate(pair):
            out[i, h] = np.median([_cycle(np.asarray(feat), V, np.asarray(r), idx)
                                   for r in refs])
    return out


def half_turn_angles(scores: np.ndarray, ratio: float = HALF_TURN_RATIO,
                     limit: Optional[float] = None) -> np.ndarray:
    """``pi`` where the turned reading wins clearly (``scores[:, 1] < ratio * scores[:, 0]``)
    and, with ``limit``, is itself at most ``limit``; else 0 (also where a score is missing).

    >>> half_turn_angles(np.array([[2.0, 6.0], [5.0, 3.0], [2.0, 1.9], [17.7, 8.4]]))
    array([0.        , 3.14159265, 0.        , 3.14159265])
    >>> half_turn_angles(np.array([[5.0, 3.0], [17.7, 8.4]]), limit=3.3)
    array([3.14159265, 0.        ])
    """
    scores = np.asarray(scores, dtype=float)
    turned = np.nan_to_num(scores[:, 1], nan=np.inf)
    turn = turned < ratio * np.nan_to_num(scores[:, 0], nan=-np.inf)
    if limit is not None:
        turn &= turned <= limit
    return np.where(turn, np.pi, 0.0)


def heading_separation(scores: np.ndarray, angles: np.ndarray) -> float:
    """Median over shapes of the reading not chosen's score over the chosen one's.

    Parameters
    ----------
    scores : ndarray of shape (n_shapes, 2)
        :func:`half_turn_scores` (as read, turned).
    angles : ndarray of shape (n_shapes,)
        The decisions (:func:`half_turn_angles`): 0 chose column 0, else column 1.

    Returns
    -------
    float
        1 for a network that reads its shapes alike both ways, large for one that tells
        their headings apart clearly; NaN when no shape has both scores.

    >>> heading_separation(np.array([[2.0, 6.0], [5.0, 3.0], [2.0, 1.9]]),
    ...                    np.array([0.0, np.pi, 0.0]))
    1.6666666666666667
    """
    scores = np.asarray(scores, dtype=float)
    turned = (np.asarray(angles) != 0).astype(int)
    rows = np.arange(len(scores))
    ratio = scores[rows, 1 - turned] / scores[rows, turned]
    ratio = ratio[np.isfinite(ratio)]
    return float(np.median(ratio)) if len(ratio) else float("nan")
