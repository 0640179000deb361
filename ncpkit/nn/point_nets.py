"""Point-cloud backbones in plain torch: PointMLP, DGCNN, PointNet++ and a residual MLP.

The NCP supplement trains PointMLP (Ma et al. 2022) on KeypointNet's point clouds and
ablates DGCNN (Wang et al. 2019), PointNet++ (Qi et al. 2017) and the per-point residual
MLP of Litany et al. 2017 (``indep_arch_loss``). The reference implementations need CUDA
extensions (farthest-point sampling, ball query); here everything is vectorised torch
and runs on a CPU: farthest-point sampling loops over the samples, never over points,
and neighbourhoods come from blocked distance matrices.

Every backbone maps per-point input features ``x`` of shape ``(n, in_channels)`` and the
point positions to per-point features ``(n, out_channels)``, with the call signature of
:class:`~ncpkit.nn.DiffusionNet`: ``net(x, shape_tensors)`` where the positions are
``shape_tensors.xyz`` (a :class:`~ncpkit.nn.ShapeTensors`; a plain ``(n, 3)`` tensor also
works). Faces and the spectral operators are not used, so the same network runs on
meshes and on point clouds. One call is one shape: the reference networks see batches of
clouds, and their BatchNorm statistics are taken over the points of a batch; here the
default ``norm="shape"`` takes them over the points of the one shape, in training and in
evaluation alike (no running statistics, so a network trained a few steps predicts what
it was trained on). ``norm="batch"`` keeps the running statistics of the references.

Sizes are for unit-area shapes (:func:`~ncpkit.estimators.unit_area`), the scale the
estimators work in: PointNet++'s ball radii are the reference's halved (the reference's
clouds fill the unit sphere, about twice as large).
"""

from __future__ import annotations

from typing import Any, Optional, Sequence, Union

import torch
import torch.nn as nn

from .tensors import ShapeTensors, as_seed, seeded_global_rng, take_rows

__all__ = [
    "farthest_point_sample",
    "knn",
    "ball_group",
    "interpolate_features",
    "PointMLP",
    "DGCNN",
    "PointNet2",
    "ResidualMLP",
    "POINTMLP_AUTHORS_CONFIG",
]

Positions = Union[ShapeTensors, torch.Tensor]

#: The PointMLP part-segmentation configuration of the authors' code (``pointMLP()`` in
#: ``part_segmentation/models/pointMLP.py`` of ma-xu/pointMLP-pytorch): 4 stages, 64-d
#: embedding doubling at every stage, 2 + 2 residual blocks per stage, 32 neighbours,
#: 4x downsampling, decoder widths (512, 256, 128, 128) with 4 blocks each, dropout 0.5.
#: ``PointMLP(**POINTMLP_AUTHORS_CONFIG)``, or ``backbone_params=POINTMLP_AUTHORS_CONFIG``
#: in the estimators. (The category token of the reference is left out: no labels here.)
POINTMLP_AUTHORS_CONFIG = dict(
    embed_dim=64, dim_expansion=(2, 2, 2, 2), pre_blocks=(2, 2, 2, 2),
    pos_blocks=(2, 2, 2, 2), k_neighbors=(32, 32, 32, 32), reducers=(4, 4, 4, 4),
    de_dims=(512, 256, 128, 128), de_blocks=(4, 4, 4, 4), gmp_dim=64, head_dim=128,
    dropout=0.5)


# ---------------------------------------------------------------------- sampling, grouping
def _check_points(xyz: torch.Tensor, name: str) -> torch.Tensor:
    xyz = torch.as_tensor(xyz)
    if xyz.dim() != 2 or xyz.shape[0] == 0:
        raise ValueError(f"{name} must have shape (n, d) with n >= 1, got {tuple(xyz.shape)}")
    return xyz


def farthest_point_sample(xyz: torch.Tensor, n: int,
                          generator: Optional[torch.Generator] = None) -> torch.Tensor:
    """Indices of ``n`` farthest-point samples of a cloud.

    Greedy: start from one point, then repeatedly add the point farthest from those
    chosen. The loop runs over the ``n`` samples; each iteration is one vectorised
    distance update over all points.

    Parameters
    ----------
    xyz : torch.Tensor of shape (N, d)
        Positions (any dimension ``d``).
    n : int
        Number of samples, ``1 <= n <= N``.
    generator : torch.Generator, optional
        Draws the first sample; without one it is point 0 (deterministic, as the CUDA
        kernel of the PointNet++ code).

    Returns
    -------
    torch.Tensor of int64, shape (n,)
        Distinct indices into ``xyz``, in the order they were chosen.

    Examples
    --------
    >>> xyz = torch.tensor([[0.0, 0, 0], [0.1, 0, 0], [1.0, 0, 0], [0.5, 0, 0]])
    >>> farthest_point_sample(xyz, 3).tolist()
    [0, 2, 3]
    """
    xyz = _check_points(xyz, "xyz")
    N = xyz.shape[0]
    if int(n) != n or not 1 <= int(n) <= N:
        raise ValueError(f"farthest_point_sample: n must be an integer in [1, {N}], got {n!r}")
    n = int(n)
    with torch.no_grad():
        pts = xyz.detach()
        out = torch.empty(n, dtype=torch.long, device=pts.device)
        first = 0 if generator is None else int(torch.randint(N, (1,), generator=generator))
        out[0] = first
        dist = (pts - pts[first]).square().sum(1)
        for i in range(1, n):
            j = torch.argmax(dist)
            out[i] = j
            dist = torch.minimum(dist, (pts - pts[j]).square().sum(1))
    return out


