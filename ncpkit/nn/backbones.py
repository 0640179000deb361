"""One factory for every feature network an estimator can train (:func:`build_network`).

``"diffusionnet"`` is the spectral surface network of the NCP supplement for meshes
(:class:`~ncpkit.nn.DiffusionNet`: it reads the operators of a shape, mesh or cloud);
the others are the point-cloud backbones of :mod:`ncpkit.nn.point_nets`, which read
only the positions (and so run on meshes too, ignoring the faces). All of them are
called the same way, ``net(x, shape_tensors)``, and are seeded by ``random_state``.
"""

from __future__ import annotations

from typing import Any, Optional

import torch

from .diffusion_net import DiffusionNet
from .point_nets import DGCNN, PointMLP, PointNet2, ResidualMLP

__all__ = ["BACKBONES", "POINT_BACKBONES", "build_network"]

#: The backbone names :func:`build_network` (and the estimators' ``backbone``) accept.
BACKBONES = ("diffusionnet", "pointmlp", "dgcnn", "pointnet2", "residual_mlp")
#: Those that read only point positions (no operators, no faces).
POINT_BACKBONES = ("pointmlp", "dgcnn", "pointnet2", "residual_mlp")

_POINT_CLASSES = {"pointmlp": PointMLP, "dgcnn": DGCNN, "pointnet2": PointNet2,
                  "residual_mlp": ResidualMLP}


def build_network(backbone: str = "diffusionnet", in_channels: int = 3,
                  out_channels: int = 128, *, width: int = 128, n_blocks: int = 4,
                  dropout: float = 0.0, random_state: Any = None,
                  params: Optional[dict] = None) -> torch.nn.Module:
    """A freshly initialised feature network.

    Parameters
    ----------
    backbone : {"diffusionnet", "pointmlp", "dgcnn", "pointnet2", "residual_mlp"}
    in_channels, out_channels : int, default=(3, 128)
    width, n_blocks : int, default=(128, 4)
        The size of DiffusionNet and of the residual MLP; the other backbones have
        their own size parameters (their defaults, or ``params``).
    dropout : float, default=0.0
        DiffusionNet's MLP dropout, or the dropout of a point backbone's head.
    random_state : None, int, numpy or torch generator
        Seeds the initialisation (same integer, same weights).
    params : dict, optional
        More keyword arguments of the backbone's class (e.g. PointMLP's ``embed_dim``,
        or :data:`~ncpkit.nn.POINTMLP_AUTHORS_CONFIG`); they override the above.

    Returns
    -------
    torch.nn.Module
        Called as ``net(x, shape_tensors)`` -> ``(n, out_channels)``.

    Examples
    --------
    >>> net = build_network("pointmlp", 3, 16, random_state=0)
    >>> type(net).__name__, net.out_channels
    ('PointMLP', 16)
    >>> build_network("residual_mlp", 3, 8, width=16, n_blocks=2).width
    16
    """
    if backbone not in BACKBONES:
        raise ValueError(f"backbone must be one of {BACKBONES}, got {backbone!r}")
    kw: dict = {"random_state": random_state}
    if backbone == "diffusionnet":
        kw.update(width=width, n_blocks=n_blocks, dropout=dropout or False)
        kw.update(params or {})
        return DiffusionNet(in_channels, out_channels, **kw)
    kw["dropout"] = float(dropout or 0.0)
    if backbone == "residual_mlp":
        kw.update(width=width, n_blocks=n_blocks)
    kw.update(params or {})
    try:
        return _POINT_CLASSES[backbone](in_channels, out_channels, **kw)
    except TypeError as exc:  # an unknown keyword in params
        raise ValueError(f"backbone {backbone!r}: {exc}") from None
