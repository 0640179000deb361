"""How a trained network's heading check decides new shapes, scored against ground truth.

Reads a stage 1 fitted and saved by ``ncp_meshes.py --save-stage1 F`` (with the aligned
training and test shapes), and studies, for every test shape, the label-free heading
decision of :mod:`ncpkit.estimators.headings` under several rules:

- ``aligner``: the shapes as the aligner left them (no check);
- ``half turn r=R``: the check as it was before ``heading_limit_`` (as read or turned
  half a turn about the up axis, turned when the half turn's median cycle error to the
  references is below ``R`` times its own; the default ``R`` is ``HALF_TURN_RATIO``);
- ``half turn r=R, limit``: the same, and the turned reading's cycle error at most the
  worst of the training shapes' chosen readings (``heading_limit_``; with ``R=0.9``, the
  shipped check);
- ``search r=R``: the same cycle error at every ``--step`` degrees, the shape read at the
  best angle when that is below ``R`` times its own.

The references (and the limit) are those of ``fit``'s check on the training shapes, rerun
with the same generator draws (the script reads the estimator's internals for it).
Each test shape's ground-truth heading is its 2-D Procrustes rotation to the first shape of
its collection through their template rows, less the collection's consensus
(``vote_angle``): the ground truth only scores. ``--evaluate`` also scores every distinct
set of headings by the mean geodesic error of the network's maps over all test pairs.

Usage::

    python benchmarks/heading_study.py --model ~/.cache/ncpkit/models/F.joblib
        [--step 30] [--ratios 0.9,0.8,0.7] [--evaluate]
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import joblib
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import print_table, write_results  # noqa: E402


def _deg(a):
    return np.degrees((np.asarray(a) + np.pi) % (2 * np.pi) - np.pi)


def consensus_headings(shapes, axis: str) -> np.ndarray:
    """Each shape's ground-truth heading (radians; turning the shape by it puts it on the
    collection's consensus heading)."""
    from ncpkit.geometry.alignment import estimate_axis_rotation, vote_angle

    ref = shapes[0]
    head = np.array([estimate_axis_rotation(s.vertices[s.correspondence],
                                            ref.vertices[ref.correspondence], axis)
                     for s in shapes])
    return np.radians(_deg(head - vote_angle(head)))


def references(model, train, random_state: int):
    """Run the fitted network's heading check on its training shapes as ``fit`` runs it
    (same generator draws): the reference features new shapes are scored against, the
    training shapes' angles, the limit and the separation for new shapes."""
    from sklearn.utils import check_random_state

    from ncpkit.estimators._base import unit_area

    shapes = unit_area(list(train))
    rng = check_random_state(random_state)
    seed = int(rng.randint(0, 2**31 - 1))
    # on a shallow copy: the model itself keeps reading every shape as it is (evaluate)
    checker = copy.copy(model).set_params(heading_check=True)
    checker._fit_headings(checker._prepare_training(shapes, rng), shapes, seed)
    return (checker._reference_features(), checker.heading_angles_, checker.heading_limit_,
            checker.heading_separation_)


def angle_scores(model, shapes, ref_feats, angles) -> np.ndarray:
    """(n_shapes, n_angles) median cycle errors to the references, per reading."""
    from ncpkit.estimators._base import unit_area
    from ncpkit.estimators.headings import half_turn_scores

    small = model._prepare_training(unit_area(list(shapes)), np.random.RandomState(0))
    feats = model._turned_features([t.tensors for t in small], angles)
    verts = [t.shape.vertices for t in small]
    cols = [half_turn_scores([(f[0], f[j]) for f in feats], verts, ref_feats)[:, 1]
            for j in range(len(angles))]
    return np.stack(cols, axis=1)


def decide(scores: np.ndarray, angles: np.ndarray, ratio: float, allowed,
           limit: float = np.inf) -> np.ndarray:
    """Per shape, the angle among ``allowed`` columns with the lowest score, when it is
    below ``ratio`` times the as-read score and at most ``limit``; else 0."""
    sub = scores[:, allowed]
    best = np.argmin(sub, axis=1)
    low = sub[np.arange(len(sub)), best]
    win = (low < ratio * scores[:, 0]) & (low <= limit)
    return np.where(win, angles[allowed][best], 0.0)


