"""Screening the deviations from the paper on validation shapes (never on test pairs).

Each configuration trains stage 1 (and, with ``--stage2``, stage 2 on stage 1's raw maps of
the training pairs) for a fixed number of steps on the training split *minus* a validation
set carved from it, and scores the maps between the validation shapes: mean geodesic error
x100 (heat geodesics) and the label-free cycle error of the same pairs. Only the
configurations that win here are run on the full protocol (``benchmarks/ncp_meshes.py``).

Validation sets (``--dataset``):

* ``faust``: train ``tr_reg_000..069``, validation ``tr_reg_070..079`` (6 of them evenly
  spaced: 15 pairs; one subject, so intra-subject pairs);
* ``smal``: every 5th SMAL_r training shape is validation (7 shapes, 21 pairs), the other 25
  train (the staged DUO-FM split, same animals in train and test).

Usage::

    python benchmarks/screen_deviations.py --dataset faust --n-iter 400 --threads 1 \
        --configs default paper_reg resolvent_100
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import DEFAULT_DATA, axis_aligner, print_table, start_run, write_results  # noqa: E402

#: name -> (parameters of both stages, of stage 1, of stage 2, align first?)
CONFIGS = {
    # ncpkit's defaults before issue 11: the resolvent mask at lam=1e-3 (effectively no
    # regulariser: entries ~1e-4 against A A^T diagonals of 1e-4..4); "default" and
    # "aligned" in the results files of that time
    "default": ({"mask": "resolvent", "lam": 1e-3}, {}, {}, None),
    # the paper's equation (squared eigenvalue difference, lambda=1e-3, unit area as in
    # DiffusionNet's reference, which also normalises to unit area)
    "paper_reg": ({"mask": "squared_difference", "lam": 1e-3}, {}, {}, None),
    "paper_reg_noclip": ({"mask": "squared_difference", "lam": 1e-3}, {"clip_grad": None}, {},
                         None),
    # the resolvent at the scale ULRSSM and DUO-FM use
    "resolvent_100": ({"mask": "resolvent", "lam": 100.0}, {}, {}, None),
    "resolvent_100_noclip": ({"mask": "resolvent", "lam": 100.0}, {"clip_grad": None}, {},
                             None),
    "resolvent_1": ({"mask": "resolvent", "lam": 1.0}, {}, {}, None),
    # NCP-UN_fmap as the main text reads it: stage 2 trained with the fmap loss too
    "paper_reg_fmap_loss": ({"mask": "squared_difference", "lam": 1e-3}, {}, {"loss": "fmap"},
                            None),
    "resolvent_100_fmap_loss": ({"mask": "resolvent", "lam": 100.0}, {}, {"loss": "fmap"}, None),
    "resolvent_100_aligned": ({"mask": "resolvent", "lam": 100.0}, {}, {}, "orient"),
    "paper_reg_noclip_aligned": ({"mask": "squared_difference", "lam": 1e-3},
                                 {"clip_grad": None}, {}, "orient"),
    # the paper's augmentation: random rotation about the up axis (full turn), both stages
    "rotate_up": ({"mask": "resolvent", "lam": 1e-3, "rotate": "up"}, {}, {}, None),
    "paper_reg_rotate_up": ({"mask": "squared_difference", "lam": 1e-3, "rotate": "up"}, {}, {},
                            None),
    # intrinsic input, as ULRSSM and DUO-FM (WKS, 128 energies)
    "wks128": ({"mask": "resolvent", "lam": 1e-3, "input_features": "wks",
                "n_input_descr": 128}, {}, {}, None),
    "paper_reg_wks128": ({"mask": "squared_difference", "lam": 1e-3, "input_features": "wks",
                          "n_input_descr": 128}, {}, {}, None),
    # DiffusionNet's reference dropout
    "dropout": ({"mask": "resolvent", "lam": 1e-3, "dropout": 0.5}, {}, {}, None),
    # ncpkit's aligner instead of rotations (SMAL_r)
    "aligned": ({"mask": "resolvent", "lam": 1e-3}, {}, {}, "orient"),
    "paper_reg_aligned": ({"mask": "squared_difference", "lam": 1e-3}, {}, {}, "orient"),
    # a cosine learning-rate decay over each stage's steps (issue 11, section 3 lever)
    "paper_reg_aligned_cosine": ({"mask": "squared_difference", "lam": 1e-3,
                                  "lr_schedule": "cosine"}, {}, {}, "orient"),
    # more of stage 1's maps as stage 2's supervision (the paper uses every training pair)
    "paper_reg_aligned_pairs400": ({"mask": "squared_difference", "lam": 1e-3}, {},
                                   {"max_train_pairs": 400}, "orient"),
    # the trained networks check each shape's heading (half turns about the up axis)
    "paper_reg_aligned_heading": ({"mask": "squared_difference", "lam": 1e-3,
                                   "heading_check": True}, {}, {}, "orient"),
    "paper_reg_aligned_heading_pairs400": ({"mask": "squared_difference", "lam": 1e-3,
                                            "heading_check": True}, {},
                                           {"max_train_pairs": 400}, "orient"),
    # stage-1 levers (session 9): ULRSSM's coupling between the fmap and the features'
    # soft map, and DiffusionNet's reference dropout, on the current recipe
    "paper_reg_aligned_heading_couple1": ({"mask": "squared_difference", "lam": 1e-3,
                                           "heading_check": True}, {"w_couple": 1.0}, {},
                                          "orient"),
    "paper_reg_aligned_couple1": ({"mask": "squared_difference", "lam": 1e-3},
                                  {"w_couple": 1.0}, {}, "orient"),
    "paper_reg_aligned_heading_couple3": ({"mask": "squared_difference", "lam": 1e-3,
                                           "heading_check": True}, {"w_couple": 3.0}, {},
                                          "orient"),
    "paper_reg_aligned_heading_couple01": ({"mask": "squared_difference", "lam": 1e-3,
                                            "heading_check": True}, {"w_couple": 0.1}, {},
                                           "orient"),
    "paper_reg_aligned_heading_dropout": ({"mask": "squared_difference", "lam": 1e-3,
                                           "heading_check": True, "dropout": 0.5}, {}, {},
                                          "orient"),
    # session 12: random turns about the up axis within +-30 degrees (the aligner's
    # residual headings reach that on SCAPE_a), both stages, after the aligner
    "paper_reg_aligned_rot30": ({"mask": "squared_difference", "lam": 1e-3, "rotate": "up",
                                 "max_angle": 30.0}, {}, {}, "orient"),
    "paper_reg_aligned_heading_rot30": ({"mask": "squared_difference", "lam": 1e-3,
                                         "heading_check": True, "rotate": "up",
                                         "max_angle": 30.0}, {}, {}, "orient"),
    # stage 2 learns only from supervision vertices whose round trip through the reverse
    # map stays within the tolerance (label-free; unit-area units)
    "paper_reg_aligned_heading_cycle02": ({"mask": "squared_difference", "lam": 1e-3,
                                           "heading_check": True}, {},
                                          {"cycle_tolerance": 0.02}, "orient"),
    "paper_reg_aligned_heading_cycle05": ({"mask": "squared_difference", "lam": 1e-3,
                                           "heading_check": True}, {},
                                          {"cycle_tolerance": 0.05}, "orient"),
    "paper_reg_aligned_heading_cycle10": ({"mask": "squared_difference", "lam": 1e-3,
                                           "heading_check": True}, {},
                                          {"cycle_tolerance": 0.1}, "orient"),
    "paper_reg_aligned_cycle02": ({"mask": "squared_difference", "lam": 1e-3}, {},
                                  {"cycle_tolerance": 0.02}, "orient"),
    "paper_reg_aligned_cycle05": ({"mask": "squared_difference", "lam": 1e-3}, {},
                                  {"cycle_tolerance": 0.05}, "orient"),
    # session 24: the positions and 16 WKS energies side by side, both stages
    "paper_reg_aligned_xyz_wks": ({"mask": "squared_difference", "lam": 1e-3,
                                   "input_features": "xyz+wks"}, {}, {}, "orient"),
    "paper_reg_aligned_heading_xyz_wks": ({"mask": "squared_difference", "lam": 1e-3,
                                           "heading_check": True, "input_features": "xyz+wks"},
                                          {}, {}, "orient"),
}


def _load(args):
    from ncpkit.datasets import load_faust_r, load_smal_r

    if args.dataset == "faust":
        shapes = load_faust_r(args.data / "FAUST_r", split="train").shapes
        train, val = shapes[:70], shapes[70:80][::2][:5] + shapes[79:80]
        return "FAUST_r validation (70-79)", train, val
    shapes = load_smal_r(args.data / "SMAL_r", split="train").shapes
    val = shapes[::5]
    train = [s for i, s in enumerate(shapes) if i % 5]
    return "SMAL_r validation (every 5th train shape)", train, val


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", choices=("faust", "smal"), required=True)
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--configs", nargs="+", default=["default", "paper_reg", "resolvent_100"],
                   choices=sorted(CONFIGS))
    p.add_argument("--n-iter", type=int, default=400, help="steps per stage")
    p.add_argument("--n-iter2", type=int, default=None,
                   help="stage-2 steps (default: --n-iter)")
    p.add_argument("--stage2", action="store_true", help="also train and score stage 2")
    p.add_argument("--max-train-pairs", type=int, default=100)
    p.add_argument("--loss", default="lie", choices=("lie", "nce", "fmap"),
                   help="stage-2 loss (lie: the one the recorded screens used, NCPRefiner's "
                        "default until issue 11)")
    p.add_argument("--train-vertices", type=int, default=1000)
    p.add_argument("--up-axis", default="y")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="3 training shapes, 10 steps")
    p.add_argument("--name", default=None)
    args = p.parse_args(argv)

    from ncpkit.estimators import make_ncp_pipeline
    from ncpkit.geometry import GeodesicCache
    from ncpkit.metrics import cycle_error, pair_errors

    if not start_run(args):
        return 2
    label, train, val = _load(args)
    if args.quick:
        train, val, args.n_iter, args.n_iter2 = train[:3], val[:3], 10, None
    pairs = [(s, t) for s in range(len(val)) for t in range(s + 1, len(val))]
    both = pairs + [(t, s) for s, t in pairs]
    cache = GeodesicCache(max_bytes=2 * 2**30, disk=True)
    rows = []

    def score(config: str, stage: str, matcher, shapes, seconds: float, **extra) -> None:
        maps = matcher.match(shapes, both)
        errs = pair_errors(maps, shapes, pairs=pairs, cache=cache)
        cyc = [cycle_error(maps[(s, t)], maps[(t, s)], shapes[s]) for s, t in pairs]
        row = {"dataset": label, "method": f"{stage} [{config}]", "metric":
               "geodesic_error_x100", "value": round(float(np.mean(list(errs.values()))), 3),
               "seconds": round(seconds, 1), "n_pairs": len(pairs),
               "cycle_error_x100": round(float(np.mean(cyc)), 3), "config": config,
               "stage": stage, "n_iter": getattr(matcher, "n_iter_", None),
               "train_vertices": args.train_vertices, "n_train": len(train),
               "pair_errors": [round(float(errs[p]), 2) for p in pairs], **extra}
        rows.append(row)
        print(f"  {config:<24} {stage:<16} {row['value']:7.2f}  "
              f"cycle {row['cycle_error_x100']:6.2f}  ({seconds:.0f} s)", flush=True)

    aligned: dict = {}  # one alignment per matcher, shared by the configurations
    stage1s: dict = {}  # one stage 1 per stage-1 configuration
    for config in args.configs:
        shared, own1, own2, align = CONFIGS[config]
        tr, va, t_align = train, val, 0.0
        if align:
            if align not in aligned:
                t0 = time.perf_counter()
                aligner = axis_aligner(align, args.up_axis, args.seed)
                aligned[align] = (aligner.fit_transform(train), aligner.transform(val),
                                  time.perf_counter() - t0)
            tr, va, t_align = aligned[align]
        pipe = make_ncp_pipeline(
            n_iter=args.n_iter, train_vertices=args.train_vertices, random_state=args.seed,
            n_threads=args.threads, up_axis=args.up_axis, **shared,
            stage1=own1, stage2={"max_train_pairs": args.max_train_pairs,
                                 "loss": args.loss, "n_iter": args.n_iter2 or args.n_iter,
                                 **own2})
        # configurations that differ only in stage 2 share one stage 1
        key1 = (repr(sorted(shared.items())), repr(sorted(own1.items())), align)
        if key1 not in stage1s:
            t0 = time.perf_counter()
            fitted = pipe["stage1"].fit(tr)
            stage1s[key1] = (fitted, time.perf_counter() - t0 + t_align)
        stage1, t1 = stage1s[key1]
        score(config, "stage 1", stage1, va, t1, **shared, **own1)
        if not args.stage2:
            continue
        t0 = time.perf_counter()
        stage2 = pipe["stage2"].fit(stage1.transform(tr))  # raw stage-1 maps
        t2 = time.perf_counter() - t0
        score(config, "stage 2 (NN)", stage2, va, t2, supervision="stage 1 (raw)", **shared)
        stage2.set_params(map_method="fmap")  # the same weights, maps read by the fmap solve
        score(config, "stage 2 + fmap", stage2, va, t2, **shared)
    print_table([{k: v for k, v in r.items() if k != "pair_errors"} for r in rows])
    name = args.name or f"screen_{args.dataset}" + ("_quick" if args.quick else "")
    print(write_results(name, rows, argv=[sys.argv[0], *(argv or sys.argv[1:])]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
