"""Where on a shape saved maps fail: per-vertex errors of each shape, and a figure.

Reads a maps file of ``benchmarks/ncp_meshes.py --save-maps`` and one of its groups
(``--dataset``, ``--method``) and scores every saved map (geodesic error x100 at the
ground-truth correspondences; heat geodesics from the disk cache all benchmarks share).
At each vertex of each shape it averages the errors of its pairs' maps there (an error
counts at its source vertex and at the target vertex the truth names). A row per shape
gives the mean error of its pairs, the share of its vertices whose mean error is above
``--bad`` (default 20) and that share in each tenth of the shape's height along ``--up``
(``bad_by_height``, lowest first): which part of a body its maps get wrong. The
``--worst`` shapes (default 2) are drawn coloured by that error, seen along two
horizontal axes (FAUST_r: from the front, +z, and the side, -x), into
``doc/<name>.png``. A first row scores the whole group (it equals the benchmark's row for
the same maps).

Usage::

    python benchmarks/where_maps_fail.py \\
        --maps ~/.cache/ncpkit/maps/ncp_faust_scape_a_supzp_seed0_maps.npz \\
        --dataset "SCAPE_a (trained on FAUST_r)" --method "stage 2 repeated (NN)" \\
        --name where_maps_fail_scape_a
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _common import DEFAULT_DATA, load_maps, print_table, start_run, write_results  # noqa: E402
from refine_maps import dataset_key, load_by_name  # noqa: E402

AXES = {"x": 0, "y": 1, "z": 2}
#: ``--up`` values: an axis, or its opposite (SMAL_r's feet point to +y: ``-y``)
UP_CHOICES = [*AXES, *(f"-{a}" for a in AXES)]


def up_direction(text: str) -> tuple[int, float]:
    """``(axis index, sign)`` of an ``--up`` value (``"-y"`` -> ``(1, -1.0)``)."""
    return AXES[text.lstrip("-")], -1.0 if text.startswith("-") else 1.0


def per_vertex_errors(maps: dict, shapes: list, cache) -> tuple[dict, dict]:
    """``({i: (n_i,) mean error x100 at each vertex of shape i, NaN where no ground truth
    reaches}, {(s, t): mean error x100})``. A map's error at a ground-truth correspondence
    counts at its source vertex and at the target vertex the truth names, so every pair
    speaks of both its shapes."""
    from ncpkit.metrics import ground_truth_pairs, point_errors

    total = {i: np.zeros(sh.n_vertices) for i, sh in enumerate(shapes)}
    count = {i: np.zeros(sh.n_vertices) for i, sh in enumerate(shapes)}
    pair_means = {}
    for (s, t), errors in point_errors(maps, shapes, cache=cache).items():
        errors = errors * 100
        pair_means[(s, t)] = float(errors.mean())
        for i, rows in zip((s, t), ground_truth_pairs(shapes[s], shapes[t])):
            np.add.at(total[i], rows, errors)
            np.add.at(count[i], rows, 1)
    per = {i: np.where(count[i] > 0, total[i] / np.maximum(count[i], 1), np.nan)
           for i in total if count[i].any()}
    return per, pair_means


def bad_by_height(values: np.ndarray, vertices: np.ndarray, up: tuple[int, float],
                  bad: float) -> list:
    """The share of vertices with ``values > bad`` in each tenth of the height along ``up``
    (``(axis, sign)``; height deciles of the vertices that have a value), lowest first."""
    known = ~np.isnan(values)
    h = up[1] * vertices[known, up[0]]
    edges = np.quantile(h, np.linspace(0.0, 1.0, 11))
    tenth = np.clip(np.searchsorted(edges, h, side="right") - 1, 0, 9)
    worse = values[known] > bad
    return [round(float(worse[tenth == i].mean()), 3) if np.any(tenth == i) else None
            for i in range(10)]


def draw(shapes: list, per: dict, worst: list, up: tuple[int, float], bad: float,
         title: str):
    """Two views of each of the ``worst`` shapes coloured by their per-vertex error."""
    from ncpkit.viz import plot_shape
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(3.2 * 2 * len(worst), 4.2))
    # matplotlib's vertical axis is its z: turn ``up`` there (a proper rotation; with y up
    # and z to the front, as FAUST_r, the front faces matplotlib's x)
    order = {0: [1, 2, 0], 1: [2, 0, 1], 2: [0, 1, 2]}[up[0]]
    flip = np.array([up[1], 1.0, up[1]])  # a downward axis: half a turn about the view's y
    # seen from matplotlib's +x, then from its -y, named in the shapes' own axes
    views = ((0.0, f"from {'+' if flip[0] > 0 else '-'}{'xyz'[order[0]]}"),
             (-90.0, f"from -{'xyz'[order[1]]}"))
    for j, s in enumerate(worst):
        shown = shapes[s].with_vertices(shapes[s].vertices[:, order] * flip)
        values = np.nan_to_num(per[s], nan=0.0)
        for v, (azim, side) in enumerate(views):
            ax = fig.add_subplot(1, 2 * len(worst), 2 * j + v + 1, projection="3d")
            plot_shape(shown, values, ax=ax, cmap="magma_r", vmin=0.0, vmax=2 * bad,
                       view=(10.0, azim), colorbar=(j == len(worst) - 1 and v == 1),
                       title=f"{shapes[s].name} ({side})")
    fig.suptitle(title, fontsize=9)
    return fig


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--maps", type=Path, required=True, help="a --save-maps file (.npz)")
    p.add_argument("--dataset", required=True, help="the group's dataset label")
    p.add_argument("--method", required=True, help="the group's method label")
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--up", choices=UP_CHOICES, default="y",
                   help="the shapes' up direction as loaded (default y; SMAL_r: -y)")
    p.add_argument("--bad", type=float, default=20.0,
                   help="a vertex's mean error x100 above this counts as failed")
    p.add_argument("--worst", type=int, default=2, help="shapes to draw (0: no figure)")
    p.add_argument("--out", type=Path, default=HERE.parent / "doc")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--name", default="where_maps_fail")
    args = p.parse_args(argv)
    if not start_run(args):
        return 2
    from ncpkit.metrics import GeodesicCache
    from ncpkit.viz import save_figure

    saved, _ = load_maps(args.maps)
    if (args.dataset, args.method) not in saved:
        known = sorted(f"{d!r} / {m!r}" for d, m in saved)
        p.error(f"no group {args.dataset!r} / {args.method!r} in {args.maps}; it holds: "
                + "; ".join(known))
    names, maps = saved[(args.dataset, args.method)]
    by_name = load_by_name(args.data, dataset_key(args.dataset))
    shapes = [by_name[n] for n in names]
    up = up_direction(args.up)
    t0 = time.perf_counter()
    cache = GeodesicCache("heat", max_bytes=4 * 2**30, disk=True)
    per, pair_means = per_vertex_errors(maps, shapes, cache)
    seconds = round(time.perf_counter() - t0, 1)
    base = {"dataset": args.dataset, "method": args.method, "geodesics": "heat",
            "maps": args.maps.name}
    rows = [{**base, "metric": "mean_geodesic_error_x100",
             "value": round(float(np.mean(list(pair_means.values()))), 3),
             "n_pairs": len(pair_means), "seconds": seconds}]
    involving = {s: [e for pair, e in pair_means.items() if s in pair] for s in per}
    ranked = sorted(per, key=lambda s: -np.mean(involving[s]))
    for s in ranked:
        known = per[s][~np.isnan(per[s])]
        rows.append({**base, "metric": "mean_geodesic_error_x100_of_its_pairs",
                     "shape": shapes[s].name, "value": round(float(np.mean(involving[s])), 3),
                     "n_pairs": len(involving[s]), "bad": args.bad,
                     "bad_fraction": round(float(np.mean(known > args.bad)), 3),
                     "bad_by_height": bad_by_height(per[s], shapes[s].vertices, up, args.bad),
                     "seconds": 0.0})
    print_table(rows, ["metric", "shape", "value", "n_pairs", "bad_fraction"])
    if args.worst:
        worst = ranked[:args.worst]
        fig = draw(shapes, per, worst, up, args.bad,
                   f"{args.dataset}, {args.method}: mean error x100 of each vertex's maps "
                   f"(colour range 0-{2 * args.bad:g})")
        print(save_figure(fig, args.out / f"{args.name}.png", overwrite=args.overwrite))
    print(write_results(args.name, rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
