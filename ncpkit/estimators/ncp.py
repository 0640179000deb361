"""Stage 2 of NCP-UN: the Neural Correspondence Prior refiner.

A freshly initialised DiffusionNet is trained, over the whole collection at once, to
*induce* given noisy maps (paper Algorithm 1, steps 3-5). Because a network finds smooth,
consistent features much more easily than the inconsistent errors of many noisy maps, the
maps read off its features (nearest neighbours, or the fmap pipeline) are better than its
supervision, on the training shapes and on new ones.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any, ClassVar, Optional, Sequence

import numpy as np
from sklearn.base import _fit_context, clone
from sklearn.pipeline import Pipeline
from sklearn.utils import check_random_state
from sklearn.utils._param_validation import Interval, StrOptions
from sklearn.utils.validation import check_is_fitted

from ..consensus import DISAGREEMENT_PAIRS_PER_SHAPE, less_distorted
from ..fmaps import features_to_p2p, p2p_to_fmap
from ..geometry.geodesics import GeodesicCache
from ..maps import MatchedShapes, PairMaps, covering_pairs, evenly_spread
from ..metrics import cycle_distances, cycle_error, disagreeing_shapes, torn_shapes
from ..shape import Shape
from ..validation import check_maps, check_pairs, check_shapes
from ._base import MAX_CACHED_MAPS, BaseMapRefiner, unit_area
from ._network import NetworkMatcher
from .stage1 import UnsupervisedFMapMatcher

__all__ = ["CycleConsistencyWarning", "MapDisagreementWarning", "NCPRefiner",
           "make_ncp_pipeline"]


class CycleConsistencyWarning(UserWarning):
    """A fitted NCPRefiner's maps are less cycle-consistent than its supervision."""


class MapDisagreementWarning(UserWarning):
    """On a few new shapes a fitted NCPRefiner's maps and the input maps disagree far more
    than on the others (:func:`ncpkit.metrics.disagreeing_shapes`)."""


class TornMapWarning(MapDisagreementWarning):
    """On a few new shapes a fitted NCPRefiner's maps tear the surface far more than on the
    others (:func:`ncpkit.metrics.torn_shapes`: a part sent to its twin), whatever the
    input maps say. A subclass of :class:`MapDisagreementWarning`: one filter silences
    both."""


class _FallbackCompute:
    """The ``compute`` of :meth:`NCPRefiner.match` with ``fallback="distortion"``: a pair
    that touches one of the ``flagged`` shapes gets the less distorted of the fitted map
    and the input map (:func:`~ncpkit.consensus.less_distorted`), any other pair the fitted
    map. Pickles with both sets of maps (not the geodesic rows, computed again)."""

    def __init__(self, own: Mapping, given: Mapping, shapes: Sequence[Shape],
                 flagged: set) -> None:
        self.own, self.given, self.shapes, self.flagged = own, given, list(shapes), flagged
        self._cache = GeodesicCache()

    def __call__(self, s: int, t: int) -> np.ndarray:
        p2p = self.own[(s, t)]
        if (s in self.flagged or t in self.flagged) and (s, t) in self.given:
            p2p = less_distorted([{(s, t): p2p}, self.given], self.shapes, [(s, t)],
                                 cache=self._cache)[0][(s, t)]
        return p2p

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "_cache"}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._cache = GeodesicCache()


def _mean_cycle_error(maps: Any, shapes: Sequence[Shape], pairs: list) -> float:
    """Mean cycle error x100 of ``maps`` over ``pairs`` (each read both ways)."""
    return float(np.mean([cycle_error(maps[(s, t)], maps[(t, s)], shapes[s])
                          for s, t in pairs]))


class _CycleMonitor:
    """``select_every``'s monitor: the mean cycle error x100 of the network's
    nearest-neighbour maps on ``pairs`` of training shapes, both ways."""

    def __init__(self, refiner: "NCPRefiner", train: list, pairs: list) -> None:
        self.refiner, self.train, self.pairs = refiner, train, pairs

    def __call__(self, it: int) -> float:
        import torch

        net = self.refiner.network_
        was_training = net.training
        net.eval()
        used = sorted({i for p in self.pairs for i in p})
        with torch.no_grad():
            feats = {i: self.refiner._features(self.train[i].tensors).cpu().numpy()
                     for i in used}
        net.train(was_training)
        errs = []
        for s, t in self.pairs:
            st, ts = features_to_p2p(feats[t], feats[s]), features_to_p2p(feats[s], feats[t])
            errs += [cycle_error(st, ts, self.train[s].shape),
                     cycle_error(ts, st, self.train[t].shape)]
        return float(np.mean(errs))


