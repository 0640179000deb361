"""How well a supervision map's round trip tells its right vertices from its wrong ones.

Reads a stage 1 fitted and saved by ``ncp_meshes.py --save-stage1 F`` (with its aligned
training shapes), computes its maps on ``--pairs`` random ordered pairs of training shapes
and their reverses, and for each tolerance of ``NCPRefiner(cycle_tolerance=...)`` reports
the share of vertices it keeps (round trip ``p2p_ts[p2p_st[i]]`` within the tolerance of
``i``, unit-area units; :func:`ncpkit.metrics.cycle_distances`) and the mean geodesic error
(x100, heat geodesics) of the kept and of the dropped ground-truth points. The filter reads
no labels; the ground truth only scores it.

Usage::

    python benchmarks/supervision_cycle.py --model ~/.cache/ncpkit/models/F.joblib \
        [--pairs 25] [--tolerances 0.02,0.05,0.1,0.2]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import joblib
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import print_table, write_results  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", type=Path, required=True,
                   help="a joblib file written by ncp_meshes.py --save-stage1")
    p.add_argument("--pairs", type=int, default=25)
    p.add_argument("--tolerances", default="0.02,0.05,0.1,0.2")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--name", default=None)
    args = p.parse_args(argv)

    import torch

    from ncpkit.estimators import unit_area
    from ncpkit.metrics import GeodesicCache, cycle_distances, point_errors

    torch.set_num_threads(args.threads)
    saved = joblib.load(args.model)
    stage1, train = saved["stage1"], saved["train"]
    t0 = time.perf_counter()
    matched = stage1.transform(train)
    shapes = unit_area(list(matched))
    rng = np.random.RandomState(args.seed)
    every = [(s, t) for s in range(len(shapes)) for t in range(len(shapes)) if s != t]
    pairs = [every[i] for i in sorted(rng.choice(len(every), args.pairs, replace=False))]
    maps = {pair: matched.maps[pair] for pair in pairs}
    back = {(t, s): matched.maps[(t, s)] for s, t in pairs}
    errors = point_errors(maps, list(matched), pairs=pairs,
                          cache=GeodesicCache(max_bytes=2 * 2**30, disk=True))
    seconds = time.perf_counter() - t0
    everything = 100 * float(np.mean(np.concatenate([errors[pair] for pair in pairs])))
    rows = []
    for tol in (float(x) for x in args.tolerances.split(",")):
        kept, dropped, share = [], [], []
        for s, t in pairs:
            dist = cycle_distances(maps[(s, t)], back[(t, s)], shapes[s])
            good = dist[matched[s].correspondence] <= tol  # at the ground-truth points
            kept.append(errors[(s, t)][good])
            dropped.append(errors[(s, t)][~good])
            share.append(float(np.mean(dist <= tol)))
        kept, dropped = np.concatenate(kept), np.concatenate(dropped)
        rows.append({"dataset": f"{args.model.stem} (training pairs)",
                     "method": f"cycle_tolerance={tol:g}", "metric": "share of vertices kept",
                     "value": round(float(np.mean(share)), 3), "seconds": round(seconds, 1),
                     "n_pairs": len(pairs),
                     "error_kept": round(100 * float(kept.mean()), 2) if kept.size else None,
                     "error_dropped": (round(100 * float(dropped.mean()), 2)
                                       if dropped.size else None),
                     "error_all": round(everything, 2), "geodesics": "heat"})
    print_table(rows)
    name = args.name or f"supervision_cycle_{args.model.stem}"
    print(write_results(name, rows, argv=[sys.argv[0], *(argv or sys.argv[1:])]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
