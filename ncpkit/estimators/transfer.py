"""Few-shot keypoint detection and part-label transfer through the maps of any matcher.

``FewShotKeypointDetector`` is the paper's FSKD (Sec. 5.3, supplement "Implementation
details on FSKD"): a few labelled shapes, chosen to cover the most keypoint ids, lend their
keypoints to new shapes through hard maps; a cycle filter drops the keypoints a target
probably lacks and the rest are merged with cycle-consistency weights. ``LabelTransfer``
carries per-vertex part labels the same way (Sec. 5.2), from one source or by a vote.
The numpy steps live in :mod:`ncpkit.transfer`; these estimators fit the matcher, pick the
sources and call them.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from numbers import Integral, Real
from typing import Any, ClassVar

import numpy as np
from sklearn.base import BaseEstimator, _fit_context, clone
from sklearn.frozen import FrozenEstimator
from sklearn.pipeline import Pipeline
from sklearn.utils._param_validation import HasMethods, Interval
from sklearn.utils.validation import check_is_fitted

from ..metrics import keypoint_id_matches, label_transfer_iou, match_maps
from ..shape import Shape
from ..transfer import (
    greedy_cover,
    merge_keypoints,
    transfer_keypoints,
    transfer_labels,
    vote_labels,
)
from ..validation import check_shapes
from ._base import _ShapeInputTags

__all__ = ["FewShotKeypointDetector", "LabelTransfer", "default_transfer_matcher"]

#: Training steps of each stage of the default matcher (:func:`default_transfer_matcher`).
DEFAULT_N_ITER = 300


def default_transfer_matcher(random_state: Any = 0) -> Pipeline:
    """The matcher :class:`FewShotKeypointDetector` and :class:`LabelTransfer` use by default.

    NCP-UN (:func:`~ncpkit.estimators.make_ncp_pipeline`) with a notebook-sized budget:
    ``n_iter=300`` steps per stage, trained on simplified copies of about 2000 vertices
    (about 2 minutes for 8 shapes of 1000 vertices on 2 CPU cores). For the paper's
    quality give a longer-trained pipeline as ``matcher``.

    Examples
    --------
    >>> default_transfer_matcher()["stage1"].n_iter
    300
    """
    from .ncp import make_ncp_pipeline

    seed = int(random_state) if isinstance(random_state, Integral) else None
    return make_ncp_pipeline(n_iter=DEFAULT_N_ITER, train_vertices=2000, random_state=seed)


_MATCHER_CONSTRAINT = [HasMethods(["fit", "match"]), Pipeline, FrozenEstimator, None]


def _unfrozen(matcher: Any) -> Any:
    """The estimator inside a ``FrozenEstimator`` (which hides a Pipeline's steps)."""
    return matcher.estimator if isinstance(matcher, FrozenEstimator) else matcher


class _TransferBase(_ShapeInputTags, BaseEstimator):
    """What both estimators share: the matcher, the annotations' checks, the sources."""

    def _check_matcher(self) -> None:
        """Checks ``_parameter_constraints`` cannot make (called first in ``fit``)."""
        m = _unfrozen(self.matcher)
        if isinstance(m, Pipeline) and not hasattr(m.steps[-1][1], "match"):
            raise TypeError(f"{type(self).__name__}: matcher is a Pipeline whose last step "
                            f"({type(m.steps[-1][1]).__name__}) has no match(); it must end "
                            "with a matcher or a map refiner")

    def _fitted_matcher(self, shapes: list[Shape]) -> Any:
        matcher = (default_transfer_matcher(self.random_state) if self.matcher is None
                   else clone(self.matcher))  # a FrozenEstimator clones to itself
        return matcher.fit(shapes, None)  # and its fit does nothing

    def _pick_sources(self, covers: dict[int, set], what: str) -> list[int]:
        """Indices (into the fitted shapes) of the sources, by greedy maximum coverage."""
        labelled = sorted(covers)
        n = len(labelled) if self.n_sources is None else int(self.n_sources)
        if n > len(labelled):
            warnings.warn(f"{type(self).__name__}: n_sources={n} but only {len(labelled)} "
                          f"shapes carry {what}: all {len(labelled)} are used",
                          UserWarning, stacklevel=3)
        picked = greedy_cover([covers[i] for i in labelled], n, random_state=self.random_state)
        return [labelled[j] for j in picked]

    def _maps_to_targets(self, targets: list[Shape], both_ways: bool):
        """The maps between the sources (group indices ``0..S-1``) and each target (index
        ``S + i``), and, per target, the source it is (by content), else None."""
        S = len(self.source_shapes_)
        hashes = {s.content_hash(): j for j, s in enumerate(self.source_shapes_)}
        same = [hashes.get(t.content_hash()) for t in targets]
        pairs = [p for i, t in enumerate(targets) if same[i] is None for j in range(S)
                 for p in ([(j, S + i), (S + i, j)] if both_ways else [(S + i, j)])]
        group = [*self.source_shapes_, *targets]
        maps = match_maps(_unfrozen(self.matcher_), group, pairs) if pairs else {}
        return maps, same


def _annotations(y: Any, shapes: list[Shape], what: str) -> dict[int, Any]:
    """``{shape index: annotation}`` from a dict, or from a list aligned with ``shapes``
    (the form cross-validation can split); ``None`` marks an unlabelled shape in both."""
    n = len(shapes)
    if y is None:
        raise ValueError(f"{what} are required: a dict {{shape index: ...}} for the "
                         "labelled shapes, or a list with one entry per shape (None where "
                         "unlabelled)")
    if isinstance(y, Mapping):
        items = [(i, a) for i, a in y.items() if a is not None]
    elif isinstance(y, (Sequence, np.ndarray)) and not isinstance(y, (str, bytes)):
        if len(y) != n:
            raise ValueError(f"{what}: a list of {len(y)} entries for {n} shapes; give one "
                             f"entry per shape (None where unlabelled), or a dict "
                             "{shape index: ...}")
        items = [(i, a) for i, a in enumerate(y) if a is not None]
    else:
        raise TypeError(f"{what} must be a dict {{shape index: ...}} or a list with one "
                        f"entry per shape, got {type(y).__name__}")
    out: dict[int, Any] = {}
    for i, a in items:
        if isinstance(i, (bool, np.bool_)) or not isinstance(i, Integral):
            raise TypeError(f"{what}: shape indices must be integers, got {i!r}")
        if not 0 <= int(i) < n:
            raise ValueError(f"{what}: shape index {i} is out of range for the {n} shapes "
                             f"given (indices 0..{n - 1})")
        out[int(i)] = a
    return out


def _where(i: int, shape: Shape) -> str:
    return f"shape {i} ({shape.name!r})"


# ---------------------------------------------------------------------- keypoints
def _check_keypoint_dict(kps: Any, i: int, shape: Shape) -> dict:
    if not isinstance(kps, Mapping):
        raise TypeError(f"keypoints of {_where(i, shape)} must be a dict {{keypoint id: "
                        f"vertex}}, got {type(kps).__name__}")
    out = {}
    for k, v in kps.items():
        if isinstance(k, (bool, np.bool_)) or not isinstance(k, (Integral, str)):
            raise TypeError(f"keypoints of {_where(i, shape)}: keypoint ids must be ints or "
                            f"strings, got {k!r}")
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, Integral):
            raise TypeError(f"keypoints of {_where(i, shape)}: keypoint {k!r} must be on a "
                            f"vertex index (an int), got {v!r}")
        if not 0 <= int(v) < shape.n_vertices:
            raise ValueError(f"keypoints of {_where(i, shape)}: keypoint {k!r} is on vertex "
                             f"{v}, which does not exist (the shape has {shape.n_vertices} "
                             "vertices)")
        out[k if isinstance(k, str) else int(k)] = int(v)
    return out


