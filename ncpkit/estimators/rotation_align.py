"""``RotationAligner``: turn every shape of a collection into one frame, in SO(3).

The full-rotation counterpart of :class:`~ncpkit.estimators.AxisAligner`, for collections
whose shapes share no up axis (SCAPE_r: signed axis permutations, tilts, one shape upside
down). Rough maps from an axiomatic matcher give pairwise rotations (Kabsch,
:func:`~ncpkit.geometry.alignment.estimate_rotation`), rotation synchronisation gives one
rotation per shape (:func:`~ncpkit.geometry.alignment.synchronize_rotations`). New shapes
are turned into the fitted frame through their maps to a few of its aligned shapes.
"""

from __future__ import annotations

from numbers import Integral, Real
from typing import Any, Optional, Sequence

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin, _fit_context
from sklearn.utils import check_random_state
from sklearn.utils._param_validation import HasMethods, Interval
from sklearn.utils.validation import check_is_fitted

from ..geometry.alignment import (
    matched_vertices,
    proper_pairs,
    rotate_shape,
    synchronize_rotations,
    trimmed_rotation,
    vote_rotation,
)
from ..shape import Shape
from ..validation import check_shapes
from .align import alignment_matcher, partner_pairs, pick_references

__all__ = ["RotationAligner", "rotation_fits"]


def rotation_fits(shapes: Sequence[Shape], maps, pairs, trim: float = 0.5) -> dict:
    """``{(s, t): (R_st, mirrored, coherence)}`` read off the maps ``p2p_st`` by
    :func:`~ncpkit.geometry.alignment.trimmed_rotation` (keeping the share ``trim``)."""
    return {(s, t): trimmed_rotation(*matched_vertices(shapes, s, t, maps[(s, t)]), trim)
            for s, t in pairs}


