"""On-the-fly data augmentation of vertex positions (NCP supplement, last paragraph of
"Implementation details"): a random rotation, a random scaling in [0.9, 1.1] and Gaussian
jitter of standard deviation 0.01 on every point.

Only the network *input* is augmented; a shape's intrinsic operators stay those of the
original shape. Rotations and scalings act about the origin: centre shapes first
(:meth:`ncpkit.Shape.normalized` does).
"""

from __future__ import annotations

import math
from typing import Any, Optional, Tuple, Union

import torch

from .tensors import torch_generator

__all__ = ["augment", "random_rotation"]

_AXES = {"x": 0, "y": 1, "z": 2}


def random_rotation(generator: Any = None, mode: str = "so3", up_axis: Union[str, int] = "y",
                    dtype: torch.dtype = torch.float32, max_angle: float = math.pi
                    ) -> torch.Tensor:
    """A random 3x3 rotation matrix.

    Parameters
    ----------
    generator : None, int or torch.Generator
    mode : {"so3", "up"}, default="so3"
        ``"so3"``: uniform (Haar) on SO(3), from a uniformly distributed unit quaternion;
        ``"up"``: a rotation about ``up_axis`` by a uniform angle in [0, 2 pi).
    up_axis : {"x", "y", "z"} or int, default="y"
        The vertical axis for ``mode="up"`` (FAUST and SCAPE are y-up).
    dtype : torch.dtype, default=torch.float32
    max_angle : float, default=pi
        ``mode="up"`` only: the angle is uniform in ``[-max_angle, max_angle]`` (radians)
        instead of the full turn, e.g. to make a network tolerant of the residual headings
        an aligner leaves without teaching it to ignore the heading altogether.

    Returns
    -------
    torch.Tensor of shape (3, 3)
        ``R`` with ``R^T R = I`` and ``det R = 1``; points rotate as ``x @ R.T``.

    Examples
    --------
    >>> R = random_rotation(0, "up", "z", max_angle=math.radians(30))
    >>> bool(abs(math.degrees(math.atan2(R[1, 0], R[0, 0]))) <= 30)
    True
    """
    g = torch_generator(generator)
    if not 0 <= max_angle <= math.pi:
        raise ValueError(f"max_angle must be in [0, pi] radians, got {max_angle}")
    if mode == "so3" and max_angle < math.pi:
        raise ValueError("max_angle bounds the rotation about the up axis (mode='up'); "
                         "mode='so3' draws uniformly on SO(3)")
    if mode == "so3":
        q = torch.randn(4, generator=g, dtype=torch.float64)
        w, x, y, z = (q / q.norm()).tolist()
        R = torch.tensor([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ], dtype=torch.float64)
    elif mode == "up":
        ax = _AXES.get(up_axis, up_axis) if isinstance(up_axis, str) else int(up_axis)
        if ax not in (0, 1, 2):
            raise ValueError(f"up_axis must be 'x', 'y', 'z' or 0, 1, 2, got {up_axis!r}")
        u = float(torch.rand(1, generator=g, dtype=torch.float64))
        # the full turn as [0, 2 pi) (the same draws as before max_angle existed)
        theta = u * 2 * math.pi if max_angle >= math.pi else (2 * u - 1) * max_angle
        c, s = torch.cos(torch.tensor(theta)), torch.sin(torch.tensor(theta))
        i, j = [a for a in range(3) if a != ax]
        R = torch.eye(3, dtype=torch.float64)
        # rotation in the (i, j) plane, right-handed about the axis ax
        sign = 1.0 if (j - i) % 3 == 1 else -1.0
        R[i, i], R[j, j] = c, c
        R[i, j], R[j, i] = -sign * s, sign * s
    else:
        raise ValueError(f"mode must be 'so3' or 'up', got {mode!r}")
    return R.to(dtype)


def augment(xyz: torch.Tensor, generator: Any = None, rotate: Union[bool, str] = True,
            scale: Optional[Tuple[float, float]] = (0.9, 1.1), jitter: Optional[float] = 0.01,
            up_axis: Union[str, int] = "y", return_transform: bool = False,
            max_angle: float = math.pi):
    """Randomly rotate, scale and jitter a point set.

    ``out = s * xyz @ R.T + sigma * noise``.

    Parameters
    ----------
    xyz : torch.Tensor of shape (n, 3)
    generator : None, int or torch.Generator
        Source of randomness (``None``: torch's global generator). Draws are made on the
        CPU and moved to ``xyz``'s device, so results do not depend on the device.
    rotate : bool or {"so3", "up"}, default=True
        ``True`` or ``"so3"``: uniform random rotation; ``"up"``: about ``up_axis`` only;
        ``False``: none.
    scale : (float, float) or None, default=(0.9, 1.1)
        Uniform range of the isotropic scale factor; ``None`` for no scaling.
    jitter : float or None, default=0.01
        Standard deviation of the per-point Gaussian noise; ``None`` or 0 for none.
    up_axis : {"x", "y", "z"} or int, default="y"
    return_transform : bool, default=False
        Also return ``(R, s)``.
    max_angle : float, default=pi
        With ``rotate="up"``: the largest angle (radians) of the rotation
        (:func:`random_rotation`).

    Returns
    -------
    torch.Tensor of shape (n, 3), or (tensor, (R, s)) with ``return_transform``.
    """
    xyz = torch.as_tensor(xyz)
    if xyz.dim() != 2 or xyz.shape[1] != 3:
        raise ValueError(f"xyz must have shape (n, 3), got {tuple(xyz.shape)}")
    if not xyz.dtype.is_floating_point:
        xyz = xyz.to(torch.float32)
    g = torch_generator(generator)
    dev, dt = xyz.device, xyz.dtype
    if rotate is True:
        rotate = "so3"
    R = (random_rotation(g, rotate, up_axis, dtype=dt, max_angle=max_angle) if rotate
         else torch.eye(3, dtype=dt)).to(dev)
    s = 1.0
    if scale is not None:
        lo, hi = float(scale[0]), float(scale[1])
        if not 0 < lo <= hi:
            raise ValueError(f"scale must be a range (low, high) with 0 < low <= high, "
                             f"got {scale}")
        s = lo + (hi - lo) * float(torch.rand(1, generator=g, dtype=torch.float64))
    out = s * (xyz @ R.T)
    if jitter:
        if jitter < 0:
            raise ValueError(f"jitter must be non-negative, got {jitter}")
        out = out + float(jitter) * torch.randn(xyz.shape, generator=g, dtype=dt).to(dev)
    return (out, (R, s)) if return_transform else out
