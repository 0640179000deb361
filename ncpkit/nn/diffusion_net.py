"""DiffusionNet (Sharp, Attaiki, Crane, Ovsjanikov; ACM ToG 2022), written from the paper.

A DiffusionNet block takes per-vertex features ``x`` (n, C) and

1. diffuses every channel ``c`` for its own learned time ``t_c`` with the spectral method
   ``x_diff = Phi (exp(-lambda t) * (Phi^T M x))`` (:class:`LearnedTimeDiffusion`);
2. takes the tangent gradient of every diffused channel, a 2-vector per vertex in its
   tangent frame, and turns pairs of gradients into rotation-invariant scalars
   (:class:`SpatialGradientFeatures`);
3. runs a per-vertex MLP on ``[x, x_diff, gradient features]`` and adds ``x`` back
   (residual connection) (:class:`DiffusionNetBlock`).

The network (:class:`DiffusionNet`) is a linear layer to the width, ``n_blocks`` blocks
and a linear layer to the output size. Only the operators of a shape (mass, spectrum,
gradients: :class:`~ncpkit.nn.ShapeTensors`) enter, which is what makes the features
largely independent of the mesh (discretisation agnosticism).

Rotations. With ``xyz`` input (the NCP default) the features are *not* invariant to a
rigid rotation of the shape: the input itself rotates and the MLPs are not equivariant.
Training uses random rotations (:func:`ncpkit.nn.augment`) to make them approximately so.
With intrinsic input (HKS, WKS) the whole network is invariant to rigid motions, and at
every input it is invariant to the choice of tangent frame at each vertex.
"""

from __future__ import annotations

from typing import Any, Callable, Optional, Sequence, Union

import torch
import torch.nn as nn

from .tensors import ShapeBatch, ShapeTensors, as_seed, seeded_global_rng, sparse_mm

__all__ = [
    "LearnedTimeDiffusion",
    "SpatialGradientFeatures",
    "MiniMLP",
    "DiffusionNetBlock",
    "DiffusionNet",
]

Ops = Union[ShapeTensors, ShapeBatch]


def _spectral_diffusion(x: torch.Tensor, st: ShapeTensors, t: torch.Tensor) -> torch.Tensor:
    coefs = torch.exp(-st.evals[:, None] * t[None, :])  # (k, C)
    return st.evecs @ (coefs * (st.evecs_trans @ x))


class LearnedTimeDiffusion(nn.Module):
    """Heat diffusion of every channel for a learned, per-channel time.

    ``forward(x, ops)`` returns ``Phi (exp(-lambda t) * (Phi^T M x))``: the exact heat flow
    restricted to the first ``k`` eigenfunctions (the "spectral" method of DiffusionNet).

    Parameters
    ----------
    channels : int
        Number of channels ``C``; one time per channel.
    init_time : float, default=0.0
        Initial diffusion time (the reference implementation starts at 0, no diffusion).

    Notes
    -----
    The times are kept non-negative as in the reference code: before each forward pass
    the parameter is clamped in place to ``>= 1e-8`` (the gradient is not blocked).
    """

    def __init__(self, channels: int, init_time: float = 0.0) -> None:
        super().__init__()
        self.channels = int(channels)
        self.diffusion_time = nn.Parameter(torch.full((self.channels,), float(init_time)))

    def forward(self, x: torch.Tensor, ops: Ops) -> torch.Tensor:
        if x.shape[-1] != self.channels:
            raise ValueError(f"LearnedTimeDiffusion expects {self.channels} channels, "
                             f"got {x.shape[-1]}")
        with torch.no_grad():
            self.diffusion_time.data.clamp_(min=1e-8)
        t = self.diffusion_time
        if isinstance(ops, ShapeBatch):
            return torch.cat([_spectral_diffusion(xi, st, t)
                              for xi, st in zip(ops.split(x), ops.shapes)], 0)
        return _spectral_diffusion(x, ops, t)