class RotationAligner(TransformerMixin, BaseEstimator):
    """Rotate shapes (in 3-D, no shared axis assumed) so that they all face the same way.

    Parameters
    ----------
    matcher : matcher, optional
        Gives the rough maps the rotations are read from (cloned in :meth:`fit`); the
        default is :class:`~ncpkit.estimators.AxisAligner`'s (WKS + fmap, with the
        orientation-preserving term for meshes). WKS is intrinsic, so the maps do not
        depend on how the shapes are turned; so are the maps of a network that reads WKS
        (``UnsupervisedFMapMatcher(input_features="wks")``), which a fitted one gives
        as ``sklearn.frozen.FrozenEstimator(fitted)``.
    n_partners : int or None, default=8
        In :meth:`fit`, match each shape to this many random others (``None``: all pairs).
    n_references : int, default=12
        In :meth:`transform`, match each new shape to this many aligned fitted shapes,
        drawn from the better-agreeing half (lower residual), and take the consensus
        rotation (:func:`~ncpkit.geometry.alignment.vote_rotation`).
    outlier_angle : float, default=30
        Degrees: pairs that disagree with the synchronised rotations by more than this
        are dropped in :meth:`fit`; proposals closer than this agree in :meth:`transform`.
    trim : float, default=0.5
        Share of each map's matches the pairwise rotation is refitted on (those it
        explains best, :func:`~ncpkit.geometry.alignment.trimmed_rotation`): rough maps
        send whole parts to the wrong place. 1: plain Kabsch on all matches. On
        ``make_creatures`` the median pairwise error of WKS maps drops from about 19 to
        10 degrees.
    random_state : int, RandomState or None, default=None
        Seeds the choice of partners and references.

    Attributes
    ----------
    rotations_ : ndarray of shape (n_shapes, 3, 3)
        ``rotations_[i]`` carries fitted shape ``i`` (about its area-weighted centroid)
        into the common frame, that of the first shape (``rotations_[0] = I``).
    residuals_ : ndarray of shape (n_shapes,)
        Per fitted shape, the mean angle (radians) between its measured pairwise rotations
        and the synchronised ones: large for a shape whose maps are flipped.
    n_reflected_pairs_ : int
        Pairs left out because their matches fit a reflection better than a rotation
        (kept only if leaving them out would disconnect a shape).
    reference_indices_ : ndarray of int
        The fitted shapes :meth:`transform` matches new shapes to.
    references_ : list of Shape
        Those shapes, aligned.
    matcher_ : matcher
        The fitted matcher.

    See Also
    --------
    AxisAligner : the same for a collection that shares an up axis (one angle per shape:
        more robust to a flipped map, since only the heading is free).

    Notes
    -----
    A left-right flipped map on a human can read as a half turn about the up axis: the
    synchronisation outvotes it when most maps are right, but a whole collection that
    every map turns the same way cannot be outvoted. On SCAPE_r's test shapes (each with
    its own rotation) see ``doc/estimators.md`` for measured figures.

    Examples
    --------
    >>> import numpy as np
    >>> from scipy.spatial.transform import Rotation
    >>> from ncpkit.datasets import make_creatures
    >>> from ncpkit.geometry.alignment import rotate_shape
    >>> shapes = make_creatures(4, 300, random_state=0)
    >>> turns = Rotation.random(4, random_state=0).as_matrix()
    >>> turned = [rotate_shape(s, R) for s, R in zip(shapes, turns)]
    >>> aligner = RotationAligner(n_partners=None, random_state=0)
    >>> aligned = aligner.fit_transform(turned)
    >>> aligner.rotations_.shape, len(aligned), aligned[1].name == turned[1].name
    ((4, 3, 3), 4, True)
    """

    def __init__(self, matcher: Any = None, n_partners: Optional[int] = 8,
                 n_references: int = 12, outlier_angle: float = 30.0, trim: float = 0.5,
                 random_state: Any = None) -> None:
        self.matcher = matcher
        self.n_partners = n_partners
        self.n_references = n_references
        self.outlier_angle = outlier_angle
        self.trim = trim
        self.random_state = random_state

    _parameter_constraints: dict = {
        "matcher": [HasMethods(["fit", "match"]), None],
        "n_partners": [Interval(Integral, 1, None, closed="left"), None],
        "n_references": [Interval(Integral, 1, None, closed="left")],
        "outlier_angle": [Interval(Real, 0, 180, closed="right")],
        "trim": [Interval(Real, 0, 1, closed="right")],
        "random_state": ["random_state"],
    }

    def _synchronise(self, shapes: list[Shape], rng) -> tuple[np.ndarray, np.ndarray, int]:
        n = len(shapes)
        pairs = partner_pairs(n, self.n_partners, rng)
        fits = rotation_fits(shapes, self.matcher_.match(shapes, pairs), pairs, self.trim)
        mirrored = {p for p, f in fits.items() if f[1]}
        relative = proper_pairs({p: f[0] for p, f in fits.items()}, mirrored, n)
        try:
            R, residual = synchronize_rotations(
                n, relative, outlier_angle=np.radians(float(self.outlier_angle)))
        except ValueError as exc:
            raise ValueError(f"RotationAligner: {exc} (shape names: "
                             f"{[s.name for s in shapes]}); raise n_partners") from None
        return R, residual, len(mirrored)

    @_fit_context(prefer_skip_nested_validation=False)
    def fit(self, shapes: Sequence[Shape], y: Any = None) -> "RotationAligner":
        """Estimate one rotation per shape from rough maps between them.

        Parameters
        ----------
        shapes : sequence of Shape
            At least 2 shapes.
        y : ignored

        Returns
        -------
        self
        """
        shapes = check_shapes(shapes, min_shapes=2)
        rng = check_random_state(self.random_state)
        self.matcher_ = alignment_matcher(self.matcher, shapes).fit(shapes, y)
        self.rotations_, self.residuals_, self.n_reflected_pairs_ = \
            self._synchronise(shapes, rng)
        self.reference_indices_ = pick_references(self.residuals_, self.n_references, rng)
        self.references_ = [rotate_shape(shapes[i], self.rotations_[i])
                            for i in self.reference_indices_]
        self._rotations_by_content_ = {s.content_hash(): R
                                       for s, R in zip(shapes, self.rotations_)}
        self.n_shapes_fit_ = len(shapes)
        return self

    def _new_rotation(self, shape: Shape) -> np.ndarray:
        """The consensus of the rotations carrying ``shape`` onto the references (fits a
        reflection explains better left out unless all are)."""
        group = [shape, *self.references_]
        pairs = [(0, j) for j in range(1, len(group))]
        maps = self.matcher_.match(group, pairs)
        fits = list(rotation_fits(group, maps, pairs, self.trim).values())
        proposals = [R for R, flip, _ in fits if not flip] or [R for R, _, _ in fits]
        return vote_rotation(np.stack(proposals), np.radians(float(self.outlier_angle)))

    def rotations(self, shapes: Sequence[Shape]) -> np.ndarray:
        """The rotations (n, 3, 3) :meth:`transform` applies: fitted shapes (by content)
        get their synchronised one, new shapes the consensus through their maps to
        :attr:`references_`."""
        check_is_fitted(self)
        shapes = check_shapes(shapes, min_shapes=1)
        known = [self._rotations_by_content_.get(s.content_hash()) for s in shapes]
        return np.stack([k if k is not None else self._new_rotation(s)
                         for s, k in zip(shapes, known)])

    def transform(self, shapes: Sequence[Shape]) -> list[Shape]:
        """Rotated copies of the shapes, each about its area-weighted centroid (faces,
        names and ground truth kept)."""
        rotations = self.rotations(shapes)
        return [rotate_shape(s, R) for s, R in zip(check_shapes(shapes), rotations)]

    def fit_transform(self, shapes: Sequence[Shape], y: Any = None) -> list[Shape]:
        """Fit on ``shapes`` and return them aligned."""
        return self.fit(shapes).transform(shapes)
