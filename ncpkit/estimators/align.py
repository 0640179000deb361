"""``AxisAligner``: turn every shape of a collection to one heading about the up axis.

A transformer placed before a network that reads ``xyz`` (stage 1 or stage 2) on a
collection that is upright but faces different ways, such as SMAL_r::

    Pipeline([("align", AxisAligner()), ("stage1", UnsupervisedFMapMatcher()),
              ("stage2", NCPRefiner())])

It needs no labels: rough maps from an axiomatic matcher (WKS + fmap by default) give the
pairwise rotations, angular synchronisation gives one angle per shape
(:mod:`ncpkit.geometry.alignment`). New shapes are turned to the heading of the fitted
collection through their maps to a few of its aligned shapes.
"""

from __future__ import annotations

import copy
import warnings
from numbers import Integral, Real
from typing import Any, Optional, Sequence, Union

import numpy as np
from scipy.sparse.csgraph import laplacian
from sklearn.base import BaseEstimator, TransformerMixin, _fit_context, clone
from sklearn.cluster import SpectralClustering
from sklearn.utils import check_random_state
from sklearn.utils._param_validation import HasMethods, Interval, StrOptions
from sklearn.utils.validation import check_is_fitted

from ..geometry.alignment import (
    axis_rotation_fit,
    check_synchronization,
    matched_vertices,
    proper_pairs,
    rotate_about_axis,
    vote_angle,
    wrap_angle,
)
from ..shape import Shape
from ..validation import check_shapes
from .baselines import DescriptorMatcher

__all__ = ["AxisAligner"]

#: ``min_gain="significant"`` turns a cluster when the share of agreeing held-out pairs
#: rises by at least ``SIGNIFICANT_SHARE`` (enough on a handful of shapes, where no test
#: can be significant), or by less when the pairs that agree only after the
#: synchronisation outnumber those that agree only as loaded by more than ``SIGN_TEST_Z``
#: standard deviations of a fair coin over the discordant pairs (one-sided, about 2.3 %).
SIGNIFICANT_SHARE = 0.05
SIGN_TEST_Z = 2.0


# shared with RotationAligner
def alignment_matcher(matcher: Any, shapes: Sequence[Shape]):
    """A clone of ``matcher``, or the aligners' default for ``shapes``: WKS + fmap, with
    the orientation-preserving term when every shape is a mesh."""
    if matcher is None:
        if all(s.is_mesh for s in shapes):
            return DescriptorMatcher("wks", n_fmap=30, solver="energy", lam_orient=1.0)
        return DescriptorMatcher("wks", n_fmap=30)
    return clone(matcher)


def partner_pairs(n: int, n_partners: Optional[int], rng) -> list[tuple[int, int]]:
    """Sorted pairs ``(s, t)``, ``s < t``: each shape with ``n_partners`` random others
    (all pairs when ``None`` or at least ``n - 1``)."""
    if n_partners is None or n_partners >= n - 1:
        return [(s, t) for s in range(n) for t in range(s + 1, n)]
    pairs = set()
    for s in range(n):
        others = np.delete(np.arange(n), s)
        for t in rng.choice(others, int(n_partners), replace=False):
            pairs.add((min(s, int(t)), max(s, int(t))))
    return sorted(pairs)


