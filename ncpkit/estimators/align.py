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

from numbers import Integral, Real
from typing import Any, Optional, Sequence

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin, _fit_context, clone
from sklearn.utils import check_random_state
from sklearn.utils._param_validation import HasMethods, Interval, StrOptions
from sklearn.utils.validation import check_is_fitted

from ..geometry.alignment import (
    axis_index,
    rotate_about_axis,
    wrap_angle,
    axis_angles_from_maps,
    estimate_axis_rotation,
    vote_angle,
)
from ..shape import Shape
from ..validation import check_shapes
from .baselines import DescriptorMatcher

__all__ = ["AxisAligner"]


class AxisAligner(TransformerMixin, BaseEstimator):
    """Rotate shapes about a shared up axis so that they all face the same way.

    Parameters
    ----------
    matcher : matcher, optional
        Gives the rough maps the rotations are read from (cloned in :meth:`fit`). Default,
        for meshes, ``DescriptorMatcher("wks", n_fmap=30, solver="energy",
        lam_orient=1.0)``: the orientation-preserving term removes most left-right flips,
        which on humans read as half turns (about 2 s a 5k-vertex pair); for point clouds,
        which have no orientation, ``DescriptorMatcher("wks", n_fmap=30)``.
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
    random_state : int, RandomState or None, default=0
        Seeds the choice of partners and references.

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

    Notes
    -----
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
                 joint_transform: bool = False, random_state: Any = 0) -> None:
        self.matcher = matcher
        self.axis = axis
        self.n_partners = n_partners
        self.n_references = n_references
        self.outlier_angle = outlier_angle
        self.joint_transform = joint_transform
        self.random_state = random_state

    _parameter_constraints: dict = {
        "matcher": [HasMethods(["fit", "match"]), None],
        "axis": [StrOptions({"x", "y", "z"}), Interval(Integral, 0, 2, closed="both")],
        "n_partners": [Interval(Integral, 1, None, closed="left"), None],
        "n_references": [Interval(Integral, 1, None, closed="left")],
        "outlier_angle": [Interval(Real, 0, 180, closed="right")],
        "joint_transform": ["boolean"],
        "random_state": ["random_state"],
    }

    # ------------------------------------------------------------------ helpers
    def _matcher(self, shapes: Sequence[Shape]):
        if self.matcher is None:
            if all(s.is_mesh for s in shapes):
                return DescriptorMatcher("wks", n_fmap=30, solver="energy", lam_orient=1.0)
            return DescriptorMatcher("wks", n_fmap=30)
        return clone(self.matcher)

    def _pairs(self, n: int, rng) -> list[tuple[int, int]]:
        if self.n_partners is None or self.n_partners >= n - 1:
            return [(s, t) for s in range(n) for t in range(s + 1, n)]
        pairs = set()
        for s in range(n):
            others = np.delete(np.arange(n), s)
            for t in rng.choice(others, int(self.n_partners), replace=False):
                pairs.add((min(s, int(t)), max(s, int(t))))
        return sorted(pairs)

    def _references(self, residuals: np.ndarray, rng) -> np.ndarray:
        """Indices of the references: a random draw from the better-agreeing half."""
        n, k = len(residuals), int(self.n_references)
        order = np.argsort(np.nan_to_num(residuals, nan=np.inf), kind="stable")
        pool = order[: max(k, (n + 1) // 2)]
        if k >= len(pool):
            return pool
        return np.sort(rng.choice(pool, k, replace=False))

    def _angle(self, maps, shapes, s: int, t: int) -> tuple[float, bool]:
        return estimate_axis_rotation(shapes[s].vertices, shapes[t].vertices[maps[(s, t)]],
                                      self.axis, return_mirror=True)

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
        shapes = check_shapes(shapes, min_shapes=2)
        rng = check_random_state(self.random_state)
        pairs = self._pairs(len(shapes), rng)
        matcher = self._matcher(shapes).fit(shapes)
        self.angles_, self.residuals_, self.n_mirrored_pairs_ = axis_angles_from_maps(
            shapes, matcher.match(shapes, pairs), self.axis,
            outlier_angle=np.radians(float(self.outlier_angle)))
        self.matcher_ = matcher
        self._angles_by_content_ = {s.content_hash(): a for s, a in zip(shapes, self.angles_)}
        self.references_ = [rotate_about_axis(shapes[i], self.angles_[i], self.axis)
                             for i in self._references(self.residuals_, rng)]
        self.n_shapes_fit_ = len(shapes)
        return self

    def _reference_proposals(self, shape: Shape) -> np.ndarray:
        """Angles that carry ``shape`` onto each reference (reflection-explained fits
        left out unless all are)."""
        group = [shape, *self.references_]
        maps = self.matcher_.match(group, [(0, j) for j in range(1, len(group))])
        fits = [self._angle(maps, group, 0, j) for j in range(1, len(group))]
        return np.array([ang for ang, flip in fits if not flip]
                        or [ang for ang, _ in fits])

    def angles(self, shapes: Sequence[Shape]) -> np.ndarray:
        """The rotation (radians) :meth:`transform` applies to each shape.

        With ``joint_transform=False``, fitted shapes (by content) get their synchronised
        angle, and a new shape is matched to :attr:`references_` and gets the consensus
        (:func:`~ncpkit.geometry.alignment.vote_angle`) of the angles that carry it onto
        them; fits that a reflection explains better are left out unless all are. With
        ``joint_transform=True`` and some shapes new, the shapes are first synchronised
        among themselves (``n_partners`` maps each, as in :meth:`fit`), then turned as a
        whole by the consensus of every shape's proposals from the references.
        """
        check_is_fitted(self)
        shapes = check_shapes(shapes, min_shapes=1)
        tol = np.radians(float(self.outlier_angle))
        known = [self._angles_by_content_.get(s.content_hash()) for s in shapes]
        if all(k is not None for k in known):  # e.g. fit_transform: the fitted angles
            return np.array(known, dtype=float)
        if self.joint_transform and len(shapes) > 1:
            rng = check_random_state(self.random_state)
            pairs = self._pairs(len(shapes), rng)
            phi, _, _ = axis_angles_from_maps(shapes, self.matcher_.match(shapes, pairs),
                                              self.axis, outlier_angle=tol)
            # phi_i + g carries shape i into the fitted frame: one g for the whole set
            offsets = np.concatenate([self._reference_proposals(s) - phi[i]
                                      for i, s in enumerate(shapes)])
            return wrap_angle(phi + vote_angle(offsets, tol))
        return np.array([k if k is not None else vote_angle(self._reference_proposals(s), tol)
                         for s, k in zip(shapes, known)])

    def transform(self, shapes: Sequence[Shape]) -> list[Shape]:
        """Rotated copies of the shapes (faces, names and ground truth kept)."""
        angles = self.angles(shapes)
        return [rotate_about_axis(s, a, self.axis) for s, a in zip(check_shapes(shapes), angles)]

    def fit_transform(self, shapes: Sequence[Shape], y: Any = None) -> list[Shape]:
        """Fit on ``shapes`` and return them aligned."""
        return self.fit(shapes).transform(shapes)
