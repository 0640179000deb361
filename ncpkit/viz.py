"""Plots of shapes, maps and error curves (matplotlib; the optional ``viz`` extra).

Every function returns a :class:`matplotlib.figure.Figure` and works headless (Agg).
Meshes are drawn as one :class:`~mpl_toolkits.mplot3d.art3d.Poly3DCollection` with
per-face colours (fast enough for tens of thousands of faces); point clouds as a scatter.
"""

from __future__ import annotations

import os
import textwrap
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from .metrics import princeton_auc, princeton_curve
from .shape import Shape
from .validation import check_p2p

__all__ = ["plot_shape", "plot_map", "plot_princeton", "save_figure", "xyz_colors"]


def _mpl():
    try:
        import matplotlib
        import matplotlib.pyplot as plt  # noqa: F401
    except ImportError:
        raise ImportError("ncpkit.viz needs matplotlib: pip install 'ncpkit[viz]' "
                          "(or pip install matplotlib)") from None
    return matplotlib


def xyz_colors(shape: Shape) -> np.ndarray:
    """A smooth per-vertex RGB colour from the vertex coordinates (each axis rescaled to
    [0.1, 0.9]); used to show a map by colour transfer."""
    v = np.asarray(shape.vertices, dtype=float)
    lo, hi = v.min(axis=0), v.max(axis=0)
    return 0.1 + 0.8 * (v - lo) / np.maximum(hi - lo, 1e-12)


def _vertex_colors(values: Optional[np.ndarray], n: int, cmap: str, vmin, vmax, name: str):
    """(n, 3|4) RGBA colours from scalars, or pass through RGB(A) colours."""
    import matplotlib

    if values is None:
        return np.tile([0.75, 0.75, 0.8, 1.0], (n, 1))
    vals = np.asarray(values, dtype=float)
    if vals.shape[0] != n:
        raise ValueError(f"values for shape {name!r} must have one row per vertex ({n}), "
                         f"got {vals.shape[0]}")
    if vals.ndim == 2 and vals.shape[1] in (3, 4):
        return np.clip(vals, 0.0, 1.0)
    if vals.ndim != 1:
        raise ValueError(f"values for shape {name!r} must be (n,) scalars or (n, 3|4) "
                         f"colours, got shape {vals.shape}")
    lo = np.nanmin(vals) if vmin is None else vmin
    hi = np.nanmax(vals) if vmax is None else vmax
    norm = matplotlib.colors.Normalize(vmin=lo, vmax=hi if hi > lo else lo + 1.0)
    return matplotlib.colormaps[cmap](norm(vals))


def _draw(ax, shape: Shape, colors: np.ndarray, point_size: float, edges: bool,
          view: Optional[tuple]) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    v = shape.vertices
    if shape.is_mesh:
        f = shape.faces
        face_col = colors[f].mean(axis=1)
        # simple headlight shading so the 3D form is readable
        n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        elev, azim = view if view is not None else (20.0, -60.0)
        e, a = np.radians(elev), np.radians(azim)
        light = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        shade = 0.55 + 0.45 * np.abs(n @ light)
        face_col = face_col.copy()
        face_col[:, :3] *= shade[:, None]
        coll = Poly3DCollection(v[f], facecolors=face_col,
                                edgecolors=(0, 0, 0, 0.15) if edges else "none",
                                linewidths=0.1 if edges else 0.0)
        ax.add_collection3d(coll)
    else:
        ax.scatter(v[:, 0], v[:, 1], v[:, 2], c=colors, s=point_size, depthshade=False,
                   linewidths=0)
    lo, hi = v.min(axis=0), v.max(axis=0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1))
    if view is not None:
        ax.view_init(elev=view[0], azim=view[1])
    ax.set_axis_off()


def plot_shape(shape: Shape, values: Optional[Any] = None, ax=None, *, cmap: str = "viridis",
               vmin: Optional[float] = None, vmax: Optional[float] = None,
               title: Optional[str] = None, view: Optional[tuple] = (20.0, -60.0),
               point_size: float = 2.0, edges: bool = False, colorbar: bool = False):
    """Draw a mesh or point cloud, optionally coloured by per-vertex values.

    Parameters
    ----------
    shape : Shape
    values : array-like, optional
        ``(n,)`` scalars (mapped through ``cmap``) or ``(n, 3|4)`` RGB(A) colours in [0, 1].
    ax : mpl_toolkits.mplot3d.Axes3D, optional
        Draw into this axes; a new figure is made otherwise.
    cmap : str, default="viridis"
    vmin, vmax : float, optional
        Colour range of scalar values.
    title : str, optional
        Default: the shape's name.
    view : (elev, azim), default=(20, -60)
    point_size : float, default=2.0
        Marker size for point clouds.
    edges : bool, default=False
        Draw mesh edges.
    colorbar : bool, default=False
        Add a colour bar (scalar values only).

    Returns
    -------
    matplotlib.figure.Figure
    """
    _mpl()
    import matplotlib.pyplot as plt

    if not isinstance(shape, Shape):
        raise TypeError(f"plot_shape expects a Shape, got {type(shape).__name__}")
    if ax is None:
        fig = plt.figure(figsize=(4, 4))
        ax = fig.add_subplot(projection="3d")
    else:
        fig = ax.figure
    colors = _vertex_colors(values, shape.n_vertices, cmap, vmin, vmax, shape.name)
    _draw(ax, shape, colors, point_size, edges, view)
    ax.set_title(shape.name if title is None else title)
    if colorbar and values is not None and np.asarray(values).ndim == 1:
        import matplotlib

        vals = np.asarray(values, dtype=float)
        sm = matplotlib.cm.ScalarMappable(
            norm=matplotlib.colors.Normalize(np.nanmin(vals) if vmin is None else vmin,
                                             np.nanmax(vals) if vmax is None else vmax),
            cmap=cmap)
        fig.colorbar(sm, ax=ax, shrink=0.6)
    return fig


