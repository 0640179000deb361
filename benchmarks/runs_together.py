"""Several runs of one recipe read together: does a label-free choice between their maps
take the spread out of runs on another dataset?

Trained on FAUST_r and matched on SCAPE_a, one command gives stage 1 errors of 4.47 and
6.71 from two runs of the same seed: each run gets a few shapes wrong (a leg sent to its
twin, a left-right flip), not the same ones. For saved runs of ``ncp_meshes.py
--save-maps`` on the same test set (same shapes, same pairs), each pair is given, without
labels, the map of the least geodesic distortion
(:func:`ncpkit.consensus.less_distorted`) among

* ``stage 2 of the runs``: every run's ``stage 2 (NN)`` maps (``--stage2``);
* ``fallback of the runs``: every run's maps after the estimator's fallback
  (:func:`ncpkit.consensus.fallback_maps` against its own stage 1, the rule of
  ``NCPRefiner(fallback="distortion")``);
* ``every stage of the runs``: every run's stage 1 and stage 2 maps.

Beside them: each run's own stage 1, stage 2 and fallback, and the better of all
candidates by the ground truth (``oracle``). The ground truth only scores (heat
geodesics, every saved pair). ``--save-maps`` writes the chosen maps (one group per rule,
named as above, with the test set's shape names) in the format ``refine_maps.py --maps``
reads, so a refinement can follow (``--source "fallback of the runs"``).

Usage::

    python benchmarks/runs_together.py --data ../shared/data --group "SCAPE_a (trained on
        FAUST_r)" --runs seed0.npz seed2.npz --name runs_together_scape_a
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (DEFAULT_DATA, load_maps, print_table, save_maps,  # noqa: E402
                     start_run, write_results)
from refine_maps import dataset_key, load_by_name  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA,
                   help="the staged datasets' folder (default: ../shared/data)")
    p.add_argument("--runs", nargs="+", required=True,
                   help="two or more maps files of ncp_meshes.py --save-maps")
    p.add_argument("--group", required=True,
                   help="the test set, as the files name it (e.g. 'SCAPE_a (trained on FAUST_r)')")
    p.add_argument("--stage2", default="stage 2 (NN)",
                   help="the saved method read as stage 2 (default 'stage 2 (NN)'; "
                        "'stage 2 repeated (NN)' for a second round)")
    p.add_argument("--n-samples", type=int, default=50,
                   help="farthest-point samples of the distortion (default 50)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--save-maps", type=Path, default=None,
                   help="write the chosen maps of every rule to this .npz (default: none)")
    p.add_argument("--name", default="runs_together",
                   help="results file stem (default runs_together)")
    args = p.parse_args(argv)
    if len(args.runs) < 2:
        p.error("--runs needs two or more maps files")

    from ncpkit.consensus import fallback_maps, less_distorted
    from ncpkit.geometry import GeodesicCache
    from ncpkit.metrics import pair_errors

    if not start_run(args):
        return 2
    t0 = time.perf_counter()
    stages, names = [], None
    for path in args.runs:
        maps, _ = load_maps(Path(path))
        if (args.group, args.stage2) not in maps:
            print(f"{path} holds no {args.stage2!r} maps of {args.group!r}")
            return 2
        run_names, first = maps[(args.group, "stage 1")]
        _, second = maps[(args.group, args.stage2)]
        if names is not None and (run_names != names or set(second) != set(stages[0][1])):
            print(f"{path}: not the shapes and pairs of {args.runs[0]}")
            return 2
        names = run_names
        stages.append((first, second))
    by_name = load_by_name(args.data, dataset_key(args.group))  # once, not once per shape
    shapes = [by_name[n] for n in names]
    pairs = list(stages[0][1])
    # distortion rows of arbitrary image vertices: in memory, shared by every rule
    rows_cache = GeodesicCache(max_bytes=2**30)
    fallen = [fallback_maps(second, first, shapes, n_samples=args.n_samples,
                            cache=rows_cache)[0] for first, second in stages]
    candidates = {
        "stage 2 of the runs": [second for _, second in stages],
        "fallback of the runs": fallen,
        "every stage of the runs": ([second for _, second in stages]
                                    + [first for first, _ in stages]),
    }
    chosen = {rule: less_distorted(sets, shapes, pairs, n_samples=args.n_samples,
                                   cache=rows_cache)
              for rule, sets in candidates.items()}

    cache = GeodesicCache(max_bytes=2 * 2**30, disk=True)
    errors: dict = {}

    def mean_error(maps) -> float:
        key = id(maps)
        if key not in errors:
            errors[key] = pair_errors(maps, shapes, pairs=pairs, cache=cache)
        return float(np.mean([errors[key][q] for q in pairs]))

    seconds = round(time.perf_counter() - t0, 1)
    rows = []

    def row(method: str, value: float, **extra) -> None:
        rows.append({"dataset": args.group, "method": method,
                     "metric": "geodesic_error_x100", "value": round(value, 3),
                     "seconds": seconds, "n_pairs": len(pairs), "geodesics": "heat",
                     "runs": [Path(r).stem for r in args.runs], "stage2": args.stage2,
                     **extra})

    for k, ((first, second), fell) in enumerate(zip(stages, fallen)):
        run = Path(args.runs[k]).stem
        row(f"run {k}: stage 1", mean_error(first), run=run)
        row(f"run {k}: {args.stage2}", mean_error(second), run=run)
        row(f"run {k}: {args.stage2[:-1]}, fallback)", mean_error(fell), run=run)
    for rule, (maps, which) in chosen.items():
        counts = np.bincount(list(which.values()), minlength=len(candidates[rule]))
        row(f"{rule}, least distorted", mean_error(maps), chosen_from=counts.tolist())
    every = candidates["every stage of the runs"]
    for maps in every:
        mean_error(maps)
    oracle = np.mean([min(errors[id(m)][q] for m in every) for q in pairs])
    row("every stage of the runs, the better by the ground truth (oracle)", float(oracle))
    print_table([{k: r[k] for k in ("dataset", "method", "value")} for r in rows])
    if args.save_maps is not None:
        print(save_maps(args.save_maps, {(args.group, rule): (names, maps)
                                         for rule, (maps, _) in chosen.items()}))
    print(write_results(args.name, rows, argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