def _check_keypoints(keypoints: Any, shapes: list[Shape]) -> dict[int, dict]:
    ann = {i: _check_keypoint_dict(k, i, shapes[i])
           for i, k in _annotations(keypoints, shapes, "keypoints").items()}
    kinds = {type(k) for d in ann.values() for k in d}
    if len(kinds) > 1:
        raise TypeError("keypoints: keypoint ids must be all ints or all strings, got both")
    return ann


def _sorted_ids(ids: Any) -> list:
    return sorted(set(ids))


class FewShotKeypointDetector(_TransferBase):
    """Few-shot keypoint detection (FSKD): keypoints of a few labelled shapes carried to
    new shapes by maps, filtered by their cycle error and merged.

    ``fit(shapes, keypoints)`` fits the matcher on all the shapes (unsupervised) and picks
    the ``n_sources`` labelled shapes that cover the most keypoint ids;
    ``predict(new_shapes)`` transfers every source keypoint to each new shape by the hard
    map source -> target, drops it if its cycle error
    ``l = ||x_v - x_{p2p_ts[p2p_st[v]]}||^2 / diag_s^2`` exceeds ``nu``, and merges the
    candidates left for an id with weights ``exp(-l / sigma)`` (weighted mean of their
    target positions, snapped to the nearest target vertex). An id no source keeps is not
    predicted: keypoints that do not exist on a target are left out.

    **Normalisation**: ``l`` is in squared bounding-box diagonals of the source
    (:func:`ncpkit.transfer.bounding_diagonal`), the units of the paper's KeypointNet
    clouds (ShapeNetCore.v2: diagonal 1), so the paper's ``nu = 0.05`` and
    ``sigma = 0.01`` apply to shapes of any scale (``nu``: a cycle distance of 0.22
    diagonals).

    Parameters
    ----------
    matcher : estimator, optional
        Anything that yields maps after ``fit(shapes)``: a matcher (``match(shapes,
        pairs)``), or a ``Pipeline`` ending with a matcher or map refiner. Cloned and
        fitted on all the shapes given to :meth:`fit`. To reuse a fitted matcher (an NCP-UN
        pipeline trained once for several tasks, the ``matcher_`` of another detector),
        wrap it in :class:`sklearn.frozen.FrozenEstimator`: it is then neither cloned nor
        refitted, in ``GridSearchCV`` too. Default
        :func:`default_transfer_matcher` (NCP-UN, 300 steps a stage).
    n_sources : int or None, default=3
        Labelled shapes to transfer from (the paper uses 3); ``None``: all of them. With
        fewer labelled shapes, all are used and a warning says so.
    nu : float, default=0.05
        Cycle-error threshold of the filter (squared diagonals).
    sigma : float, default=0.01
        Scale of the merge weights (squared diagonals).
    cycle_filter : bool, default=True
        ``False`` keeps every transferred keypoint (ablation without step 2).
    merge : bool, default=True
        ``False`` keeps, per id, the candidate of smallest cycle error instead of the
        weighted mean (ablation without step 3).
    keypoint_ids : list of int or str, optional
        The ids to detect (default: every id of the labelled shapes). An id on none of the
        labelled shapes is an error; one on none of the chosen sources a warning.
    random_state : int, RandomState or None, default=0
        Breaks ties of the source choice (and seeds the default matcher).

    Attributes
    ----------
    matcher_ : estimator
        The fitted matcher.
    sources_ : list of int
        Indices (into the shapes of :meth:`fit`) of the chosen sources, in the order
        picked (each adds the most ids not yet covered).
    source_shapes_ : list of Shape
    source_keypoints_ : list of dict
        The keypoints of each source (restricted to ``keypoint_ids_``).
    keypoint_ids_ : list
        The ids detected (sorted).
    uncovered_ids_ : list
        Ids of ``keypoint_ids_`` on no chosen source (never predicted).
    n_shapes_fit_ : int

    Notes
    -----
    ``nu``, ``sigma``, ``cycle_filter`` and ``merge`` are read by :meth:`predict` only:
    an ablation can switch them with ``set_params`` without fitting the matcher again.

    A target with the content of a source (e.g. a fitted source passed to
    :meth:`predict`) gets that source's keypoints back as they are.

    For cross-validation (``GridSearchCV``), pass ``keypoints`` as a list aligned with the
    shapes (``None`` where unlabelled), which scikit-learn can split; :meth:`score` is an
    id-aware keypoint IoU.

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> from ncpkit.estimators import DescriptorMatcher, FewShotKeypointDetector
    >>> shapes = make_creatures(4, 300, random_state=0)
    >>> kps = {0: {0: 3, 1: 40, 3: 7}, 1: {0: 10, 2: 99}}    # shape 0 covers more ids
    >>> fskd = FewShotKeypointDetector(DescriptorMatcher("wks", k=30, n_fmap=20),
    ...                                n_sources=2).fit(shapes, kps)
    >>> fskd.sources_, fskd.keypoint_ids_
    ([0, 1], [0, 1, 2, 3])
    >>> pred = fskd.predict(shapes[2:])
    >>> len(pred), all(set(p) <= {0, 1, 2, 3} for p in pred)
    (2, True)
    """

    def __init__(self, matcher: Any = None, n_sources: int | None = 3, nu: float = 0.05,
                 sigma: float = 0.01, cycle_filter: bool = True, merge: bool = True,
                 keypoint_ids: Sequence | None = None, random_state: Any = 0) -> None:
        self.matcher = matcher
        self.n_sources = n_sources
        self.nu = nu
        self.sigma = sigma
        self.cycle_filter = cycle_filter
        self.merge = merge
        self.keypoint_ids = keypoint_ids
        self.random_state = random_state

    _parameter_constraints: ClassVar[dict] = {
        "matcher": _MATCHER_CONSTRAINT,
        "n_sources": [Interval(Integral, 1, None, closed="left"), None],
        "nu": [Interval(Real, 0, None, closed="left")],
        "sigma": [Interval(Real, 0, None, closed="neither")],
        "cycle_filter": ["boolean"],
        "merge": ["boolean"],
        "keypoint_ids": ["array-like", None],
        "random_state": ["random_state"],
    }

    @_fit_context(prefer_skip_nested_validation=False)
    def fit(self, shapes: Sequence[Shape], keypoints: Any = None) -> FewShotKeypointDetector:
        """Fit the matcher on all shapes and choose the labelled sources.

        Parameters
        ----------
        shapes : sequence of Shape
            Labelled and unlabelled shapes (the matcher learns from all of them).
        keypoints : dict {shape index: {keypoint id: vertex}}, or list
            The labelled shapes' keypoints (ids: ints or strings; vertices: indices into
            that shape). A list has one entry per shape, ``None`` where unlabelled.

        Returns
        -------
        self
        """
        self._check_matcher()
        shapes = check_shapes(shapes, min_shapes=1)
        ann = {i: d for i, d in _check_keypoints(keypoints, shapes).items() if d}
        if not ann:
            raise ValueError("keypoints: no shape carries a keypoint; FSKD needs at least "
                             "one labelled shape")
        present = {k for d in ann.values() for k in d}
        if self.keypoint_ids is None:
            ids = _sorted_ids(present)
        else:
            wanted = [k if isinstance(k, str) else int(k) for k in self.keypoint_ids]
            missing = [k for k in wanted if k not in present]
            if missing:
                raise ValueError(f"keypoint_ids {missing} are on none of the labelled "
                                 f"shapes (whose ids are {_sorted_ids(present)}): no "
                                 "source can lend them")
            ids = _sorted_ids(wanted)
            ann = {i: {k: v for k, v in d.items() if k in set(ids)} for i, d in ann.items()}
            ann = {i: d for i, d in ann.items() if d}
        self.sources_ = self._pick_sources({i: set(d) for i, d in ann.items()}, "keypoints")
        self.source_shapes_ = [shapes[i] for i in self.sources_]
        self.source_keypoints_ = [dict(ann[i]) for i in self.sources_]
        self.keypoint_ids_ = ids
        covered = {k for d in self.source_keypoints_ for k in d}
        self.uncovered_ids_ = [k for k in ids if k not in covered]
        if self.keypoint_ids is not None and self.uncovered_ids_:
            warnings.warn(f"FewShotKeypointDetector: keypoint ids {self.uncovered_ids_} are "
                          f"on none of the {len(self.sources_)} chosen sources and will "
                          "never be predicted; raise n_sources", UserWarning, stacklevel=2)
        self.matcher_ = self._fitted_matcher(shapes)
        self.n_shapes_fit_ = len(shapes)
        return self

    def predict(self, shapes: Sequence[Shape], *, return_details: bool = False) -> Any:
        """Keypoints of each shape: ``{keypoint id: vertex}``, ids no source keeps left out.

        Parameters
        ----------
        shapes : sequence of Shape
        return_details : bool, default=False
            Also return, per shape, the :class:`~ncpkit.transfer.KeypointCandidates`
            (one row per source keypoint: target vertex, cycle error, kept, weight;
            ``source`` is the fitted shape index of its source).

        Returns
        -------
        list of dict, or (list of dict, list of KeypointCandidates)
        """
        check_is_fitted(self)
        targets = check_shapes(shapes, min_shapes=1)
        S = len(self.source_shapes_)
        maps, same = self._maps_to_targets(targets, both_ways=True)
        preds, details = [], []
        for i, t in enumerate(targets):
            if same[i] is not None:  # a source itself: its own keypoints, cycle error 0
                j = same[i]
                ident = np.arange(t.n_vertices)
                parts = [transfer_keypoints(self.source_keypoints_[j], ident, ident,
                                            t.vertices, source=self.sources_[j])]
            else:
                parts = [transfer_keypoints(self.source_keypoints_[j], maps[(j, S + i)],
                                            maps[(S + i, j)], self.source_shapes_[j].vertices,
                                            source=self.sources_[j]) for j in range(S)]
            found, det = merge_keypoints(parts, t.vertices, nu=self.nu, sigma=self.sigma,
                                         cycle_filter=self.cycle_filter, merge=self.merge)
            preds.append({k: found[k] for k in self.keypoint_ids_ if k in found})
            details.append(det)
        return (preds, details) if return_details else preds

    def score(self, shapes: Sequence[Shape], keypoints: Any = None, *,
              threshold: float = 0.05) -> float:
        """Mean id-aware keypoint IoU over the labelled shapes (greater is better).

        Per shape ``TP / (TP + FP + FN)``: a predicted id is a true positive when the
        shape has that id within ``threshold`` bounding-box diagonals (Euclidean) of the
        prediction; ids the shape lacks are false positives, missed ids false negatives.
        Only ``keypoint_ids`` count when that parameter is set. (UKPGAN's id-free IoU on
        graph geodesics is the benchmark metric; this one needs no geodesics.)

        Parameters
        ----------
        shapes : sequence of Shape
        keypoints : dict or list
            Their true keypoints, as in :meth:`fit`; shapes without are skipped.
        threshold : float, default=0.05
        """
        targets = check_shapes(shapes, min_shapes=1)
        ann = _check_keypoints(keypoints, targets)
        if not ann:
            raise ValueError("score: no shape carries keypoints to compare with")
        order = sorted(ann)
        preds = self.predict([targets[i] for i in order])
        wanted = None if self.keypoint_ids is None else set(self.keypoint_ids_)
        ious = []
        for i, p in zip(order, preds):
            true = ann[i] if wanted is None else {k: v for k, v in ann[i].items()
                                                  if k in wanted}
            tp, n_pred, n_true = keypoint_id_matches(p, true, targets[i].vertices,
                                                     threshold=float(threshold))
            union = n_pred + n_true - tp
            ious.append(1.0 if union == 0 else tp / union)
        return float(np.mean(ious))


