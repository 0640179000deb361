"""Few-shot keypoint detection (FSKD) and part-label transfer through learned maps (NCP
paper Sec. 5.3 and 5.2, supplement "Implementation details on FSKD"; issue 13, Show 4-5).

Experiments (``--experiment``, default ``all``), one fitted matcher per dataset shared by
both:

* ``keypoints``: :class:`~ncpkit.estimators.FewShotKeypointDetector` with 3 labelled
  sources on FAUST_r and SMAL_r (the 20 template keypoints, ids 0-19, carried to every
  shape by its ``.vts``) and on the 13 real KeypointNet airplanes (human-annotated
  semantic ids). The IoU against the distance threshold 0.00-0.10
  (:data:`~ncpkit.metrics.KEYPOINT_IOU_THRESHOLDS`), UKPGAN's metric
  (:func:`~ncpkit.metrics.keypoint_iou_curve`: 20-NN-graph geodesics, pooled over the
  targets, keypoint ids not used), for four variants from **one** prediction: full FSKD
  (cycle filter + merge), without the cycle filter, without the merge (the candidate of
  smallest cycle error per id), without both. ``nu``, ``sigma``, ``cycle_filter`` and
  ``merge`` act after the maps, so the variants re-run
  :func:`ncpkit.transfer.merge_keypoints` on the candidates of one
  ``predict(..., return_details=True)``; the full variant is exactly ``predict``'s output.
* ``labels``: :class:`~ncpkit.estimators.LabelTransfer` of the template part labels
  (geodesic Voronoi cells: 6 parts on FAUST_r, 7 on SMAL_r) to the test shapes, mean IoU
  (:func:`~ncpkit.metrics.label_transfer_iou`, per shape, then averaged) from 1 source
  against a per-vertex vote over 3 and 5 sources (the sources in ``LabelTransfer``'s
  order, so the 3 are the first 3 of the 5), plus the mean over the 5 sources each alone.

**Setting.** FAUST_r / SMAL_r: the matcher is fitted on the training split (``--n-train``
evenly spaced of it: by default 40 of FAUST_r's 000-079, five poses of each of the 8
subjects, and all 32 of SMAL_r), without labels; ``--n-labelled``
training shapes drawn with ``--seed`` are the labelled candidates, and FSKD picks the 3 that
cover the most ids (``ncpkit.transfer.greedy_cover``); targets are the test split (FAUST_r
080-099, SMAL_r's 17), never seen by the matcher. Every template keypoint exists on every
shape, so, to make source selection, filter and merge matter as on KeypointNet, **each
labelled candidate keeps a seeded random 70 % of the ids** (drops ``--drop`` = 30 %: 6 of
20); a target's ground truth keeps all 20. The same candidates carry complete part labels
for ``labels``. KeypointNet airplanes: only 13 clouds are staged, so the matcher is fitted
on all 13 (transductive, no labels); ``--n-labelled`` of them drawn with ``--seed`` are the
labelled candidates (their real annotated id subsets), FSKD picks 3, and the targets are
the 10 clouds that are not sources (ground truth: all their annotated ids).

**Matchers** (``--matcher``): ``ncp`` (default): NCP-UN, ``make_ncp_pipeline`` (stage 1 the
unsupervised fmap network, stage 2 LIE, maps by nearest neighbours), ``--n-iter1`` /
``--n-iter2`` steps on ``--train-vertices``-vertex copies (clouds: ``--cloud-n-iter1`` /
``--cloud-n-iter2`` on the full 2048 points); on meshes DiffusionNet on xyz
(``clip_grad=1``, as ``ncp_meshes.py``), on the KeypointNet clouds the paper's point-cloud
recipe (slim PointMLP, ``lam=0``, bijectivity + spectral chamfer loss, ``doc/networks.md``).
``wks``: WKS + functional map + ZoomOut (``DescriptorMatcher``, nothing trained; the smoke
run's). ``xyz``: nearest neighbours in coordinates + ZoomOut (the paper notes this baseline
is strong on aligned data; a full run adds its rows, ``--also-matchers``). With ``ncp`` or
``xyz`` the
meshes are first turned to one heading about the up axis (``AxisAligner``, label-free, fit
on the training shapes, ``--align``; ``--align-partners 4`` and ``--align-references 8``
maps a shape, fewer than the library's 8 / 12, for time); KeypointNet is in ShapeNet's
canonical frame.

**Normalisation.** FSKD's cycle error ``l = ||x_v - x_{p2p_ts[p2p_st[v]]}||^2 / diag_s^2``
is a squared distance in units of the source's axis-aligned bounding-box diagonal
(:func:`ncpkit.transfer.bounding_diagonal`; for the meshes, of the aligned copy the matcher
saw), the units of ShapeNetCore.v2 / KeypointNet (diagonal 1; 0.94-1.00 on the 13
airplanes), so the paper's ``nu = 0.05`` and ``sigma = 0.01`` are used as they are (a cycle
distance of 0.22 and 0.1 diagonals). The IoU thresholds are in the same units: KeypointNet
clouds in their own coordinates (UKPGAN's metric as is); FAUST_r / SMAL_r targets (as
loaded, unit area) scaled to a unit bounding-box diagonal, the 20-NN graph on their mesh
vertices.

Rows: ``value`` is the IoU at threshold 0.05 (``iou_mean`` the mean over the 11
thresholds, ``iou_curve`` the curve); ``id_iou_at_0.05`` scores labelling too (a predicted
id is a hit when the target has that id within 0.05 diagonals, Euclidean). ``seconds`` is
the shared matcher fit (and alignment) plus this row's prediction and scoring.
``--png`` (default ``doc/fskd_iou.png`` for a full run) plots IoU against threshold, one
panel per dataset.

Usage::

    python benchmarks/fskd.py --quick --threads 1      # smoke run, WKS maps, ~1 min
    python benchmarks/fskd.py --threads 1              # the full run

The full run trains NCP-UN for 1000 / 600 steps on the meshes and 300 / 300 on the clouds
(estimated 13-20 minutes on one thread, see ``doc/estimators.md``); ``--experiment
labels`` or ``--datasets ...`` run parts of it.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import DEFAULT_DATA, axis_aligner, print_table, start_run, write_results

DOC_PNG = Path(__file__).resolve().parent.parent / "doc" / "fskd_iou.png"
DATASETS = ("FAUST_r", "SMAL_r", "KeypointNet")
#: FSKD variants: (method label, cycle_filter, merge).
VARIANTS = (("FSKD (filter + merge)", True, True),
            ("without the cycle filter", False, True),
            ("without the merge", True, False),
            ("without filter and merge", False, False))
NORMALISATION = ("nu, sigma: squared cycle distance / squared bounding-box diagonal of the "
                 "source (ShapeNetCore.v2 units); IoU thresholds: bounding-box diagonals of "
                 "the target (KeypointNet: its own coordinates, diagonal 0.94-1.00)")


def cpu_minutes() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return (r.ru_utime + r.ru_stime) / 60.0


def evenly(items: list, n) -> list:
    """``n`` items evenly spaced (all when ``n`` is None or too large)."""
    if n is None or n >= len(items):
        return list(items)
    return [items[i] for i in np.linspace(0, len(items) - 1, n).round().astype(int)]


# ---------------------------------------------------------------------- data
def load_mesh_dataset(name: str, args) -> dict:
    """Train/test shapes, keypoints, part labels and the labelled candidates (drawn from
    the training shapes; each keeps a seeded ``1 - drop`` share of the ids)."""
    from ncpkit.datasets import load_faust_r, load_smal_r

    loader = {"FAUST_r": load_faust_r, "SMAL_r": load_smal_r}[name]
    train = loader(args.data / name, split="train", keypoints=True, parts=True)
    test = loader(args.data / name, split="test", keypoints=True, parts=True)
    tr = evenly(list(range(len(train.shapes))), args.n_train or None)
    te = evenly(list(range(len(test.shapes))), args.n_test)
    rng = np.random.default_rng(args.seed)
    cands = sorted(rng.choice(len(tr), min(args.n_labelled, len(tr)), replace=False).tolist())
    n_ids = len(train.keypoint_rows)
    n_keep = n_ids - round(args.drop * n_ids)
    kp = {}
    for c in cands:
        keep = sorted(rng.choice(n_ids, n_keep, replace=False).tolist())
        kp[c] = {k: train.keypoints[tr[c]][k] for k in keep}
    return {
        "name": name, "fit_shapes": [train.shapes[i] for i in tr],
        "targets": [test.shapes[i] for i in te],
        "target_keypoints": [test.keypoints[i] for i in te],
        "labelled_keypoints": kp,
        "labelled_parts": {c: train.labels[tr[c]] for c in cands},
        "target_parts": [test.labels[i] for i in te], "mesh": True,
        "setting": (f"matcher fit on {len(tr)} {name} training shapes (no labels); "
                    f"{len(cands)} labelled candidates drawn from them (seed {args.seed}), "
                    f"each keeping {n_keep} of {n_ids} template ids; {len(te)} test shapes "
                    "as targets (all ids)")}


def load_keypointnet_dataset(args) -> dict:
    from ncpkit.datasets import load_keypointnet

    b = load_keypointnet(args.data / "KeypointNet", category="airplane", split="all")
    n = len(b.shapes)
    rng = np.random.default_rng(args.seed)
    cands = sorted(rng.choice(n, min(args.n_labelled, n), replace=False).tolist())
    return {"name": "KeypointNet", "fit_shapes": list(b.shapes), "all_keypoints": b.keypoints,
            "labelled_keypoints": {c: dict(b.keypoints[c]) for c in cands}, "mesh": False,
            "setting": (f"matcher fit on all {n} staged KeypointNet airplane clouds (no "
                        f"labels); {len(cands)} labelled candidates drawn (seed "
                        f"{args.seed}) with their annotated ids; targets: the clouds that "
                        "are not sources (all their ids)")}


# ---------------------------------------------------------------------- matchers
def make_matcher(kind: str, mesh: bool, args):
    from ncpkit.estimators import DescriptorMatcher, make_ncp_pipeline

    if kind == "wks":
        return DescriptorMatcher("wks", n_fmap=30, zoomout=args.zoomout,
                                 zoomout_subsample=1000)
    if kind == "xyz":
        return DescriptorMatcher("xyz", method="nn", zoomout=args.zoomout,
                                 zoomout_subsample=1000)
    n1, n2 = (args.n_iter1, args.n_iter2) if mesh else (args.cloud_n_iter1, args.cloud_n_iter2)
    stage1 = {"n_iter": n1, "max_time": args.max_time, "clip_grad": 1.0}
    stage2 = {"n_iter": n2, "max_time": args.max_time, "loss": "lie",
              "max_train_pairs": args.max_train_pairs}
    if mesh:
        return make_ncp_pipeline(k=128, train_vertices=args.train_vertices,
                                 random_state=args.seed, n_threads=args.threads,
                                 stage1=stage1, stage2=stage2)
    # the supplement's point-cloud recipe (doc/networks.md), trained on the full clouds
    return make_ncp_pipeline(backbone="pointmlp", lam=0, random_state=args.seed,
                             n_threads=args.threads,
                             stage1={**stage1, "w_bij": 1, "w_orth": 0, "w_lap": 0,
                                     "w_chamfer": 1},
                             stage2=stage2)


def align(ds: dict, args) -> dict:
    """Turn the meshes to one heading (``--align``; fit on the training shapes) once, for
    every matcher of the dataset."""
    ds["matcher_shapes"], ds["matcher_targets"] = ds["fit_shapes"], ds.get("targets")
    ds["align_seconds"] = 0.0
    if ds["mesh"] and args.align_now:
        t0 = time.perf_counter()
        aligner = axis_aligner(args.align_matcher, "y", args.seed).set_params(
            n_partners=args.align_partners, n_references=args.align_references)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            ds["matcher_shapes"] = aligner.fit_transform(ds["fit_shapes"])
            ds["matcher_targets"] = aligner.transform(ds["targets"])
        ds["align_seconds"] = time.perf_counter() - t0
        print(f"  {ds['name']}: aligned in {ds['align_seconds']:.0f} s", flush=True)
    return ds


def fit_matcher(ds: dict, kind: str, args) -> dict:
    """``ds`` with the matcher ``kind`` fitted on its (aligned) fitting shapes."""
    t0 = time.perf_counter()
    matcher = make_matcher(kind, ds["mesh"], args).fit(ds["matcher_shapes"])
    fit_seconds = time.perf_counter() - t0
    # per network stage: training steps and the seconds of the training loop alone (the
    # rest of fit_seconds is operators, simplified copies and stage 1's maps for stage 2)
    steps = {name: {"steps": step.n_iter_, "train_seconds": round(step.fit_time_, 1)}
             for name, step in getattr(matcher, "steps", []) if hasattr(step, "fit_time_")}
    print(f"  {ds['name']}: {kind} matcher fitted in {fit_seconds:.0f} s"
          + (f" ({steps})" if steps else ""), flush=True)
    return {**ds, "matcher": matcher, "matcher_name": kind, "steps": steps,
            "timing": {"align_seconds": ds["align_seconds"], "fit_seconds": fit_seconds},
            "suffix": "" if kind == args.matcher else f" [{kind} maps]"}


# ---------------------------------------------------------------------- keypoints
def _unit_diagonal(shape):
    """The shape scaled to a unit bounding-box diagonal (the metric's units)."""
    from ncpkit import Shape
    from ncpkit.transfer import bounding_diagonal

    return Shape(shape.vertices / bounding_diagonal(shape.vertices), shape.faces,
                 name=shape.name, validate=False)


def _id_iou(preds, truths, shapes, threshold: float = 0.05) -> float:
    """Pooled id-aware IoU (:func:`ncpkit.metrics.keypoint_id_matches` summed over shapes)."""
    from ncpkit.metrics import keypoint_id_matches

    tp, n_pred, n_true = np.sum([keypoint_id_matches(p, t, s.vertices, threshold=threshold)
                                 for p, t, s in zip(preds, truths, shapes)], axis=0)
    union = n_pred + n_true - tp
    return 1.0 if union == 0 else float(tp / union)


def run_keypoints(ds: dict, args) -> list[dict]:
    from sklearn.frozen import FrozenEstimator

    from ncpkit.estimators import FewShotKeypointDetector
    from ncpkit.metrics import KEYPOINT_IOU_THRESHOLDS, keypoint_iou_curve
    from ncpkit.transfer import merge_keypoints

    fskd = FewShotKeypointDetector(FrozenEstimator(ds["matcher"]), n_sources=args.n_sources,
                                   nu=args.nu, sigma=args.sigma, random_state=args.seed)
    fskd.fit(ds["matcher_shapes"], ds["labelled_keypoints"])
    if ds["mesh"]:
        targets, eval_shapes, truths = ds["matcher_targets"], ds["targets"], \
            ds["target_keypoints"]
    else:  # KeypointNet: every cloud that is not a source is a target
        idx = [i for i in range(len(ds["fit_shapes"])) if i not in set(fskd.sources_)]
        targets = [ds["matcher_shapes"][i] for i in idx]
        eval_shapes = [ds["fit_shapes"][i] for i in idx]
        truths = [ds["all_keypoints"][i] for i in idx]
    t0 = time.perf_counter()
    preds, details = fskd.predict(targets, return_details=True)
    t_predict = time.perf_counter() - t0
    metric_shapes = [_unit_diagonal(s) for s in eval_shapes] if ds["mesh"] else eval_shapes
    source_names = [ds["matcher_shapes"][i].name for i in fskd.sources_]
    print(f"  {ds['name']}: sources {source_names} cover "
          f"{len(fskd.keypoint_ids_) - len(fskd.uncovered_ids_)} of "
          f"{len(fskd.keypoint_ids_)} ids; {len(targets)} targets predicted in "
          f"{t_predict:.1f} s", flush=True)
    base = ds["timing"]["align_seconds"] + ds["timing"]["fit_seconds"] + t_predict
    rows = []
    for label, cycle_filter, merge in VARIANTS:
        t0 = time.perf_counter()
        out, kept = [], []
        for t, det in zip(targets, details):
            found, d = merge_keypoints(det, t.vertices, nu=args.nu, sigma=args.sigma,
                                       cycle_filter=cycle_filter, merge=merge)
            out.append(found)
            kept.append(d.kept)
        if cycle_filter and merge:  # the full variant is predict's own output
            assert all(o == p for o, p in zip(out, preds)), "merge_keypoints != predict"
        thr, iou = keypoint_iou_curve(out, truths, metric_shapes,
                                      thresholds=KEYPOINT_IOU_THRESHOLDS, n_neighbors=20)
        at = float(iou[np.flatnonzero(np.isclose(thr, 0.05))[0]])
        kept_all = np.concatenate(kept) if kept else np.zeros(0, bool)
        row = {"dataset": ds["name"], "method": label + ds["suffix"],
               "metric": "keypoint_iou_at_0.05",
               "value": round(at, 4), "seconds": round(base + time.perf_counter() - t0, 1),
               "iou_mean": round(float(iou.mean()), 4),
               "id_iou_at_0.05": round(_id_iou(out, truths, metric_shapes), 4),
               "n_predicted": int(sum(map(len, out))), "n_true": int(sum(map(len, truths))),
               "kept_share": round(float(kept_all.mean()), 3) if kept_all.size else None,
               "cycle_filter": cycle_filter, "merge": merge, "nu": args.nu,
               "sigma": args.sigma, "normalisation": NORMALISATION,
               "matcher": ds["matcher_name"], "n_sources": len(fskd.sources_),
               "sources": source_names,
               "source_ids": [sorted(k) for k in fskd.source_keypoints_],
               "ids_not_on_sources": sorted({k for t in truths for k in t}
                                            - {k for d in fskd.source_keypoints_ for k in d}),
               "n_targets": len(targets),
               "setting": ds["setting"], "fit_seconds": round(ds["timing"]["fit_seconds"], 1),
               "align_seconds": round(ds["timing"]["align_seconds"], 1),
               "predict_seconds": round(t_predict, 1), "matcher_steps": ds["steps"] or None,
               "thresholds": [round(float(x), 2) for x in thr],
               "iou_curve": [round(float(x), 4) for x in iou]}
        rows.append(row)
        print(f"    {label + ds['suffix']:<28} IoU@0.05 {at:.3f}  mean {iou.mean():.3f}  id-IoU "
              f"{row['id_iou_at_0.05']:.3f}  predicted {row['n_predicted']}/{row['n_true']}",
              flush=True)
    return rows


# ---------------------------------------------------------------------- labels
def run_labels(ds: dict, args) -> list[dict]:
    from sklearn.frozen import FrozenEstimator

    from ncpkit.estimators import LabelTransfer
    from ncpkit.metrics import label_transfer_iou, match_maps
    from ncpkit.transfer import transfer_labels, vote_labels

    n_max = max(args.label_sources)
    if len(ds["labelled_parts"]) < n_max:
        raise SystemExit(f"labels: a vote of {n_max} sources needs --n-labelled >= {n_max}")
    t0 = time.perf_counter()
    lt = LabelTransfer(FrozenEstimator(ds["matcher"]), n_sources=n_max,
                       random_state=args.seed).fit(ds["matcher_shapes"], ds["labelled_parts"])
    sources, targets = lt.source_shapes_, ds["matcher_targets"]
    S = len(sources)
    # one map per (target, source), the way LabelTransfer.predict reads them
    maps = match_maps(ds["matcher"], [*sources, *targets],
                      [(S + i, j) for i in range(len(targets)) for j in range(S)])
    per_source = [[transfer_labels(lt.source_labels_[j], maps[(S + i, j)]) for j in range(S)]
                  for i in range(len(targets))]
    t_maps = time.perf_counter() - t0
    truth = ds["target_parts"]

    def score(labels):
        return float(np.mean([label_transfer_iou(p, g) for p, g in zip(labels, truth)]))

    if args.quick:  # the votes below are what LabelTransfer(n_sources=3).predict gives
        check = LabelTransfer(FrozenEstimator(ds["matcher"]), n_sources=min(3, S),
                              random_state=args.seed).fit(ds["matcher_shapes"],
                                                          ds["labelled_parts"])
        assert check.sources_ == lt.sources_[:min(3, S)]
        assert all(np.array_equal(a, vote_labels(ps[:min(3, S)]))
                   for a, ps in zip(check.predict(targets), per_source))
    alone = [score([ps[j] for ps in per_source]) for j in range(S)]
    base = ds["timing"]["align_seconds"] + ds["timing"]["fit_seconds"] + t_maps
    names = [s.name for s in sources]
    common = {"metric": "mean_part_iou", "matcher": ds["matcher_name"],
              "n_targets": len(targets),
              "setting": ds["setting"], "fit_seconds": round(ds["timing"]["fit_seconds"], 1),
              "align_seconds": round(ds["timing"]["align_seconds"], 1),
              "maps_seconds": round(t_maps, 1), "matcher_steps": ds["steps"] or None}
    rows = []
    for n in args.label_sources:
        t0 = time.perf_counter()
        value = score([vote_labels(ps[:n]) for ps in per_source])
        label = ("1 source" if n == 1 else f"vote of {n} sources") + ds["suffix"]
        rows.append({"dataset": ds["name"] + " parts", "method": label, **common,
                     "value": round(value, 4),
                     "seconds": round(base + time.perf_counter() - t0, 1), "n_sources": n,
                     "sources": names[:n]})
        print(f"    labels, {label:<18} mean IoU {value:.3f}", flush=True)
    rows.append({"dataset": ds["name"] + " parts",
                 "method": f"1 source (mean of {S} alone){ds['suffix']}",
                 **common, "value": round(float(np.mean(alone)), 4),
                 "seconds": round(base, 1), "n_sources": 1, "sources": names,
                 "each_source_alone": [round(a, 4) for a in alone]})
    print(f"    labels, each of {S} alone: {np.round(alone, 3).tolist()}", flush=True)
    return rows


# ---------------------------------------------------------------------- plot
def plot(rows: list[dict], path: Path, primary: str) -> None:
    """IoU against threshold, one panel per dataset: the four variants with the primary
    matcher's maps, full FSKD with each other matcher's in grey."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ncpkit.viz import save_figure

    curves = [r for r in rows if "iou_curve" in r]
    names = [d for d in DATASETS if any(r["dataset"] == d for r in curves)]
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.8), squeeze=False)
    for ax, name in zip(axes[0], names):
        mine = [r for r in curves if r["dataset"] == name and r["matcher"] == primary]
        for r, style in zip(mine, ("-o", "--s", ":^", "-.v")):
            ax.plot(r["thresholds"], r["iou_curve"], style, ms=3, label=r["method"])
        others = [r for r in curves if r["dataset"] == name and r["matcher"] != primary
                  and r["cycle_filter"] and r["merge"]]
        for r, style in zip(others, ("-", "--", ":")):
            ax.plot(r["thresholds"], r["iou_curve"], style, color="0.55", lw=1,
                    label=f"FSKD, {r['matcher']} maps")
        ax.set_title(f"{name} ({primary} maps, {mine[0]['n_targets'] if mine else '?'} "
                     "targets)", fontsize="medium")
        ax.set_xlabel("distance threshold (bounding-box diagonals)")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize="x-small", loc="upper left")
    axes[0][0].set_ylabel("keypoint IoU (20-NN-graph geodesics)")
    fig.suptitle("Few-shot keypoint detection from 3 labelled shapes")
    save_figure(fig, path, overwrite=True)
    print(f"wrote {path}")


# ---------------------------------------------------------------------- main
def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--experiment", choices=("all", "keypoints", "labels"), default="all")
    p.add_argument("--datasets", nargs="+", choices=DATASETS, default=list(DATASETS),
                   help="labels run on FAUST_r and SMAL_r only")
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--quick", action="store_true",
                   help="smoke run: 6 training / 3 test shapes, WKS maps unless --matcher")
    p.add_argument("--matcher", choices=("ncp", "wks", "xyz"), default=None,
                   help="ncp (default), wks or xyz (DescriptorMatcher + ZoomOut; --quick: wks)")
    p.add_argument("--also-matchers", nargs="*", choices=("ncp", "wks", "xyz"), default=None,
                   help="also run these matchers on the same (aligned) shapes and labelled "
                        "sources, rows marked '[xyz maps]' etc. (default: xyz for a full "
                        "run, the paper's strong baseline on aligned data; none for --quick)")
    p.add_argument("--n-iter1", type=int, default=1000, help="ncp on the meshes: stage-1 steps")
    p.add_argument("--n-iter2", type=int, default=600, help="ncp on the meshes: stage-2 steps")
    p.add_argument("--cloud-n-iter1", type=int, default=300,
                   help="ncp on the KeypointNet clouds: stage-1 steps (2048 points: about "
                        "3x the cost of a mesh step on 1000-vertex copies)")
    p.add_argument("--cloud-n-iter2", type=int, default=300,
                   help="ncp on the KeypointNet clouds: stage-2 steps")
    p.add_argument("--max-time", type=float, default=None, help="ncp: seconds per stage")
    p.add_argument("--train-vertices", type=int, default=1000,
                   help="ncp on meshes: train on simplified copies of this size")
    p.add_argument("--max-train-pairs", type=int, default=100,
                   help="ncp: stage-2 training pairs (of stage 1's maps)")
    p.add_argument("--zoomout", type=int, default=60, help="wks / xyz: ZoomOut size")
    p.add_argument("--align", dest="align", action="store_true", default=None,
                   help="turn the meshes to one heading first (default with ncp and xyz)")
    p.add_argument("--no-align", dest="align", action="store_false")
    p.add_argument("--align-matcher", choices=("closed_form", "energy", "orient"),
                   default="orient",
                   help="the fmap solve of the aligner's WKS maps (_common.axis_aligner)")
    p.add_argument("--align-partners", type=int, default=4,
                   help="AxisAligner n_partners: maps per training shape (library default 8)")
    p.add_argument("--align-references", type=int, default=8,
                   help="AxisAligner n_references: maps per test shape (library default 12)")
    p.add_argument("--n-train", type=int, default=40,
                   help="meshes: fit on this many training shapes, evenly spaced (FAUST_r 40 "
                        "of 80, 5 per subject; SMAL_r all 32); 0: all")
    p.add_argument("--n-test", type=int, default=None,
                   help="meshes: this many test shapes as targets, evenly spaced (all)")
    p.add_argument("--n-labelled", type=int, default=6, help="labelled candidates")
    p.add_argument("--n-sources", type=int, default=3, help="FSKD sources (paper: 3)")
    p.add_argument("--drop", type=float, default=0.3,
                   help="meshes: share of the template ids each labelled candidate lacks")
    p.add_argument("--nu", type=float, default=0.05)
    p.add_argument("--sigma", type=float, default=0.01)
    p.add_argument("--label-sources", type=int, nargs="+", default=[1, 3, 5])
    p.add_argument("--png", type=Path, default=None,
                   help=f"IoU plot (default {DOC_PNG.relative_to(DOC_PNG.parents[1])} for a "
                        "full run, none for --quick)")
    p.add_argument("--no-png", action="store_true")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--name", default=None, help="results file stem (default fskd[_quick])")
    args = p.parse_args(argv)

    if not start_run(args):
        return 2
    if args.matcher is None:
        args.matcher = "wks" if args.quick else "ncp"
    if args.also_matchers is None:
        args.also_matchers = [] if args.quick else ["xyz"]
    if args.quick:
        args.n_train = min(args.n_train or 6, 6)
        args.n_test = min(args.n_test or 3, 3)
        args.n_labelled = max(min(args.n_labelled, 5), max(args.label_sources))
        args.n_iter1, args.n_iter2 = min(args.n_iter1, 10), min(args.n_iter2, 10)
        args.cloud_n_iter1, args.cloud_n_iter2 = (min(args.cloud_n_iter1, 10),
                                                  min(args.cloud_n_iter2, 10))
        args.max_train_pairs = min(args.max_train_pairs, 10)
    args.align_now = (bool({args.matcher, *args.also_matchers} & {"ncp", "xyz"})
                      if args.align is None else args.align)
    t_all = time.perf_counter()
    rows: list[dict] = []
    for name in args.datasets:
        if args.experiment == "labels" and name == "KeypointNet":
            continue
        print(f"{name}:", flush=True)
        ds = (load_keypointnet_dataset(args) if name == "KeypointNet"
              else load_mesh_dataset(name, args))
        align(ds, args)
        for kind in [args.matcher, *[m for m in args.also_matchers if m != args.matcher]]:
            fitted = fit_matcher(ds, kind, args)
            if args.experiment in ("all", "keypoints"):
                rows += run_keypoints(fitted, args)
            if args.experiment in ("all", "labels") and ds["mesh"]:
                rows += run_labels(fitted, args)
        print(f"  {name} done at {(time.perf_counter() - t_all) / 60:.1f} min wall, "
              f"{cpu_minutes():.1f} CPU min", flush=True)
    total = time.perf_counter() - t_all
    print(f"total {total / 60:.1f} min wall, {cpu_minutes():.1f} CPU min")
    for r in rows:
        r.setdefault("total_wall_minutes", round(total / 60, 1))
        r.setdefault("aligned", args.align_matcher if args.align_now and
                     not r["dataset"].startswith("KeypointNet") else False)
    print_table([{k: r[k] for k in ("dataset", "method", "metric", "value", "seconds")}
                 | {k: r[k] for k in ("iou_mean", "id_iou_at_0.05", "n_predicted", "n_true")
                    if k in r} for r in rows])
    name = args.name or "fskd" + ("_quick" if args.quick else "")
    print(write_results(name, rows, argv=[sys.argv[0], *(argv or sys.argv[1:])]))
    png = None if args.no_png else (args.png or (None if args.quick else DOC_PNG))
    if png is not None and any("iou_curve" in r for r in rows):
        plot(rows, png, args.matcher)
    return 0


if __name__ == "__main__":
    sys.exit(main())
