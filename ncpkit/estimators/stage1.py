"""Stage 1 of NCP-UN: an unsupervised deep functional-map matcher.

A siamese DiffusionNet gives per-vertex features ``F``; their spectral projections give a
functional map per pair through the regularised least-squares solve (supplement eq.
``fmap_energy``), and the network is trained without labels by asking those maps to be
bijective and orthogonal (Roufosse et al. 2019, Sharma & Ovsjanikov 2020, Sharp et al.
2022). Maps are read off the fmap (supplement eq. ``p2p_fmap``). On point clouds the
supplement trains PointMLP with ``lambda = 0``, the bijectivity loss and a spectral chamfer
loss (``backbone="pointmlp", lam=0, w_orth=0, w_chamfer=...``; see the class docstring).
"""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Real
from typing import Any, ClassVar, Optional, Sequence

from sklearn.base import _fit_context
from sklearn.utils import check_random_state
from sklearn.utils._param_validation import Interval

from ..shape import Shape
from ..validation import check_shapes
from ._base import unit_area
from ._network import NetworkMatcher

__all__ = ["UnsupervisedFMapMatcher"]

_non_negative = [Interval(Real, 0, None, closed="left")]


@dataclass(eq=False, repr=False, kw_only=True)
class UnsupervisedFMapMatcher(NetworkMatcher):
    """Unsupervised deep functional maps (stage 1): a network + bijectivity/orthogonality.

    Point clouds (NCP supplement, "Implementation details", KeypointNet): PointMLP on xyz,
    the fmap solved with ``lambda = 0``, the bijectivity loss plus the spectral chamfer
    loss, then stage 2 a fresh PointMLP trained with LIE and maps by nearest neighbours::

        stage1 = UnsupervisedFMapMatcher(backbone="pointmlp", lam=0, w_bij=1, w_orth=0,
                                         w_lap=0, w_chamfer=1)
        stage2 = NCPRefiner(backbone="pointmlp", loss="lie")

    (``make_ncp_pipeline(backbone="pointmlp", lam=0, stage1={"w_orth": 0, "w_chamfer":
    1})`` builds both.) The supplement gives no weight for the chamfer term; ``1`` puts
    it at the scale of the bijectivity loss on unit-area shapes. The shapes may be point
    clouds (``faces=None``: their operators come from the point-cloud Laplacian) or meshes.

    Parameters
    ----------
    w_bij, w_orth, w_lap : float, default=(1.0, 1.0, 0.0)
        Weights of the bijectivity ``||C_12 C_21 - I||^2``, orthogonality
        ``||C^T C - I||^2`` and Laplacian-commutativity losses.
    w_couple : float, default=0.0
        Weight of the coupling loss ``||C_st - Phi_t^+ S_ts Phi_s||^2`` between each fmap
        and the soft point map of the features (ULRSSM, Cao et al. 2023; see
        :func:`ncpkit.nn.coupling_loss`). ``0`` trains with the paper's losses only.
    tau : float, default=0.07
        Temperature of that soft map.
    w_chamfer : float, default=0.0
        Weight of the spectral chamfer loss of the supplement's point-cloud stage 1
        (:func:`ncpkit.nn.spectral_chamfer_loss`, both directions): the chamfer distance
        between each shape's coordinates projected on its basis, ``Phi_s Phi_s^+ X_s``,
        and the same coordinates sent through the other shape's spectrum and back,
        ``Phi_s C_ts C_st Phi_s^+ X_s`` (a mean over points, where the supplement sums).
        ``0``: the mesh configuration, unchanged.
    map_method : {"fmap", "nn"}, default="fmap"
        How maps are read off the features: the fmap pipeline (stage 1's own), or nearest
        neighbours in feature space. With ``n_iter=0`` the network is untrained: the
        "neural bias" experiment of the paper (Fig. 2, left).
    clip_grad : float or None, default=1.0
        Clip the gradient's norm to this value before each step. The fmap solve is
        ill-conditioned for untrained features and its first gradients are huge: on
        FAUST_r (300 steps, ``benchmarks/stage1_probe.py``) clipping took the error from
        6.37 (untrained) to 3.66, where unclipped training made it 10.69. On the generated
        demo it changes little (stage 1 2.09 against 1.98, stage 2 1.72 against 1.79).

    Other Parameters
    ----------------
    {shared_parameters}

    Attributes
    ----------
    network_ : torch.nn.Module
    n_iter_ : int
        Steps actually run.
    loss_curve_ : list of float
    fit_time_ : float
        Seconds spent training.
    diverged_ : bool
        Whether training stopped at a non-finite loss (a ``TrainingDivergedWarning`` said
        so; the weights are the last finite ones).
    {heading_attributes}

    Examples
    --------
    >>> from ncpkit.datasets import make_creatures
    >>> shapes = make_creatures(3, 300, random_state=0)
    >>> m = UnsupervisedFMapMatcher(n_iter=2, width=16, n_blocks=1, k=20, n_fmap=10,
    ...                             random_state=0).fit(shapes)
    >>> m.predict(shapes)[0].shape                   # features
    (300, 128)
    >>> maps = m.match(shapes, pairs=[(0, 1)])       # maps
    >>> maps[(0, 1)].shape == (shapes[0].n_vertices,)
    True
    """

    w_bij: float = 1.0
    w_orth: float = 1.0
    w_lap: float = 0.0
    w_couple: float = 0.0
    tau: float = 0.07
    w_chamfer: float = 0.0
    map_method: str = "fmap"
    clip_grad: Optional[float] = 1.0

    _parameter_constraints: ClassVar[dict] = {
        **NetworkMatcher._parameter_constraints,
        "w_bij": _non_negative,
        "w_orth": _non_negative,
        "w_lap": _non_negative,
        "w_couple": _non_negative,
        "tau": [Interval(Real, 0, None, closed="neither")],
        "w_chamfer": _non_negative,
    }

    def _uses_fmap(self) -> bool:
        return True  # trained through the fmap solve

    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, shapes: Sequence[Shape], y: Any = None) -> "UnsupervisedFMapMatcher":
        """Train the network on a collection, without labels.

        Parameters
        ----------
        shapes : sequence of Shape
            At least two meshes or point clouds (not unit-area ones are normalised
            internally).
        y : ignored
            Unsupervised: ground truth on the shapes is never read.
        """
        from ..nn import torch_generator, unsupervised_fmap_loss

        self._check_consistency()
        shapes = unit_area(check_shapes(shapes, min_shapes=2))
        rng = check_random_state(self.random_state)
        seed = int(rng.randint(0, 2**31 - 1))
        gen = torch_generator(seed)
        train = self._prepare_training(shapes, rng)
        if not (self.warm_start and hasattr(self, "network_")):
            self.network_ = self._make_network(seed)
        n = len(train)

        def step(_: int):
            s, t = rng.choice(n, size=2, replace=False)
            ts, tt = train[s].tensors, train[t].tensors
            F_s = self._features(ts, True, gen)
            F_t = self._features(tt, True, gen)
            return unsupervised_fmap_loss(F_s, F_t, ts, tt, n_fmap=self.n_fmap, lam=self.lam,
                                          mask=self.mask, w_bij=self.w_bij,
                                          w_orth=self.w_orth, w_lap=self.w_lap,
                                          w_couple=self.w_couple, tau=self.tau,
                                          w_chamfer=self.w_chamfer)

        self._train(step, "stage 1")
        self._fit_headings(train, shapes, seed)
        return self
