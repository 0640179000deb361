"""Test-time NCP: denoise each map with its own freshly initialised network.

For each pair ``(s, t)`` and its noisy map ``p2p_st``, a new DiffusionNet is trained to
*induce* the map (NCE loss by default, Adam, no augmentation: NCP supplement, "test time
optimization"); the cycle loss of the maps read off its features is tracked at every step,
training stops ``patience`` steps after its last improvement, and the map of the weights
with the lowest cycle loss is returned (nearest neighbours in feature space). Ground truth
is never used for stopping. The torch side is :func:`ncpkit.nn.denoise_map_network`.

Pairs are independent: :meth:`PairDenoiser.denoise` runs them in parallel with joblib, each
seeded from ``random_state`` and its pair indices, so a pair's result does not depend on
``n_jobs`` nor on which pairs are asked together.
"""

from __future__ import annotations

import copy
import threading
import warnings
from dataclasses import dataclass, field, fields, make_dataclass
from numbers import Integral, Real
from typing import Any, ClassVar, Optional, Sequence

import numpy as np
from joblib import Parallel, delayed, effective_n_jobs
from sklearn.base import _fit_context
from sklearn.utils import check_random_state
from sklearn.utils._param_validation import Interval, StrOptions
from sklearn.utils.validation import check_is_fitted

from ..fmaps import features_to_p2p
from ..geometry import GeodesicSolver
from ..maps import MatchedShapes, PairMaps, RefineCompute
from ..metrics import mean_geodesic_error
from ..shape import Shape
from ..validation import check_maps, check_p2p, check_pairs, check_shapes
from ._base import MAX_CACHED_MAPS, BaseMapRefiner, unit_area, warn_if_degenerate
from ._network import SHARED_PARAMETERS_DOC, NetworkMatcher
from .ncp import NCPRefiner

__all__ = ["PairDenoiser"]

Pair = tuple[int, int]

#: The parameters of :class:`NetworkMatcher` a denoiser has. Their defaults, types,
#: constraints and documentation are read from ``NetworkMatcher`` (declared there, once);
#: the others do not apply (no augmentation, warm start, time budget or ZoomOut; maps are
#: read by nearest neighbours).
NETWORK_PARAMETERS = ("backbone", "backbone_params", "k", "width", "n_blocks", "out_channels",
                      "input_features", "n_input_descr", "n_iter", "lr", "clip_grad",
                      "train_vertices", "n_fmap", "lam", "mask", "device", "random_state",
                      "verbose", "n_jobs", "n_threads")

# A dataclass mixin whose fields are NetworkMatcher's fields of those names.
_NetworkParameters = make_dataclass(
    "_NetworkParameters",
    [(f.name, f.type, field(default=f.default)) for f in fields(NetworkMatcher)
     if f.name in NETWORK_PARAMETERS],
    eq=False, repr=False, kw_only=True)
_NetworkParameters.__module__ = __name__
_NetworkParameters._parameter_constraints = {
    name: NetworkMatcher._parameter_constraints[name] for name in NETWORK_PARAMETERS}


def _shared_doc(names: set[str]) -> str:
    """The entries of :data:`SHARED_PARAMETERS_DOC` documenting only parameters in ``names``."""
    blocks: list[list[str]] = []
    for line in SHARED_PARAMETERS_DOC.splitlines():
        if line and not line[0].isspace():
            blocks.append([line])
        elif blocks:
            blocks[-1].append(line)
    keep = [b for b in blocks
            if {n.strip() for n in b[0].split(" : ")[0].split(",")} <= names]
    return "\n".join("    " + line if line else line for b in keep for line in b)