# ---------------------------------------------------------------------- labels
def _check_labels(labels: Any, shapes: list[Shape]) -> dict[int, np.ndarray]:
    out = {}
    for i, lab in _annotations(labels, shapes, "labels").items():
        a = np.asarray(lab)
        where = _where(i, shapes[i])
        if a.ndim != 1 or a.shape[0] != shapes[i].n_vertices:
            raise ValueError(f"labels of {where}: expected one label per vertex "
                             f"({shapes[i].n_vertices}), got an array of shape {a.shape}")
        if a.dtype.kind not in "iu" and (
                a.dtype.kind != "f" or not np.all(np.isfinite(a)) or np.any(a != np.round(a))):
            raise ValueError(f"labels of {where}: labels must be integers")
        out[i] = a.astype(np.int64)
    return out


class LabelTransfer(_TransferBase):
    """Per-vertex (part) labels of a few labelled shapes carried to new shapes by maps.

    Each new shape reads the labels of a source through the map target -> source
    (``labels_t = labels_s[p2p_ts]``); with several sources a per-vertex majority vote
    decides, ties going to the source picked first. Sources are the labelled shapes
    covering the most label values (greedy, as :class:`FewShotKeypointDetector` picks
    keypoint sources; ties by ``random_state``).

    Parameters
    ----------
    matcher : estimator, optional
        As in :class:`FewShotKeypointDetector` (default :func:`default_transfer_matcher`).
    n_sources : int or None, default=1
        Sources per target (one: plain transfer; more: a vote); ``None``: all labelled
        shapes. With fewer labelled shapes, all are used and a warning says so.
    random_state : int, RandomState or None, default=0

    Attributes
    ----------
    matcher_ : estimator
    sources_ : list of int
        Indices (into the shapes of :meth:`fit`) of the sources, in the order picked.
    source_shapes_ : list of Shape
    source_labels_ : list of ndarray
    classes_ : ndarray
        The label values of the sources (the values :meth:`predict` can give).
    n_shapes_fit_ : int

    Notes
    -----
    A target with the content of a source gets that source's labels back. For
    ``GridSearchCV`` pass ``labels`` as a list aligned with the shapes (``None`` where
    unlabelled).

    Examples
    --------
    >>> import numpy as np
    >>> from ncpkit.datasets import make_creatures
    >>> from ncpkit.estimators import DescriptorMatcher, LabelTransfer
    >>> shapes = make_creatures(3, 300, random_state=0)
    >>> parts = (shapes[0].vertices[:, 2] > 0).astype(int)      # two parts
    >>> lt = LabelTransfer(DescriptorMatcher("wks", k=30, n_fmap=20)).fit(shapes, {0: parts})
    >>> [p.shape for p in lt.predict(shapes[1:])], lt.classes_.tolist()
    ([(300,), (300,)], [0, 1])
    """

    def __init__(self, matcher: Any = None, n_sources: int | None = 1,
                 random_state: Any = 0) -> None:
        self.matcher = matcher
        self.n_sources = n_sources
        self.random_state = random_state

    _parameter_constraints: ClassVar[dict] = {
        "matcher": _MATCHER_CONSTRAINT,
        "n_sources": [Interval(Integral, 1, None, closed="left"), None],
        "random_state": ["random_state"],
    }

    @_fit_context(prefer_skip_nested_validation=False)
    def fit(self, shapes: Sequence[Shape], labels: Any = None) -> LabelTransfer:
        """Fit the matcher on all shapes and choose the labelled sources.

        Parameters
        ----------
        shapes : sequence of Shape
        labels : dict {shape index: int array of length n_vertices}, or list
            Per-vertex labels of the labelled shapes (a list: one entry per shape,
            ``None`` where unlabelled).

        Returns
        -------
        self
        """
        self._check_matcher()
        shapes = check_shapes(shapes, min_shapes=1)
        ann = _check_labels(labels, shapes)
        if not ann:
            raise ValueError("labels: no shape is labelled; LabelTransfer needs at least one")
        self.sources_ = self._pick_sources({i: set(np.unique(a).tolist())
                                            for i, a in ann.items()}, "labels")
        self.source_shapes_ = [shapes[i] for i in self.sources_]
        self.source_labels_ = [ann[i] for i in self.sources_]
        self.classes_ = np.unique(np.concatenate(self.source_labels_))
        self.matcher_ = self._fitted_matcher(shapes)
        self.n_shapes_fit_ = len(shapes)
        return self

    def predict(self, shapes: Sequence[Shape]) -> list[np.ndarray]:
        """Per-vertex labels of each shape (int64 arrays of length ``n_vertices``)."""
        check_is_fitted(self)
        targets = check_shapes(shapes, min_shapes=1)
        S = len(self.source_shapes_)
        maps, same = self._maps_to_targets(targets, both_ways=False)
        out = []
        for i in range(len(targets)):
            if same[i] is not None:
                out.append(self.source_labels_[same[i]].copy())
                continue
            out.append(vote_labels([transfer_labels(self.source_labels_[j], maps[(S + i, j)])
                                    for j in range(S)]))
        return out

    def score(self, shapes: Sequence[Shape], labels: Any = None) -> float:
        """Mean over the labelled shapes of the mean IoU of the predicted labels
        (:func:`ncpkit.metrics.label_transfer_iou`); greater is better."""
        targets = check_shapes(shapes, min_shapes=1)
        ann = _check_labels(labels, targets)
        if not ann:
            raise ValueError("score: no shape carries labels to compare with")
        order = sorted(ann)
        preds = self.predict([targets[i] for i in order])
        ious = []
        for i, p in zip(order, preds):
            _, code = np.unique(np.concatenate([p, ann[i]]), return_inverse=True)
            ious.append(label_transfer_iou(code[:len(p)], code[len(p):]))
        return float(np.mean(ious))