class SpatialGradientFeatures(nn.Module):
    """Rotation-invariant scalar features from the tangent gradients of every channel.

    The gradients of channel ``c`` at a vertex form a complex number ``u_c = g_x + i g_y``
    in the vertex's tangent frame. With ``with_gradient_rotations=True`` (the default,
    the *complex-linear* form of the DiffusionNet paper and its reference code) a learned
    complex matrix ``A = A_re + i A_im`` (C x C) mixes the channels, ``w = A u``, and the
    feature is ``tanh(Re(conj(u_c) w_c))``: the dot product of each gradient with a learned
    rotated and scaled combination of all gradients. With ``False``, ``A`` is real (only
    scalings, no rotations: ``w = A u``). Both are invariant to rotating the tangent frame
    of any vertex, since ``u`` and ``w`` rotate together.

    Parameters
    ----------
    channels : int
    with_gradient_rotations : bool, default=True
    """

    def __init__(self, channels: int, with_gradient_rotations: bool = True) -> None:
        super().__init__()
        self.channels = int(channels)
        self.with_gradient_rotations = bool(with_gradient_rotations)
        self.A_re = nn.Linear(self.channels, self.channels, bias=False)
        if self.with_gradient_rotations:
            self.A_im = nn.Linear(self.channels, self.channels, bias=False)

    def forward(self, gx: torch.Tensor, gy: torch.Tensor) -> torch.Tensor:
        """``gx``, ``gy``: (n, C) gradient components in each vertex's frame -> (n, C)."""
        if self.with_gradient_rotations:
            w_re = self.A_re(gx) - self.A_im(gy)
            w_im = self.A_re(gy) + self.A_im(gx)
        else:
            w_re, w_im = self.A_re(gx), self.A_re(gy)
        return torch.tanh(gx * w_re + gy * w_im)


class MiniMLP(nn.Sequential):
    """A per-vertex multilayer perceptron ``sizes[0] -> ... -> sizes[-1]``.

    Linear layers with ``activation`` between them (none after the last); with dropout,
    a :class:`torch.nn.Dropout` precedes every linear layer but the first.

    Parameters
    ----------
    sizes : sequence of int
        Layer widths, input first (at least two).
    dropout : bool or float, default=False
        ``True`` means p=0.5 (the reference value).
    activation : type, default=torch.nn.ReLU
    """

    def __init__(self, sizes: Sequence[int], dropout: Union[bool, float] = False,
                 activation: type = nn.ReLU) -> None:
        sizes = [int(s) for s in sizes]
        if len(sizes) < 2:
            raise ValueError(f"MiniMLP needs at least an input and an output size, got {sizes}")
        p = 0.5 if dropout is True else float(dropout or 0.0)
        if not 0.0 <= p < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {dropout}")
        layers: list = []
        for i in range(len(sizes) - 1):
            if p > 0 and i > 0:
                layers.append(nn.Dropout(p))
            layers.append(nn.Linear(sizes[i], sizes[i + 1]))
            if i < len(sizes) - 2:
                layers.append(activation())
        super().__init__(*layers)


class DiffusionNetBlock(nn.Module):
    """One DiffusionNet block: diffusion, gradient features, MLP, residual.

    ``out = x + MLP([x, diffuse(x), gradient_features(grad diffuse(x))])``.

    Parameters
    ----------
    width : int
        Channels in and out.
    mlp_hidden : sequence of int, optional
        Hidden sizes of the MLP (default ``[width, width]``, as the reference).
    dropout : bool or float, default=False
    with_gradient_features : bool, default=True
        ``False`` drops step 2 (then the shapes need no gradient operators).
    with_gradient_rotations : bool, default=True
        See :class:`SpatialGradientFeatures`.
    init_time : float, default=0.0
    """

    def __init__(self, width: int, mlp_hidden: Optional[Sequence[int]] = None,
                 dropout: Union[bool, float] = False, with_gradient_features: bool = True,
                 with_gradient_rotations: bool = True, init_time: float = 0.0) -> None:
        super().__init__()
        self.width = int(width)
        self.with_gradient_features = bool(with_gradient_features)
        self.diffusion = LearnedTimeDiffusion(self.width, init_time=init_time)
        n_in = 2 * self.width
        if self.with_gradient_features:
            self.gradient_features = SpatialGradientFeatures(
                self.width, with_gradient_rotations=with_gradient_rotations)
            n_in += self.width
        hidden = [self.width, self.width] if mlp_hidden is None else list(mlp_hidden)
        self.mlp = MiniMLP([n_in] + hidden + [self.width], dropout=dropout)

    def forward(self, x: torch.Tensor, ops: Ops) -> torch.Tensor:
        x_diff = self.diffusion(x, ops)
        parts = [x, x_diff]
        if self.with_gradient_features:
            if not ops.has_gradients:
                name = getattr(ops, "name", "batch")
                raise ValueError(f"shape {name!r}: grad_x/grad_y are missing; compute the "
                                 "operators with gradients=True or build the network with "
                                 "with_gradient_features=False")
            n = x.shape[0]
            g = sparse_mm(ops.grad_xy, x_diff)  # (2n, C): [grad_x; grad_y] in one product
            parts.append(self.gradient_features(g[:n], g[n:]))
        return x + self.mlp(torch.cat(parts, dim=-1))