def _denoise_task(denoiser: "PairDenoiser", shape_s: Shape, shape_t: Shape, p2p_st: np.ndarray,
                  pair: Pair, p2p_ts: Optional[np.ndarray] = None
                  ) -> tuple[np.ndarray, dict, list]:
    """One pair, in a joblib worker: the map, its trace and the warnings raised.

    Warnings are recorded (to be raised again by the caller: a worker process's warnings
    would be lost) only in a main thread: ``catch_warnings`` is not thread-safe, and a
    thread of the threading backend warns in the caller's process anyway.
    """
    if threading.current_thread() is not threading.main_thread():
        return (*denoiser._denoise_one(shape_s, shape_t, p2p_st, pair, p2p_ts), [])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        p2p, trace = denoiser._denoise_one(shape_s, shape_t, p2p_st, pair, p2p_ts)
    return p2p, trace, [(w.category, str(w.message)) for w in caught]


class _DenoiseCompute(RefineCompute):
    """``compute`` of the lazy :class:`PairMaps` of :meth:`PairDenoiser.match`: like
    :class:`RefineCompute`, and tells the refiner which pair it is (its seed)."""

    def __call__(self, s: int, t: int) -> np.ndarray:
        return self.refiner.refine(self.shapes[s], self.shapes[t], self.maps[(s, t)],
                                   pair=(s, t), p2p_ts=_map_back(self.maps, (s, t)))


def _map_back(maps: Any, pair: Pair) -> Optional[np.ndarray]:
    """The input map of the reverse pair, where the input has one."""
    return maps[pair[::-1]] if pair[::-1] in maps else None