def evaluate(model, shapes, turns, cache) -> float:
    from ncpkit.geometry.alignment import rotate_about_axis
    from ncpkit.metrics import pair_errors

    headed = [rotate_about_axis(s, a, model.up_axis, center="area") if a else s
              for s, a in zip(shapes, turns)]
    pairs = [(s, t) for s in range(len(shapes)) for t in range(s + 1, len(shapes))]
    errors = pair_errors(model.match(headed, pairs), headed, pairs=pairs, cache=cache)
    return float(np.mean(list(errors.values())))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", type=Path, required=True)
    p.add_argument("--step", type=float, default=30.0, help="search step, degrees")
    p.add_argument("--ratios", default="0.9,0.8,0.7")
    p.add_argument("--seed", type=int, default=0, help="the fit's random_state")
    p.add_argument("--evaluate", action="store_true")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--name", default="heading_study")
    args = p.parse_args(argv)
    if not args.model.is_file():
        print(f"{args.model} not found (write it with ncp_meshes.py --save-stage1)")
        return 2
    import torch

    from ncpkit.metrics import GeodesicCache

    saved = joblib.load(args.model)
    model, train, tests = saved["stage1"], saved["train"], saved["tests"]
    model.set_params(n_threads=args.threads)
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    if getattr(model, "heading_angles_", None) is not None:
        raise SystemExit(f"{args.model}: the saved stage 1 ran its own heading check; save "
                         "one fitted without --heading-check")
    ref_feats, train_turns, limit, separation = references(model, train, args.seed)
    print(f"references ready ({time.perf_counter() - t0:.0f} s); training shapes turned: "
          f"{int(np.sum(train_turns != 0))}; limit (worst chosen training score) {limit:.2f}; "
          f"separation {separation:.2f}", flush=True)
    angles = np.radians(np.arange(0.0, 360.0, args.step))
    half = [0, int(np.argmin(np.abs(angles - np.pi)))]
    ratios = [float(r) for r in args.ratios.split(",")]
    cache = GeodesicCache(max_bytes=4 * 2**30, disk=True)
    rows = []
    for dataset, shapes in tests.items():
        t0 = time.perf_counter()
        truth = consensus_headings(shapes, model.up_axis)
        scores = angle_scores(model, shapes, ref_feats, angles)
        seconds = time.perf_counter() - t0
        rules = {"aligner": np.zeros(len(shapes))}
        for r in ratios:
            rules[f"half turn r={r:g}"] = decide(scores, angles, r, half)
        for r in ratios:
            rules[f"half turn r={r:g}, limit"] = decide(scores, angles, r, half, limit)
        for r in ratios:
            rules[f"search r={r:g}"] = decide(scores, angles, r, np.arange(len(angles)))
        print(f"{dataset}: per shape, ground-truth residual and cycle error per angle "
              f"({', '.join(f'{a:.0f}' for a in np.degrees(angles))})")
        for s, h, sc in zip(shapes, truth, scores):
            print(f"  {s.name:<14} {np.degrees(h):7.1f}  " + " ".join(f"{v:5.1f}" for v in sc))
        scored: dict = {}
        for rule, turns in rules.items():
            err = np.abs(_deg(truth - turns))
            key = tuple(np.round(turns, 6))
            if args.evaluate and key not in scored:
                scored[key] = evaluate(model, shapes, turns, cache)
            rows.append({"dataset": dataset, "method": rule, "metric": "share within 20 degrees",
                         "value": round(float(np.mean(err < 20)), 3),
                         "seconds": round(seconds, 1), "n_shapes": len(shapes),
                         "median_deg": round(float(np.median(err)), 1),
                         "max_deg": round(float(err.max()), 1),
                         "turned": [f"{s.name} ({np.degrees(a):.0f})"
                                    for s, a in zip(shapes, turns) if a],
                         "off": [f"{s.name} ({e:.0f})" for s, e in zip(shapes, err) if e >= 20],
                         "heading_limit": round(float(limit), 3),
                         "heading_separation": round(float(separation), 3),
                         **({"geodesic_error_x100": round(scored[key], 3),
                             "n_pairs": len(shapes) * (len(shapes) - 1) // 2}
                            if args.evaluate else {})})
        rows.append({"dataset": dataset, "method": "scores", "metric": "cycle error x100",
                     "value": None, "seconds": round(seconds, 1),
                     "angles_deg": [round(float(a), 1) for a in np.degrees(angles)],
                     "truth_deg": [round(float(a), 1) for a in np.degrees(truth)],
                     "scores": {s.name: [round(float(v), 2) for v in sc]
                                for s, sc in zip(shapes, scores)}})
    print_table([{k: v for k, v in r.items() if k not in ("scores", "angles_deg", "truth_deg")}
                 for r in rows])
    print(write_results(args.name, rows, argv=[sys.argv[0], *(argv or sys.argv[1:])]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
