"""What a refinement does to the true map: the ceiling of ZoomOut, an oracle study.

Every label-free refinement of the project is ZoomOut, and on FAUST_r's test pairs it
ends near the same error whatever it starts from (stage-2 maps at 2.10 or at 1.84 both
end at 1.74 with dense ZoomOut 128). This script starts it from the ground truth itself
(:func:`ncpkit.metrics.ground_truth_map`: each vertex goes where its nearest ground-truth
vertex goes), on every pair ``s < t`` of a split, and scores the result: the error a
refinement's fixed point costs on its own, a floor that no starting map can beat. It
reads the labels, so its rows are labelled "oracle" and are never a method's figure.

Refinements are those of ``refine_maps.py`` (``--methods``: ``none``, ``zoomout:K``,
``@sourceN``, ``@dense``, ...), scored with each of ``--geodesics``.

Usage::

    python benchmarks/zoomout_ceiling.py --data ../shared/data --dataset FAUST_r \\
        --methods none,zoomout:128@source1000 --geodesics heat,exact_near
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import DEFAULT_DATA, print_table, start_run, write_results  # noqa: E402
from refine_maps import LOADERS, geodesic_methods, refine_each  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--dataset", default="FAUST_r", choices=sorted(LOADERS))
    p.add_argument("--split", default="test", choices=["train", "test"])
    p.add_argument("--methods", default="none,zoomout:128@source1000")
    p.add_argument("--geodesics", default="heat")
    p.add_argument("--quick", action="store_true", help="the first 6 shapes (15 pairs)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--name", default=None)
    args = p.parse_args(argv)
    geodesics = geodesic_methods(p, args.geodesics)
    if not start_run(args):
        return 2
    import ncpkit.datasets as ds
    from ncpkit.metrics import GeodesicCache, ground_truth_map, pair_errors

    loader = getattr(ds, LOADERS[args.dataset])
    shapes = loader(args.data / args.dataset, split=args.split).shapes
    shapes = shapes[:6] if args.quick else shapes
    pairs = [(s, t) for s in range(len(shapes)) for t in range(s + 1, len(shapes))]
    truth = {(s, t): ground_truth_map(shapes[s], shapes[t]) for s, t in pairs}
    caches = {g: GeodesicCache(g, max_bytes=4 * 2**30, disk=True) for g in geodesics}
    label = f"{args.dataset} {args.split} pairs"
    rows = []
    for method, refined, seconds in refine_each(args.methods.split(","), shapes, truth, {}):
        for geodesic, cache in caches.items():
            errs = np.array(list(pair_errors(refined, shapes, pairs=pairs,
                                             cache=cache).values()))
            rows.append({"dataset": label, "method": f"ground truth (oracle) + {method}",
                         "metric": "geodesic_error_x100", "value": round(float(errs.mean()), 3),
                         "seconds": round(seconds, 1), "n_pairs": len(pairs),
                         "median": round(float(np.median(errs)), 3),
                         "max": round(float(errs.max()), 3), "geodesics": geodesic,
                         "oracle": True})
            print(f"  {label} {method:<24} {geodesic:<10} {errs.mean():7.3f}  "
                  f"({seconds:.0f} s)", flush=True)
    print_table(rows)
    name = args.name or f"zoomout_ceiling_{args.dataset.lower()}" + ("_quick" if args.quick
                                                                     else "")
    print(write_results(name, rows, argv=[sys.argv[0], *(argv or sys.argv[1:])]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
