"""The shared layer of the matchers that train a feature network (stage 1 and stage 2).

:class:`NetworkMatcher` declares, once, the parameters both stages have (network, training,
augmentation, how maps are read off the features, runtime) and their constraints; each
stage is a dataclass subclass that adds its own. Dataclasses give the explicit keyword-only
``__init__`` that scikit-learn's ``get_params`` / ``clone`` read, without copying twenty
parameters between classes. Everything torch is in :mod:`ncpkit.nn`; this module imports it
lazily, so that ``import ncpkit.estimators`` stays light.

Training speed on a CPU comes from choices measured in ``benchmarks/training_speed.py``:
operators are computed once per shape (and cached on disk), networks are trained on
simplified copies of the shapes (``train_vertices``) and applied to the full-resolution
ones (DiffusionNet is discretisation-agnostic), losses look at sampled vertices.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from numbers import Integral, Real
from typing import Any, Callable, ClassVar, Optional, Sequence, Union

import numpy as np
from sklearn.utils._param_validation import Interval, StrOptions
from sklearn.utils.validation import check_is_fitted

from ..fmaps import features_to_p2p, fmap_to_p2p, solve_fmap, zoomout_refine
from ..geometry import compute_operators, precompute_operators, simplify
from ..geometry.alignment import axis_rotation, rotate_about_axis
from ..shape import Shape
from ..validation import check_shapes
from ._base import BaseMatcher, unit_area, warn_if_degenerate, zoomout_schedule
from .align import pick_references
from .headings import half_turn_angles, half_turn_scores, heading_separation

__all__ = ["NetworkMatcher", "TrainShape", "SHARED_PARAMETERS_DOC", "HEADING_REFERENCES"]

#: Reference shapes of the heading check (``heading_check=True``).
HEADING_REFERENCES = 8

_positive_int = [Interval(Integral, 1, None, closed="left")]
_optional_positive_int = [Interval(Integral, 1, None, closed="left"), None]

#: numpydoc text of the shared parameters; each subclass's docstring shows it in place of
#: ``{shared_parameters}``.
SHARED_PARAMETERS_DOC = """\
backbone : {"diffusionnet", "pointmlp", "dgcnn", "pointnet2", "residual_mlp"}, \
default="diffusionnet"
    The feature network (:func:`ncpkit.nn.build_network`): DiffusionNet, the NCP
    supplement's network for meshes, or a point-cloud backbone (PointMLP, the
    supplement's network for point clouds; DGCNN, PointNet++ and the per-point residual
    MLP of its backbone ablation), which reads only the positions and so runs on meshes
    (ignoring the faces) and on point clouds alike. DiffusionNet runs on clouds too,
    through their point-cloud Laplacian.
backbone_params : dict, optional
    More keyword arguments of the backbone's class, e.g.
    :data:`ncpkit.nn.POINTMLP_AUTHORS_CONFIG` for the authors' PointMLP (the default
    PointMLP is slimmer: see :class:`ncpkit.nn.PointMLP`).