def plot_map(shape_s: Shape, shape_t: Shape, p2p_st: Any, *, colors_t: Optional[Any] = None,
             titles: Optional[Sequence[str]] = None, view: Optional[tuple] = (20.0, -60.0),
             figsize: tuple = (8, 4), point_size: float = 2.0):
    """Show a map by colour transfer: colour ``t`` smoothly, pull the colours back to ``s``.

    Parameters
    ----------
    shape_s, shape_t : Shape
    p2p_st : array-like of int, shape (n_s,)
        Map from ``shape_s`` to ``shape_t``: vertex ``i`` of ``s`` gets the colour of
        vertex ``p2p_st[i]`` of ``t``.
    colors_t : array-like, optional
        ``(n_t, 3)`` colours of the target; default :func:`xyz_colors` of ``shape_t``.
    titles : (str, str), optional
    view : (elev, azim)
    figsize : tuple
    point_size : float

    Returns
    -------
    matplotlib.figure.Figure
        Two 3D axes: the source (transferred colours) and the target.
    """
    _mpl()
    import matplotlib.pyplot as plt

    p2p = check_p2p(p2p_st, shape_s.n_vertices, shape_t.n_vertices,
                    name=f"map from shape {shape_s.name!r} to shape {shape_t.name!r}")
    ct = xyz_colors(shape_t) if colors_t is None else np.asarray(colors_t, dtype=float)
    if ct.shape[0] != shape_t.n_vertices or ct.ndim != 2 or ct.shape[1] not in (3, 4):
        raise ValueError(f"colors_t must be ({shape_t.n_vertices}, 3|4) colours of shape "
                         f"{shape_t.name!r}, got {ct.shape}")
    fig = plt.figure(figsize=figsize)
    names = titles or (f"{shape_s.name} (pulled back)", shape_t.name)
    ax_s = fig.add_subplot(1, 2, 1, projection="3d")
    ax_t = fig.add_subplot(1, 2, 2, projection="3d")
    plot_shape(shape_s, ct[p2p], ax=ax_s, title=names[0], view=view, point_size=point_size)
    plot_shape(shape_t, ct, ax=ax_t, title=names[1], view=view, point_size=point_size)
    return fig


def plot_princeton(curves: Mapping[str, Any], ax=None, *, thresholds: Optional[Any] = None,
                   title: str = "Princeton benchmark", show_auc: bool = True):
    """Cumulative geodesic-error curves.

    Parameters
    ----------
    curves : dict {label: errors or (thresholds, fraction)}
        Per-point errors in unit-area units (from :func:`ncpkit.metrics.geodesic_errors`),
        or a curve from :func:`ncpkit.metrics.princeton_curve`.
    ax : matplotlib Axes, optional
    thresholds : array-like, optional
        For raw errors; default ``linspace(0, 0.25, 101)``.
    title : str
    show_auc : bool, default=True
        Append the normalised area under the curve to each label.

    Returns
    -------
    matplotlib.figure.Figure
    """
    _mpl()
    import matplotlib.pyplot as plt

    if not isinstance(curves, Mapping) or not curves:
        raise ValueError("curves must be a non-empty dict {label: errors or (thr, frac)}")
    if ax is None:
        fig, ax = plt.subplots(figsize=(5, 4))
    else:
        fig = ax.figure
    for label, c in curves.items():
        if isinstance(c, tuple) and len(c) == 2:
            thr, frac = (np.asarray(a, float) for a in c)
        else:
            thr, frac = princeton_curve(c, thresholds)
        lab = f"{label} (AUC {princeton_auc((thr, frac)):.3f})" if show_auc else str(label)
        # long labels wrapped, so that the legend stays inside the axes
        ax.plot(thr, frac, label=textwrap.fill(lab, 44))
    ax.set_xlabel("geodesic error (unit-area units)")
    ax.set_ylabel("fraction of correspondences")
    ax.set_ylim(0, 1.01)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize="small")
    ax.set_title(title)
    return fig


def save_figure(fig, path: "str | os.PathLike[str]", *, overwrite: bool = False,
                dpi: int = 120) -> str:
    """Save a figure; refuses to replace an existing file unless ``overwrite=True``.

    Returns
    -------
    str
        The path written.
    """
    path = os.fspath(path)
    if os.path.exists(path) and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise FileNotFoundError(f"folder does not exist: {parent}")
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    return path