@dataclass(eq=False, repr=False, kw_only=True)
class NCPRefiner(NetworkMatcher):
    """Fit a fresh network on noisy maps; predict features that give better maps.

    Parameters
    ----------
    loss : {"nce", "lie", "fmap"}, default="nce"
        ``"nce"``: PointInfoNCE (temperature ``tau``); ``"lie"``: soft-correspondence loss
        of Marin et al. 2020 (supplement eq. LIE), the paper's choice for NCP-UN;
        ``"fmap"``: supervised functional-map loss of GeomFMaps (NCP-UN_fmap). NCE is the
        default since issue 11: trained on the training split's stage-1 maps, it beat LIE
        on the training pairs themselves (FAUST_r 3.72 -> 2.76 against 3.59) and on new
        shapes (FAUST_r 190 test pairs 2.73 against 3.67, SMAL_r 136 pairs 4.46 against
        8.26; ``doc/estimators.md``).
    map_method : {"nn", "fmap"}, default="nn"
        How maps are read off the features: nearest neighbours in feature space, or the
        fmap pipeline ("Stage2 + fmap" in the paper).
    n_samples : int, default=1000
        Source vertices sampled per step for the LIE and NCE losses (memory-bounded).
    tau : float, default=0.07
        PointInfoNCE temperature.
    max_train_pairs : int, optional
        Train on at most this many (randomly chosen) of the given pairs.
    check_pairs : int, default=10
        After training, compare the cycle error (no labels needed) of the fitted maps with
        the supervision's on up to this many training pairs given in both directions
        (evenly spread); a fitted model less cycle-consistent than its input warns
        (:class:`CycleConsistencyWarning`). The same check runs on new shapes: when
        :meth:`match` is given the :class:`~ncpkit.maps.MatchedShapes` of the previous
        stage (as in a ``Pipeline``), up to this many of the asked pairs (evenly spread,
        both ways) compare the fitted maps with the input's, and a warning says where
        stage 2 is less cycle-consistent than its input on those shapes. Given refined
        maps (``MatchedShapes.refiners`` not empty: a map refiner before this step), both
        checks first refine the fitted maps of those pairs by the same refiners (their
        cost for ``2 * check_pairs`` maps), unless ``zoomout`` refines them already.
        On new shapes a second check compares the two sets of maps shape by shape, on
        asked pairs that put every shape in about eight of them, and names the shapes
        where they disagree far more than on the others (:class:`MapDisagreementWarning`:
        a part swapped in every pair of a shape, which the cycle error does not see), and
        the shapes where the fitted maps tear the surface far more than on the others
        (:class:`TornMapWarning`, :func:`~ncpkit.metrics.torn_shapes`: neighbours sent
        far apart, the seam of a swapped part, seen even where the input maps make the
        same swap; a warning only). ``0`` skips every check (and ``fallback``).
    fallback : {"distortion"} or None, default="distortion"
        What :meth:`match` does on the shapes the disagreement check flags: with
        ``"distortion"``, each asked pair that touches one of them gets the less distorted
        of the fitted map and the input map (:func:`~ncpkit.consensus.less_distorted`:
        the change of geodesic distances between 50 sample points, label-free), every
        other pair the fitted map. On 13 saved runs (every test pair; ``python
        benchmarks/stage2_disagreement.py``) it changes nothing on the 8 where stage 2 is
        better than its input and lowers the 5 where it is not, below both stages on 3
        (stage 1 / stage 2 / with it: SCAPE_a trained on FAUST_r 4.47 / 7.02 / 4.40,
        FAUST_r trained on SCAPE_r 5.27 / 5.64 / 5.05, SCAPE_r trained on FAUST_r 13.93 /
        13.95 / 13.49; then 12.63 / 13.70 / 13.47, and SCAPE_a with another seed 6.30 /
        7.72 / 6.90, where both stages swap ``mesh059``'s legs). The shapes whose fitted
        maps tear (:class:`TornMapWarning`) are only named: falling back on them too
        lowered a rerun of that seed (7.59 -> 7.23) but raised a SMAL_r run where stage 2
        is the better (4.04 -> 4.16; ``doc/estimators.md``).
        ``None``: the fitted maps everywhere (the paper's stage 2).
    select_every : int, optional
        Label-free checkpoint selection: every this many steps, the cycle error of the
        network's own maps between ``check_pairs`` pairs of training shapes (10 when
        ``check_pairs=0``; evenly spread over all pairs, both ways, nearest neighbours at
        the training resolution)
        is measured, and ``fit`` keeps the weights that gave the lowest
        (``selected_step_``, ``selection_curve_``). Trained too long, stage 2 starts to
        fit its supervision's errors (SMAL_r: 5000 steps 4.64 against 2500 steps 4.20).
        ``None`` (default): the last weights.
    validation_fraction : float, default=0.0
        With ``select_every``: hold this share of the shapes out of training (at least 2;
        the maps touching them are not learned from) and measure the selection's cycle
        error between them instead, on shapes stage 2 has not seen (as scikit-learn's
        ``MLPClassifier(early_stopping=True, validation_fraction=...)`` does with labels).
        ``0``: measure it on training shapes.
    cycle_tolerance : float, optional
        Learn only from the supervision vertices the maps agree on: a vertex of a pair
        ``(s, t)`` whose round trip through the reverse map ``(t, s)`` lands farther than
        this from it (Euclidean, unit-area shape; :func:`~ncpkit.metrics.cycle_distances`)
        is mapped wrongly one way or the other, and the LIE / NCE losses do not sample it.
        Label-free; pairs given one way only are used whole. Symmetric mistakes agree both
        ways and pass. ``None`` (default): every vertex, as the paper.

    Other Parameters
    ----------------
    {shared_parameters}

    Attributes
    ----------
    network_ : torch.nn.Module
    n_iter_ : int
    loss_curve_ : list of float
    fit_time_ : float
    diverged_ : bool
        Whether training stopped at a non-finite loss (see ``TrainingDivergedWarning``).
    {heading_attributes}
    n_train_pairs_ : int
    train_pairs_ : list of (int, int)
        The pairs of ``maps`` it was trained on (after ``max_train_pairs``): compare stage 2
        with the very maps it learned from on these.
    supervision_cycle_error_, cycle_error_ : float or None
        Mean cycle error (x100) of the supervision maps and of the fitted maps on the
        checked pairs (``None`` when no pair was given in both directions).
    selected_step_ : int or None
        With ``select_every``: the step whose weights were kept (None otherwise).
    selection_curve_ : list of (int, float)
        With ``select_every``: (step, cycle error x100) at each measurement.
    validation_shapes_ : ndarray of int
        The shapes held out by ``validation_fraction`` (empty otherwise).
    trusted_fraction_ : float or None
        With ``cycle_tolerance``: the share of the supervision vertices kept, over the
        pairs given both ways (None otherwise).

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> shapes = make_creatures(3, 300, random_state=0)
    >>> noisy = {(0, 1): np.zeros(shapes[0].n_vertices, int)}
    >>> feats = NCPRefiner(n_iter=2, width=16, n_blocks=1, k=20,
    ...                    random_state=0).fit(shapes, noisy).predict(shapes)
    >>> feats[0].shape
    (300, 128)
    """

    loss: str = "nce"
    n_samples: int = 1000
    tau: float = 0.07
    max_train_pairs: Optional[int] = None
    check_pairs: int = 10
    select_every: Optional[int] = None
    validation_fraction: float = 0.0
    cycle_tolerance: Optional[float] = None
    fallback: Optional[str] = "distortion"

    _parameter_constraints: ClassVar[dict] = {
        **NetworkMatcher._parameter_constraints,
        "loss": [StrOptions({"lie", "nce", "fmap"})],
        "n_samples": [Interval(Integral, 1, None, closed="left")],
        "tau": [Interval(Real, 0, None, closed="neither")],
        "max_train_pairs": [Interval(Integral, 1, None, closed="left"), None],
        "check_pairs": [Interval(Integral, 0, None, closed="left")],
        "select_every": [Interval(Integral, 1, None, closed="left"), None],
        "validation_fraction": [Interval(Real, 0, 1, closed="left")],
        "cycle_tolerance": [Interval(Real, 0, None, closed="left"), None],
        "fallback": [StrOptions({"distortion"}), None],
    }

    def _uses_fmap(self) -> bool:
        return self.loss == "fmap" or self.map_method == "fmap"

    def _extra_fitted_state(self) -> dict:
        return {"selected_step_": self.selected_step_,
                "validation_shapes_": [int(i) for i in self.validation_shapes_],
                "selection_curve_": [list(x) for x in self.selection_curve_],
                "n_train_pairs_": int(self.n_train_pairs_),
                "train_pairs_": [list(p) for p in self.train_pairs_],
                "supervision_cycle_error_": self.supervision_cycle_error_,
                "cycle_error_": self.cycle_error_,
                "trusted_fraction_": self.trusted_fraction_}

    # ---------------------------------------------------------------- fit
    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, shapes: Sequence[Shape], maps: Any = None) -> "NCPRefiner":
        """Train a fresh network so that its features induce ``maps``.

        Parameters
        ----------
        shapes : sequence of Shape, or MatchedShapes
            The collection. A :class:`~ncpkit.maps.MatchedShapes` (the output of a previous
            matcher's ``transform``, e.g. stage 1 in a ``Pipeline``) brings its maps along.
        maps : mapping or iterable, optional
            ``{(s, t): p2p_st}`` or ``(s, t, p2p_st)`` triples: noisy maps *from* shape
            ``s`` *to* shape ``t`` (length ``n_s``, values in ``[0, n_t)``). Required unless
            ``shapes`` is a MatchedShapes. (In a Pipeline, the ``y`` passed to ``fit``
            lands here; leave it ``None`` there.)
        """
        from ..nn import ncp_loss, torch_generator

        self._check_consistency()
        if self.cycle_tolerance is not None and self.loss == "fmap":
            raise ValueError("cycle_tolerance filters the vertices the 'nce' and 'lie' losses "
                             "sample; loss='fmap' fits each map whole: use one or the other")
        rng = check_random_state(self.random_state)
        if maps is None and isinstance(shapes, MatchedShapes):
            maps = shapes.maps
        if maps is None:
            raise ValueError("NCPRefiner.fit needs maps: pass fit(shapes, maps) or put a "
                             "stage-1 matcher before it in a Pipeline")
        shapes_in = shapes
        shapes = check_shapes(shapes, min_shapes=2)
        pairs = list(maps.keys()) if hasattr(maps, "keys") else None
        given = maps if pairs is not None else None  # all: the reverses, for cycle_tolerance
        if pairs is not None and self.max_train_pairs is not None and \
                len(pairs) > self.max_train_pairs:
            keep = rng.choice(len(pairs), self.max_train_pairs, replace=False)
            chosen = [pairs[i] for i in sorted(keep)]
            maps = maps.subset(chosen) if hasattr(maps, "subset") else \
                {p: maps[p] for p in chosen}
        maps = check_maps(maps, shapes_in)  # reads lazy maps once: int arrays, small
        as_given = shapes  # the shapes any refiners of the input refined (the checks)
        shapes = unit_area(shapes)
        trusted = self._trusted_vertices(shapes, shapes_in, maps,
                                         maps if given is None else given)
        seed = int(rng.randint(0, 2**31 - 1))
        gen = torch_generator(seed)
        train = self._prepare_training(shapes, rng)
        supervision = self._supervision(train, maps, trusted)
        self.validation_shapes_ = self._validation_shapes(len(train), seed)
        if len(self.validation_shapes_):  # held out: stage 2 never sees their maps
            held = set(self.validation_shapes_.tolist())
            supervision = [x for x in supervision if x[0] not in held and x[1] not in held]
            if not supervision:
                raise ValueError(f"validation_fraction={self.validation_fraction} holds out "
                                 "shapes that every given map touches: no map is left to "
                                 "train on")
        if not (self.warm_start and hasattr(self, "network_")):
            self.network_ = self._make_network(seed)
        self.n_train_pairs_ = len(supervision)
        self.train_pairs_ = [(int(s), int(t)) for s, t, _, _ in supervision]
        fmaps = self._supervision_fmaps(train, supervision) if self.loss == "fmap" else None

        def step(_: int):
            j = int(rng.randint(len(supervision)))
            s, t, p2p, rows = supervision[j]
            ts, tt = train[s].tensors, train[t].tensors
            F_s = self._features(ts, True, gen)
            F_t = self._features(tt, True, gen)
            return ncp_loss(self.loss, F_s, F_t, p2p, ts, tt, n_samples=self.n_samples,
                            tau=self.tau, generator=gen, rows=rows,
                            C_ts=None if fmaps is None else fmaps[j], n_fmap=self.n_fmap,
                            lam=self.lam, mask=self.mask)

        monitor = self._selection_monitor(train) if self.select_every else None
        result = self._train(step, "stage 2", monitor=monitor,
                             monitor_every=self.select_every or 1)
        self.selected_step_ = result.best_step if monitor is not None else None
        self.selection_curve_ = [(int(i), float(v)) for i, v in
                                 zip(result.monitored_steps, result.monitored)]
        self._fit_headings(train, shapes, seed)
        self._check_cycle_consistency(shapes, maps, getattr(shapes_in, "refiners", ()),
                                      as_given)
        return self

    def _validation_shapes(self, n: int, seed: int) -> np.ndarray:
        """Indices of the shapes ``select_every`` holds out (``validation_fraction``)."""
        if not (self.select_every and self.validation_fraction):
            return np.zeros(0, dtype=np.int64)
        k = max(2, int(round(self.validation_fraction * n)))
        if k > n - 2:
            raise ValueError(f"validation_fraction={self.validation_fraction} holds out {k} of "
                             f"{n} shapes; at least 2 must be left to train on")
        return np.sort(np.random.RandomState(seed).choice(n, k, replace=False))

    def _selection_monitor(self, train: list) -> "_CycleMonitor":
        members = (self.validation_shapes_ if len(self.validation_shapes_)
                   else np.arange(len(train)))
        every = [(int(s), int(t)) for i, s in enumerate(members) for t in members[i + 1:]]
        return _CycleMonitor(self, train, evenly_spread(every, max(1, self.check_pairs or 10)))

    def set_fitted_state(self, state: dict) -> None:
        super().set_fitted_state(state)
        if hasattr(self, "validation_shapes_"):  # plain list in the state
            self.validation_shapes_ = np.asarray(self.validation_shapes_, dtype=np.int64)

    def _check_cycle_consistency(self, shapes: list[Shape], maps: dict,
                                 refiners: tuple = (), originals: Sequence[Shape] = ()
                                 ) -> None:
        """Warn when the fitted maps are less cycle-consistent than their supervision (the
        fitted maps refined first by ``refiners`` on ``originals`` when the supervision was
        refined so: :meth:`_like_input`)."""
        both = [(s, t) for (s, t) in maps if s < t and (t, s) in maps]
        self.supervision_cycle_error_ = self.cycle_error_ = None
        if not both or not self.check_pairs:
            return
        pairs = evenly_spread(both, self.check_pairs)
        own, refined = self._like_input(self.match(shapes, pairs + [(t, s) for s, t in pairs]),
                                        originals, refiners)
        self.supervision_cycle_error_ = _mean_cycle_error(maps, shapes, pairs)
        self.cycle_error_ = _mean_cycle_error(own, shapes, pairs)
        if self.cycle_error_ > self.supervision_cycle_error_:
            warnings.warn(
                f"NCPRefiner: the fitted maps{refined} are less cycle-consistent than the "
                f"maps it was trained on (cycle error x100 {self.cycle_error_:.2f} against "
                f"{self.supervision_cycle_error_:.2f} on {len(pairs)} training pairs): stage 2 "
                "may be worse than its input (train longer, or check the supervision)",
                CycleConsistencyWarning, stacklevel=3)

    def _like_input(self, own: Mapping, shapes: Sequence[Shape], refiners: tuple
                    ) -> tuple[Mapping, str]:
        """The fitted maps ``own`` made comparable with refined input maps: refined by the
        same ``refiners`` (a ``MatchedShapes``' ``refiners``) unless this model refines its
        own maps (``zoomout``); also the words that say so in a warning."""
        if not refiners or self.zoomout is not None:
            return own, ""
        for refiner in refiners:
            own = {(s, t): refiner.refine(shapes[s], shapes[t], p2p)
                   for (s, t), p2p in own.items()}
        names = " + ".join(type(r).__name__ for r in refiners)
        return own, f" (refined by {names}, as the input was)"

    # ---------------------------------------------------------------- maps
    def match(self, shapes: Sequence[Shape], pairs: Optional[Any] = None) -> PairMaps:
        """Maps between shapes from the fitted features (lazy, as for every matcher).

        Given the :class:`~ncpkit.maps.MatchedShapes` of the previous stage (a
        ``Pipeline``'s stage 1), the maps are also checked against the input maps on up to
        ``check_pairs`` of the asked pairs (label-free, see ``check_pairs``), and shape by
        shape on pairs that put every shape in about eight of them (a
        :class:`MapDisagreementWarning` names the shapes where the two disagree far more
        than elsewhere: :meth:`compare_with_input`); with ``fallback="distortion"`` the
        pairs of those shapes get the less distorted of the two maps.
        """
        maps = super().match(shapes, pairs)
        if isinstance(shapes, MatchedShapes) and self.check_pairs:
            falls_back = self.fallback == "distortion"
            flagged = self._compare_with_input(shapes, maps.pairs, maps, warn=True,
                                               falls_back=falls_back)[1]
            if flagged and falls_back:
                maps = PairMaps(maps.shapes, maps.pairs, max_cached=MAX_CACHED_MAPS,
                                compute=_FallbackCompute(maps, shapes.maps, maps.shapes,
                                                         set(flagged)))
        return maps

    def compare_with_input(self, shapes: MatchedShapes, pairs: Optional[Any] = None, *,
                           warn: bool = False) -> Optional[tuple[float, float, int]]:
        """Cycle errors (x100, no labels) of the fitted maps and of the input maps on new
        shapes.

        Parameters
        ----------
        shapes : MatchedShapes
            The previous stage's output (shapes with their maps).
        pairs : iterable of (s, t), optional
            The pairs to draw from (all pairs by default); up to ``check_pairs`` of them
            (evenly spread, at least 1) are read both ways, from both sets of maps.
        warn : bool, default=False
            Warn (:class:`CycleConsistencyWarning`) when the fitted maps are less
            cycle-consistent than the input's, and (:class:`MapDisagreementWarning`)
            when on a few shapes they disagree with the input maps far more than on the
            others (:func:`~ncpkit.metrics.disagreeing_shapes` over pairs that put every
            shape in about eight of them, both sets read raw): the check that sees a part
            swapped the same way in every pair of a shape, which the cycle error does not;
            and (:class:`TornMapWarning`) where the fitted maps tear far more than
            elsewhere (:func:`~ncpkit.metrics.torn_shapes`), which sees the swap even
            when the input maps make it too.

        When the input maps were refined (``shapes.refiners``: a map refiner between the
        stages, as ``make_ncp_pipeline(supervision_refiner=...)`` puts it), the fitted maps
        are refined by the same refiners before the two are compared, unless this model
        refines its own (``zoomout``): refined maps are more cycle-consistent than raw ones
        whatever their accuracy.

        Returns
        -------
        (float, float, int) or None
            The fitted maps' mean cycle error, the input maps' and the number of pairs;
            ``None`` when the input holds no pair both ways.
        """
        return self._compare_with_input(shapes, pairs, None, warn=warn)[0]

    def _compare_with_input(self, shapes: MatchedShapes, pairs: Optional[Any],
                            computed: Optional[PairMaps], *, warn: bool,
                            falls_back: bool = False
                            ) -> tuple[Optional[tuple[float, float, int]], dict]:
        """:meth:`compare_with_input`, reading the fitted maps from ``computed`` (the maps
        :meth:`match` returns) where it holds them; also the shapes the disagreement check
        flagged (with ``warn``; empty otherwise). ``falls_back``: the warning says that
        :meth:`match` replaces their maps."""
        check_is_fitted(self, "network_")
        if not isinstance(shapes, MatchedShapes):
            raise TypeError("compare_with_input needs the MatchedShapes of the previous stage "
                            f"(its transform output), got {type(shapes).__name__}")
        pairs = check_pairs(pairs, len(shapes))
        flagged = self._warn_disagreeing(shapes, pairs, computed, falls_back) if warn else {}
        both = sorted({(min(p), max(p)) for p in pairs
                       if (p[0], p[1]) in shapes.maps and (p[1], p[0]) in shapes.maps})
        if not both:
            return None, flagged
        chosen = evenly_spread(both, max(1, self.check_pairs))
        own = self._fitted_maps(shapes, chosen + [(t, s) for s, t in chosen], computed)
        plain = list(shapes)
        own, refined = self._like_input(own, plain, getattr(shapes, "refiners", ()))
        result = (_mean_cycle_error(own, plain, chosen),
                  _mean_cycle_error(shapes.maps, plain, chosen), len(chosen))
        if warn and result[0] > result[1]:
            warnings.warn(
                f"NCPRefiner: on these shapes the maps{refined} are less cycle-consistent "
                f"than the input maps ({shapes.source or 'the previous stage'}; cycle error "
                f"x100 {result[0]:.2f} against {result[1]:.2f} on {result[2]} pairs): stage 2 "
                "may be worse than its input here; compare with the previous stage's maps",
                CycleConsistencyWarning, stacklevel=3)
        return result, flagged

    def _fitted_maps(self, shapes: MatchedShapes, pairs: list,
                     computed: Optional[PairMaps]) -> dict:
        """``{pair: this model's map}`` of ``pairs``, read from ``computed`` (the maps
        :meth:`match` returns) where it holds them, the others computed here."""
        extra = [p for p in pairs if computed is None or p not in computed]
        fresh = super().match(shapes, extra) if extra else {}
        return {p: (fresh if p in fresh else computed)[p] for p in pairs}

    def _warn_disagreeing(self, shapes: MatchedShapes, pairs: list,
                          computed: Optional[PairMaps], falls_back: bool) -> dict:
        """Warn about the new shapes whose fitted maps are suspect, on the asked pairs that
        put every shape in about eight of them: where the fitted maps and the input maps
        disagree far more than on the other shapes (:class:`MapDisagreementWarning`), and
        where the fitted maps tear the surface far more (:class:`TornMapWarning`). A part
        swapped the same way in every pair of a shape (crossed legs, a pose unlike the
        training shapes') keeps the cycle error low, so the cycle check misses it; the maps
        move, or, where the input maps swap it too, tear along its seam. The fitted maps
        are read raw (a refinement of the input adds about the same to every shape, which
        only makes the test stricter). Returns the shapes the disagreement check flagged
        (:func:`~ncpkit.metrics.disagreeing_shapes`), the ones :meth:`match` falls back on;
        torn shapes are only named."""
        given = [(int(s), int(t)) for s, t in pairs if (s, t) in shapes.maps]
        chosen = covering_pairs(given, DISAGREEMENT_PAIRS_PER_SHAPE)
        n_read = len({i for p in chosen for i in p})
        if n_read < 3:  # no "typical shape" to compare with
            return {}
        plain = list(shapes)
        fitted = self._fitted_maps(shapes, chosen, computed)
        flagged = disagreeing_shapes(fitted, shapes.maps, plain, chosen)
        torn = torn_shapes(fitted, plain, chosen)
        source = shapes.source or "the previous stage"
        then = ("their pairs get the less distorted of the two maps (fallback="
                "'distortion'; None keeps the fitted maps)" if falls_back else
                "compare those shapes' maps with the previous stage's")
        if flagged:
            named = ", ".join(f"{plain[i].name!r} ({v:.1f})" for i, v in flagged.items())
            warnings.warn(
                f"NCPRefiner: on {len(flagged)} of {n_read} "
                f"shapes the maps disagree with the input maps ({source}) far more than on "
                f"the others: {named} (median distance "
                "x100 between the two maps' images over the shape's pairs; see "
                "ncpkit.metrics.disagreeing_shapes). One of the two is wrong there, "
                "often stage 2 on a pose unlike its training shapes' (a part swapped "
                "consistently, which the cycle error does not see); " + then,
                MapDisagreementWarning, stacklevel=4)
        if torn:
            named = ", ".join(f"{plain[i].name!r} ({v:.2f} %)" for i, v in torn.items())
            warnings.warn(
                f"NCPRefiner: on {len(torn)} of {n_read} shapes the maps tear the surface "
                f"far more than on the others: {named} (median share of neighbouring "
                "vertices sent far apart over the shape's pairs; see "
                "ncpkit.metrics.torn_shapes): a part sent to its twin there, perhaps by "
                f"the input maps ({source}) too; compare those shapes' maps with the "
                "previous stage's, or with another matcher's",
                TornMapWarning, stacklevel=4)
        return flagged

    def _trusted_vertices(self, shapes: list[Shape], shapes_in: Any, maps: dict,
                          given: Any) -> dict:
        """``{(s, t): bool mask over s's vertices}`` of the supervision vertices whose round
        trip through the given reverse map stays within ``cycle_tolerance`` (unit-area
        ``shapes``); empty when it is off. Sets ``trusted_fraction_``."""
        self.trusted_fraction_ = None
        if self.cycle_tolerance is None:
            return {}
        back = [(t, s) for (s, t) in maps if (t, s) in given]
        reverse = check_maps({p: given[p] for p in back}, shapes_in) if back else {}
        trusted = {(s, t): cycle_distances(p2p, reverse[(t, s)], shapes[s])
                   <= self.cycle_tolerance
                   for (s, t), p2p in maps.items() if (t, s) in reverse}
        if trusted:
            self.trusted_fraction_ = float(np.mean(np.concatenate(list(trusted.values()))))
        return trusted

    @staticmethod
    def _supervision(train, maps, trusted: Optional[dict] = None
                     ) -> list[tuple[int, int, Any, Any]]:
        """``(s, t, p2p_st, rows)``: maps moved to the training resolution, as torch index
        tensors, with the training vertices of ``s`` to learn from (``None``: all; from the
        ``trusted`` masks). A pair with no trusted vertex is left out."""
        import torch

        dev = train[0].tensors.xyz.device
        out = []
        for (s, t), p2p in maps.items():
            keep = (trusted or {}).get((s, t))
            if train[s].to_original is not None:
                p2p = p2p[train[s].to_original]
                keep = None if keep is None else keep[train[s].to_original]
            if train[t].from_original is not None:
                p2p = train[t].from_original[p2p]
            rows = None if keep is None else torch.as_tensor(np.flatnonzero(keep), device=dev)
            if rows is not None and rows.numel() == 0:
                continue
            out.append((s, t, torch.as_tensor(p2p, dtype=torch.long, device=dev), rows))
        if not out:
            raise ValueError("NCPRefiner: cycle_tolerance leaves no supervision vertex: every "
                             "given map disagrees with its reverse beyond it; raise it")
        return out

    def _supervision_fmaps(self, train, supervision) -> list:
        """The fmap ``C_ts`` (k_s, k_t) of each supervision map ``p2p_st``, for loss="fmap"."""
        import torch

        k = self.n_fmap
        out = []
        for s, t, p2p, _ in supervision:
            ts, tt = train[s].tensors, train[t].tensors
            C = p2p_to_fmap(p2p.cpu().numpy(), tt.evecs[:, :k].cpu().numpy(),
                            ts.evecs[:, :k].cpu().numpy(), ts.mass.cpu().numpy())
            out.append(torch.as_tensor(C, dtype=ts.xyz.dtype, device=ts.xyz.device))
        return out