@dataclass(eq=False, repr=False, kw_only=True)
class PairDenoiser(_NetworkParameters, BaseMapRefiner):
    """Denoise maps pair by pair with a fresh network each (test-time NCP, Sec. 4.2).

    A map refiner: :meth:`fit` validates (and keeps) the input maps, the training happens
    in :meth:`match` / :meth:`transform` / :meth:`denoise`, on the pairs asked for.

    Parameters
    ----------
    loss : {"nce", "lie", "fmap"}, default="nce"
        What the network is trained on (see :class:`NCPRefiner`); the supplement uses NCE.
    patience : int, default=100
        Steps without a lower cycle loss before a pair stops (the paper's 100).
    n_samples : int, default=1000
        Source vertices sampled per step by the loss, and the (fixed) rows on which the
        cycle loss is evaluated.
    tau : float, default=0.07
        PointInfoNCE temperature.
    n_iter : int, default=1000
        Most training steps per pair.
    n_jobs : int, optional
        Pairs denoised in parallel (joblib; ``None`` follows the caller's
        ``joblib.parallel_config``). Several pairs asked at once with more than one job
        are computed eagerly (:meth:`denoise`); otherwise maps are computed when read.
    track_error : bool, default=False
        When both shapes carry ground truth, record the geodesic error (x100) of the
        current map every ``track_every`` steps in ``traces_`` (for experiments: it costs
        a full-resolution forward pass and never decides anything).
    track_every : int, default=10

    Other Parameters
    ----------------
    {network_parameters}

    Attributes
    ----------
    maps_ : dict or None
        The validated input maps given to :meth:`fit` (None with a MatchedShapes).
    n_shapes_fit_ : int
    seed_ : int
        Drawn from ``random_state`` by :meth:`fit`; pair ``(s, t)`` is seeded from
        ``(seed_, s, t)``.
    traces_ : dict
        ``pair -> {"loss", "cycle_loss", "best_iteration", "input_cycle_loss", "n_iter",
        "kept_input", "diverged", "seconds"}`` (and ``"error"``: ``[(step, error x100)]``
        with ``track_error``), for every pair denoised so far.

    Notes
    -----
    The cycle loss ``L_cycle = ||X_s - Pi_st Pi_ts X_s||^2`` (mean over sampled rows of
    ``s``, on the training resolution) uses *hard* nearest-neighbour maps, as the paper's
    "binary matrices": they are the maps returned, the criterion needs no gradient, and it
    never builds an ``n_s x n_t`` matrix. A pair whose cycle loss never gets below its
    input maps' (``p2p_st`` then the input map ``p2p_ts`` back when the input has one, as a
    stage-1 ``MatchedShapes`` does; else ``p2p_st`` inverted on its image) stops after
    ``patience`` steps and keeps its input map, with a warning naming it.

    Training stage 2 on a test collection's own maps, without labels (the "first
    configuration" of Sec. 4.1), is :class:`NCPRefiner` fitted on those maps; this
    estimator is the per-pair alternative, for when there is no collection.

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> shapes = make_creatures(2, 300, random_state=0)
    >>> noisy = {(0, 1): np.zeros(300, int)}          # everything sent to vertex 0
    >>> den = PairDenoiser(n_iter=3, patience=2, width=8, n_blocks=1, k=20, random_state=0)
    >>> den.fit(shapes, noisy).match(shapes)[(0, 1)].shape
    (300,)
    >>> den.traces_[(0, 1)]["n_iter"] <= 3
    True
    """

    loss: str = "nce"
    patience: int = 100
    n_samples: int = 1000
    tau: float = 0.07
    track_error: bool = False
    track_every: int = 10

    _parameter_constraints: ClassVar[dict] = {
        **_NetworkParameters._parameter_constraints,
        "loss": [StrOptions({"lie", "nce", "fmap"})],
        "patience": [Interval(Integral, 1, None, closed="left")],
        "n_samples": [Interval(Integral, 1, None, closed="left")],
        "tau": [Interval(Real, 0, None, closed="neither")],
        "track_error": ["boolean"],
        "track_every": [Interval(Integral, 1, None, closed="left")],
    }

    # ---------------------------------------------------------------- helpers
    def _network_spec(self) -> NCPRefiner:
        """A stage-2 estimator with these network parameters: it builds the network, the
        tensors, the training resolution and the supervision (no copy of that code here)."""
        return NCPRefiner(**{p: getattr(self, p) for p in NETWORK_PARAMETERS if p != "n_jobs"},
                          loss=self.loss, n_samples=self.n_samples, tau=self.tau,
                          augment=False, map_method="nn")

    def _check_consistency(self) -> None:
        self._network_spec()._check_consistency()

    def _pair_seed(self, pair: Pair) -> int:
        return int(np.random.SeedSequence([self.seed_, *pair]).generate_state(1)[0] >> 1)

    # ---------------------------------------------------------------- fit
    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, shapes: Sequence[Shape], maps: Any = None) -> "PairDenoiser":
        """Validate the parameters, the shapes and the maps to denoise (nothing is trained).

        Parameters
        ----------
        shapes : sequence of Shape, or MatchedShapes
            The collection (a MatchedShapes brings its maps, which are read later, lazily).
        maps : mapping or iterable, optional
            ``{(s, t): p2p_st}`` or ``(s, t, p2p_st)`` triples, as :class:`NCPRefiner`
            takes them; kept as ``maps_`` for :meth:`match` on the same shapes.
        """
        self._check_consistency()
        shape_list = check_shapes(shapes, min_shapes=2)
        self.maps_ = None if maps is None else check_maps(maps, shapes)
        self.n_shapes_fit_ = len(shape_list)
        self.seed_ = int(check_random_state(self.random_state).randint(0, 2**31 - 1))
        self.traces_: dict = {}
        return self

    # ---------------------------------------------------------------- one pair
    def _denoise_one(self, shape_s: Shape, shape_t: Shape, p2p_st: Any, pair: Pair,
                     p2p_ts: Any = None) -> tuple[np.ndarray, dict]:
        """Denoise one map (no state changes: it runs in joblib workers); ``p2p_ts``, the
        input map back if any, only sets the cycle loss to beat."""
        import torch

        from ..nn import denoise_map_network, torch_threads

        p2p_st = check_p2p(p2p_st, shape_s.n_vertices, shape_t.n_vertices,
                           name=f"input map {pair}")
        seed = self._pair_seed(pair)
        rng = np.random.RandomState(seed)
        spec = self._network_spec()
        shapes_u = unit_area([shape_s, shape_t])
        train = spec._prepare_training(shapes_u, rng)
        back = {} if p2p_ts is None else {(1, 0): check_p2p(
            p2p_ts, shape_t.n_vertices, shape_s.n_vertices, name=f"input map {pair[::-1]}")}
        (_, _, sup, _), *rest = NCPRefiner._supervision(train, {(0, 1): p2p_st, **back})
        C_ts = (spec._supervision_fmaps(train, [(0, 1, sup, None)])[0] if self.loss == "fmap"
                else None)
        net = spec._make_network(seed)
        x_s, x_t = (spec._input(ts.tensors) for ts in train)
        full = None

        def full_map() -> np.ndarray:
            nonlocal full
            if full is None:  # full-resolution tensors (the training ones if not simplified)
                full = [ts.tensors if ts.to_original is None else spec._tensors([s])[0]
                        for ts, s in zip(train, shapes_u)]
            with torch.no_grad():
                F_s, F_t = (net(spec._input(t), t).cpu().numpy() for t in full)
            for F, shape in ((F_s, shape_s), (F_t, shape_t)):
                warn_if_degenerate(F, shape, type(self).__name__)
            return features_to_p2p(F_t, F_s)

        track = None
        if self.track_error and shape_s.correspondence is not None and \
                shape_t.correspondence is not None:
            solver = GeodesicSolver(shapes_u[1])

            def track(_net) -> float:
                return mean_geodesic_error(full_map(), shapes_u[0], shapes_u[1],
                                           solver=solver)

        res = denoise_map_network(
            net, train[0].tensors, train[1].tensors, x_s, x_t, sup,
            p2p_ts=rest[0][2] if rest else None, loss=self.loss,
            n_iter=self.n_iter, lr=self.lr, patience=self.patience, n_samples=self.n_samples,
            tau=self.tau, seed=seed, C_ts=C_ts, n_fmap=self.n_fmap, lam=self.lam,
            mask=self.mask, clip_grad=self.clip_grad, n_threads=self.n_threads, track=track,
            track_every=self.track_every, verbose=bool(self.verbose),
            desc=f"PairDenoiser {pair}")
        kept_input = res.best_step is None
        if kept_input:
            out = p2p_st
        else:
            with torch_threads(self.n_threads):
                out = full_map()
        trace = {"loss": res.losses, "cycle_loss": res.cycle_losses,
                 "best_iteration": res.best_step, "input_cycle_loss": res.baseline,
                 "n_iter": len(res.losses), "kept_input": kept_input,
                 "diverged": res.diverged_at is not None, "seconds": res.seconds}
        if track is not None:
            trace["error"] = res.errors
        return out, trace

    def _record(self, pair: Pair, trace: dict, caught: Sequence = ()) -> None:
        """Keep a pair's trace; say (in this process) what its training said."""
        for category, message in caught:
            warnings.warn(message, category, stacklevel=3)
        self.traces_[pair] = trace
        if trace["kept_input"]:
            warnings.warn(f"PairDenoiser: pair {pair}: the cycle loss never got below the "
                          f"input map's ({trace['input_cycle_loss']:.4g}) in "
                          f"{trace['n_iter']} steps (patience={self.patience}); kept the "
                          "input map", RuntimeWarning, stacklevel=3)

    def refine(self, shape_s: Shape, shape_t: Shape, p2p_st: Any, *,
               pair: Pair = (0, 1), p2p_ts: Any = None) -> np.ndarray:
        """Denoise one map ``p2p_st`` (length ``n_s``); ``pair`` names it (its seed and its
        key in ``traces_``); ``p2p_ts``, the input map back if any, sets the cycle loss to
        beat."""
        check_is_fitted(self, "seed_")
        p2p, trace, caught = _denoise_task(self, shape_s, shape_t, p2p_st, pair, p2p_ts)
        self._record(pair, trace, caught)
        return p2p

    # ---------------------------------------------------------------- many pairs
    def _resolve(self, shapes: Any, pairs: Optional[Any], maps: Any
                 ) -> tuple[list[Shape], list[Pair], Any]:
        """The shapes, the pairs asked for (validated) and the maps they come from."""
        check_is_fitted(self, "seed_")
        shape_list = check_shapes(shapes, min_shapes=2)
        if maps is not None:
            src = maps
        elif isinstance(shapes, MatchedShapes) or self.maps_ is None:
            src = self._input_maps(shapes, None)
        else:
            if len(shape_list) != self.n_shapes_fit_:
                raise ValueError(f"the maps given to fit join {self.n_shapes_fit_} shapes, "
                                 f"but {len(shape_list)} were given: pass maps=...")
            src = self.maps_
        pairs = list(src) if pairs is None else check_pairs(pairs, len(shape_list))
        for s, t in pairs:
            if s == t:
                raise ValueError(f"pair {(s, t)} maps shape {s} ({shape_list[s].name!r}) to "
                                 "itself: there is nothing to denoise")
            if (s, t) not in src:
                raise KeyError(f"no input map for pair {(s, t)}")
        checked = pairs if not isinstance(src, PairMaps) else pairs[:1]  # lazy: read later
        for s, t in checked:
            check_p2p(src[(s, t)], shape_list[s].n_vertices, shape_list[t].n_vertices,
                      name=f"input map {(s, t)} ({shape_list[s].name!r} -> "
                           f"{shape_list[t].name!r})")
        return shape_list, pairs, src

    def denoise(self, shapes: Sequence[Shape], maps: Any = None,
                pairs: Optional[Any] = None) -> dict[Pair, np.ndarray]:
        """Denoise the maps of ``pairs`` now, in parallel (``n_jobs``, joblib).

        Parameters
        ----------
        shapes : MatchedShapes or sequence of Shape
        maps : mapping {(s, t): p2p_st}, optional
            Default: ``shapes.maps`` for a MatchedShapes, else the maps given to :meth:`fit`.
        pairs : iterable of (s, t), optional
            Default: every pair of the input maps.

        Returns
        -------
        dict
            ``{(s, t): p2p_st}`` denoised; their traces are in ``traces_``.
        """
        shape_list, pairs, src = self._resolve(shapes, pairs, maps)
        worker = copy.copy(self)  # what a worker needs: parameters and seed, not all maps
        worker.maps_, worker.traces_ = None, {}
        results = Parallel(n_jobs=self.n_jobs)(
            delayed(_denoise_task)(worker, shape_list[s], shape_list[t], src[(s, t)], (s, t),
                                   _map_back(src, (s, t)))
            for s, t in pairs)
        out = {}
        for pair, (p2p, trace, caught) in zip(pairs, results):
            self._record(pair, trace, caught)
            out[pair] = p2p
        return out

    def match(self, shapes: Sequence[Shape], pairs: Optional[Any] = None, *,
              maps: Any = None) -> PairMaps:
        """Denoised maps.

        With one pair, or one job, maps are denoised when read (a lazy
        :class:`~ncpkit.maps.PairMaps`); several pairs with more than one job (``n_jobs``
        or the caller's ``joblib.parallel_config``) are denoised at once, in parallel, by
        :meth:`denoise`. The maps are the same either way.

        Parameters
        ----------
        shapes : MatchedShapes or sequence of Shape
        pairs : iterable of (s, t), optional
            Default: every pair of the input maps.
        maps : mapping {(s, t): p2p_st}, optional
            Default: ``shapes.maps`` for a MatchedShapes, else the maps given to :meth:`fit`.
        """
        shape_list, pairs, src = self._resolve(shapes, pairs, maps)
        if len(pairs) > 1 and effective_n_jobs(self.n_jobs) > 1:
            return PairMaps.from_dict(shape_list, self.denoise(shape_list, src, pairs))
        return PairMaps(shape_list, pairs, compute=_DenoiseCompute(self, shape_list, src),
                        max_cached=MAX_CACHED_MAPS)


PairDenoiser.__doc__ = PairDenoiser.__doc__.replace(
    "    {network_parameters}", _shared_doc(set(NETWORK_PARAMETERS) - {"n_iter", "n_jobs"}))