def pick_references(residuals: np.ndarray, k: int, rng,
                    members: Optional[np.ndarray] = None) -> np.ndarray:
    """Sorted indices of ``k`` references among ``members`` (default: all): a random draw
    from their better-agreeing half (lower ``residuals``; NaN counts as worst)."""
    members = np.arange(len(residuals)) if members is None else np.asarray(members)
    k = int(k)
    order = members[np.argsort(np.nan_to_num(residuals[members], nan=np.inf), kind="stable")]
    pool = order[: max(k, (len(order) + 1) // 2)]
    if k >= len(pool):
        return np.sort(pool)
    return np.sort(rng.choice(pool, k, replace=False))


class AxisAligner(TransformerMixin, BaseEstimator):
    """Rotate shapes about a shared up axis so that they all face the same way.

    Parameters
    ----------
    matcher : matcher, optional
        Gives the rough maps the rotations are read from (cloned in :meth:`fit`). Default,
        for meshes, ``DescriptorMatcher("wks", n_fmap=30, solver="energy",
        lam_orient=1.0)``: the orientation-preserving term removes most left-right flips,
        which on humans read as half turns (about 2 s a 5k-vertex pair); for point clouds,
        which have no orientation, ``DescriptorMatcher("wks", n_fmap=30)``. A matcher
        fitted beforehand (a stage-1 network, say) goes in as
        ``sklearn.frozen.FrozenEstimator(fitted)``.
    axis : {"x", "y", "z"}, default="y"
        The up axis shared by the collection.
    n_partners : int or None, default=8
        In :meth:`fit`, match each shape to this many random others (``None``: all
        pairs, ``N (N - 1) / 2`` maps). 4-8 partners gave the same angles as all pairs on
        SMAL_r.
    n_references : int, default=12
        In :meth:`transform`, match each new shape to this many aligned fitted shapes and
        take the consensus angle (:func:`~ncpkit.geometry.alignment.vote_angle`). They
        are drawn at random from the better-agreeing half of the fitted shapes: the very
        best-agreeing ones tend to share one pose, so their maps to a new shape fail
        together (with 5 of them, FAUST_r's ``tr_reg_098`` came out turned 155 degrees).
    outlier_angle : float, default=30
        Degrees: proposals for a shape's angle closer than this agree (the vote of
        :func:`~ncpkit.geometry.alignment.vote_angle`, in :meth:`fit` and
        :meth:`transform` alike).
    joint_transform : bool, default=False
        In :meth:`transform`, align the shapes passed together as one collection: first
        among themselves, then turned as a whole to the fitted frame by one angle voted
        over all their maps to the references. For a new collection that is easier to
        match within itself than to the fitted one (another dataset, another remeshing).
        The result then depends on which shapes are passed together.
    min_gain : "significant", float or None, default="significant"
        The label-free check (:func:`~ncpkit.geometry.alignment.check_synchronization`):
        shapes are turned only where the synchronised angles predict held-out pairs
        better than leaving the shapes as loaded does. A pair agrees when its angle is
        within ``agreement_angle``: the held-out residual ``theta_st - (phi_s - phi_t)``
        after, ``|theta_st|`` before. ``"significant"``: where the share of agreeing pairs
        rises by at least 0.05 (``SIGNIFICANT_SHARE``), or by less when the pairs that
        agree only after outnumber those that agree only before by more than
        ``SIGN_TEST_Z`` (2) standard deviations (a sign test on the held-out pairs). A
        float: where the share rises by at least that much (0.05 was the default until
        the sign test was added: a few shapes facing away, FAUST_r's
        pose 8, a tenth of the shapes, can only gain a few points, and 0.05 refused
        FAUST_r's training shapes on 2 of 6 seeds, 80 % -> 85 %, which sent a run's
        stage 1 from 3 to 12.7; the sign test turns them on all 6 and refuses the mixed
        collection as 0.05 does: ``doc/estimators.md``). Where the check fails, the
        shapes keep their heading (angle 0) and a warning says so. ``None``: no check,
        always turn (the behaviour before the check existed).
    agreement_angle : float, default=20
        Degrees: a pair agrees when its (residual) angle is within this.
    clusters : int, "auto" or None, default=None
        ``None``: one synchronisation over the whole collection. An int: first split the
        shapes into this many clusters of shapes whose maps agree (spectral clustering of
        the pair graph weighted by each map's squared planar Procrustes coherence,
        :func:`~ncpkit.geometry.alignment.axis_rotation_fit`: a map between shapes of
        different classes explains little of their geometry by a rotation), then
        synchronise and check each cluster on its own pairs. ``"auto"``: the number of
        clusters from the largest eigengap of the normalised graph Laplacian, between 2
        and 8. For a collection of several classes (humans and quadrupeds), whose
        cross-class maps carry no heading.
    random_state : int, RandomState or None, default=0
        Seeds the choice of partners and references, the folds of the check and the
        clustering.

    Attributes
    ----------
    angles_ : ndarray of shape (n_shapes,)
        The rotation (radians) applied to each fitted shape.
    residuals_ : ndarray of shape (n_shapes,)
        Per fitted shape, the median disagreement (radians) with its partners: large for
        a shape whose maps are flipped front to back.
    n_mirrored_pairs_ : int
        Pairs left out because their matches fit a reflection better than a rotation.
    references_ : list of Shape
        The aligned fitted shapes :meth:`transform` matches new shapes to.
    clusters_ : ndarray of shape (n_shapes,)
        The cluster of each fitted shape (all 0 with ``clusters=None``; a connected
        component of the pairs inside a spectral cluster counts as a cluster).
    aligned_clusters_ : ndarray of bool, shape (n_clusters,)
        Whether the check let each cluster be turned.
    cluster_agreement_ : ndarray of shape (n_clusters, 3)
        Per cluster: agreement before, agreement after (held out), pairs checked.
    agreement_before_, agreement_after_ : float
        Over all checked pairs: share within ``agreement_angle`` as loaded, and of the
        held-out residuals of the synchronisation.

    Notes
    -----
    Fitted on a mixed collection (humans and quadrupeds), the synchronisation also fits
    the cross-class maps, which carry no heading, and can leave fewer within-class pairs
    facing the same way than there were as loaded; the check catches that
    (``doc/estimators.md``).

    A map that swaps front and back gives a pairwise angle about 180 degrees off; the
    synchronisation outvotes it when most maps are right. A left-right flipped map that
    fits a reflection better than a rotation is left out; on humans many flipped maps
    pass that test and read as a half turn too, which is why the default matcher adds the
    orientation-preserving term. A whole category that every map turns head to tail
    cannot be outvoted. Measured against the ground-truth headings (``doc/data.md``):
    SMAL_r, 45 of 49 animals within 16 degrees (4 hippos reversed); FAUST_r fitted on
    every other training shape, all 20 test shapes within 5 degrees (without the
    orientation term ``tr_reg_094`` came out 163 degrees off).

    Examples
    --------
    >>> import numpy as np
    >>> from ncpkit.datasets import make_creatures
    >>> from ncpkit.geometry.alignment import axis_rotation
    >>> shapes = make_creatures(3, 400, random_state=0)
    >>> turned = [s.with_vertices(s.vertices @ axis_rotation(a, "y").T)
    ...           for s, a in zip(shapes, [0.0, 2.0, -1.0])]
    >>> aligner = AxisAligner(n_partners=None).fit(turned)
    >>> aligner.angles_.shape, len(aligner.transform(turned))
    ((3,), 3)
    """

    def __init__(self, matcher: Any = None, axis: str = "y", n_partners: Optional[int] = 8,
                 n_references: int = 12, outlier_angle: float = 30.0,
                 joint_transform: bool = False, min_gain: Union[float, str, None] = "significant",
                 agreement_angle: float = 20.0, clusters: Any = None,
                 random_state: Any = 0) -> None:
        self.matcher = matcher
        self.axis = axis
        self.n_partners = n_partners
        self.n_references = n_references
        self.outlier_angle = outlier_angle
        self.joint_transform = joint_transform
        self.min_gain = min_gain
        self.agreement_angle = agreement_angle
        self.clusters = clusters
        self.random_state = random_state

    _parameter_constraints: dict = {
        "matcher": [HasMethods(["fit", "match"]), None],
        "axis": [StrOptions({"x", "y", "z"}), Interval(Integral, 0, 2, closed="both")],
        "n_partners": [Interval(Integral, 1, None, closed="left"), None],
        "n_references": [Interval(Integral, 1, None, closed="left")],
        "outlier_angle": [Interval(Real, 0, 180, closed="right")],
        "joint_transform": ["boolean"],
        "min_gain": [Interval(Real, -1, 1, closed="both"), StrOptions({"significant"}), None],
        "agreement_angle": [Interval(Real, 0, 180, closed="right")],
        "clusters": [Interval(Integral, 1, None, closed="left"), StrOptions({"auto"}), None],
        "random_state": ["random_state"],
    }

    def _check_consistency(self) -> None:
        if self.joint_transform and self.clusters is not None:
            raise ValueError("joint_transform=True aligns new shapes as one collection; it "
                             "cannot be combined with clusters (use one or the other)")

    # ------------------------------------------------------------------ helpers
    def _fits(self, shapes: Sequence[Shape], maps, pairs) -> dict:
        """``{(s, t): (theta_st, mirrored, coherence)}`` read off the maps."""
        return {(s, t): axis_rotation_fit(*matched_vertices(shapes, s, t, maps[(s, t)]),
                                          self.axis)
                for s, t in pairs}

    def _cluster_labels(self, n: int, fits: dict, rng) -> np.ndarray:
        """Spectral clusters of the pair graph weighted by squared coherence."""
        if self.clusters is None or n < 3:
            return np.zeros(n, dtype=np.int64)
        A = np.zeros((n, n))
        for (s, t), (_, _, rho) in fits.items():
            A[s, t] = A[t, s] = rho ** 2
        A += 1e-6 * (1 - np.eye(n))  # connected, so that the spectrum is defined
        if self.clusters == "auto":
            ev = np.linalg.eigvalsh(laplacian(A, normed=True))[: min(8, n - 1) + 1]
            k = int(np.argmax(np.diff(ev)[1:])) + 2
        else:
            k = min(int(self.clusters), n)
        if k <= 1:
            return np.zeros(n, dtype=np.int64)
        return SpectralClustering(k, affinity="precomputed", assign_labels="discretize",
                                  random_state=rng.randint(2**31 - 1)).fit_predict(A)

    def _synchronise(self, shapes: Sequence[Shape], rng) -> dict:
        """Maps, pairwise angles, clusters, the check and the resulting angles."""
        n = len(shapes)
        pairs = partner_pairs(n, self.n_partners, rng)
        fits = self._fits(shapes, self.matcher_.match(shapes, pairs), pairs)
        labels = self._cluster_labels(n, fits, rng)
        within = {p: f[0] for p, f in fits.items() if labels[p[0]] == labels[p[1]]}
        mirrored = {p for p, f in fits.items() if f[1]}
        relative = {}
        for c in np.unique(labels):
            sub = {p: a for p, a in within.items() if labels[p[0]] == c}
            members = np.flatnonzero(labels == c)
            if len(members) < 2 or not sub:
                continue
            local = {int(i): j for j, i in enumerate(members)}
            kept = proper_pairs({(local[a], local[b]): th for (a, b), th in sub.items()},
                                {(local[a], local[b]) for a, b in mirrored if a in local
                                 and b in local}, len(members))
            relative.update({(int(members[a]), int(members[b])): th
                             for (a, b), th in kept.items()})
        # the check's folds draw from a copy of the generator, so that the references drawn
        # after it are those of an aligner without the check (same seed, same references)
        check = check_synchronization(
            n, relative, tol=np.radians(float(self.agreement_angle)),
            outlier_angle=np.radians(float(self.outlier_angle)),
            random_state=copy.deepcopy(rng))
        ok = check.n_checked > 0
        if self.min_gain is None:
            applied = np.bincount(check.labels, minlength=len(ok)) > 1
        else:
            applied = ok & (check.after >= check.before + self._share_margin())
            if self.min_gain == "significant":
                net = check.gained - check.lost
                applied |= ok & (net > SIGN_TEST_Z * np.sqrt(check.gained + check.lost))
        phi = np.where(applied[check.labels], check.phi, 0.0)
        w = check.n_checked
        before = float(np.sum(np.nan_to_num(check.before) * w) / max(1, w.sum()))
        after = float(np.sum(np.nan_to_num(check.after) * w) / max(1, w.sum()))
        return dict(phi=phi, residual=check.residual, labels=check.labels, applied=applied,
                    table=np.column_stack([check.before, check.after, w]),
                    before=before, after=after, n_mirrored=len(mirrored))

    def _share_margin(self) -> float:
        """The rise of the share of agreeing held-out pairs that suffices to turn."""
        return SIGNIFICANT_SHARE if self.min_gain == "significant" else float(self.min_gain)

    def _warn(self, info: dict, what: str) -> None:
        if self.min_gain is None:  # no check, nothing refused
            return
        t = info["table"]
        # refused clusters that had room to gain (not already agreeing as loaded)
        refused = np.flatnonzero(~info["applied"] & (t[:, 2] > 0)
                                 & (t[:, 0] < 1 - self._share_margin()))
        if not len(refused):
            return
        rows = ", ".join(f"{int(np.sum(info['labels'] == c))} shapes: "
                         f"{info['table'][c, 0]:.0%} -> {info['table'][c, 1]:.0%}"
                         for c in refused)
        hint = "" if self.clusters is not None else \
            "; clusters='auto' aligns within clusters of shapes whose maps agree"
        warnings.warn(
            f"AxisAligner: {what}: synchronised headings would not agree with clearly more "
            f"held-out pairs (within {self.agreement_angle:g} degrees) than as loaded "
            f"({rows}); those shapes are left unturned (angle 0){hint}", UserWarning,
            stacklevel=3)

    # ------------------------------------------------------------------ API
    @_fit_context(prefer_skip_nested_validation=False)
    def fit(self, shapes: Sequence[Shape], y: Any = None) -> "AxisAligner":
        """Estimate one rotation per shape from rough maps between them.

        Parameters
        ----------
        shapes : sequence of Shape
            At least 2 shapes sharing an up axis.
        y : ignored

        Returns
        -------
        self
        """
        self._check_consistency()
        shapes = check_shapes(shapes, min_shapes=2)
        rng = check_random_state(self.random_state)
        self.matcher_ = alignment_matcher(self.matcher, shapes).fit(shapes, y)
        info = self._synchronise(shapes, rng)
        self._warn(info, "fit")
        self.angles_, self.residuals_ = info["phi"], info["residual"]
        self.n_mirrored_pairs_ = info["n_mirrored"]
        self.clusters_, self.aligned_clusters_ = info["labels"], info["applied"]
        self.cluster_agreement_ = info["table"]
        self.agreement_before_, self.agreement_after_ = info["before"], info["after"]
        self._angles_by_content_ = {s.content_hash(): a for s, a in zip(shapes, self.angles_)}
        refs = np.concatenate([pick_references(self.residuals_, self.n_references, rng,
                                               np.flatnonzero(self.clusters_ == c))
                               for c in np.unique(self.clusters_)])
        self.references_ = [rotate_about_axis(shapes[i], self.angles_[i], self.axis)
                            for i in refs]
        self.reference_clusters_ = self.clusters_[refs]
        self.n_shapes_fit_ = len(shapes)
        return self

    def _reference_fits(self, shape: Shape) -> list:
        """``(theta, mirrored, coherence)`` of the maps from ``shape`` to each reference."""
        group = [shape, *self.references_]
        pairs = [(0, j) for j in range(1, len(group))]
        fits = self._fits(group, self.matcher_.match(group, pairs), pairs)
        return [fits[p] for p in pairs]

    def _reference_proposals(self, shape: Shape) -> np.ndarray:
        """Angles that carry ``shape`` onto the references of its cluster (the cluster
        whose references its maps explain best; reflection-explained fits left out unless
        all are); empty when that cluster was not turned."""
        fits = self._reference_fits(shape)
        rc = self.reference_clusters_
        if len(np.unique(rc)) > 1:
            rho = np.array([f[2] for f in fits])
            best = max(np.unique(rc), key=lambda c: np.median(rho[rc == c]))
            fits = [f for f, c in zip(fits, rc) if c == best]
        else:
            best = rc[0]
        if not self.aligned_clusters_[best]:
            return np.zeros(0)
        return np.array([a for a, flip, _ in fits if not flip] or [a for a, _, _ in fits])

    def _vote(self, proposals: np.ndarray) -> float:
        if not len(proposals):
            return 0.0
        return vote_angle(proposals, np.radians(float(self.outlier_angle)))

    def angles(self, shapes: Sequence[Shape]) -> np.ndarray:
        """The rotation (radians) :meth:`transform` applies to each shape.

        With ``joint_transform=False``, fitted shapes (by content) get their synchronised
        angle, and a new shape is matched to :attr:`references_` and gets the consensus
        (:func:`~ncpkit.geometry.alignment.vote_angle`) of the angles that carry it onto
        them; fits that a reflection explains better are left out unless all are. With
        clusters, only the references of the cluster whose maps explain the new shape
        best (highest median coherence) vote, and a shape of a cluster the check left
        unturned gets 0. With ``joint_transform=True`` and some shapes new, the shapes
        are first synchronised among themselves (``n_partners`` maps each, as in
        :meth:`fit`, with the same check), then turned as a whole by the consensus of
        every shape's proposals from the references.
        """
        check_is_fitted(self)
        shapes = check_shapes(shapes, min_shapes=1)
        known = [self._angles_by_content_.get(s.content_hash()) for s in shapes]
        if all(k is not None for k in known):  # e.g. fit_transform: the fitted angles
            return np.array(known, dtype=float)
        if not self.aligned_clusters_.any():  # nothing was turned: neither are new shapes
            return np.array([k if k is not None else 0.0 for k in known])
        if self.joint_transform and len(shapes) > 1:
            info = self._synchronise(shapes, check_random_state(self.random_state))
            self._warn(info, "joint transform")
            phi = info["phi"]
            # phi_i + g carries shape i into the fitted frame: one g for the whole set
            offsets = np.concatenate([self._reference_proposals(s) - phi[i]
                                      for i, s in enumerate(shapes)])
            return wrap_angle(phi + self._vote(offsets))
        return np.array([k if k is not None else self._vote(self._reference_proposals(s))
                         for s, k in zip(shapes, known)])

    def transform(self, shapes: Sequence[Shape]) -> list[Shape]:
        """Rotated copies of the shapes (faces, names and ground truth kept)."""
        angles = self.angles(shapes)
        return [rotate_about_axis(s, a, self.axis) for s, a in zip(check_shapes(shapes), angles)]

    def fit_transform(self, shapes: Sequence[Shape], y: Any = None) -> list[Shape]:
        """Fit on ``shapes`` and return them aligned."""
        return self.fit(shapes).transform(shapes)
