"""Short stage-1 training probes on FAUST_r: does a setting help within a few hundred steps?

Trains :class:`~ncpkit.estimators.UnsupervisedFMapMatcher` on the first ``--n-train``
FAUST_r training shapes (simplified to ``--train-vertices``) for ``--n-iter`` steps under
each setting, and evaluates its fmap maps on the pairs between 6 test shapes of both
subjects (80, 83, ..., 95: 15 pairs, full resolution). The first row is the untrained
network (``n_iter=0``), the baseline every setting has to beat.

Usage::

    python benchmarks/stage1_probe.py [--data ../shared/data] [--n-iter 300] [--threads 1]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import DEFAULT_DATA, print_table, start_run, write_results  # noqa: E402

SETTINGS = [  # clip_grad=1.0 became the default after these probes
    ("untrained (n_iter=0)", {"n_iter": 0}),
    ("lr=1e-3", {"clip_grad": None}),
    ("lr=1e-4", {"lr": 1e-4, "clip_grad": None}),
    ("lr=1e-3, w_couple=1", {"w_couple": 1.0, "clip_grad": None}),
    ("lr=1e-4, w_couple=1", {"lr": 1e-4, "w_couple": 1.0, "clip_grad": None}),
    ("lr=1e-3, clip_grad=1 (default)", {}),
]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--n-iter", type=int, default=300)
    p.add_argument("--n-train", type=int, default=30)
    p.add_argument("--train-vertices", type=int, default=1000)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--only", nargs="*", default=None,
                   help="run only the settings whose label contains one of these strings")
    p.add_argument("--name", default=None, help="results file stem (default stage1_probe)")
    p.add_argument("--quick", action="store_true")
    args = p.parse_args(argv)

    from ncpkit.datasets import load_faust_r
    from ncpkit.estimators import UnsupervisedFMapMatcher
    from ncpkit.metrics import GeodesicCache, evaluate_maps

    if not start_run(args):
        return 2
    train = load_faust_r(args.data / "FAUST_r", split="train").shapes[: args.n_train]
    test = load_faust_r(args.data / "FAUST_r", split="test").shapes[::3][:6]
    settings = SETTINGS
    if args.only:
        settings = [st for st in SETTINGS if any(o in st[0] for o in args.only)]
    if args.quick:
        train, test, args.n_iter, settings = train[:3], test[:3], 5, SETTINGS[:2]
    pairs = [(s, t) for s in range(len(test)) for t in range(s + 1, len(test))]
    cache = GeodesicCache(disk=True)
    rows = []
    for label, kw in settings:
        # mask: the recorded runs' regulariser (the default until issue 11)
        params = dict(n_iter=args.n_iter, train_vertices=args.train_vertices, random_state=0,
                      mask="resolvent")
        params.update(kw)
        t0 = time.perf_counter()
        m = UnsupervisedFMapMatcher(**params).fit(train)
        err = evaluate_maps(m.match(test, pairs), test, pairs=pairs, cache=cache)
        curve = m.loss_curve_
        rows.append({"dataset": "FAUST_r", "method": f"stage 1, {label}",
                     "metric": "geodesic_error_x100", "value": round(err, 3),
                     "seconds": round(time.perf_counter() - t0, 1), "n_pairs": len(pairs),
                     "n_iter": m.n_iter_, "n_train": len(train),
                     "loss_first": round(float(sum(curve[:20]) / len(curve[:20])), 2)
                     if curve else None,
                     "loss_last": round(float(sum(curve[-20:]) / len(curve[-20:])), 2)
                     if curve else None})
        print(f"  {label:<28} {err:7.2f}", flush=True)
    print_table(rows)
    name = args.name or "stage1_probe" + ("_quick" if args.quick else "")
    print(write_results(name, rows, argv=[sys.argv[0], *(argv or sys.argv[1:])]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
