"""ZoomOut as a map refiner that can end a ``Pipeline``.

The fmap math is :func:`ncpkit.fmaps.zoomout_refine`; this is its estimator.

>>> from sklearn.pipeline import make_pipeline
>>> from ncpkit.datasets import make_creatures
>>> from ncpkit.estimators import DescriptorMatcher, ZoomOutRefiner
>>> shapes = make_creatures(2, 300, random_state=0)
>>> pipe = make_pipeline(DescriptorMatcher("wks", k=40, n_fmap=20),
...                      ZoomOutRefiner(k_init=20, k_final=40, k=40))
>>> refined = pipe.fit(shapes).transform(shapes)   # MatchedShapes, maps refined lazily
>>> refined.maps[(0, 1)].shape
(300,)
"""

from __future__ import annotations

from numbers import Integral
from typing import Any, Optional, Sequence, Union

import numpy as np
from sklearn.base import _fit_context
from sklearn.utils._param_validation import Interval, StrOptions

from ..fmaps import check_sizes, zoomout_refine
from ..shape import Shape
from ._base import BaseMapRefiner

__all__ = ["ZoomOutRefiner", "iterated_projections", "projection_params"]


class ZoomOutRefiner(BaseMapRefiner):
    """Refine the maps of a previous matcher with ZoomOut (no training).

    Use it after a matcher in a ``Pipeline``: ``transform`` takes the
    :class:`~ncpkit.maps.MatchedShapes` of the previous step and returns the same shapes
    with every map refined lazily (on first access).

    Parameters
    ----------
    k_init : int, default=20
    k_final : int, default=100
    step : int, default=1
    n_subsample : int, optional
        Farthest-point samples per shape for the iterations (the last conversion is dense).
    sampling : {"both", "source"}, default="both"
        With ``n_subsample``: samples of both shapes, or (``"source"``) of the source shape
        only, searched against every target vertex and area-weighted
        (:func:`ncpkit.fmaps.zoomout`; close to dense ZoomOut, cheaper).
    k : int, optional
        Eigenpairs to compute (default ``k_final``).
    random_state : int or None, default=0
    n_final_iter : int, default=0
        More iterations at ``k_final`` once there. With ``k_init == k_final`` the map is
        projected ``n_final_iter + 1`` times on that basis (iterated projections, which
        pass ZoomOut's floor on NCP-UN's FAUST_r maps: :func:`ncpkit.fmaps.zoomout`).
    bijective : bool, default=False
        Refine both directions of each pair together (:func:`ncpkit.fmaps.zoomout`'s
        ``bijective``; about twice the cost). Not with ``sampling="source"``.
    sizes : sequence of int, optional
        The size of every projection in order (:func:`ncpkit.fmaps.zoomout`'s ``sizes``),
        instead of ``k_init``, ``k_final``, ``step`` and ``n_final_iter`` (then unused):
        ``[128] * 4 + [256] * 2`` projects each map four times on 128 functions, then twice
        on 256 (:func:`iterated_projections` builds it).

    Attributes
    ----------
    n_shapes_fit_ : int
        Nothing is learned; :meth:`fit` validates its input.
    """

    _parameter_constraints: dict = {
        "k_init": [Interval(Integral, 1, None, closed="left")],
        "k_final": [Interval(Integral, 1, None, closed="left")],
        "step": [Interval(Integral, 1, None, closed="left")],
        "n_subsample": [Interval(Integral, 1, None, closed="left"), None],
        "sampling": [StrOptions({"both", "source"})],
        "k": [Interval(Integral, 1, None, closed="left"), None],
        "random_state": [Interval(Integral, 0, None, closed="left"), None],
        "n_final_iter": [Interval(Integral, 0, None, closed="left")],
        "bijective": ["boolean"],
        "sizes": [list, tuple, None],
    }

    def __init__(self, k_init: int = 20, k_final: int = 100, step: int = 1,
                 n_subsample: Optional[int] = None, k: Optional[int] = None,
                 random_state: Any = 0, sampling: str = "both",
                 n_final_iter: int = 0, bijective: bool = False,
                 sizes: Optional[Sequence[int]] = None) -> None:
        self.k_init = k_init
        self.k_final = k_final
        self.step = step
        self.n_subsample = n_subsample
        self.k = k
        self.random_state = random_state
        self.sampling = sampling
        self.n_final_iter = n_final_iter
        self.bijective = bijective
        self.sizes = sizes

    def _check_consistency(self) -> None:
        if self.sizes is not None:
            check_sizes(self.sizes, "sizes")
        elif self.k_init > self.k_final:
            raise ValueError(f"k_init={self.k_init} must be <= k_final={self.k_final}")
        largest = self.k_final if self.sizes is None else max(self.sizes)
        if self.k is not None and self.k < largest:
            raise ValueError(f"k={self.k} must be >= " + (
                f"k_final={self.k_final}" if self.sizes is None
                else f"the largest of sizes ({largest})"))
        if self.bijective and self.sampling == "source" and self.n_subsample is not None:
            raise ValueError("bijective=True does not take sampling='source'")

    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, shapes: Sequence[Shape], y: Any = None) -> "ZoomOutRefiner":
        """Validate parameters and shapes (``MatchedShapes`` or a list); learns nothing."""
        self._check_consistency()
        return super().fit(shapes, y)

    def refine(self, shape_s: Shape, shape_t: Shape, p2p_st: Any) -> np.ndarray:
        """One refined map ``p2p_st`` (see :func:`ncpkit.fmaps.zoomout_refine`)."""
        return zoomout_refine(shape_s, shape_t, p2p_st, k_init=self.k_init,
                              k_final=self.k_final, step=self.step,
                              n_subsample=self.n_subsample, random_state=self.random_state,
                              k=self.k, sampling=self.sampling,
                              n_final_iter=self.n_final_iter, bijective=self.bijective,
                              sizes=self.sizes)