k : int, default=128
    Eigenpairs of the operators (DiffusionNet's diffusion, and the functional maps).
width, n_blocks, out_channels : int, default=(128, 4, 128)
    DiffusionNet size (NCP supplement defaults); ``width`` and ``n_blocks`` size the
    residual MLP too (Litany et al. use 7 blocks), the other point backbones have their
    own sizes (``backbone_params``). ``out_channels`` is every backbone's output size.
dropout : float, default=0.0
    Dropout probability inside DiffusionNet's MLPs, or in a point backbone's head (the
    reference implementations use 0.5; ``0`` turns it off, as the NCP supplement's
    configuration does not mention it).
input_features : {"xyz", "hks", "wks", "xyz+hks", "xyz+wks"}, default="xyz"
    What the network reads at each vertex: positions (the NCP paper's input), a spectral
    descriptor (intrinsic: the same in every pose, blind to left and right), or both side
    by side (``3 + n_input_descr`` channels; augmentation and heading turns move the
    positions only).
n_input_descr : int, default=16
    HKS times / WKS energies of a descriptor input.
n_iter : int, default=1000
    Training steps (one random pair per step).
max_time : float, optional
    Stop training after this many seconds.
lr : float, default=1e-3
    Adam learning rate.
lr_schedule : {"constant", "cosine"}, default="constant"
    ``"cosine"``: decay the learning rate from ``lr`` to 0 along half a cosine over the
    ``n_iter`` steps (:func:`ncpkit.nn.fit_network`); a run stopped by ``max_time`` ends
    before the decay does, so budget such runs in steps.
clip_grad : float or None, default=None
    Clip the gradient's norm to this value before each step (``None``: no clipping).
train_vertices : int, optional
    Train on simplified copies of the shapes with about this many vertices (fast on a
    CPU); features and maps are always computed on the full shapes.
augment : bool, default=True
    Data augmentation of xyz input during training (supplement): random scaling by a
    factor in ``[1 - scale_spread, 1 + scale_spread]`` and Gaussian jitter of standard
    deviation ``jitter``.
scale_spread : float, default=0.1
    Half-width of the random scaling range (the paper's [0.9, 1.1]).
jitter : float, default=0.01
    Standard deviation of the jitter (unit-area shapes).
rotate : {None, "up", "so3"}, default=None
    Random rotations during training: about ``up_axis``, or uniform on SO(3). The paper
    rotates its inputs; with xyz input on consistently aligned data, rotations make the
    network learn an invariance it does not need, and on a CPU budget of a few hundred
    steps they cost accuracy (on the generated default, stage 2 after 100 steps: 1.6
    without rotations, 8.1 with ``"up"``). Use them for data of mixed orientation.
max_angle : float, default=180
    With ``rotate="up"``: the largest angle (degrees) of the random rotation, uniform in
    ``[-max_angle, max_angle]``; 180 is the full turn (the paper's). A small range
    teaches a network reading xyz the residual headings an aligner leaves while it still
    learns which way shapes face, so ``heading_check`` works with it (below 90 degrees).
    Measured with 30 on FAUST_r -> SCAPE_a: stage 1 better (8.91 -> 7.61), stage 2 not
    (8.74 -> 9.31; ``doc/estimators.md``).
up_axis : {"x", "y", "z"}, default="y"
    The vertical axis for ``rotate="up"`` and ``heading_check`` ("y" for FAUST_r, "z"
    for :func:`~ncpkit.datasets.make_creatures`).
heading_check : bool or "fitted", default=False
    After training, check each shape's heading with the trained network
    (:mod:`ncpkit.estimators.headings`): a network reading xyz learns the heading of
    most of its collection, and a shape left facing backwards (``AxisAligner`` leaves
    SMAL_r's hippos head to tail) gives maps to the others with a larger round-trip
    error than its half turn about ``up_axis`` does. A shape, fitted or new, whose half
    turn has a median cycle error below 0.9 times its own against ``HEADING_REFERENCES``
    (8) training shapes is read turned: ``predict`` computes its features on the turned
    copy (maps are vertex indices, unchanged) and ``transform`` returns the turned
    copies, so that the next stage trains on them. New shapes are checked at the
    training resolution, and turned only into a reading at most as inconsistent as the
    worst fitted shape's (``heading_limit_``): on a shape unlike the training set both
    readings are poor, and the less poor is often the wrong one. ``"fitted"`` checks the
    fitted shapes only and reads new shapes as they come: for new shapes an aligner has
    already aligned among themselves (``AxisAligner`` fitted on them), which a network
    that barely tells its shapes' headings apart (``heading_separation_`` near 1) can
    only turn wrongly (FAUST_r -> SCAPE_a, ``doc/estimators.md``). Needs an input
    with positions (``"xyz"``, ``"xyz+hks"``, ``"xyz+wks"``) and ``rotate=None`` (or
    ``rotate="up"`` with ``max_angle`` below 90).
warm_start : bool, default=False
    Continue training the fitted network on a new ``fit`` (a fresh optimiser each time)
    instead of starting from a new one.
n_fmap : int, default=30
    Size of the functional maps (where an fmap is solved).
lam : float, default=1e-3
    Weight of the Laplacian-commutativity regulariser in the fmap solve; ``0`` disables it.
mask : {"squared_difference", "resolvent"}, default="squared_difference"
    Which regulariser mask: the squared eigenvalue-difference mask of GeomFMaps and of
    the NCP paper (with ``lam=1e-3`` on unit-area shapes, the paper's setting), or the
    resolvent mask of DPFM/ULRSSM (their ``lam`` scales differ: the resolvent needs about
    ``lam=100``, and at ``1e-3`` is no regulariser; see :func:`ncpkit.fmaps.laplacian_mask`
    and ``doc/functional_maps.md``). The paper's is the default since issue 11: it wins on
    every real benchmark measured (FAUST_r validation, SMAL_r), not on the generated demo.
zoomout : int or sequence of int, optional
    Refine every predicted map with ZoomOut up to this spectral size (more than ``k``
    computes that many eigenpairs for the refinement alone); a sequence is the size of
    every projection in order (:func:`ncpkit.fmaps.zoomout`'s ``sizes``; then
    ``zoomout_init`` and ``zoomout_final_iter`` are unused; :func:`~ncpkit.estimators.
    projection_params` builds one). On
    FAUST_r's stage-2 maps (2.10), 60 is a fixed point (2.10), ``k`` (128) gives 1.80 and,
    dense (``zoomout_subsample=None``), 1.74; on SMAL_r (non-isometric) ZoomOut makes
    the maps worse (``doc/functional_maps.md``).
zoomout_init : int, default=20
    Spectral size ZoomOut starts from.
zoomout_subsample : int or None, default=2000
    ZoomOut iterates on this many farthest-point samples per shape, then converts once
    densely (dense ZoomOut costs about 20 s a pair at 5k vertices here); ``None``: dense.
zoomout_sampling : {"both", "source"}, default="both"
    How the subsampled ZoomOut iterates (:func:`ncpkit.fmaps.zoomout`'s ``sampling``):
    ``"source"`` samples the source shape only, searches every vertex of the target and
    weights the fit by the samples' areas, close to dense ZoomOut at a fraction of its
    cost (10 FAUST_r stage-2 maps, ZoomOut 128: 1.74 ``"both"``, 1.56 ``"source"`` at
    1000 samples, 1.57 dense).
zoomout_final_iter : int, default=0
    More ZoomOut iterations at ``zoomout`` once there (:func:`ncpkit.fmaps.zoomout`'s
    ``n_final_iter``); with ``zoomout_init == zoomout`` the map is projected
    ``zoomout_final_iter + 1`` times on that basis (iterated projections).
zoomout_bijective : bool, default=False
    Refine both directions of each pair together (:func:`ncpkit.fmaps.zoomout`'s
    ``bijective``; about twice the cost; not with ``zoomout_sampling="source"``).
device : str, default="cpu"
random_state : int, RandomState or None, default=None
verbose : bool, default=False
    Progress bars.
n_jobs : int, optional
    Parallel operator precomputation.
n_threads : int, optional
    Torch intra-op threads while training and predicting (restored afterwards); ``None``
    leaves torch's setting. On a shared machine, 1 thread per process avoids the
    oversubscription that made steps 15x slower here
    (``benchmarks/results/training_speed.json``)."""


#: numpydoc text of the heading check's fitted attributes, shown in place of
#: ``{heading_attributes}`` in each subclass's docstring.
HEADING_ATTRIBUTES_DOC = """\
heading_angles_ : ndarray of shape (n_shapes,) or None
    With ``heading_check=True``: the turn (0 or pi about ``up_axis``) each fitted
    shape is read with; ``None`` otherwise.
heading_scores_ : ndarray of shape (n_shapes, 2)
    The check's median cycle errors (x100) as read and turned.
heading_limit_ : float
    The largest median cycle error among the fitted shapes' chosen readings: a new shape
    is turned only when its turned reading is at most this (as consistent as a training
    shape's), since on a shape unlike the training set both readings can be poor.
heading_separation_ : float
    Median over the fitted shapes of the reading not chosen's cycle error over the
    chosen one's (:func:`~ncpkit.estimators.headings.heading_separation`): how decisive
    the check is (about 1.1-1.3 for networks trained on humans, 3 on animals).
heading_references_ : list of Shape
    The training-resolution shapes (in their heading) new shapes are checked against.
heading_by_content_ : dict
    Content hash of each fitted shape -> its angle."""


@dataclass
class TrainShape:
    """One shape as the training loop sees it (possibly simplified)."""

    shape: Shape                      # training-resolution shape
    tensors: Any                      # ncpkit.nn.ShapeTensors
    to_original: Optional[np.ndarray]  # train vertex -> original vertex (None: identity)
    from_original: Optional[np.ndarray]  # original vertex -> train vertex


@dataclass(eq=False, repr=False, kw_only=True)
class NetworkMatcher(BaseMatcher):
    """Base of the network matchers: the shared parameters, network, features, state.

    Shapes that are not unit-area and centred (scans in millimetres, say) are normalised
    internally (:func:`~ncpkit.estimators.unit_area`); maps are vertex indices, so they
    need no mapping back.

    Parameters
    ----------
    {shared_parameters}
    """

    backbone: str = "diffusionnet"
    backbone_params: Optional[dict] = None
    k: int = 128
    width: int = 128
    n_blocks: int = 4
    out_channels: int = 128
    dropout: float = 0.0
    input_features: str = "xyz"
    n_input_descr: int = 16
    n_iter: int = 1000
    max_time: Optional[float] = None
    lr: float = 1e-3
    lr_schedule: str = "constant"
    clip_grad: Optional[float] = None
    train_vertices: Optional[int] = None
    augment: bool = True
    scale_spread: float = 0.1
    jitter: float = 0.01
    rotate: Optional[str] = None
    max_angle: float = 180.0
    up_axis: str = "y"
    heading_check: bool | str = False
    warm_start: bool = False
    map_method: str = "nn"
    n_fmap: int = 30
    lam: float = 1e-3
    mask: str = "squared_difference"
    zoomout: Union[None, int, Sequence[int]] = None
    zoomout_init: int = 20
    zoomout_subsample: Optional[int] = 2000
    zoomout_sampling: str = "both"
    zoomout_final_iter: int = 0
    zoomout_bijective: bool = False
    device: str = "cpu"
    random_state: Any = None
    verbose: bool = False
    n_jobs: Optional[int] = None
    n_threads: Optional[int] = None

    _parameter_constraints: ClassVar[dict] = {
        "backbone": [StrOptions({"diffusionnet", "pointmlp", "dgcnn", "pointnet2",
                                 "residual_mlp"})],
        "backbone_params": [dict, None],
        "k": _positive_int,
        "width": _positive_int,
        "n_blocks": _positive_int,
        "out_channels": _positive_int,
        "dropout": [Interval(Real, 0, 1, closed="left")],
        "input_features": [StrOptions({"xyz", "hks", "wks", "xyz+hks", "xyz+wks"})],
        "n_input_descr": _positive_int,
        "n_iter": [Interval(Integral, 0, None, closed="left")],
        "max_time": [Interval(Real, 0, None, closed="neither"), None],
        "lr": [Interval(Real, 0, None, closed="neither")],
        "lr_schedule": [StrOptions({"constant", "cosine"})],
        "clip_grad": [Interval(Real, 0, None, closed="neither"), None],
        "train_vertices": [Interval(Integral, 4, None, closed="left"), None],
        "augment": ["boolean"],
        "scale_spread": [Interval(Real, 0, 1, closed="left")],
        "jitter": [Interval(Real, 0, None, closed="left")],
        "rotate": [StrOptions({"up", "so3"}), None],
        "max_angle": [Interval(Real, 0, 180, closed="right")],
        "up_axis": [StrOptions({"x", "y", "z"})],
        "heading_check": ["boolean", StrOptions({"fitted"})],
        "warm_start": ["boolean"],
        "map_method": [StrOptions({"nn", "fmap"})],
        "n_fmap": _positive_int,
        "lam": [Interval(Real, 0, None, closed="left")],
        "mask": [StrOptions({"resolvent", "squared_difference"})],
        "zoomout": [*_optional_positive_int, list, tuple],
        "zoomout_init": _positive_int,
        "zoomout_subsample": _optional_positive_int,
        "zoomout_sampling": [StrOptions({"both", "source"})],
        "zoomout_final_iter": [Interval(Integral, 0, None, closed="left")],
        "zoomout_bijective": ["boolean"],
        "device": [str],
        "random_state": ["random_state"],
        "verbose": ["verbose"],
        "n_jobs": [Integral, None],
        "n_threads": _optional_positive_int,
    }

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        indent = " " * 4
        for key, doc in (("{shared_parameters}", SHARED_PARAMETERS_DOC),
                         ("{heading_attributes}", HEADING_ATTRIBUTES_DOC)):
            if cls.__doc__ and key in cls.__doc__:
                text = "\n".join(indent + line if line else line for line in doc.splitlines())
                cls.__doc__ = cls.__doc__.replace(indent + key, text)

    @classmethod
    def shared_parameter_names(cls) -> list[str]:
        """Names of the parameters every network matcher has (declared here, once)."""
        return [f.name for f in fields(NetworkMatcher)]

    # ---------------------------------------------------------------- validation
    def _uses_fmap(self) -> bool:
        """Whether a functional map of size ``n_fmap`` is solved (training or maps)."""
        return self.map_method == "fmap"

    def _check_consistency(self) -> None:
        """Checks between parameters (each parameter alone is checked by scikit-learn)."""
        if self._uses_fmap() and self.n_fmap > self.k:
            raise ValueError(f"n_fmap={self.n_fmap} must be <= k={self.k} (the fmap needs "
                             "that many eigenpairs)")
        if self.max_angle < 180 and self.rotate != "up":
            raise ValueError(f"max_angle={self.max_angle} bounds the rotation about up_axis: "
                             f"it needs rotate='up' (got rotate={self.rotate!r})")
        learns_heading = self.rotate is None or (self.rotate == "up" and self.max_angle < 90)
        if self.heading_check and (not self._input_has_xyz() or not learns_heading):
            raise ValueError(
                f"heading_check={self.heading_check!r} compares a shape's xyz features with "
                "its half turn's: "
                f"it needs input_features with positions ('xyz', 'xyz+hks', 'xyz+wks') "
                "and rotate=None or rotate='up' with "
                f"max_angle < 90 (got input_features={self.input_features!r}, rotate="
                f"{self.rotate!r}, max_angle={self.max_angle}), whose networks do not learn "
                "a heading")
        if self.zoomout is not None:
            sizes, largest = zoomout_schedule(self.zoomout)  # a schedule is validated here
            if sizes is None and largest < self.zoomout_init:
                raise ValueError(f"zoomout={self.zoomout} must be >= zoomout_init="
                                 f"{self.zoomout_init}")
        if (self.zoomout_bijective and self.zoomout_sampling == "source"
                and self.zoomout_subsample is not None):
            raise ValueError("zoomout_bijective=True does not take zoomout_sampling='source'")

    # ---------------------------------------------------------------- building
    def _make_network(self, seed: Optional[int]):
        from ..nn import build_network, input_channels, resolve_device

        net = build_network(self.backbone,
                            input_channels(self.input_features, self.n_input_descr),
                            self.out_channels, width=self.width, n_blocks=self.n_blocks,
                            dropout=self.dropout, random_state=seed,
                            params=self.backbone_params)
        return net.to(resolve_device(self.device))

    def _input_has_xyz(self) -> bool:
        """Whether the network's input holds the positions (its first three columns)."""
        from ..nn import reads_xyz

        return reads_xyz(self.input_features)

    def _reads_positions(self) -> bool:
        """Whether the network groups points by their positions (a point backbone)."""
        return self.backbone != "diffusionnet"

    def _tensors(self, shapes: Sequence[Shape]) -> list:
        from ..nn import ShapeTensors, resolve_device

        for s in shapes:
            if s.n_vertices <= self.k:
                raise ValueError(f"shape {s.name!r} has {s.n_vertices} vertices: it needs more "
                                 f"than k={self.k} for its spectrum (lower k)")
        ops = precompute_operators(list(shapes), k=self.k,
                                   gradients=not self._reads_positions(),
                                   n_jobs=self.n_jobs, verbose=bool(self.verbose))
        dev = resolve_device(self.device)
        return [ShapeTensors.from_operators(o, s.vertices, device=dev)
                for s, o in zip(shapes, ops)]

    def _prepare_training(self, shapes: Sequence[Shape], rng: np.random.RandomState
                          ) -> list[TrainShape]:
        """Simplify (when ``train_vertices`` asks for it) and build the tensors."""
        train_shapes, to_orig, from_orig = [], [], []
        target = self.train_vertices
        for s in shapes:
            if target is not None and s.is_mesh and s.n_vertices > target:
                small, to_o, from_o = simplify(s, target, random_state=rng.randint(2**31 - 1),
                                               return_from_original=True)
                train_shapes.append(small)
                to_orig.append(to_o)
                from_orig.append(from_o)
            else:
                train_shapes.append(s)
                to_orig.append(None)
                from_orig.append(None)
        tensors = self._tensors(train_shapes)
        return [TrainShape(s, t, a, b) for s, t, a, b in zip(train_shapes, tensors, to_orig,
                                                              from_orig)]

    def _input(self, tensors, augment: bool = False, generator=None):
        """Network input of one shape (augmented during training)."""
        from ..nn import network_input

        aug = augment and self.augment
        return network_input(tensors, self.input_features, self.n_input_descr,
                             generator=generator, rotate=self.rotate if augment else None,
                             up_axis=self.up_axis, max_angle=np.radians(self.max_angle),
                             scale=(1 - self.scale_spread, 1 + self.scale_spread)
                             if aug else None,
                             jitter=self.jitter if aug else None)

    def _features(self, tensors, augment: bool = False, generator=None):
        """The network's features of one shape (a training step's, with ``augment``).

        A point backbone groups points by their positions: with augmented xyz input it
        reads the augmented positions too, so that its neighbourhoods and the input agree.
        """
        x = self._input(tensors, augment, generator)
        if augment and self._reads_positions() and self._input_has_xyz():
            tensors = tensors.with_xyz(x[:, :3])
        return self.network_(x, tensors)

    # ---------------------------------------------------------------- training
    def _train(self, step: Callable[[int], Any], desc: str,
               monitor: Optional[Callable[[int], float]] = None, monitor_every: int = 1) -> Any:
        """Run the shared training loop; sets ``loss_curve_``, ``n_iter_``, ``fit_time_``."""
        from ..nn import fit_network

        result = fit_network(self.network_, step, n_iter=self.n_iter, lr=self.lr,
                             monitor=monitor, monitor_every=monitor_every,
                             lr_schedule=self.lr_schedule, max_time=self.max_time,
                             clip_grad=self.clip_grad, n_threads=self.n_threads,
                             verbose=bool(self.verbose), desc=desc)
        self.loss_curve_ = result.losses
        self.n_iter_ = len(result.losses)
        self.fit_time_ = result.seconds
        self.diverged_ = result.diverged_at is not None
        return result

    # ---------------------------------------------------------------- headings
    def _both_headings(self, tensors: Sequence[Any]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per shape, the features as read and of its half turn about ``up_axis``."""
        return [tuple(f) for f in self._turned_features(tensors, (0.0, np.pi))]

    def _turned_features(self, tensors: Sequence[Any], angles: Sequence[float]
                         ) -> list[list[np.ndarray]]:
        """Per shape, the network's features of the shape turned by each of ``angles``
        (radians about ``up_axis``, about the area-weighted centroid)."""
        import torch

        from ..nn import torch_threads

        rotations = [torch.as_tensor(axis_rotation(a, self.up_axis)) for a in angles]
        out = []
        self.network_.eval()
        with torch.no_grad(), torch_threads(self.n_threads):
            for t in tensors:
                x = self._input(t)
                xyz, rest = x[:, :3], x[:, 3:]  # a descriptor beside the positions stays
                # about the area-weighted centroid, as _headed turns (and unit_area centres)
                c = (t.mass[:, None] * xyz).sum(0, keepdim=True) / t.mass.sum()
                feats = []
                for a, R in zip(angles, rotations):
                    if a == 0:
                        feats.append(self.network_(x, t).cpu().numpy())
                        continue
                    turned = (xyz - c) @ R.to(x).T + c
                    t_turned = t.with_xyz(turned) if self._reads_positions() else t
                    feats.append(self.network_(torch.cat([turned, rest], dim=1),
                                               t_turned).cpu().numpy())
                out.append(feats)
        return out

    def _reference_features(self) -> list[np.ndarray]:
        """The network's features of :attr:`heading_references_`, in their heading (new
        shapes are checked against these; their turned readings are not needed)."""
        return [f[0] for f in self._turned_features(self._tensors(self.heading_references_),
                                                    (0.0,))]

    def _fit_headings(self, train: Sequence[TrainShape], shapes: Sequence[Shape],
                      seed: int) -> None:
        """The heading check of the fitted shapes (``heading_check=True``): two rounds, the
        second against references drawn from the better-agreeing half of the first."""
        if not self.heading_check:
            self.heading_angles_ = None
            return
        rng = np.random.RandomState(seed)
        n = len(train)
        feats = self._both_headings([t.tensors for t in train])
        verts = [t.shape.vertices for t in train]
        refs = np.sort(rng.choice(n, min(HEADING_REFERENCES, n), replace=False))
        angles = np.zeros(n)
        for _ in range(2):
            ref_feats = [feats[r][int(angles[r] != 0)] for r in refs]
            skip = [[j for j, r in enumerate(refs) if r == i] for i in range(n)]
            scores = half_turn_scores(feats, verts, ref_feats, skip=skip, random_state=seed)
            angles = half_turn_angles(scores)
            chosen = scores[np.arange(n), (angles != 0).astype(int)]
            refs = pick_references(chosen, min(HEADING_REFERENCES, n), rng)
        # new shapes are turned only into a reading as consistent as these (headings())
        self.heading_limit_ = float(np.nanmax(chosen))
        # how decisive the check is (a diagnostic: how far apart the two readings are)
        self.heading_separation_ = heading_separation(scores, angles)
        self.heading_angles_ = angles
        self.heading_scores_ = scores
        self.heading_references_ = [rotate_about_axis(train[r].shape, angles[r], self.up_axis,
                                                      center="area")
                                    for r in refs]
        self.heading_by_content_ = {s.content_hash(): float(a) for s, a in zip(shapes, angles)}

    def headings(self, shapes: Sequence[Shape]) -> np.ndarray:
        """The turn (radians about ``up_axis``: 0 or pi) the network reads each shape with.

        Fitted shapes (by content) get the angle of the check in ``fit``; a new shape is
        checked against :attr:`heading_references_` (at the training resolution), or left
        as it is with ``heading_check="fitted"``. All 0 with ``heading_check=False``.
        """
        check_is_fitted(self, "network_")
        shapes = unit_area(check_shapes(shapes))
        if getattr(self, "heading_angles_", None) is None:
            return np.zeros(len(shapes))
        known = [self.heading_by_content_.get(s.content_hash()) for s in shapes]
        todo = [i for i, k in enumerate(known) if k is None]
        if todo and self.heading_check == "fitted":  # new shapes are read as they come
            known = [0.0 if k is None else k for k in known]
        elif todo:  # at the training resolution, prepared as fit prepares its shapes
            small = self._prepare_training([shapes[i] for i in todo], np.random.RandomState(0))
            feats = self._both_headings([t.tensors for t in small])
            angles = half_turn_angles(half_turn_scores(feats, [t.shape.vertices for t in small],
                                                       self._reference_features()),
                                      limit=getattr(self, "heading_limit_", None))
            for i, a in zip(todo, angles):
                known[i] = float(a)
        return np.array(known, dtype=float)

    def _headed(self, shapes: list[Shape]) -> list[Shape]:
        """The shapes as the network reads them: turned where the heading check says so."""
        if getattr(self, "heading_angles_", None) is None:
            return shapes
        return [rotate_about_axis(s, a, self.up_axis, center="area") if a else s
                for s, a in zip(shapes, self.headings(shapes))]

    def _shapes_and_features(self, shapes: list[Shape]) -> tuple[list[Shape], list]:
        headed = self._headed(shapes)
        return headed, self._network_features(headed)

    # ---------------------------------------------------------------- features
    def predict(self, shapes: Sequence[Shape]) -> list[np.ndarray]:
        """Per-vertex features of the fitted network, at each shape's full resolution
        (of its turned copy where the heading check turns it, ``heading_check``).

        Returns
        -------
        list of ndarray of shape (n_i, out_channels), float32
        """
        check_is_fitted(self, "network_")
        return self._shapes_and_features(check_shapes(shapes))[1]

    def _network_features(self, shapes: Sequence[Shape]) -> list[np.ndarray]:
        import torch

        from ..nn import torch_threads

        out = []
        self.network_.eval()
        with torch.no_grad(), torch_threads(self.n_threads):
            for s, t in zip(shapes, self._tensors(unit_area(shapes))):
                feat = self._features(t).cpu().numpy()
                warn_if_degenerate(feat, s, type(self).__name__)
                out.append(feat)
        return out

    def match_pair(self, shape_s: Shape, shape_t: Shape, feat_s: Optional[np.ndarray] = None,
                   feat_t: Optional[np.ndarray] = None) -> np.ndarray:
        """``p2p_st`` from the features: nearest neighbours or the fmap pipeline
        (``map_method``), then ZoomOut when ``zoomout`` is set."""
        feat_s, feat_t = self._pair_features(shape_s, shape_t, feat_s, feat_t)
        shape_s, shape_t = unit_area([shape_s, shape_t])
        if self.map_method == "nn":
            p2p_st = features_to_p2p(feat_t, feat_s)
        else:
            k = self.n_fmap
            ops_s = compute_operators(shape_s, k=self.k, gradients=False)
            ops_t = compute_operators(shape_t, k=self.k, gradients=False)
            A_t = ops_t.evecs_trans[:k] @ feat_t.astype(float)
            A_s = ops_s.evecs_trans[:k] @ feat_s.astype(float)
            C_ts = solve_fmap(A_t, A_s, ops_t.evals[:k], ops_s.evals[:k], lam_lap=self.lam,
                              mask=self.mask)
            p2p_st = fmap_to_p2p(C_ts, ops_t.evecs[:, :k], ops_s.evecs[:, :k])
        if self.zoomout is not None:
            sizes, k_final = zoomout_schedule(self.zoomout)
            p2p_st = zoomout_refine(shape_s, shape_t, p2p_st,
                                    k_init=min(self.zoomout_init, k_final),
                                    k_final=k_final, n_subsample=self.zoomout_subsample,
                                    k=max(self.k, k_final),
                                    sampling=self.zoomout_sampling,
                                    n_final_iter=self.zoomout_final_iter,
                                    bijective=self.zoomout_bijective,
                                    sizes=sizes)
        return p2p_st

    # ---------------------------------------------------------------- persistence
    def get_fitted_state(self) -> dict:
        """The network's weights and the small fitted attributes, as plain data.

        Returns
        -------
        dict
            ``{"weights": state_dict (CPU tensors), "attributes": {...}}``; the input of
            :meth:`set_fitted_state` and of :func:`ncpkit.io.save_model`.
        """
        check_is_fitted(self, "network_")
        attributes = {"n_iter_": int(self.n_iter_),
                      "loss_curve_": [float(x) for x in self.loss_curve_],
                      "fit_time_": float(self.fit_time_),
                      "diverged_": bool(self.diverged_)}
        attributes.update(self._extra_fitted_state())
        if getattr(self, "heading_angles_", None) is not None:
            attributes.update({
                "heading_angles_": [float(a) for a in self.heading_angles_],
                "heading_scores_": np.asarray(self.heading_scores_).tolist(),
                # None for a model saved before the limit existed (no limit: as then)
                "heading_limit_": (None if getattr(self, "heading_limit_", None) is None
                                   else float(self.heading_limit_)),
                "heading_separation_": (None if getattr(self, "heading_separation_", None)
                                        is None else float(self.heading_separation_)),
                "heading_by_content_": dict(self.heading_by_content_),
                "heading_references_": [{"name": r.name, "vertices": r.vertices.tolist(),
                                         "faces": None if r.faces is None else
                                         r.faces.tolist()}
                                        for r in self.heading_references_]})
        weights = {k: v.detach().cpu() for k, v in self.network_.state_dict().items()}
        return {"weights": weights, "attributes": attributes}

    def _extra_fitted_state(self) -> dict:
        """Fitted attributes of a subclass, for :meth:`get_fitted_state`."""
        return {}

    def set_fitted_state(self, state: dict) -> None:
        """Rebuild the network from the parameters and load ``state`` into it.

        Raises
        ------
        ValueError
            When the weights do not fit a network with these parameters.
        """
        net = self._make_network(seed=0)
        try:
            net.load_state_dict(state["weights"])
        except (RuntimeError, KeyError, TypeError) as exc:
            raise ValueError(f"weights do not fit a {type(self).__name__} with these "
                             f"parameters: {exc}") from None
        net.eval()
        self.network_ = net
        for name, value in state.get("attributes", {}).items():
            if name == "heading_references_":
                value = [Shape(np.asarray(r["vertices"], dtype=float),
                               None if r["faces"] is None else np.asarray(r["faces"]),
                               name=r["name"]) for r in value]
            elif name in ("heading_angles_", "heading_scores_"):
                value = np.asarray(value, dtype=float)
            setattr(self, name, value)

    def __getstate__(self) -> dict:
        # Pickle the weights as CPU tensors so a model trained on a GPU loads anywhere
        # (the network is rebuilt from the parameters on unpickling).
        state = dict(self.__dict__)
        net = state.pop("network_", None)
        if net is not None:
            state["_network_state"] = {k: v.detach().cpu()
                                         for k, v in net.state_dict().items()}
        return state

    def __setstate__(self, state: dict) -> None:
        weights = state.pop("_network_state", None)
        self.__dict__.update(state)
        if weights is not None:
            net = self._make_network(seed=0)
            net.load_state_dict(weights)
            net.eval()
            self.network_ = net