def make_ncp_pipeline(*, stage1: Optional[dict] = None, stage2: Optional[dict] = None,
                      stage2_rounds: int = 1,
                      supervision_refiner: Optional[BaseMapRefiner] = None,
                      **shared: Any) -> Pipeline:
    """NCP-UN as a ``Pipeline``: stage 1 then stage 2, the shared parameters given once.

    Parameters
    ----------
    stage1, stage2 : dict, optional
        Parameters of :class:`UnsupervisedFMapMatcher` / :class:`NCPRefiner` alone (they
        override ``shared``).
    stage2_rounds : int, default=1
        Rounds of stage 2: each round is a fresh :class:`NCPRefiner` (the same parameters)
        trained on the previous round's maps (the paper's optional repetition). Steps
        ``"stage2"``, ``"stage2_round2"``, ...; the last one matches.
    supervision_refiner : BaseMapRefiner, optional
        A map refiner (e.g. :func:`~ncpkit.estimators.iterated_projections`) put before
        every round of stage 2, so that each round learns from refined maps: steps
        ``"refine_stage1"``, ``"refine_stage2"``, ... (clones, lazily refining the pairs
        the next round reads). Label-free, but not the paper's
        protocol, which trains on the raw maps. Default: none.
    **shared
        Parameters both stages have (:meth:`NetworkMatcher.shared_parameter_names`:
        ``k``, ``width``, ``n_iter``, ``train_vertices``, ``random_state``, ...).

    Returns
    -------
    Pipeline
        Steps ``"stage1"`` and ``"stage2"`` (and the further rounds and refiners);
        ``fit(shapes)`` trains them in turn, stage 2 on the maps of stage 1.

    Examples
    --------
    >>> pipe = make_ncp_pipeline(width=16, n_iter=10, stage2={"loss": "nce"})
    >>> pipe["stage1"].width, pipe["stage2"].width, pipe["stage2"].loss
    (16, 16, 'nce')
    >>> [name for name, _ in make_ncp_pipeline(stage2_rounds=2).steps]
    ['stage1', 'stage2', 'stage2_round2']
    >>> from ncpkit.estimators import iterated_projections
    >>> projections = iterated_projections(128, 8, bijective=True)  # a ZoomOutRefiner
    >>> [name for name, _ in make_ncp_pipeline(stage2_rounds=2,
    ...                                        supervision_refiner=projections).steps]
    ['stage1', 'refine_stage1', 'stage2', 'refine_stage2', 'stage2_round2']
    """
    names = set(NetworkMatcher.shared_parameter_names())
    unknown = sorted(set(shared) - names)
    if unknown:
        raise TypeError(f"make_ncp_pipeline: {unknown} are not parameters both stages have; "
                        "give stage-specific ones in stage1={...} or stage2={...}")
    if isinstance(stage2_rounds, bool) or not isinstance(stage2_rounds, Integral) or \
            stage2_rounds < 1:
        raise ValueError(f"make_ncp_pipeline: stage2_rounds must be an int >= 1, got "
                         f"{stage2_rounds!r}")
    if supervision_refiner is not None and not isinstance(supervision_refiner, BaseMapRefiner):
        raise TypeError("make_ncp_pipeline: supervision_refiner must be a map refiner (a "
                        "BaseMapRefiner such as ZoomOutRefiner), got "
                        f"{type(supervision_refiner).__name__}")
    params2 = {**shared, **(stage2 or {})}
    steps = [("stage1", UnsupervisedFMapMatcher(**{**shared, **(stage1 or {})}))]
    for r in range(1, stage2_rounds + 1):
        if supervision_refiner is not None:
            steps.append((f"refine_{steps[-1][0]}", clone(supervision_refiner)))
        steps.append(("stage2" if r == 1 else f"stage2_round{r}", NCPRefiner(**params2)))
    return Pipeline(steps)