def iterated_projections(k: Union[int, Sequence[int]], n: Union[int, Sequence[int]], *,
                         bijective: bool = False) -> ZoomOutRefiner:
    """A refiner that projects each map ``n`` times on ``k`` basis functions (dense).

    ZoomOut without the ladder (``k_init == k_final == k``, ``n_final_iter = n - 1``):
    on maps that are already good (a stage 2's) iterated projections pass ZoomOut's floor,
    and ``bijective=True`` refines both directions together (``doc/functional_maps.md``).
    Sequences give a coarse-to-fine schedule: ``iterated_projections([128, 256], [4, 2])``
    projects four times on 128 functions, then twice on 256, in one refinement
    (``sizes=[128] * 4 + [256] * 2``; with ``bijective``, both directions are carried from
    one size to the next). :func:`projection_params` gives the same refinement as a network
    matcher's parameters.

    Examples
    --------
    >>> r = iterated_projections(128, 8, bijective=True)
    >>> r.k_init, r.k_final, r.n_final_iter, r.bijective
    (128, 128, 7, True)
    >>> iterated_projections([128, 256], [4, 2], bijective=True).sizes
    [128, 128, 128, 128, 256, 256]
    """
    sizes = _projection_sizes(k, n)
    if sizes is None:
        return ZoomOutRefiner(k_init=k, k_final=k, n_final_iter=n - 1, bijective=bijective)
    return ZoomOutRefiner(k_init=sizes[0], k_final=max(sizes), sizes=sizes,
                          bijective=bijective)


def projection_params(k: Union[int, Sequence[int]], n: Union[int, Sequence[int]], *,
                      bijective: bool = False) -> dict:
    """The network matchers' ``zoomout*`` parameters of :func:`iterated_projections`.

    Examples
    --------
    >>> from ncpkit.estimators import NCPRefiner
    >>> NCPRefiner(**projection_params(200, 2, bijective=True)).zoomout_final_iter
    1
    >>> projection_params([128, 256], [1, 2])["zoomout"]
    [128, 256, 256]
    """
    sizes = _projection_sizes(k, n)
    if sizes is None:
        return dict(zoomout=k, zoomout_init=k, zoomout_final_iter=n - 1,
                    zoomout_subsample=None, zoomout_bijective=bijective)
    return dict(zoomout=sizes, zoomout_init=sizes[0], zoomout_final_iter=0,
                zoomout_subsample=None, zoomout_bijective=bijective)


def _projection_sizes(k: Any, n: Any) -> Optional[list[int]]:
    """``None`` for one size ``k`` (checked), else the schedule of sizes ``k[i]`` repeated
    ``n[i]`` times."""
    many = [isinstance(v, (list, tuple)) for v in (k, n)]
    if any(many) and not all(many):
        raise ValueError(f"iterated projections: give k and n both as ints or both as "
                         f"sequences, got k={k!r}, n={n!r}")
    pairs = list(zip(k, n)) if all(many) else [(k, n)]
    if all(many) and (len(k) != len(n) or not k):
        raise ValueError(f"iterated projections: k and n must be non-empty and of the same "
                         f"length, got k={k!r}, n={n!r}")
    for kk, nn in pairs:
        for name, value in (("k", kk), ("n", nn)):
            if isinstance(value, bool) or not isinstance(value, Integral) or value < 1:
                raise ValueError(f"iterated projections: {name} must be an int >= 1, got "
                                 f"{value!r}")
    return [int(kk) for kk, nn in pairs for _ in range(nn)] if all(many) else None