def knn(query: torch.Tensor, points: torch.Tensor, k: int, *, block: int = 2048
        ) -> torch.Tensor:
    """Indices of the ``k`` nearest ``points`` of every query row, nearest first.

    Exact (brute force), computed in blocks of ``block`` query rows so that memory stays
    ``O(block * N)``; no gradient flows through indices.

    Parameters
    ----------
    query : torch.Tensor of shape (m, d)
    points : torch.Tensor of shape (N, d)
    k : int
        ``1 <= k <= N``.
    block : int, default=2048

    Returns
    -------
    torch.Tensor of int64, shape (m, k)
        A query that is one of the points finds itself first.

    Examples
    --------
    >>> pts = torch.tensor([[0.0], [1.0], [3.0]])
    >>> knn(torch.tensor([[0.9], [2.9]]), pts, 2).tolist()
    [[1, 0], [2, 1]]
    """
    query = _check_points(query, "query")
    points = _check_points(points, "points")
    if query.shape[1] != points.shape[1]:
        raise ValueError(f"query and points must have the same dimension, got "
                         f"{query.shape[1]} and {points.shape[1]}")
    N = points.shape[0]
    if int(k) != k or not 1 <= int(k) <= N:
        raise ValueError(f"knn: k must be an integer in [1, {N}], got {k!r}")
    k = int(k)
    with torch.no_grad():
        q, p = query.detach(), points.detach()
        p_sq = p.square().sum(1)
        out = []
        for s in range(0, q.shape[0], block):
            qb = q[s:s + block]
            # squared distances up to the per-row constant |q|^2 (does not change the order)
            d = p_sq[None, :] - 2.0 * (qb @ p.T)
            out.append(torch.topk(d, k, dim=1, largest=False, sorted=True).indices)
    return torch.cat(out, 0)


def ball_group(query: torch.Tensor, points: torch.Tensor, k: int, radius: float
               ) -> torch.Tensor:
    """Up to ``k`` neighbours within ``radius`` of each query, padded with the nearest.

    The ball query of PointNet++: the ``k`` nearest points, where those farther than
    ``radius`` are replaced by the nearest one (so every group has ``k`` entries and
    none reaches beyond the ball, except the nearest point of a query with none inside).

    Parameters
    ----------
    query : torch.Tensor of shape (m, d)
    points : torch.Tensor of shape (N, d)
    k : int
        Group size (at most ``N``; more is clipped to ``N``).
    radius : float

    Returns
    -------
    torch.Tensor of int64, shape (m, min(k, N))
    """
    idx = knn(query, points, min(int(k), points.shape[0]))
    with torch.no_grad():
        d2 = (points[idx] - query[:, None, :]).square().sum(-1)
        far = d2 > float(radius) ** 2
        idx = torch.where(far, idx[:, :1].expand_as(idx), idx)
    return idx


def interpolate_features(xyz_to: torch.Tensor, xyz_from: torch.Tensor, feat_from: torch.Tensor,
                         k: int = 3) -> torch.Tensor:
    """Features of ``xyz_from`` interpolated at ``xyz_to`` by inverse distances.

    The feature propagation of PointNet++: the ``k`` nearest points, weights
    ``1 / (d^2 + 1e-8)`` normalised to sum to 1 (a single source point is copied).

    Parameters
    ----------
    xyz_to : torch.Tensor of shape (n, 3)
    xyz_from : torch.Tensor of shape (s, 3)
    feat_from : torch.Tensor of shape (s, c)
    k : int, default=3

    Returns
    -------
    torch.Tensor of shape (n, c)
    """
    s = xyz_from.shape[0]
    if s == 1:
        return feat_from.expand(xyz_to.shape[0], -1)
    k = min(int(k), s)
    idx = knn(xyz_to, xyz_from, k)
    d2 = (xyz_from[idx] - xyz_to[:, None, :]).square().sum(-1)
    w = 1.0 / (d2 + 1e-8)
    w = w / w.sum(1, keepdim=True)
    return (take_rows(feat_from, idx) * w[..., None]).sum(1)