class DiffusionNet(nn.Module):
    """DiffusionNet: per-vertex features of a surface (or point cloud) from its operators.

    Parameters
    ----------
    in_channels : int, default=3
        Input size: 3 for ``xyz`` (the NCP default), or the number of HKS/WKS scales.
    out_channels : int, default=128
    width : int, default=128
    n_blocks : int, default=4
        The NCP supplement uses 4 blocks of width 128, xyz input, k=128, 128-d output.
    dropout : bool or float, default=False
        Dropout in the blocks' MLPs (``True``: p=0.5).
    last_activation : callable, optional
        Applied to the output (e.g. ``torch.nn.functional.log_softmax`` for segmentation).
    outputs_at : {"vertices", "global_mean"}, default="vertices"
        Per-vertex features ``(n, out_channels)`` or their mass-weighted mean
        ``(out_channels,)``.
    with_gradient_features : bool, default=True
    with_gradient_rotations : bool, default=True
        The complex-linear gradient features of the paper (see
        :class:`SpatialGradientFeatures`).
    mlp_hidden : sequence of int, optional
        Hidden sizes of every block's MLP (default ``[width, width]``).
    init_time : float, default=0.0
        Initial diffusion time of every channel.
    random_state : None, int, numpy or torch generator
        Seeds the weight initialisation without touching the global torch random state
        (the initialisation runs under :func:`~ncpkit.nn.tensors.seeded_global_rng`, one
        at a time across threads). Two networks built with the same integer have
        identical weights.

    Examples
    --------
    >>> net = DiffusionNet(in_channels=3, out_channels=16, width=32, n_blocks=2,
    ...                    random_state=0)
    >>> features = net(shape_tensors.xyz, shape_tensors)  # doctest: +SKIP
    """

    def __init__(self, in_channels: int = 3, out_channels: int = 128, width: int = 128,
                 n_blocks: int = 4, dropout: Union[bool, float] = False,
                 last_activation: Optional[Callable[[torch.Tensor], torch.Tensor]] = None,
                 outputs_at: str = "vertices", with_gradient_features: bool = True,
                 with_gradient_rotations: bool = True,
                 mlp_hidden: Optional[Sequence[int]] = None, init_time: float = 0.0,
                 random_state: Any = None) -> None:
        super().__init__()
        for nm, v in (("in_channels", in_channels), ("out_channels", out_channels),
                      ("width", width), ("n_blocks", n_blocks)):
            if int(v) != v or int(v) < (0 if nm == "n_blocks" else 1):
                raise ValueError(f"{nm} must be a positive integer, got {v!r}")
        if outputs_at not in ("vertices", "global_mean"):
            raise ValueError(f"outputs_at must be 'vertices' or 'global_mean', got {outputs_at!r}")
        if last_activation is not None and not callable(last_activation):
            raise ValueError("last_activation must be callable or None")
        self.in_channels = int(in_channels)
        self.out_channels = int(out_channels)
        self.width = int(width)
        self.n_blocks = int(n_blocks)
        self.outputs_at = outputs_at
        self.last_activation = last_activation
        with seeded_global_rng(as_seed(random_state)):
            self._build(dropout, with_gradient_features, with_gradient_rotations,
                        mlp_hidden, init_time)

    def _build(self, dropout, with_gradient_features, with_gradient_rotations, mlp_hidden,
               init_time) -> None:
        self.first_lin = nn.Linear(self.in_channels, self.width)
        self.blocks = nn.ModuleList([
            DiffusionNetBlock(self.width, mlp_hidden=mlp_hidden, dropout=dropout,
                              with_gradient_features=with_gradient_features,
                              with_gradient_rotations=with_gradient_rotations,
                              init_time=init_time)
            for _ in range(self.n_blocks)])
        self.last_lin = nn.Linear(self.width, self.out_channels)

    # -------------------------------------------------------------- forward
    def _check_input(self, x: Optional[torch.Tensor], st: ShapeTensors) -> torch.Tensor:
        if x is None:
            if self.in_channels != 3:
                raise ValueError(f"shape {st.name!r}: x=None means xyz input, but the network "
                                 f"expects {self.in_channels} channels")
            x = st.xyz
        x = torch.as_tensor(x)
        if x.dim() != 2 or x.shape[0] != st.n_vertices or x.shape[1] != self.in_channels:
            raise ValueError(f"shape {st.name!r}: input features must have shape "
                             f"({st.n_vertices}, {self.in_channels}), got {tuple(x.shape)}")
        return x.to(device=st.device, dtype=st.dtype)

    def _trunk(self, x: torch.Tensor, ops: Ops) -> torch.Tensor:
        x = self.first_lin(x)
        for block in self.blocks:
            x = block(x, ops)
        x = self.last_lin(x)
        if self.last_activation is not None:
            x = self.last_activation(x)
        return x

    def forward(self, x: Optional[torch.Tensor], shape_tensors: ShapeTensors) -> torch.Tensor:
        """Features of one shape.

        Parameters
        ----------
        x : torch.Tensor of shape (n, in_channels), or None
            Input features; ``None`` uses ``shape_tensors.xyz``.
        shape_tensors : ShapeTensors

        Returns
        -------
        torch.Tensor
            ``(n, out_channels)``, or ``(out_channels,)`` with ``outputs_at="global_mean"``.
        """
        if not isinstance(shape_tensors, ShapeTensors):
            raise ValueError("DiffusionNet.forward takes one ShapeTensors; use forward_many "
                             "for several shapes")
        x = self._check_input(x, shape_tensors)
        out = self._trunk(x, shape_tensors)
        if self.outputs_at == "global_mean":
            m = shape_tensors.mass
            out = (m[:, None] * out).sum(0) / m.sum()
        return out

    def forward_many(self, items: Sequence[tuple], batch: Optional[ShapeBatch] = None
                     ) -> list:
        """Features of several shapes (any vertex counts) in one pass.

        The shapes' vertices are concatenated so that the linear layers run once on the
        whole batch; diffusion is applied per shape and the gradients as one block-diagonal
        sparse product. The result equals ``[self(x, st) for x, st in items]``.

        Parameters
        ----------
        items : sequence of (x, ShapeTensors)
            ``x`` may be ``None`` (xyz input).
        batch : ShapeBatch, optional
            A prebuilt ``ShapeBatch`` of the same shapes, to reuse its block-diagonal
            gradient across calls (built here when omitted).

        Returns
        -------
        list of torch.Tensor
            One ``(n_i, out_channels)`` (or ``(out_channels,)``) tensor per shape.
        """
        items = list(items)
        if not items:
            return []
        if batch is None:
            batch = ShapeBatch([st for _, st in items])
        elif len(batch) != len(items) or any(a is not b for a, b in
                                            zip(batch.shapes, (st for _, st in items))):
            raise ValueError("batch must hold exactly the ShapeTensors of items, in order")
        xs = [self._check_input(x, st) for x, st in items]
        out = batch.split(self._trunk(torch.cat(xs, 0), batch))
        if self.outputs_at == "global_mean":
            out = [(st.mass[:, None] * o).sum(0) / st.mass.sum()
                   for o, st in zip(out, batch.shapes)]
        return out
