"""NCP-UN on a real dataset: stage 1, stage 2, their maps and Princeton curves.

Turns every shape to one heading about +y (``AxisAligner``, label-free: SMAL_r's animals
and FAUST_r's pose 8 face different ways, and the networks read xyz), trains stage 1
(unsupervised deep functional maps) and stage 2 (NCP) on the training split of SMAL_r or
FAUST_r, evaluates both on test pairs (with ``--stage2-rounds 2``, also the rounds read
together, ``rounds_ensemble``; with ``--refine``, also stage 2's maps refined by
the label-free projections chosen on each dataset's training pairs: FAUST_r four bijective
projections at 128 then two at 256, SMAL_r two at 200; ``doc/functional_maps.md``), and
saves

* ``<out>_maps_stage1.png`` and ``<out>_maps_stage2.png``: one test pair, the target
  coloured by its coordinates and the colours pulled back to the source through the
  stage-1 and the stage-2 maps;
* ``<out>_maps_refined.png`` with ``--refine`` (``<out>_maps_rounds.png`` with
  ``--stage2-rounds 2``): the same for the refined maps (the rounds read together);
* ``<out>_princeton.png``: the Princeton curves (fraction of correspondences within each
  geodesic error) of both stages (and of the refined maps).

Usage::

    python examples/ncp_real_dataset.py --data ../shared/data/SMAL_r [--n-iter 500] [--refine]
        [--stage2-rounds 2]

The dataset folder is never written to; the outputs go to the current folder (existing
files are not overwritten unless ``--force``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="a SMAL_r or FAUST_r folder")
    p.add_argument("--n-iter", type=int, default=500, help="training steps per stage")
    p.add_argument("--n-train", type=int, default=None, help="use only this many train shapes")
    p.add_argument("--n-test", type=int, default=6, help="test shapes to evaluate")
    p.add_argument("--out", default="ncp_example")
    p.add_argument("--force", action="store_true")
    p.add_argument("--no-align", dest="align", action="store_false",
                   help="skip the heading alignment (a few minutes at 5k vertices)")
    p.add_argument("--stage2-rounds", type=int, default=1,
                   help="rounds of stage 2 (with 2 or more, also score them read together)")
    p.add_argument("--refine", action="store_true",
                   help="also score stage 2's maps refined by iterated projections")
    args = p.parse_args()

    from ncpkit.datasets import load_faust_r, load_smal_r
    from ncpkit.estimators import (AxisAligner, iterated_projections, make_ncp_pipeline,
                                   rounds_ensemble)
    from ncpkit.metrics import GeodesicCache, geodesic_errors
    from ncpkit.viz import plot_map, plot_princeton, save_figure

    faust = "faust" in args.data.name.lower()
    loader = load_faust_r if faust else load_smal_r
    train = loader(args.data, split="train").shapes[: args.n_train]
    test = loader(args.data, split="test").shapes[: args.n_test]
    print(f"{len(train)} training shapes, {len(test)} test shapes from {args.data}")
    if args.align:  # aligned copies: same vertices, faces and ground truth
        aligner = AxisAligner(axis="y").fit(train)
        train, test = aligner.transform(train), aligner.transform(test)

    ncp = make_ncp_pipeline(n_iter=args.n_iter, train_vertices=2000, random_state=0,
                            stage2_rounds=args.stage2_rounds,
                            verbose=True).fit(train)  # stage 2 learns from stage 1's maps
    stage1, stage2 = ncp["stage1"], ncp[-1]  # the last round of stage 2
    models = [("stage 1", stage1), ("stage 2 (NCP)", stage2)]
    if args.stage2_rounds > 1:  # every round's features side by side: no training added
        models.append(("rounds read together", rounds_ensemble(ncp)))

    pairs = [(s, t) for s in range(len(test)) for t in range(s + 1, len(test))]
    cache = GeodesicCache()
    errors, maps = {}, {}
    for label, model in models:
        maps[label] = model.match(test, pairs)
        errs = [geodesic_errors(maps[label][(s, t)], test[s], test[t], solver=cache)
                for s, t in pairs]
        errors[label] = np.concatenate(errs)
        print(f"{label:<22} mean geodesic error x100: {100 * errors[label].mean():.2f}")
    if args.refine:  # one refiner, a schedule of sizes (no training, no labels)
        sizes, counts = ([128, 256], [4, 2]) if faust else ([200], [2])
        refiner = iterated_projections(sizes, counts, bijective=True).fit(test)
        label = "stage 2 + projections"
        maps[label] = {(s, t): refiner.refine(test[s], test[t], p2p)
                       for (s, t), p2p in maps["stage 2 (NCP)"].items()}
        errors[label] = np.concatenate([
            geodesic_errors(maps[label][(s, t)], test[s], test[t], solver=cache)
            for s, t in pairs])
        print(f"{label:<22} mean geodesic error x100: {100 * errors[label].mean():.2f}")

    s, t = pairs[0]
    for label in maps:
        fig = plot_map(test[s], test[t], maps[label][(s, t)],
                       titles=(f"{test[s].name}: {label}", test[t].name))
        tag = {"stage 1": "stage1", "stage 2 (NCP)": "stage2",
               "rounds read together": "rounds"}.get(label, "refined")
        print("saved", save_figure(fig, f"{args.out}_maps_{tag}.png", overwrite=args.force))
    fig = plot_princeton(errors)
    print("saved", save_figure(fig, f"{args.out}_princeton.png", overwrite=args.force))


if __name__ == "__main__":
    main()
