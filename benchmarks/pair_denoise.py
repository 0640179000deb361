"""Test-time denoising (paper Sec. 5.1.2, "Ours (Test-Time Optimization)"): stage-1 maps on
a test set, each pair then denoised by its own fresh network (:class:`PairDenoiser`).

Experiments (``--experiment``):

* ``smal``: stage 1 (``UnsupervisedFMapMatcher``) trained on SMAL_r ``shapes_train``, its
  maps on every unordered test pair ``s < t`` (17 shapes, 136 pairs), each denoised with
  NCE and early stopping on the cycle loss (patience 100). Paper: stage 1 7.8, test-time
  optimisation 6.4 (NCP-UN 6.0).

Errors are mean geodesic errors x100 on unit-area shapes (heat-method geodesics). Rows also
give, for the denoiser, the per-pair steps, best steps and how many pairs kept their input.

Usage::

    python benchmarks/pair_denoise.py --experiment smal [--data ../shared/data] [--quick]
        [--align] [--n-jobs 2]
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import DEFAULT_DATA, print_table, start_run, write_results  # noqa: E402
from ncp_meshes import Runner, align, cpu_minutes  # noqa: E402

PAPER = {("SMAL_r", "stage 1"): 7.8, ("SMAL_r", "test-time denoising"): 6.4}


def smal(run: Runner, args) -> None:
    from ncpkit.datasets import load_smal_r
    from ncpkit.estimators import PairDenoiser, UnsupervisedFMapMatcher

    train = load_smal_r(args.data / "SMAL_r", split="train").shapes
    test = load_smal_r(args.data / "SMAL_r", split="test").shapes
    if args.quick:  # 3 test shapes: 3 pairs
        train, test = train[:4], test[:3]
    if args.align:  # one heading about the up axis (label-free), as ncp_meshes.py --align
        train, (test,) = align(run, train, [test])
    # mask: the recorded runs' regulariser (the default until issue 11)
    net = dict(k=128, train_vertices=args.train_vertices, random_state=args.seed,
               n_threads=args.threads, verbose=args.verbose, mask="resolvent")
    t0 = time.perf_counter()
    stage1 = UnsupervisedFMapMatcher(n_iter=args.n_iter1, clip_grad=1.0, **net).fit(train)
    t_stage1 = time.perf_counter() - t0
    print(f"stage 1 trained: {stage1.n_iter_} steps in {t_stage1:.0f} s", flush=True)
    run.evaluate("SMAL_r", "stage 1", stage1, test, t_stage1, n_iter=stage1.n_iter_,
                 paper=PAPER[("SMAL_r", "stage 1")])
    matched = stage1.transform(test)  # lazy stage-1 maps: the denoiser's input
    denoiser = PairDenoiser(n_iter=args.n_iter, patience=args.patience, loss=args.loss,
                            n_jobs=args.n_jobs, **net).fit(matched)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        run.evaluate("SMAL_r", "test-time denoising", denoiser, matched, t_stage1,
                     paper=PAPER[("SMAL_r", "test-time denoising")], loss=args.loss,
                     patience=args.patience, max_iter=args.n_iter)
    traces = denoiser.traces_.values()
    run.rows[-1].update(
        steps_per_pair=[t["n_iter"] for t in traces],
        best_iteration_per_pair=[t["best_iteration"] for t in traces],
        input_cycle_loss_per_pair=[round(t["input_cycle_loss"], 6) for t in traces],
        best_cycle_loss_per_pair=[round(min(t["cycle_loss"]), 6) for t in traces],
        pairs_kept_input=sum(t["kept_input"] for t in traces),
        denoise_seconds=round(sum(t["seconds"] for t in traces), 1),
        warnings=len(caught))
    print(f"  {run.rows[-1]['pairs_kept_input']} of {len(traces)} pairs kept their input; "
          f"steps per pair {np.mean([t['n_iter'] for t in traces]):.0f} on average")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--experiment", choices=("smal",), required=True)
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--quick", action="store_true",
                   help="4 training and 3 test shapes (3 pairs), few steps: a smoke run")
    p.add_argument("--n-iter1", type=int, default=2000, help="stage 1 steps")
    p.add_argument("--align", action="store_true",
                   help="turn all shapes to one heading about --up-axis first (AxisAligner)")
    p.add_argument("--align-matcher", choices=("closed_form", "energy", "orient"),
                   default="orient")
    p.add_argument("--up-axis", default="y")
    p.add_argument("--n-iter", type=int, default=1000, help="most denoising steps per pair")
    p.add_argument("--patience", type=int, default=100)
    p.add_argument("--loss", default="nce", choices=("nce", "lie", "fmap"))
    p.add_argument("--train-vertices", type=int, default=2000)
    p.add_argument("--n-jobs", type=int, default=1, help="pairs denoised in parallel")
    p.add_argument("--max-pairs", type=int, default=None, help="evaluate a subset of pairs")
    p.add_argument("--threads", type=int, default=1, help="torch threads per process")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--verbose", action="store_true")
    p.add_argument("--name", default=None,
                   help="results file stem (default pair_denoise_<experiment>)")
    args = p.parse_args(argv)
    args.align_joint = False  # what ncp_meshes.align reads
    if not start_run(args):
        return 2
    if args.quick:
        args.n_iter1, args.n_iter, args.patience = (min(args.n_iter1, 20), min(args.n_iter, 30),
                                                    min(args.patience, 10))
    run = Runner(args)
    t0 = time.perf_counter()
    smal(run, args)
    total = time.perf_counter() - t0
    print(f"total {total / 60:.1f} min wall, {cpu_minutes():.1f} CPU min")
    name = args.name or f"pair_denoise_{args.experiment}" + ("_quick" if args.quick else "")
    for r in run.rows:
        r.setdefault("total_wall_minutes", round(total / 60, 1))
    print_table([{k: v for k, v in r.items()
                  if k not in ("pair_errors", "worst_shapes", "steps_per_pair",
                               "best_iteration_per_pair", "input_cycle_loss_per_pair",
                               "best_cycle_loss_per_pair")} for r in run.rows])
    print(write_results(name, run.rows, argv=[sys.argv[0], *(argv or sys.argv[1:])]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
