"""How much the geodesic method moves the error figures: heat method against exact (MMP).

Every figure of the project is a mean geodesic error measured with the heat method
(potpourri3d); the literature's tables use exact or fast-marching distances. This
benchmark measures the difference where it matters, at the small distances that the
errors of good maps are made of:

1. **Per distance.** Rows of heat and exact distances (``tvb-gdist``, full MMP rows) from
   ``--sources`` random vertices of ``--shapes`` test shapes per dataset; the mean ratio
   heat / exact in bins of exact distance (x100, unit area), and the bins' share of all
   distances.
2. **Per map.** Label-free axiomatic maps of every test pair (``DescriptorMatcher("wks",
   solver="energy", lam_orient=1.0)``, then ZoomOut 20 -> ``--zoomout`` in steps of 5 on
   1000 samples per shape), scored with the heat method and with ``exact_near`` (exact MMP distances
   within a tenth of ``sqrt(area)`` of each vertex, heat beyond:
   :class:`ncpkit.geometry.GeodesicSolver`); before that, ``exact_near`` rows are checked
   against full exact rows on the part-1 sources.

Rows of part 2 carry both means and their ratio. Needs the ``exact`` extra
(``pip install tvb-gdist``).

Usage::

    python benchmarks/geodesic_protocol.py --data ../shared/data [--datasets FAUST_r SMAL_r]
        [--shapes 3] [--sources 20] [--zoomout 128] [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import DEFAULT_DATA, print_table, start_run, write_results  # noqa: E402
from refine_maps import LOADERS  # noqa: E402

BINS = [(0, 1), (1, 2), (2, 3), (3, 5), (5, 10), (10, 30), (30, np.inf)]


def per_distance(label, shapes, n_shapes, n_sources, seed=0):
    """Part 1: heat / exact by bins of exact distance; also checks ``exact_near``."""
    from ncpkit.geometry import GeodesicSolver

    rng = np.random.default_rng(seed)
    heat, exact, worst = [], [], 0.0
    t0 = time.perf_counter()
    for sh in shapes[:n_shapes]:
        src = rng.choice(sh.n_vertices, n_sources, replace=False)
        e = GeodesicSolver(sh, "exact").rows(src)
        near_solver = GeodesicSolver(sh, "exact_near")
        near = near_solver.rows(src)
        inside = e < near_solver.near_radius * np.sqrt(sh.area) * (1 - 1e-9)
        worst = max(worst, float(np.abs(near[inside] - e[inside]).max()))
        heat.append(GeodesicSolver(sh, "heat").rows(src).ravel() / np.sqrt(sh.area))
        exact.append(e.ravel() / np.sqrt(sh.area))
    seconds = time.perf_counter() - t0
    h, e = 100 * np.concatenate(heat), 100 * np.concatenate(exact)
    print(f"{label}: exact_near against exact within the radius: max |diff| {worst:.2e}")
    rows = []
    for lo, hi in BINS:
        m = (e > lo) & (e <= hi)
        if not m.any():
            continue
        rows.append({"dataset": label, "method": f"heat / exact, exact distance in ({lo}, {hi}]",
                     "metric": "mean ratio", "value": round(float(np.mean(h[m] / e[m])), 4),
                     "seconds": round(seconds, 1), "share": round(float(m.mean()), 4),
                     "mean_difference_x100": round(float(np.mean(h[m] - e[m])), 4),
                     "n_distances": int(m.sum()), "n_shapes": min(n_shapes, len(shapes)),
                     "n_sources": n_sources, "exact_near_max_deviation": worst})
    return rows


def per_map(label, shapes, zoomout):
    """Part 2: axiomatic maps of all test pairs, scored with heat and exact_near."""
    from ncpkit.estimators import DescriptorMatcher
    from ncpkit.metrics import GeodesicCache, pair_errors

    pairs = [(s, t) for s in range(len(shapes)) for t in range(s + 1, len(shapes))]
    caches = {g: GeodesicCache(g, max_bytes=4 * 2**30, disk=True)
              for g in ("heat", "exact_near")}
    rows = []
    for zo in (None, zoomout):
        t0 = time.perf_counter()
        m = DescriptorMatcher("wks", solver="energy", lam_orient=1.0, zoomout=zo,
                              zoomout_step=5, zoomout_subsample=1000).fit(shapes)
        maps = dict(m.match(shapes, pairs).items())
        seconds = time.perf_counter() - t0
        name = "WKS + FMAP (energy, orientation term)" + (f" + ZoomOut {zo}" if zo else "")
        means = {}
        for geodesic, cache in caches.items():
            t1 = time.perf_counter()
            errs = np.array(list(pair_errors(maps, shapes, pairs=pairs, cache=cache).values()))
            means[geodesic] = errs
            rows.append({"dataset": label, "method": name, "metric": "geodesic_error_x100",
                         "value": round(float(errs.mean()), 3), "seconds": round(seconds, 1),
                         "median": round(float(np.median(errs)), 3), "n_pairs": len(pairs),
                         "geodesics": geodesic,
                         "evaluation_seconds": round(time.perf_counter() - t1, 1)})
            print(f"  {label} {name:<48} {geodesic:<10} {errs.mean():7.3f}", flush=True)
        ratio = means["exact_near"] / means["heat"]
        rows.append({"dataset": label, "method": name, "metric": "exact_near / heat",
                     "value": round(float(means["exact_near"].mean() / means["heat"].mean()), 4),
                     "seconds": round(seconds, 1), "n_pairs": len(pairs),
                     "per_pair_ratio_range": [round(float(ratio.min()), 4),
                                              round(float(ratio.max()), 4)]})
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--datasets", nargs="+", default=["FAUST_r", "SMAL_r"],
                   choices=sorted(LOADERS))
    p.add_argument("--shapes", type=int, default=3, help="part 1: shapes per dataset")
    p.add_argument("--sources", type=int, default=20, help="part 1: sources per shape")
    p.add_argument("--zoomout", type=int, default=128, help="part 2: ZoomOut's final size")
    p.add_argument("--maps-datasets", nargs="*", default=["FAUST_r"],
                   help="part 2 runs on these (all their test pairs)")
    p.add_argument("--quick", action="store_true", help="6 test shapes (15 pairs) in part 2")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--name", default=None)
    args = p.parse_args(argv)
    if not start_run(args):
        return 2
    try:
        import gdist  # noqa: F401
    except ImportError:
        print("needs tvb-gdist (pip install tvb-gdist, or the 'exact' extra)")
        return 2
    import ncpkit.datasets as ds

    rows = []
    for label in args.datasets:
        shapes = getattr(ds, LOADERS[label])(args.data / label, split="test").shapes
        rows += per_distance(label, shapes, args.shapes, args.sources)
        if label in args.maps_datasets:
            rows += per_map(label, shapes[:6] if args.quick else shapes, args.zoomout)
    print_table(rows, columns=["dataset", "method", "metric", "value", "share", "n_pairs",
                               "geodesics"])
    name = args.name or ("geodesic_protocol_quick" if args.quick else "geodesic_protocol")
    print(write_results(name, rows, argv=[sys.argv[0], *(argv or sys.argv[1:])]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