# ---------------------------------------------------------------------- layers
def _norm(channels: int, norm: Optional[str]) -> nn.Module:
    if norm == "shape":
        return nn.BatchNorm1d(channels, track_running_stats=False)
    if norm == "batch":
        return nn.BatchNorm1d(channels)
    if norm is None:
        return nn.Identity()
    raise ValueError(f"norm must be 'shape', 'batch' or None, got {norm!r}")


def _normed(norm_layer: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """Normalise over every row of ``x`` (..., c): all points (and neighbours) of a shape.

    A single row has no statistics of its own (a one-point stage of a tiny cloud): it
    passes unnormalised where the layer would use the statistics of the input."""
    shape = x.shape
    rows = x.reshape(-1, shape[-1])
    if rows.shape[0] == 1 and isinstance(norm_layer, nn.BatchNorm1d) and \
            (norm_layer.training or not norm_layer.track_running_stats):
        return x
    return norm_layer(rows).reshape(shape)


class LinearNormAct(nn.Module):
    """``act(norm(W x + b))`` on the last axis: the reference networks' 1x1 convolution,
    batch normalisation and activation."""

    def __init__(self, c_in: int, c_out: int, norm: Optional[str] = "shape",
                 act: Optional[nn.Module] = None) -> None:
        super().__init__()
        self.lin = nn.Linear(int(c_in), int(c_out))
        self.norm = _norm(int(c_out), norm)
        self.act = nn.ReLU() if act is None else act

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(_normed(self.norm, self.lin(x)))


class ResidualBlock(nn.Module):
    """``act(x + norm(W2 act(norm(W1 x))))``: PointMLP's residual point-MLP block (and the
    residual layer of Litany et al.'s per-point network)."""

    def __init__(self, channels: int, expansion: float = 1.0, norm: Optional[str] = "shape"
                 ) -> None:
        super().__init__()
        hidden = max(1, round(channels * expansion))
        self.inner = LinearNormAct(channels, hidden, norm)
        self.lin = nn.Linear(hidden, channels)
        self.norm = _norm(channels, norm)
        self.act = nn.ReLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(x + _normed(self.norm, self.lin(self.inner(x))))


def _mlp(sizes: Sequence[int], norm: Optional[str], act_factory=nn.ReLU) -> nn.Sequential:
    return nn.Sequential(*[LinearNormAct(a, b, norm, act_factory())
                           for a, b in zip(sizes[:-1], sizes[1:])])


def _tuple(v: Any, name: str, n: Optional[int] = None) -> tuple:
    t = tuple(v) if isinstance(v, (list, tuple)) else (v,)
    if n is not None and len(t) != n:
        raise ValueError(f"{name} must have {n} entries (one per stage), got {len(t)}")
    return t


# ---------------------------------------------------------------------- base
class PointBackbone(nn.Module):
    """Common part of the point backbones: input checks, seeding, the call signature.

    Subclasses build their layers in ``_build`` (called under a seeded
    :func:`~ncpkit.nn.tensors.seeded_global_rng` when ``random_state`` is given) and implement
    ``_forward(x, xyz)``.
    """

    def __init__(self, in_channels: int, out_channels: int, dropout: float,
                 random_state: Any) -> None:
        super().__init__()
        for nm, v in (("in_channels", in_channels), ("out_channels", out_channels)):
            if int(v) != v or int(v) < 1:
                raise ValueError(f"{nm} must be a positive integer, got {v!r}")
        p = 0.5 if dropout is True else float(dropout or 0.0)
        if not 0.0 <= p < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {dropout!r}")
        self.in_channels = int(in_channels)
        self.out_channels = int(out_channels)
        self.dropout = p
        self._seed = as_seed(random_state)

    def _init_layers(self, **kw: Any) -> None:
        with seeded_global_rng(self._seed):
            self._build(**kw)

    def _build(self, **kw: Any) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _forward(self, x: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:  # pragma: no cover
        raise NotImplementedError

    def _check_input(self, x: Optional[torch.Tensor], shape_tensors: Positions
                     ) -> tuple[torch.Tensor, torch.Tensor]:
        if isinstance(shape_tensors, ShapeTensors):
            xyz, name = shape_tensors.xyz, shape_tensors.name
        elif isinstance(shape_tensors, torch.Tensor):
            xyz, name = shape_tensors, "shape"
        else:
            raise TypeError(f"{type(self).__name__}.forward takes a ShapeTensors or an "
                             f"(n, 3) tensor of positions, got {type(shape_tensors).__name__}")
        if xyz.dim() != 2 or xyz.shape[1] != 3 or xyz.shape[0] < 2:
            raise ValueError(f"shape {name!r}: positions must have shape (n, 3) with n >= 2, "
                             f"got {tuple(xyz.shape)}")
        if x is None:
            if self.in_channels != 3:
                raise ValueError(f"shape {name!r}: x=None means xyz input, but the network "
                                 f"expects {self.in_channels} channels")
            x = xyz
        x = torch.as_tensor(x)
        if x.dim() != 2 or x.shape[0] != xyz.shape[0] or x.shape[1] != self.in_channels:
            raise ValueError(f"shape {name!r}: input features must have shape "
                             f"({xyz.shape[0]}, {self.in_channels}), got {tuple(x.shape)}")
        return x.to(device=xyz.device, dtype=xyz.dtype), xyz

    def forward(self, x: Optional[torch.Tensor], shape_tensors: Positions) -> torch.Tensor:
        """Per-point features of one shape.

        Parameters
        ----------
        x : torch.Tensor of shape (n, in_channels), or None
            Input features; ``None`` uses the positions (xyz input).
        shape_tensors : ShapeTensors or torch.Tensor of shape (n, 3)
            Where the points are (``shape_tensors.xyz``); nothing else is read.

        Returns
        -------
        torch.Tensor of shape (n, out_channels)
        """
        x, xyz = self._check_input(x, shape_tensors)
        return self._forward(x, xyz)

    def forward_many(self, items: Sequence[tuple], batch: Any = None) -> list:
        """``[self(x, st) for x, st in items]`` (the interface of
        :meth:`DiffusionNet.forward_many`; shapes are run one by one, since neighbourhoods
        and normalisation are per shape). ``batch`` is ignored."""
        return [self(x, st) for x, st in items]


# ---------------------------------------------------------------------- PointMLP
class _GeometricAffine(nn.Module):
    """PointMLP's local grouper: FPS anchors, kNN groups, the geometric affine module.

    For anchors ``a`` and their ``k`` neighbours ``j``, the grouped feature
    ``[f_j, p_j]`` (feature and position) is centred on the anchor's, divided by one
    standard deviation over the whole shape's groups, scaled and shifted by learned
    ``alpha``, ``beta`` (the "geometric affine module"), and concatenated with the anchor's
    feature: ``(m, k, 2 d + 3)``.
    """

    def __init__(self, channels: int, reducer: int, k: int, use_xyz: bool,
                 normalize: Optional[str]) -> None:
        super().__init__()
        self.reducer, self.k, self.use_xyz = int(reducer), int(k), bool(use_xyz)
        if normalize not in ("anchor", "center", None):
            raise ValueError(f"normalize must be 'anchor', 'center' or None, got {normalize!r}")
        self.normalize = normalize
        c = channels + (3 if use_xyz else 0)
        if normalize is not None:
            self.alpha = nn.Parameter(torch.ones(c))
            self.beta = nn.Parameter(torch.zeros(c))

    def forward(self, xyz: torch.Tensor, feat: torch.Tensor):
        n = xyz.shape[0]
        m = max(1, n // self.reducer)
        anchors = farthest_point_sample(xyz, m)
        new_xyz, new_feat = xyz[anchors], feat[anchors]
        idx = knn(new_xyz, xyz, min(self.k, n))           # (m, k)
        grouped = take_rows(feat, idx)                      # (m, k, d)
        center = new_feat
        if self.use_xyz:
            grouped = torch.cat([grouped, xyz[idx]], -1)   # (m, k, d + 3)
            center = torch.cat([new_feat, new_xyz], -1)
        if self.normalize is not None:
            if self.normalize == "anchor":
                diff = grouped - center[:, None, :]
                std = diff.std() if diff.numel() > 1 else diff.new_ones(())
            else:
                mean = grouped.mean(1, keepdim=True)
                diff = grouped - mean
                std = grouped.std(1, keepdim=True) if grouped.shape[1] > 1 \
                    else diff.new_ones(())
            grouped = self.alpha * diff / (std + 1e-5) + self.beta
        k = grouped.shape[1]
        out = torch.cat([grouped, new_feat[:, None, :].expand(-1, k, -1)], -1)
        return new_xyz, out


class PointMLP(PointBackbone):
    """PointMLP (Ma et al., ICLR 2022), per-point (segmentation) form, in plain torch.

    An embedding of the input; ``S`` stages, each of which downsamples the cloud by
    farthest-point sampling (``n / reducers[i]`` anchors), groups the ``k_neighbors[i]``
    nearest points of every anchor through the geometric affine module, runs residual
    point-MLP blocks on the groups (``pre_blocks``), max-pools each group, and runs more
    residual blocks on the anchors (``pos_blocks``); a decoder propagates the features
    back, stage by stage, to all points (3-NN inverse-distance interpolation, skip
    connections, ``de_blocks`` residual blocks); a global context (max-pooled features of
    every stage) joins every point's feature before a two-layer head.

    **The defaults are a slimmer network than the authors'** (3 stages, 32-d embedding,
    one residual block per step, 16 neighbours; 0.64 M parameters against 16.8 M), sized for a CPU
    with 2 cores. The authors' part-segmentation configuration, which the NCP supplement
    uses, is :data:`POINTMLP_AUTHORS_CONFIG` (``PointMLP(**POINTMLP_AUTHORS_CONFIG)``).

    Parameters
    ----------
    in_channels : int, default=3
    out_channels : int, default=128
    embed_dim : int, default=32
    dim_expansion : sequence of int, default=(2, 2, 2)
        Channel factor of every stage (its length is the number of stages).
    pre_blocks, pos_blocks : sequence of int, default=(1, 1, 1)
        Residual blocks per stage on the groups / on the anchors.
    k_neighbors : sequence of int, default=(16, 16, 16)
        Group size per stage (clipped to the points left).
    reducers : sequence of int, default=(4, 4, 4)
        Downsampling factor per stage.
    de_dims : sequence of int, default=(128, 64, 64)
        Decoder widths, coarsest first (one per stage).
    de_blocks : sequence of int, default=(1, 1, 1)
        Residual blocks per decoder step.
    gmp_dim : int, default=64
        Width of the global context.
    head_dim : int, default=128
        Hidden width of the head.
    res_expansion : float, default=1.0
        Hidden width factor of the residual blocks.
    use_xyz : bool, default=True
        Group positions together with features.
    normalize : {"anchor", "center", None}, default="anchor"
        The geometric affine module's centring (None: no affine module).
    norm : {"shape", "batch", None}, default="shape"
        Batch normalisation over the points of the shape, with (``"batch"``) or without
        (``"shape"``) running statistics for evaluation; None: no normalisation.
    dropout : float, default=0.0
        Dropout before the last layer (the authors' 0.5).
    random_state : None, int, numpy or torch generator
        Seeds the initialisation (as :class:`~ncpkit.nn.DiffusionNet`).

    Examples
    --------
    >>> xyz = torch.randn(300, 3, generator=torch.Generator().manual_seed(0))
    >>> net = PointMLP(out_channels=16, random_state=0)
    >>> net(xyz, xyz).shape
    torch.Size([300, 16])
    """

    def __init__(self, in_channels: int = 3, out_channels: int = 128, *, embed_dim: int = 32,
                 dim_expansion: Sequence[int] = (2, 2, 2), pre_blocks: Sequence[int] = (1, 1, 1),
                 pos_blocks: Sequence[int] = (1, 1, 1),
                 k_neighbors: Sequence[int] = (16, 16, 16),
                 reducers: Sequence[int] = (4, 4, 4), de_dims: Sequence[int] = (128, 64, 64),
                 de_blocks: Sequence[int] = (1, 1, 1), gmp_dim: int = 64, head_dim: int = 128,
                 res_expansion: float = 1.0, use_xyz: bool = True,
                 normalize: Optional[str] = "anchor", norm: Optional[str] = "shape",
                 dropout: float = 0.0, random_state: Any = None) -> None:
        super().__init__(in_channels, out_channels, dropout, random_state)
        n_st = len(_tuple(dim_expansion, "dim_expansion"))
        if n_st < 1:
            raise ValueError("PointMLP needs at least one stage (dim_expansion)")
        cfg = dict(embed_dim=int(embed_dim), dim_expansion=_tuple(dim_expansion, "dim_expansion"),
                   pre_blocks=_tuple(pre_blocks, "pre_blocks", n_st),
                   pos_blocks=_tuple(pos_blocks, "pos_blocks", n_st),
                   k_neighbors=_tuple(k_neighbors, "k_neighbors", n_st),
                   reducers=_tuple(reducers, "reducers", n_st),
                   de_dims=_tuple(de_dims, "de_dims", n_st),
                   de_blocks=_tuple(de_blocks, "de_blocks", n_st),
                   gmp_dim=int(gmp_dim), head_dim=int(head_dim),
                   res_expansion=float(res_expansion), use_xyz=bool(use_xyz),
                   normalize=normalize, norm=norm)
        for nm in ("k_neighbors", "reducers"):
            if any(int(v) < 1 for v in cfg[nm]):
                raise ValueError(f"{nm} must be positive integers, got {cfg[nm]}")
        self.config = cfg
        self._init_layers(**cfg)

    def _build(self, *, embed_dim, dim_expansion, pre_blocks, pos_blocks, k_neighbors,
               reducers, de_dims, de_blocks, gmp_dim, head_dim, res_expansion, use_xyz,
               normalize, norm) -> None:
        self.embedding = LinearNormAct(self.in_channels, embed_dim, norm)
        self.groupers = nn.ModuleList()
        self.pre = nn.ModuleList()
        self.pos = nn.ModuleList()
        last = embed_dim
        en_dims = [last]
        for i, factor in enumerate(dim_expansion):
            out = int(last * factor)
            self.groupers.append(_GeometricAffine(last, reducers[i], k_neighbors[i], use_xyz,
                                                  normalize))
            c_group = 2 * last + (3 if use_xyz else 0)
            self.pre.append(nn.Sequential(
                LinearNormAct(c_group, out, norm),
                *[ResidualBlock(out, res_expansion, norm) for _ in range(pre_blocks[i])]))
            self.pos.append(nn.Sequential(
                *[ResidualBlock(out, res_expansion, norm) for _ in range(pos_blocks[i])]))
            last = out
            en_dims.append(out)
        rev = en_dims[::-1]                       # coarsest first
        de = [rev[0], *de_dims]
        self.decoder = nn.ModuleList([
            nn.Sequential(LinearNormAct(de[i] + rev[i + 1], de[i + 1], norm),
                          *[ResidualBlock(de[i + 1], res_expansion, norm)
                            for _ in range(de_blocks[i])])
            for i in range(len(dim_expansion))])
        self.gmp_maps = nn.ModuleList([LinearNormAct(c, gmp_dim, norm) for c in rev])
        # one global vector per shape: nothing to normalise it against (the reference
        # normalises it over a batch of clouds)
        self.gmp_end = LinearNormAct(gmp_dim * len(rev), gmp_dim, None)
        self.head = nn.Sequential(LinearNormAct(gmp_dim + de[-1], head_dim, norm),
                                  nn.Dropout(self.dropout),
                                  nn.Linear(head_dim, self.out_channels))

    def _forward(self, x: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
        x = self.embedding(x)
        xyzs, feats = [xyz], [x]
        for grouper, pre, pos in zip(self.groupers, self.pre, self.pos):
            xyz, grouped = grouper(xyz, x)              # (m, 3), (m, k, c)
            x = pos(pre(grouped).amax(1))               # max over each group: (m, out)
            xyzs.append(xyz)
            feats.append(x)
        xyzs, feats = xyzs[::-1], feats[::-1]
        gmp = [m(f).amax(0) for m, f in zip(self.gmp_maps, feats)]
        context = self.gmp_end(torch.cat(gmp)[None])    # (1, gmp_dim)
        x = feats[0]
        for i, dec in enumerate(self.decoder):
            up = interpolate_features(xyzs[i + 1], xyzs[i], x)
            x = dec(torch.cat([feats[i + 1], up], -1))
        x = torch.cat([x, context.expand(x.shape[0], -1)], -1)
        return self.head(x)


# ---------------------------------------------------------------------- DGCNN
class DGCNN(PointBackbone):
    """DGCNN (Wang et al., ToG 2019), segmentation form: EdgeConv on dynamic kNN graphs.

    Each EdgeConv layer takes, for every point ``i`` and each of its ``k`` nearest
    neighbours ``j``, the edge feature ``[x_j - x_i, x_i]``, runs an MLP on it and
    max-pools over ``j``. The first graph is the kNN graph of the positions; the later
    ones are rebuilt in the current feature space (the "dynamic" graph). The outputs of
    all EdgeConv layers are concatenated, lifted to ``emb_dims`` and max-pooled into a
    global feature that joins every point before the head. The defaults are the
    reference's part-segmentation sizes (without its spatial transform network and
    category label); its dropout is 0.5.

    Parameters
    ----------
    in_channels : int, default=3
    out_channels : int, default=128
    k : int, default=20
        Neighbours of every graph (clipped to ``n``).
    edge_channels : sequence of sequence of int, default=((64, 64), (64, 64), (64,))
        The MLP widths of each EdgeConv layer.
    emb_dims : int, default=1024
    head_dims : sequence of int, default=(256, 256, 128)
    norm : {"shape", "batch", None}, default="shape"
        See :class:`PointMLP`.
    dropout : float, default=0.0
        Dropout after the first two head layers.
    random_state : None, int, numpy or torch generator

    Examples
    --------
    >>> xyz = torch.randn(200, 3, generator=torch.Generator().manual_seed(0))
    >>> DGCNN(out_channels=8, emb_dims=64, random_state=0)(xyz, xyz).shape
    torch.Size([200, 8])
    """

    def __init__(self, in_channels: int = 3, out_channels: int = 128, *, k: int = 20,
                 edge_channels: Sequence[Sequence[int]] = ((64, 64), (64, 64), (64,)),
                 emb_dims: int = 1024, head_dims: Sequence[int] = (256, 256, 128),
                 norm: Optional[str] = "shape", dropout: float = 0.0,
                 random_state: Any = None) -> None:
        super().__init__(in_channels, out_channels, dropout, random_state)
        if int(k) < 1:
            raise ValueError(f"k must be a positive integer, got {k!r}")
        edges = tuple(tuple(int(c) for c in _tuple(e, "edge_channels")) for e in edge_channels)
        if not edges or any(len(e) == 0 for e in edges):
            raise ValueError(f"edge_channels needs at least one non-empty layer, got {edges}")
        self.k = int(k)
        self.config = dict(k=self.k, edge_channels=edges, emb_dims=int(emb_dims),
                           head_dims=tuple(int(h) for h in head_dims), norm=norm)
        self._init_layers(edges=edges, emb_dims=int(emb_dims),
                          head_dims=self.config["head_dims"], norm=norm)

    def _build(self, *, edges, emb_dims, head_dims, norm) -> None:
        def act():
            return nn.LeakyReLU(0.2)

        self.edge_convs = nn.ModuleList()
        c = self.in_channels
        for widths in edges:
            self.edge_convs.append(_mlp([2 * c, *widths], norm, act))
            c = widths[-1]
        c_cat = sum(w[-1] for w in edges)
        self.lift = LinearNormAct(c_cat, emb_dims, norm, act())
        layers: list = []
        c = emb_dims + c_cat
        for i, h in enumerate(head_dims):
            layers.append(LinearNormAct(c, h, norm, act()))
            if i < 2 and self.dropout > 0:
                layers.append(nn.Dropout(self.dropout))
            c = h
        layers.append(nn.Linear(c, self.out_channels))
        self.head = nn.Sequential(*layers)

    def _forward(self, x: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
        n = x.shape[0]
        k = min(self.k, n)
        outs = []
        graph_space = xyz
        for conv in self.edge_convs:
            idx = knn(graph_space, graph_space, k)           # (n, k), itself first
            edge = torch.cat([take_rows(x, idx) - x[:, None, :],
                              x[:, None, :].expand(-1, k, -1)], -1)
            x = conv(edge).amax(1)
            outs.append(x)
            graph_space = x
        cat = torch.cat(outs, -1)
        glob = self.lift(cat).amax(0, keepdim=True)
        return self.head(torch.cat([glob.expand(n, -1), cat], -1))


# ---------------------------------------------------------------------- PointNet++
class PointNet2(PointBackbone):
    """PointNet++ (Qi et al., NeurIPS 2017), single-scale grouping segmentation network.

    Set abstraction levels: farthest-point sampling (``n / reducers[i]`` centroids), a
    ball query (``n_neighbors[i]`` points within ``radii[i]``), a shared MLP on
    ``[p_j - c, f_j]`` and a max-pool per ball; a last level pools the whole cloud.
    Feature propagation goes back up by 3-NN inverse-distance interpolation with skip
    connections, then a head. Defaults: the reference ``pointnet2_part_seg_ssg`` sizes
    (``512`` and ``128`` centroids for 2048 points are ``reducers=(4, 4)``), with ball
    radii halved for unit-area shapes (the reference's 0.2 and 0.4 are for clouds in
    the unit sphere); no category label.

    Parameters
    ----------
    in_channels : int, default=3
    out_channels : int, default=128
    reducers : sequence of int, default=(4, 4)
        Downsampling factor per sampled level (the length is the number of levels).
    radii : sequence of float, default=(0.1, 0.2)
    n_neighbors : sequence of int, default=(32, 64)
    sa_mlps : sequence of sequence of int
        MLP widths of each set abstraction, the last one the global level (default
        ``((64, 64, 128), (128, 128, 256), (256, 512, 1024))``).
    fp_mlps : sequence of sequence of int
        MLP widths of each feature propagation, coarsest first (default
        ``((256, 256), (256, 128), (128, 128, 128))``).
    head_dim : int, default=128
    norm : {"shape", "batch", None}, default="shape"
    dropout : float, default=0.0
        Dropout in the head (the reference's 0.5).
    random_state : None, int, numpy or torch generator

    Examples
    --------
    >>> xyz = torch.randn(200, 3, generator=torch.Generator().manual_seed(0))
    >>> PointNet2(out_channels=8, random_state=0)(xyz, xyz).shape
    torch.Size([200, 8])
    """

    def __init__(self, in_channels: int = 3, out_channels: int = 128, *,
                 reducers: Sequence[int] = (4, 4), radii: Sequence[float] = (0.1, 0.2),
                 n_neighbors: Sequence[int] = (32, 64),
                 sa_mlps: Sequence[Sequence[int]] = ((64, 64, 128), (128, 128, 256),
                                                     (256, 512, 1024)),
                 fp_mlps: Sequence[Sequence[int]] = ((256, 256), (256, 128), (128, 128, 128)),
                 head_dim: int = 128, norm: Optional[str] = "shape", dropout: float = 0.0,
                 random_state: Any = None) -> None:
        super().__init__(in_channels, out_channels, dropout, random_state)
        n_lv = len(_tuple(reducers, "reducers"))
        cfg = dict(reducers=tuple(int(r) for r in _tuple(reducers, "reducers")),
                   radii=tuple(float(r) for r in _tuple(radii, "radii", n_lv)),
                   n_neighbors=tuple(int(r) for r in _tuple(n_neighbors, "n_neighbors", n_lv)),
                   sa_mlps=tuple(tuple(int(c) for c in m) for m in sa_mlps),
                   fp_mlps=tuple(tuple(int(c) for c in m) for m in fp_mlps),
                   head_dim=int(head_dim), norm=norm)
        if len(cfg["sa_mlps"]) != n_lv + 1 or len(cfg["fp_mlps"]) != n_lv + 1:
            raise ValueError(f"sa_mlps and fp_mlps need {n_lv + 1} entries (the sampled levels "
                             f"and the global one), got {len(cfg['sa_mlps'])} and "
                             f"{len(cfg['fp_mlps'])}")
        if any(r < 1 for r in cfg["reducers"]) or any(r < 1 for r in cfg["n_neighbors"]):
            raise ValueError("reducers and n_neighbors must be positive integers")
        self.config = cfg
        self._init_layers(**cfg)

    def _build(self, *, reducers, radii, n_neighbors, sa_mlps, fp_mlps, head_dim, norm
               ) -> None:
        self.sa = nn.ModuleList()
        c = self.in_channels
        dims = [c]
        for widths in sa_mlps:
            self.sa.append(_mlp([c + 3, *widths], norm))
            c = widths[-1]
            dims.append(c)
        # feature propagation, coarsest first: level L+1 (global) -> L -> ... -> 0 (points)
        self.fp = nn.ModuleList()
        c_up = dims[-1]
        skips = dims[-2::-1]  # features of level L, ..., 1, then the input (level 0)
        for i, widths in enumerate(fp_mlps):
            c_skip = skips[i] + (3 if i == len(fp_mlps) - 1 else 0)  # level 0: [xyz, x]
            self.fp.append(_mlp([c_up + c_skip, *widths], norm))
            c_up = widths[-1]
        self.head = nn.Sequential(LinearNormAct(c_up, head_dim, norm), nn.Dropout(self.dropout),
                                  nn.Linear(head_dim, self.out_channels))

    def _forward(self, x: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
        cfg = self.config
        xyzs, feats = [xyz], [x]
        p, f = xyz, x
        for i, mlp in enumerate(self.sa[:-1]):
            m = max(1, p.shape[0] // cfg["reducers"][i])
            c_idx = farthest_point_sample(p, m)
            centers = p[c_idx]
            idx = ball_group(centers, p, cfg["n_neighbors"][i], cfg["radii"][i])  # (m, k)
            grouped = torch.cat([p[idx] - centers[:, None, :], take_rows(f, idx)], -1)
            f = mlp(grouped).amax(1)
            p = centers
            xyzs.append(p)
            feats.append(f)
        # global level: all points, positions relative to the origin
        g = self.sa[-1](torch.cat([p, f], -1)[None]).amax(1)           # (1, c)
        up, up_xyz = g, p.mean(0, keepdim=True)
        for i, mlp in enumerate(self.fp):
            level = len(feats) - 1 - i
            skip = feats[level]
            if level == 0:
                skip = torch.cat([xyzs[0], skip], -1)
            interp = interpolate_features(xyzs[level], up_xyz, up)
            up, up_xyz = mlp(torch.cat([interp, skip], -1)), xyzs[level]
        return self.head(up)


# ---------------------------------------------------------------------- residual MLP
class ResidualMLP(PointBackbone):
    """The per-point residual network of Litany et al. 2017 ("Deep functional maps").

    A linear layer to ``width``, ``n_blocks`` fully connected residual layers (linear,
    normalisation, ReLU, linear, normalisation, skip, ReLU), a linear layer to the
    output. Every point is processed alone: the network never sees a neighbourhood (the
    NCP supplement's weak baseline). FMNet uses 7 residual layers of width 352 on SHOT.

    Parameters
    ----------
    in_channels : int, default=3
    out_channels : int, default=128
    width : int, default=128
    n_blocks : int, default=7
    norm : {"shape", "batch", None}, default="shape"
    dropout : float, default=0.0
        Dropout before the last layer.
    random_state : None, int, numpy or torch generator

    Examples
    --------
    >>> xyz = torch.randn(50, 3, generator=torch.Generator().manual_seed(0))
    >>> ResidualMLP(out_channels=8, width=16, n_blocks=2, random_state=0)(xyz, xyz).shape
    torch.Size([50, 8])
    """

    def __init__(self, in_channels: int = 3, out_channels: int = 128, *, width: int = 128,
                 n_blocks: int = 7, norm: Optional[str] = "shape", dropout: float = 0.0,
                 random_state: Any = None) -> None:
        super().__init__(in_channels, out_channels, dropout, random_state)
        for nm, v in (("width", width), ("n_blocks", n_blocks)):
            if int(v) != v or int(v) < (0 if nm == "n_blocks" else 1):
                raise ValueError(f"{nm} must be a positive integer, got {v!r}")
        self.width, self.n_blocks = int(width), int(n_blocks)
        self.config = dict(width=self.width, n_blocks=self.n_blocks, norm=norm)
        self._init_layers(norm=norm)

    def _build(self, *, norm) -> None:
        self.first = nn.Linear(self.in_channels, self.width)
        self.blocks = nn.Sequential(*[ResidualBlock(self.width, 1.0, norm)
                                      for _ in range(self.n_blocks)])
        self.last = nn.Sequential(nn.Dropout(self.dropout),
                                  nn.Linear(self.width, self.out_channels))

    def _forward(self, x: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
        return self.last(self.blocks(self.first(x)))
