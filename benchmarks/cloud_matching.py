"""Sparse point-cloud matching (NCP-UN on clouds) and the stage-2 backbone / loss ablation
(issue 13, Show 1 and 2; paper Sec. 5.1.1, supplement ``indep_arch_loss``).

The paper's point-cloud recipe throughout (``doc/networks.md``): stage 1
:class:`~ncpkit.estimators.UnsupervisedFMapMatcher` with ``backbone="pointmlp", lam=0,
w_bij=1, w_orth=0, w_lap=0, w_chamfer=1`` (maps by its fmap), stage 2 a fresh
:class:`~ncpkit.estimators.NCPRefiner` with ``backbone="pointmlp", loss="lie"`` trained on
stage 1's maps of the training clouds, maps by nearest neighbours in feature space. The
PointMLP is ncpkit's slim default (0.64 M parameters), not the authors' segmentation
configuration (16.8 M, ``POINTMLP_AUTHORS_CONFIG``): 2 shared CPU cores. Both stages take
a fixed step budget (``--n-iter1``, ``--n-iter2``), one torch thread by default.

Experiments (``--experiment``):

* ``meshes-as-clouds`` (Show 1): for each of ``--datasets`` (SMAL_r, FAUST_r, SCAPE_r),
  ``--n-points`` clouds (:func:`ncpkit.datasets.load_clouds`, 1024 by default: one to one,
  cloud point ``i`` of shape A corresponds to point ``i`` of shape B; 2048 is many-to-one).
  Training split for training (no labels), test split for testing; test pairs are all
  unordered ``s < t`` of the test clouds (``--max-pairs``: that many, evenly spread).
  Methods: the xyz nearest-neighbour baseline (``DescriptorMatcher("xyz", method="nn")``,
  on unit-area clouds; the paper notes it is strong on aligned data), stage 1, stage 2.
  Stage 2 is trained on stage 1's maps of ``--max-train-pairs`` ordered training pairs
  (unordered pairs drawn by ``--seed``, both directions), and is also compared with the very
  maps it learned from on ``--supervision-pairs`` of those pairs (rows ``<dataset> (stage-2
  training pairs)``). The clouds are used **as loaded**: FAUST_r is upright and faces one
  way except pose 8 of each subject, SMAL_r's animals face different headings about +y,
  SCAPE_r's shapes are not consistently oriented (``doc/data.md``). ``--align`` first turns
  every cloud to one heading about +y with :class:`~ncpkit.estimators.AxisAligner` (WKS +
  fmap maps on the clouds, no labels; fitted on the training clouds, test clouds turned
  through their maps to them); rows then say ``aligned``.
* ``keypointnet``: the 13 real KeypointNet airplane clouds staged here (2048 points; the
  other ~1000 annotated airplanes have no cloud here, and no other KeypointNet category has
  more than one). **Deviation:** the paper trains on the category's training split and tests
  on its test split; here stage 1 and stage 2 are trained on these 13 clouds themselves
  (unsupervised: keypoint labels are never read), and evaluated on the paper's 38 ordered
  pairs of them (same semantic-id sets, CPAE's rule). So the stage-2 rows are stage 2 on its
  own training collection, and the stage-1 row is its supervision on those pairs. Metric:
  the L2 keypoint-transfer error in the files' coordinates (ShapeNetCore.v2, unit
  bounding-box diagonal; :func:`ncpkit.metrics.keypoint_transfer_errors`), mean over all
  transferred keypoints, and the fraction of keypoints within each threshold of
  0.00, 0.01, ..., 0.10 (the paper's curve), plus the xyz-NN baseline (on the centred,
  unit-area clouds the networks read, and in the files' coordinates). Stage 2 is trained on
  stage 1's maps of all 156 ordered pairs.
* ``ablation`` (Show 2, supplement ``indep_arch_loss``): on ``--dataset`` clouds (default
  SMAL_r: the noisier stage 1, as on meshes, paper 7.8 against FAUST_r's 3.8, and in the
  smoke runs), stage 1 is trained once and its maps of
  the training pairs are computed once: the **same input maps** (optionally perturbed by
  ``--noise``, a share of each map's points sent to random points, as the paper perturbs
  its stage-1 maps; default 0: the stage-1 maps as they are) go to every variant, each a
  fresh stage 2 at the same step budget ``--n-iter2``: PointMLP with LIE / NCE / FMAP, and
  with LIE DGCNN, PointNet++, ResidualMLP (7 blocks of width 128, Litany et al.). Two
  evaluations, laid out as the paper's table (input maps | each variant): on
  ``--eval-train-pairs`` evenly spread pairs of the training maps (the paper's setting:
  stage 2 against the maps it was given) and on the test pairs (stage 1's maps of the test
  pairs as the input column; stage 2 applied to the test clouds).

**Errors (fixed).** Clouds drawn from meshes are scored on their source meshes
(:func:`ncpkit.metrics.cloud_geodesic_errors` through ``point_errors(meshes=,
mesh_vertices=)``): the heat-method geodesic distance on the target mesh between the mesh
vertices of the predicted and the true cloud point, over ``sqrt(area)`` of the (unit-area)
target mesh, x100 in ``value``. Each row carries the per-pair means and the Princeton / PCK
curve ``princeton`` at thresholds ``linspace(0, 0.25, 26)`` (unit-area units), pooled over
all points of all pairs. **Smoothness** (ablation): the Dirichlet energy of each map
(:func:`ncpkit.metrics.map_smoothness`) computed on the clouds, with the point-cloud
Laplacian of the source cloud (robust-laplacian, 30 neighbours) and the target cloud's
coordinates (those of its unit-area mesh), mean over pairs; lower is smoother.

Every row: ``dataset``, ``method``, ``metric``, ``value``, ``seconds`` (the method's wall
seconds: training, plus maps and scoring), and the step counts and seconds per step.

Usage (the full-size runs; ``--quick`` for a smoke run of about a minute)::

    OMP_NUM_THREADS=1 python benchmarks/cloud_matching.py --experiment meshes-as-clouds \\
        --threads 1 --n-iter1 500 --n-iter2 500       # all three datasets, ~14 min
    OMP_NUM_THREADS=1 python benchmarks/cloud_matching.py --experiment keypointnet \\
        --threads 1 --n-iter1 500 --n-iter2 500       # ~6 min
    OMP_NUM_THREADS=1 python benchmarks/cloud_matching.py --experiment ablation \\
        --threads 1 --n-iter1 500 --n-iter2 400       # SMAL_r, 6 variants, ~15 min

(wall times extrapolated from the smoke runs' seconds per step on the 2 shared cores at a
load average of about 3.5; see ``doc/networks.md``).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import DEFAULT_DATA, print_table, start_run, write_results

#: Thresholds of the Princeton / PCK curves of the mesh-derived clouds (unit-area units).
PRINCETON_THRESHOLDS = np.linspace(0.0, 0.25, 26)
#: Thresholds of the KeypointNet curve (L2, ShapeNetCore.v2 units: unit bounding-box diagonal).
KEYPOINT_THRESHOLDS = np.linspace(0.0, 0.10, 11)
#: Stage-2 variants of the ablation: (label, backbone, loss).
ABLATION_VARIANTS = [("PointMLP LIE", "pointmlp", "lie"), ("PointMLP NCE", "pointmlp", "nce"),
                     ("PointMLP FMAP", "pointmlp", "fmap"), ("DGCNN LIE", "dgcnn", "lie"),
                     ("PointNet++ LIE", "pointnet2", "lie"),
                     ("ResidualMLP LIE", "residual_mlp", "lie")]
#: The supplement's table (KeypointNet Chair; error x100 / smoothness): another dataset.
PAPER_ABLATION = {"input maps": (9.5, 234.9), "PointMLP LIE": (5.1, 10.3),
                  "PointMLP NCE": (5.1, 10.1), "PointMLP FMAP": (5.2, 9.9),
                  "DGCNN LIE": (5.0, 11.3), "PointNet++ LIE": (5.3, 9.7),
                  "ResidualMLP LIE": (8.1, 8.3)}
PAPER_ABLATION_NOTE = ("paper: KeypointNet Chair, its stage-1 maps perturbed with noise; "
                       "here mesh-derived clouds: compare the pattern, not the numbers")


# --------------------------------------------------------------------------- helpers
def unordered_pairs(n: int) -> list[tuple[int, int]]:
    return [(s, t) for s in range(n) for t in range(s + 1, n)]


def spread(items: list, n: int | None) -> list:
    """``n`` evenly spread items of the list (all of them when ``n`` is None or larger)."""
    if n is None or n >= len(items):
        return list(items)
    return [items[i] for i in np.unique(np.linspace(0, len(items) - 1, n).round().astype(int))]


def training_pairs(n: int, max_pairs: int | None, seed: int) -> list[tuple[int, int]]:
    """Ordered training pairs: ``max_pairs // 2`` unordered pairs drawn by ``seed``, each in
    both directions (so that stage 2's cycle check has pairs), sorted."""
    und = unordered_pairs(n)
    if max_pairs is not None and 2 * len(und) > max_pairs:
        rng = np.random.RandomState(seed)
        keep = rng.choice(len(und), max(1, max_pairs // 2), replace=False)
        und = [und[i] for i in sorted(keep)]
    return sorted(und + [(t, s) for s, t in und])


def as_dict(maps, pairs) -> dict:
    return {p: np.asarray(maps[p]) for p in pairs}


def perturb(maps: dict, shapes, fraction: float, seed: int) -> dict:
    """Each map with ``fraction`` of its points sent to uniformly random target points."""
    if not fraction:
        return maps
    rng = np.random.RandomState(seed)
    out = {}
    for (s, t), p2p in maps.items():
        p2p = p2p.copy()
        rows = rng.choice(len(p2p), round(fraction * len(p2p)), replace=False)
        p2p[rows] = rng.randint(0, shapes[t].n_vertices, len(rows))
        out[(s, t)] = p2p
    return out


def stage1_matcher(args):
    """The paper's point-cloud stage 1 (supplement, implementation details)."""
    from ncpkit.estimators import UnsupervisedFMapMatcher

    return UnsupervisedFMapMatcher(backbone="pointmlp", lam=0.0, w_bij=1.0, w_orth=0.0,
                                   w_lap=0.0, w_chamfer=1.0, n_iter=args.n_iter1,
                                   random_state=args.seed, n_threads=args.threads,
                                   verbose=args.verbose)


def stage2_refiner(args, backbone: str = "pointmlp", loss: str = "lie"):
    """A fresh stage 2 (maps by nearest neighbours); ResidualMLP with Litany's 7 blocks."""
    from ncpkit.estimators import NCPRefiner

    return NCPRefiner(backbone=backbone, loss=loss, n_iter=args.n_iter2,
                      n_blocks=7 if backbone == "residual_mlp" else 4,
                      random_state=args.seed, n_threads=args.threads, verbose=args.verbose)


def fit_quiet(est, *fit_args):
    """Fit, returning (estimator, seconds, warnings' messages)."""
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        est.fit(*fit_args)
    msgs = sorted({str(w.message)[:160] for w in caught
                   if not issubclass(w.category, DeprecationWarning)})
    return est, time.perf_counter() - t0, msgs


def steps_info(est, seconds: float) -> dict:
    n = int(getattr(est, "n_iter_", 0))
    fit_time = float(getattr(est, "fit_time_", seconds))
    return {"n_iter": n, "seconds_per_step": round(fit_time / n, 4) if n else None,
            "fit_seconds": round(seconds, 1)}


class Scorer:
    """Scores maps between mesh-derived clouds on their source meshes and makes the rows."""

    def __init__(self, args) -> None:
        from ncpkit.metrics import GeodesicCache

        self.args = args
        self.rows: list[dict] = []
        self.cache = GeodesicCache(max_bytes=2 * 2**30, disk=True)

    def geodesic(self, dataset: str, method: str, maps: dict, bunch, pairs, seconds: float,
                 smooth: bool = False, **extra) -> dict:
        from ncpkit.metrics import map_smoothness, point_errors, princeton_curve

        t0 = time.perf_counter()
        points = point_errors(maps, bunch.shapes, pairs=pairs, cache=self.cache,
                              meshes=bunch.meshes, mesh_vertices=bunch.mesh_vertices)
        e = np.array([100.0 * points[p].mean() for p in pairs])
        _, frac = princeton_curve(np.concatenate([points[p] for p in pairs]),
                                  PRINCETON_THRESHOLDS)
        row = {"dataset": dataset, "method": method, "metric": "geodesic_error_x100",
               "value": round(float(e.mean()), 3), "seconds": None, "n_pairs": len(pairs),
               "median": round(float(np.median(e)), 3),
               "share_above_20": round(float(np.mean(e > 20)), 3),
               "n_points": bunch.shapes[0].n_vertices, "errors": "heat geodesics on the "
               "source meshes, / sqrt(area)", **extra}
        if smooth:
            d = [map_smoothness(maps[p], bunch.shapes[p[0]], bunch.shapes[p[1]])
                 for p in pairs]
            row["smoothness"] = round(float(np.mean(d)), 3)
            row["smoothness_on"] = "clouds (point-cloud Laplacian of the source cloud)"
        row["seconds"] = round(seconds + time.perf_counter() - t0, 1)
        row["pair_errors"] = [round(float(v), 2) for v in e]
        row["princeton"] = [round(float(f), 4) for f in frac]
        self.rows.append(row)
        sm = f"  smoothness {row['smoothness']:.1f}" if smooth else ""
        print(f"  {dataset:<36} {method:<32} {row['value']:7.2f}{sm}  ({row['seconds']:.0f} s)",
              flush=True)
        return row


def load_split(args, dataset: str, split: str, n_shapes: int | None):
    from ncpkit.datasets import load_clouds

    b = load_clouds(dataset, split, n_points=args.n_points, root=args.data,
                    random_state=args.seed)
    if n_shapes is not None and n_shapes < len(b.shapes):
        keep = spread(list(range(len(b.shapes))), n_shapes)
        for key in ("shapes", "meshes", "mesh_vertices", "names"):
            b[key] = [b[key][i] for i in keep]
    return b


def align_clouds(args, train, test):
    """Turn the clouds to one heading about +y (AxisAligner on the clouds, no labels)."""
    from ncpkit.estimators import AxisAligner

    t0 = time.perf_counter()
    aligner = AxisAligner(axis="y", random_state=args.seed)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        train.shapes = aligner.fit_transform(train.shapes)
        test.shapes = aligner.transform(test.shapes)
    seconds = time.perf_counter() - t0
    info = {"aligned": "AxisAligner on the clouds (WKS + fmap, no labels)",
            "align_seconds": round(seconds, 1),
            "align_turned_train": int(np.sum(np.asarray(aligner.angles_) != 0)),
            "align_agreement": [round(float(aligner.agreement_before_), 3),
                                round(float(aligner.agreement_after_), 3)],
            "align_warnings": sorted({str(w.message)[:200] for w in caught})}
    print(f"  aligned about +y in {seconds:.0f} s: {info['align_turned_train']} of "
          f"{len(train.shapes)} training clouds turned; held-out pairs agreeing "
          f"{info['align_agreement'][0]:.0%} -> {info['align_agreement'][1]:.0%}", flush=True)
    return info


# --------------------------------------------------------------------------- experiments
def meshes_as_clouds(run: Scorer, args) -> None:
    from ncpkit.estimators import DescriptorMatcher

    for dataset in args.datasets:
        print(f"{dataset}: {args.n_points}-point clouds", flush=True)
        train = load_split(args, dataset, "train", args.train_shapes)
        test = load_split(args, dataset, "test", args.test_shapes)
        common = {**(align_clouds(args, train, test) if args.align else {"aligned": False}),
                  "n_train": len(train.shapes), "n_test": len(test.shapes)}
        pairs = spread(unordered_pairs(len(test.shapes)), args.max_pairs)

        t0 = time.perf_counter()
        xyz = DescriptorMatcher("xyz", method="nn").fit(test.shapes)
        run.geodesic(dataset, "xyz nearest neighbour", as_dict(xyz.match(test.shapes, pairs),
                                                               pairs),
                     test, pairs, time.perf_counter() - t0, **common)

        stage1, t1, w1 = fit_quiet(stage1_matcher(args), train.shapes)
        print(f"  stage 1: {stage1.n_iter_} steps in {t1:.0f} s", flush=True)
        t0 = time.perf_counter()
        maps1 = as_dict(stage1.match(test.shapes, pairs), pairs)
        run.geodesic(dataset, "stage 1 (PointMLP, fmap)", maps1, test, pairs,
                     t1 + time.perf_counter() - t0, **common, **steps_info(stage1, t1),
                     warnings=w1)

        tp = training_pairs(len(train.shapes), args.max_train_pairs, args.seed)
        t0 = time.perf_counter()
        supervision = as_dict(stage1.match(train.shapes, tp), tp)
        t_sup = time.perf_counter() - t0
        stage2, t2, w2 = fit_quiet(stage2_refiner(args), train.shapes, supervision)
        print(f"  stage 2: {stage2.n_iter_} steps on {stage2.n_train_pairs_} pairs in "
              f"{t2:.0f} s (supervision maps {t_sup:.0f} s)", flush=True)
        t0 = time.perf_counter()
        maps2 = as_dict(stage2.match(test.shapes, pairs), pairs)
        run.geodesic(dataset, "stage 2 (PointMLP, LIE, NN)", maps2, test, pairs,
                     t2 + time.perf_counter() - t0, **common, **steps_info(stage2, t2),
                     n_train_pairs=stage2.n_train_pairs_, supervision_seconds=round(t_sup, 1),
                     cycle_error=stage2.cycle_error_,
                     supervision_cycle_error=stage2.supervision_cycle_error_, warnings=w2)
        if args.supervision_pairs:
            used = spread(tp, args.supervision_pairs)
            label = f"{dataset} (stage-2 training pairs)"
            run.geodesic(label, "supervision (stage 1 maps)", supervision, train, used, t_sup,
                         **common)
            t0 = time.perf_counter()
            own = as_dict(stage2.match(train.shapes, used), used)
            run.geodesic(label, "stage 2 (PointMLP, LIE, NN)", own, train, used,
                         t2 + time.perf_counter() - t0, **common)


def keypointnet(run: Scorer, args) -> None:
    from ncpkit.datasets import load_keypointnet
    from ncpkit.estimators import DescriptorMatcher
    from ncpkit.metrics import keypoint_transfer_errors, pck

    b = load_keypointnet(args.data, category="airplane", split="all")
    shapes, kps, pairs = b.shapes, b.keypoints, list(b.pairs)
    print(f"KeypointNet airplane: {len(shapes)} clouds, {len(pairs)} ordered pairs "
          f"({b.n_dropped} annotated models without a cloud)", flush=True)
    deviation = ("trained without labels on the 13 staged airplane clouds themselves and "
                 "evaluated on their 38 ordered pairs (the paper: train split / test split "
                 "of ~1000 airplanes, not available here)")

    def score(method: str, maps, seconds: float, **extra) -> None:
        t0 = time.perf_counter()
        errs = [keypoint_transfer_errors(np.asarray(maps[(s, t)]), kps[s], kps[t], shapes[s],
                                         shapes[t]) for s, t in pairs]
        allerr = np.concatenate(errs)
        curve = [round(pck(allerr, float(r)), 4) for r in KEYPOINT_THRESHOLDS]
        row = {"dataset": "KeypointNet airplane (13 clouds)", "method": method,
               "metric": "keypoint_l2_error", "value": round(float(allerr.mean()), 4),
               "seconds": round(seconds + time.perf_counter() - t0, 1),
               "n_pairs": len(pairs), "n_keypoints": int(allerr.size),
               "pck_0.05": curve[5], "pck_0.10": curve[10],
               "pck_thresholds": [round(float(r), 2) for r in KEYPOINT_THRESHOLDS],
               "pck": curve, "units": "L2 in the files' coordinates (unit bbox diagonal)",
               "deviation": deviation, **extra,
               "pair_errors": [round(float(e.mean()), 4) for e in errs]}
        run.rows.append(row)
        print(f"  {method:<40} mean {row['value']:.4f}  PCK@0.05 {curve[5]:.3f}  "
              f"PCK@0.10 {curve[10]:.3f}  ({row['seconds']:.0f} s)", flush=True)

    t0 = time.perf_counter()
    xyz = DescriptorMatcher("xyz", method="nn").fit(shapes)
    score("xyz nearest neighbour", xyz.match(shapes, pairs), time.perf_counter() - t0,
          coordinates="centred, unit-area clouds (what the networks read)")
    t0 = time.perf_counter()
    raw = {(s, t): cKDTree(shapes[t].vertices).query(shapes[s].vertices)[1] for s, t in pairs}
    score("xyz nearest neighbour (file coordinates)", raw, time.perf_counter() - t0,
          coordinates="the files' coordinates, as loaded")
    stage1, t1, w1 = fit_quiet(stage1_matcher(args), shapes)
    print(f"  stage 1: {stage1.n_iter_} steps in {t1:.0f} s", flush=True)
    everything = [(s, t) for s in range(len(shapes)) for t in range(len(shapes)) if s != t]
    t0 = time.perf_counter()
    supervision = as_dict(stage1.match(shapes, everything), everything)
    t_sup = time.perf_counter() - t0
    score("stage 1 (PointMLP, fmap)", supervision, t1 + t_sup, **steps_info(stage1, t1),
          warnings=w1, note="also stage 2's supervision on these pairs")
    stage2, t2, w2 = fit_quiet(stage2_refiner(args), shapes, supervision)
    print(f"  stage 2: {stage2.n_iter_} steps on {stage2.n_train_pairs_} pairs in {t2:.0f} s",
          flush=True)
    t0 = time.perf_counter()
    maps2 = as_dict(stage2.match(shapes, pairs), pairs)
    score("stage 2 (PointMLP, LIE, NN)", maps2, t2 + time.perf_counter() - t0,
          **steps_info(stage2, t2), n_train_pairs=stage2.n_train_pairs_, warnings=w2)


def ablation(run: Scorer, args) -> None:
    dataset = args.dataset
    print(f"ablation on {dataset} {args.n_points}-point clouds", flush=True)
    train = load_split(args, dataset, "train", args.train_shapes)
    test = load_split(args, dataset, "test", args.test_shapes)
    common = {**(align_clouds(args, train, test) if args.align else {"aligned": False}),
              "n_train": len(train.shapes), "n_test": len(test.shapes), "noise": args.noise,
              "paper_note": PAPER_ABLATION_NOTE}
    test_pairs = spread(unordered_pairs(len(test.shapes)), args.max_pairs)
    tp = training_pairs(len(train.shapes), args.max_train_pairs, args.seed)
    eval_train = spread(tp, args.eval_train_pairs)
    train_label = f"{dataset} training pairs"
    test_label = f"{dataset} test pairs"

    stage1, t1, w1 = fit_quiet(stage1_matcher(args), train.shapes)
    print(f"  stage 1: {stage1.n_iter_} steps in {t1:.0f} s", flush=True)
    t0 = time.perf_counter()
    inputs = perturb(as_dict(stage1.match(train.shapes, tp), tp), train.shapes, args.noise,
                     args.seed)
    t_in = time.perf_counter() - t0
    maps1_test = as_dict(stage1.match(test.shapes, test_pairs), test_pairs)
    t1_test = time.perf_counter() - t0 - t_in
    label_in = "input maps (stage 1" + (f" + {args.noise:g} noise)" if args.noise else ")")
    s1 = {**steps_info(stage1, t1), "warnings": w1}
    run.geodesic(train_label, label_in, inputs, train, eval_train, t1 + t_in, smooth=True,
                 **common, **s1, paper=PAPER_ABLATION["input maps"])
    run.geodesic(test_label, "input maps (stage 1)", maps1_test, test, test_pairs,
                 t1 + t1_test, smooth=True, **common, **s1)
    for label, backbone, loss in ABLATION_VARIANTS:
        if args.variants and label not in args.variants:
            continue
        est, t2, w2 = fit_quiet(stage2_refiner(args, backbone, loss), train.shapes, inputs)
        print(f"  {label}: {est.n_iter_} steps in {t2:.0f} s", flush=True)
        info = {**common, **steps_info(est, t2), "backbone": backbone, "loss": loss,
                "n_parameters": int(sum(p.numel() for p in est.network_.parameters())),
                "n_train_pairs": est.n_train_pairs_, "warnings": w2}
        t0 = time.perf_counter()
        own = as_dict(est.match(train.shapes, eval_train), eval_train)
        run.geodesic(train_label, label, own, train, eval_train, t2 + time.perf_counter() - t0,
                     smooth=True, **info, paper=PAPER_ABLATION[label])
        t0 = time.perf_counter()
        new = as_dict(est.match(test.shapes, test_pairs), test_pairs)
        run.geodesic(test_label, label, new, test, test_pairs, t2 + time.perf_counter() - t0,
                     smooth=True, **info)


# --------------------------------------------------------------------------- main
def main(argv: Any = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--experiment", required=True,
                   choices=("meshes-as-clouds", "keypointnet", "ablation"))
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--quick", action="store_true",
                   help="smoke run: 6 training and 4 test clouds (all 13 KeypointNet "
                        "clouds), 20 steps a stage")
    p.add_argument("--datasets", nargs="+", default=["SMAL_r", "FAUST_r", "SCAPE_r"],
                   choices=("SMAL_r", "FAUST_r", "SCAPE_r"), help="meshes-as-clouds")
    p.add_argument("--dataset", default="SMAL_r", choices=("SMAL_r", "FAUST_r", "SCAPE_r"),
                   help="ablation")
    p.add_argument("--variants", nargs="+", default=None,
                   choices=[v[0] for v in ABLATION_VARIANTS],
                   help="ablation: the stage-2 variants to run (default all)")
    p.add_argument("--n-points", type=int, default=1024, help="points per cloud (1024, 2048)")
    p.add_argument("--n-iter1", type=int, default=500, help="stage-1 steps")
    p.add_argument("--n-iter2", type=int, default=500, help="stage-2 steps (each variant)")
    p.add_argument("--train-shapes", type=int, default=None,
                   help="use this many training clouds (evenly spread; default all)")
    p.add_argument("--test-shapes", type=int, default=None,
                   help="use this many test clouds (evenly spread; default all)")
    p.add_argument("--max-pairs", type=int, default=None,
                   help="evaluate this many test pairs s < t, evenly spread (default all)")
    p.add_argument("--max-train-pairs", type=int, default=1000,
                   help="ordered training pairs of stage 2 (half as many unordered pairs "
                        "drawn by --seed, both directions)")
    p.add_argument("--supervision-pairs", type=int, default=20,
                   help="meshes-as-clouds: score stage 2 against its own supervision on this "
                        "many of its training pairs (0: skip)")
    p.add_argument("--eval-train-pairs", type=int, default=40,
                   help="ablation: training pairs on which each variant meets its input maps")
    p.add_argument("--noise", type=float, default=0.0,
                   help="ablation: share of each input map's points sent to random points")
    p.add_argument("--align", action="store_true",
                   help="turn the clouds to one heading about +y first (AxisAligner, no "
                        "labels)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--verbose", action="store_true")
    p.add_argument("--name", default=None,
                   help="results file stem (default cloud_matching_<experiment>[_quick])")
    args = p.parse_args(argv)
    if not 0.0 <= args.noise < 1.0:
        p.error("--noise must lie in [0, 1)")
    if args.quick:
        args.n_iter1 = min(args.n_iter1, 20)
        args.n_iter2 = min(args.n_iter2, 20)
        args.train_shapes = min(args.train_shapes or 6, 6)
        args.test_shapes = min(args.test_shapes or 4, 4)
        args.supervision_pairs = min(args.supervision_pairs, 4)
        args.eval_train_pairs = min(args.eval_train_pairs, 5)
    if not start_run(args):
        return 2
    run = Scorer(args)
    t0 = time.perf_counter()
    {"meshes-as-clouds": meshes_as_clouds, "keypointnet": keypointnet,
     "ablation": ablation}[args.experiment](run, args)
    total = time.perf_counter() - t0
    print(f"total {total / 60:.1f} min wall")
    for r in run.rows:
        r.setdefault("total_wall_minutes", round(total / 60, 1))
        r.setdefault("threads", args.threads)
        r.setdefault("seed", args.seed)
    print_table([{k: v for k, v in r.items()
                  if k in ("dataset", "method", "value", "smoothness", "pck_0.05", "seconds",
                           "n_pairs", "n_iter", "seconds_per_step")} for r in run.rows])
    name = args.name or ("cloud_matching_" + args.experiment.replace("-", "_")
                         + ("_quick" if args.quick else ""))
    print(write_results(name, run.rows,
                        argv=[sys.argv[0], *(sys.argv[1:] if argv is None else argv)]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
