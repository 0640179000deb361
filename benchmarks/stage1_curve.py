"""Stage 1 along training: FAUST_r test error every few hundred steps.

Trains :class:`~ncpkit.estimators.UnsupervisedFMapMatcher` on the FAUST_r training shapes
(simplified to ``--train-vertices``) in chunks of ``--every`` steps (``warm_start=True``,
so each chunk continues the same network with a fresh Adam) and, after each chunk,
evaluates its fmap maps on all pairs between ``--test-shapes`` evenly spaced test shapes
at full resolution. Step 0 is the untrained network. Each row also gives the share of
pairs whose error is above 20 (left-right flips and worse), the median pair error and the
mean training loss of the chunk.

Usage::

    python benchmarks/stage1_curve.py [--data ../shared/data] [--steps 3200] [--every 400]
        [--clip-grad 1.0] [--lr 1e-3] [--threads 1]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (DEFAULT_DATA, axis_aligner, print_table, start_run,  # noqa: E402
                     write_results)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--steps", type=int, default=3200)
    p.add_argument("--every", type=int, default=400)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--clip-grad", type=float, default=1.0, help="0: no clipping")
    p.add_argument("--w-lap", type=float, default=0.0)
    p.add_argument("--train-vertices", type=int, default=1000)
    p.add_argument("--n-train", type=int, default=80)
    p.add_argument("--test-shapes", type=int, default=10)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--align-matcher", choices=("closed_form", "energy", "orient"),
                   default="orient", help="see ncp_meshes.py --align-matcher")
    p.add_argument("--align", action="store_true",
                   help="turn all shapes to one heading first (AxisAligner on WKS fmap maps "
                        "from --align-matcher: FAUST_r's pose 8 faces 90 degrees away)")
    p.add_argument("--name", default="stage1_curve")
    p.add_argument("--quick", action="store_true")
    args = p.parse_args(argv)

    from ncpkit.datasets import load_faust_r
    from ncpkit.estimators import UnsupervisedFMapMatcher
    from ncpkit.metrics import GeodesicCache, mean_geodesic_error

    if not start_run(args):
        return 2
    if args.quick:
        args.steps, args.every, args.n_train, args.test_shapes = 20, 10, 4, 3
    train = load_faust_r(args.data / "FAUST_r", split="train").shapes[: args.n_train]
    test = load_faust_r(args.data / "FAUST_r", split="test").shapes
    test = test[:: max(1, len(test) // args.test_shapes)][: args.test_shapes]
    if args.align:
        aligner = axis_aligner(args.align_matcher)
        train = aligner.fit_transform(train)
        test = aligner.transform(test)
    pairs = [(s, t) for s in range(len(test)) for t in range(s + 1, len(test))]
    cache = GeodesicCache(max_bytes=4 * 2**30, disk=True)
    est = UnsupervisedFMapMatcher(n_iter=0, lr=args.lr, clip_grad=args.clip_grad or None,
                                  w_lap=args.w_lap, train_vertices=args.train_vertices,
                                  warm_start=True, random_state=args.seed,
                                  mask="resolvent")  # the recorded runs' (pre-issue-11 default)
    rows, steps, t_train = [], 0, 0.0
    while True:
        t0 = time.perf_counter()
        est.fit(train)
        t_train += time.perf_counter() - t0
        steps += est.n_iter_
        maps = est.match(test, pairs)
        errs = np.array([mean_geodesic_error(maps[(s, t)], test[s], test[t], solver=cache)
                         for s, t in pairs])
        loss = float(np.mean(est.loss_curve_)) if est.n_iter_ else None
        rows.append({"dataset": "FAUST_r", "method": f"stage 1 after {steps} steps",
                     "metric": "geodesic_error_x100", "value": round(float(errs.mean()), 3),
                     "seconds": round(t_train, 1), "steps": steps,
                     "median": round(float(np.median(errs)), 3),
                     "share_above_20": round(float(np.mean(errs > 20)), 3),
                     "chunk_loss": None if loss is None else round(loss, 2),
                     "n_pairs": len(pairs), "lr": args.lr, "clip_grad": args.clip_grad,
                     "w_lap": args.w_lap,
                     "aligned": args.align_matcher if args.align else False,
                     "pair_errors": [round(float(e), 2) for e in errs]})
        print(f"  {steps:5d} steps  error {errs.mean():6.2f}  median {np.median(errs):6.2f}  "
              f">20: {np.mean(errs > 20):.2f}  loss {loss}  ({t_train:.0f} s)", flush=True)
        if steps >= args.steps:
            break
        est.set_params(n_iter=args.every)
    print_table([{k: v for k, v in r.items() if k != "pair_errors"} for r in rows])
    print(write_results(args.name, rows, argv=[sys.argv[0], *(argv or sys.argv[1:])]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
