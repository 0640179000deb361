"""Does the shape-by-shape disagreement check see where stage 2 ends worse than its input?

For saved runs of ``ncp_meshes.py --save-maps`` (stage 1 and stage 2 maps of every test
pair), the label-free :func:`ncpkit.metrics.disagreeing_shapes` (stage 2 against stage 1,
the defaults ``NCPRefiner``'s :class:`~ncpkit.estimators.MapDisagreementWarning` uses, on
the pairs that put each shape in about eight of them, ``--per-shape``) is set beside what
the ground truth says: the mean error of both stages and, for each flagged shape, its
mean error over its pairs in both stages (a diagnosis: the check itself reads no labels).
The shapes where stage 2's maps tear the surface far more than elsewhere
(:func:`ncpkit.metrics.torn_shapes`, what ``TornMapWarning`` names) are listed in
``torn``; ``fallback_error_with_tears`` is the fallback on those shapes too
(``fallback_maps(tears=True)``), ``fallback_error_with_more_tears`` on those of them that
stage 2 tears more than stage 1 (``tears="more"``), ``fallback_error`` the estimator's rule, and
``fallback_error_by_tears`` the same suspect shapes with each of their pairs given the map
that tears less (:func:`ncpkit.metrics.map_tears`) instead of the less distorted one. The
torn shapes are read at ``--tears-threshold`` (default 0.1, the estimator's), each with
stage 1's median tears beside stage 2's (both stages tearing: a swap both make, or a
shape whose maps stretch everywhere), and ``median_tears_percent`` gives the median shape's.
One row per run and test set.

Usage::

    python benchmarks/stage2_disagreement.py --data ../shared/data   # the runs of RUNS
    python benchmarks/stage2_disagreement.py --runs "maps.npz:SCAPE_a (trained on FAUST_r)"
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (DEFAULT_DATA, load_maps, mean_by_shape, print_table,  # noqa: E402
                     start_run, write_results)
from refine_maps import dataset_key, load_by_name  # noqa: E402

#: the saved runs read by default: (maps file in ~/.cache/ncpkit/maps, test set)
RUNS = [
    ("ncp_faust_scape_a_joint_fitted_xyzwks", "SCAPE_a (trained on FAUST_r)"),
    ("ncp_faust_scape_a_joint_fitted_xyzwks", "FAUST_r"),
    ("ncp_scape_steps_rotation_xyzwks_maps", "FAUST_r (trained on SCAPE_r)"),
    ("ncp_scape_steps_rotation_xyzwks_maps", "SCAPE_r"),
    ("ncp_faust_scape_r_rotation_xyzwks_maps", "SCAPE_r (trained on FAUST_r)"),
    ("ncp_smal_supproj_xyzwks_seed0_maps", "SMAL_r"),
    ("ncp_smal_rounds2_seed1_maps", "SMAL_r"),
    ("ncp_scape_steps_rotation_maps", "FAUST_r (trained on SCAPE_r)"),
    ("ncp_scape_steps_rotation_maps", "SCAPE_r"),
    ("ncp_faust_scape_r_rotation_maps", "SCAPE_r (trained on FAUST_r)"),
    ("ncp_faust_rounds_seed1_maps", "FAUST_r"),
    ("ncp_faust_scape_a_joint_fitted_xyzwks_seed1", "SCAPE_a (trained on FAUST_r)"),
    ("ncp_faust_scape_a_joint_fitted_xyzwks_seed1", "FAUST_r"),
]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--maps-dir", type=Path, default=Path.home() / ".cache" / "ncpkit" / "maps")
    p.add_argument("--runs", nargs="*", default=None,
                   help="FILE.npz:TEST SET entries (default: the runs of RUNS)")
    p.add_argument("--factor", type=float, default=3.0)
    p.add_argument("--floor", type=float, default=2.0)
    p.add_argument("--per-shape", type=int, default=None,
                   help="pairs per shape the check reads (default: NCPRefiner's, "
                        "ncpkit.consensus.DISAGREEMENT_PAIRS_PER_SHAPE; 0: every pair)")
    p.add_argument("--n-samples", type=int, default=50,
                   help="sample points of the geodesic distortion (default 50)")
    p.add_argument("--tears-threshold", type=float, default=0.1,
                   help="map_tears' threshold for the torn shapes (default 0.1, "
                        "TornMapWarning's)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--name", default="stage2_disagreement")
    args = p.parse_args(argv)

    from ncpkit.consensus import DISAGREEMENT_PAIRS_PER_SHAPE, fallback_maps, less_distorted
    from ncpkit.geometry import GeodesicCache
    from ncpkit.maps import covering_pairs
    from ncpkit.metrics import map_tears, pair_errors, torn_shapes

    if not start_run(args):
        return 2
    per_shape = (DISAGREEMENT_PAIRS_PER_SHAPE if args.per_shape is None
                 else args.per_shape or None)
    runs = ([tuple(r.rsplit(":", 1)) for r in args.runs] if args.runs else
            [(str(args.maps_dir / f"{stem}.npz"), group) for stem, group in RUNS])
    cache = GeodesicCache(max_bytes=2 * 2**30, disk=True)
    loaded: dict = {}
    rows = []
    for path, group in runs:
        if not Path(path).is_file():
            print(f"skipped (not found): {path}")
            continue
        t0 = time.perf_counter()
        maps, _ = load_maps(Path(path))
        names, first = maps[(group, "stage 1")]
        _, second = maps[(group, "stage 2 (NN)")]
        key = dataset_key(group)
        if key not in loaded:
            loaded[key] = load_by_name(args.data, key)
        shapes = [loaded[key][n] for n in names]
        # distortion rows of arbitrary image vertices: in memory, not in the disk cache
        rows_cache = GeodesicCache(max_bytes=2**30)
        fallen, flagged = fallback_maps(second, first, shapes, per_shape=per_shape,
                                        factor=args.factor, floor=args.floor,
                                        n_samples=args.n_samples, cache=rows_cache)
        # the same rule on the torn shapes too, at --tears-threshold
        fallen_torn, suspects = fallback_maps(second, first, shapes, per_shape=per_shape,
                                              factor=args.factor, floor=args.floor,
                                              tears=True, tears_threshold=args.tears_threshold,
                                              n_samples=args.n_samples, cache=rows_cache)
        # ... and on those of them that stage 2 tears more than stage 1 does
        fallen_more, _ = fallback_maps(second, first, shapes, per_shape=per_shape,
                                       factor=args.factor, floor=args.floor,
                                       tears="more", tears_threshold=args.tears_threshold,
                                       n_samples=args.n_samples, cache=rows_cache)
        read = covering_pairs(list(second), per_shape) if per_shape else list(second)
        torn = torn_shapes(second, shapes, read, threshold=args.tears_threshold)

        def tears(maps_, p):
            return map_tears(maps_[p], shapes[p[0]], shapes[p[1]],
                             threshold=args.tears_threshold)

        # both stages' tears over the pairs the check reads: does stage 2 tear, or both?
        tears_of = {stage: {p: tears(maps_, p) for p in read}
                    for stage, maps_ in (("stage1", first), ("stage2", second))}
        median_tears = {stage: {i: float(np.median([v for p, v in t.items() if i in p]))
                                for i in {i for p in read for i in p}}
                        for stage, t in tears_of.items()}
        e1 = pair_errors(first, shapes, pairs=list(first), cache=cache)
        e2 = pair_errors(second, shapes, pairs=list(second), cache=cache)

        def kept_input(maps):
            return {p for p in second if not np.array_equal(maps[p], second[p])}

        took = kept_input(fallen)
        fallback = np.mean([e1[p] if p in took else e2[p] for p in second])
        torn_too = kept_input(fallen_torn)
        with_tears = np.mean([e1[p] if p in torn_too else e2[p] for p in second])
        more_too = kept_input(fallen_more)
        with_more_tears = np.mean([e1[p] if p in more_too else e2[p] for p in second])
        # the same suspect shapes' pairs, each given the map that tears less
        fewer_tears = {p for p in second if (p[0] in suspects or p[1] in suspects)
                       and tears(first, p) < tears(second, p)}
        by_tears = np.mean([e1[p] if p in fewer_tears else e2[p] for p in second])
        _, chosen = less_distorted([second, first], shapes, list(second),
                                   n_samples=args.n_samples, cache=rows_cache)
        everywhere = np.mean([e1[p] if chosen[p] else e2[p] for p in second])
        oracle = np.mean([min(e1[p], e2[p]) for p in second])
        on1, on2 = mean_by_shape(e1), mean_by_shape(e2)  # ground truth: the diagnosis
        m1, m2 = float(np.mean(list(e1.values()))), float(np.mean(list(e2.values())))
        rows.append({
            "dataset": group, "method": "stage 2 vs stage 1: shapes the check flags",
            "metric": "flagged shapes", "value": len(flagged),
            "seconds": round(time.perf_counter() - t0, 1), "run": Path(path).stem,
            "n_pairs": len(second), "stage1_error": round(m1, 3),
            "stage2_error": round(m2, 3), "stage2_worse": bool(m2 >= m1),
            "fallback_error": round(float(fallback), 3),
            "fallback_pairs": len(took),
            "fallback_error_with_tears": round(float(with_tears), 3),
            "fallback_error_with_more_tears": round(float(with_more_tears), 3),
            "fallback_error_by_tears": round(float(by_tears), 3),
            "tears_threshold": args.tears_threshold,
            "torn": {names[i]: {"tears_percent": round(v, 3),
                                "stage1_tears_percent": round(median_tears["stage1"][i], 3),
                                "stage1_error": round(on1[i], 2),
                                "stage2_error": round(on2[i], 2)} for i, v in torn.items()},
            "median_tears_percent": {
                stage: round(float(np.median(list(m.values()))), 3)
                for stage, m in median_tears.items()},
            "choice_everywhere_error": round(float(everywhere), 3),
            "oracle_error": round(float(oracle), 3), "n_samples": args.n_samples,
            "flagged": {names[i]: {"disagreement": round(v, 1),
                                   "stage1_error": round(on1[i], 2),
                                   "stage2_error": round(on2[i], 2)}
                        for i, v in flagged.items()},
            "factor": args.factor, "floor": args.floor, "per_shape": per_shape or "all",
            "geodesics": "heat"})
        print(f"{group:<30} {Path(path).stem:<42} stage 1 {m1:6.2f} stage 2 {m2:6.2f} "
              f"fallback {fallback:6.2f} (with tears {with_tears:6.2f}, "
              f"with more tears {with_more_tears:6.2f}, "
              f"chosen by tears {by_tears:6.2f}, "
              f"everywhere {everywhere:6.2f}, oracle {oracle:6.2f}) "
              f"flagged {rows[-1]['flagged']} torn {rows[-1]['torn']}", flush=True)
    print_table([{k: r[k] for k in ("dataset", "run", "stage1_error", "stage2_error",
                                    "value", "fallback_error", "fallback_error_with_tears",
                                    "fallback_error_with_more_tears", "fallback_error_by_tears",
                                    "choice_everywhere_error")}
                 for r in rows])
    caught = sum(r["value"] > 0 for r in rows if r["stage2_worse"])
    false = sum(r["value"] > 0 for r in rows if not r["stage2_worse"])
    print(f"runs where stage 2 ends no better than stage 1: {sum(r['stage2_worse'] for r in rows)}"
          f", flagged {caught}; runs where it is better: "
          f"{sum(not r['stage2_worse'] for r in rows)}, flagged {false}")
    print("with the fallback: no worse than both stages in "
          f"{sum(r['fallback_error'] <= min(r['stage1_error'], r['stage2_error']) for r in rows)}"
          f" of {len(rows)} runs; worse than stage 2 in "
          f"{sum(r['fallback_error'] > r['stage2_error'] for r in rows)}")
    print(write_results(args.name, rows, argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
