"""NCP-UN and the axiomatic matcher on a mixed collection (humans and quadrupeds).

The collection is :func:`ncpkit.datasets.load_mixed`: seeded subsets of FAUST_r, SCAPE_r
and SMAL_r (training splits for training, test splits for testing), half of the shapes
turned about +y by seeded angles. Every method sees the whole mixed collection without
labels; scores are per source dataset, over the within-dataset test pairs only (ground
truth across datasets does not exist), as mean geodesic errors x100 on unit-area shapes
(heat geodesics). Rows say ``mixed/<source dataset>``.

Methods:

* ``axiomatic``: ``DescriptorMatcher("wks", solver="energy", lam_orient=1.0)``, with and
  without ZoomOut (``--zoomout``); intrinsic, so the aligner does not change it (run once).
* ``stage 1`` / ``stage 2 (NN)`` (``make_ncp_pipeline``, ``train_vertices=1000``,
  ``--n-iter`` steps per stage, trained on the mixed training collection; stage 2 on at
  most ``--max-train-pairs`` stage-1 maps drawn among all pairs, label-free), each with
  ``--aligners``: ``none``; ``check`` (``AxisAligner()``: the label-free check, refuses
  when synchronising would not help); ``clusters`` (``AxisAligner(clusters="auto")``);
  ``blind`` (``AxisAligner(min_gain=None)``, the behaviour before the check). An aligner
  is fitted on the training collection and turns the test shapes through its references;
  where it turns nothing the network rows are those of ``none`` (not retrained); the
  aligners share one memo of their WKS maps (same seed: same pairs). Each
  aligner also gets a row scoring headings: the share of within-dataset test pairs
  facing within 20 degrees (ground truth only for scoring), as loaded and after.
* ``--clusterwise``: NCP-UN per kind of shape, ``ClusterwiseMatcher(n_clusters=
  --n-clusters)`` over ``AxisAligner()`` -> stage 1 -> stage 2: the training shapes are
  clustered by their spectra (label-free), each cluster gets its own pipeline, each test
  shape the nearest cluster's.

Every NCP-UN run also scores its last round's maps refined by ZoomOut ``--zoomout``
(``zoomout=`` of the last stage 2, as the axiomatic row's; ``--zoomout 0``: none).

``--stage2-rounds N``: stage 2 repeated (``make_ncp_pipeline(stage2_rounds=N)``), a row per
round (``stage 2 repeated (NN)``, ``stage 2 repeated x2 (NN)``, ...), also per cluster.

``--heading-check``: both stages of every NCP-UN row also check each shape's heading after
training (``heading_check=True``: half turns about +y, label-free);
``--no-stage2-heading-check``: stage 1 only. ``--datasets``: which sources to mix.

Usage::

    python benchmarks/mixed_collection.py [--data ../shared/data] [--quick] [--threads 1]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (DEFAULT_DATA, print_table, stage2_label, start_run,  # noqa: E402
                     write_results)
from alignment_headings import MIXED_VARIANTS, MemoMatcher  # noqa: E402

def heading_share(shapes, pairs, tol: float = 20.0) -> float:
    """Share of ``pairs`` whose ground-truth headings are within ``tol`` degrees."""
    from ncpkit.geometry.alignment import agreement, estimate_axis_rotation

    return agreement([estimate_axis_rotation(shapes[s].vertices[shapes[s].correspondence],
                                             shapes[t].vertices[shapes[t].correspondence])
                      for s, t in pairs], np.radians(tol))


class Bench:
    def __init__(self, args, test):
        from ncpkit.metrics import GeodesicCache

        self.args, self.test = args, test
        self.rows: list[dict] = []
        self.cache = GeodesicCache(max_bytes=4 * 2**30)

    def evaluate(self, method: str, matcher, shapes, seconds_fit: float, **extra) -> None:
        """One row per source dataset: mean error over its within-dataset test pairs."""
        from ncpkit.metrics import pair_errors

        t0 = time.perf_counter()
        errs = pair_errors(matcher.match(shapes, self.test.pairs), shapes,
                           pairs=self.test.pairs, cache=self.cache)
        seconds = seconds_fit + time.perf_counter() - t0
        src = np.array(self.test.source)
        for d in dict.fromkeys(self.test.source):
            e = np.array([v for (s, _), v in errs.items() if src[s] == d])
            self.rows.append({"dataset": f"mixed/{d}", "method": method,
                              "metric": "geodesic_error_x100", "value": round(float(e.mean()), 3),
                              "seconds": round(seconds, 1), "n_pairs": len(e),
                              "median": round(float(np.median(e)), 3), **extra})
            print(f"  mixed/{d:<8} {method:<28} {extra.get('aligner', ''):<9} "
                  f"{e.mean():7.2f}  ({seconds:.0f} s)", flush=True)


def axiomatic(bench: Bench, test) -> None:
    from ncpkit.estimators import DescriptorMatcher

    for zo in (None, bench.args.zoomout):
        t0 = time.perf_counter()
        m = DescriptorMatcher("wks", solver="energy", lam_orient=1.0, zoomout=zo).fit(test)
        bench.evaluate("axiomatic" + (f" + ZoomOut {zo}" if zo else ""), m, test,
                       time.perf_counter() - t0, aligner="n/a (intrinsic)")


def ncp(bench: Bench, train, test, aligner: str, t_align: float) -> None:
    a = bench.args
    budget = {"n_iter": a.n_iter, "train_vertices": a.train_vertices,
              "n_train_shapes": len(train), "aligner": aligner,
              "heading_check": a.heading_check}
    pipe = make_pipe(a)
    t0 = time.perf_counter()
    stage1 = pipe["stage1"].fit(train)
    t1 = time.perf_counter() - t0 + t_align
    if a.heading_check:
        print(f"  heading check ({aligner}) turned training shapes "
              f"{[sh.name for sh, g in zip(train, stage1.heading_angles_) if g]} and test "
              f"shapes {[sh.name for sh, g in zip(test, stage1.headings(test)) if g]}",
              flush=True)
    bench.evaluate("stage 1", stage1, test, t1, **budget, steps=stage1.n_iter_)
    previous, seconds = stage1, t1
    for r, (_, stage2) in enumerate(pipe.steps[1:], start=1):  # stage 2, then its rounds
        t0 = time.perf_counter()
        stage2.fit(previous.transform(train))
        seconds += time.perf_counter() - t0
        bench.evaluate(f"{stage2_label(r)} (NN)", stage2, test, seconds, **budget,
                       steps=stage2.n_iter_, n_train_pairs=stage2.n_train_pairs_, round=r)
        previous = stage2
    with_zoomout(bench, [previous], previous, test, seconds, **budget, round=a.stage2_rounds)


def ncp_clusterwise(bench: Bench, train, test, train_source) -> None:
    """NCP-UN per kind of shape: ``ClusterwiseMatcher`` over ``AxisAligner`` -> stage 1 ->
    stage 2, one pipeline per cluster of the training shapes' spectra (both rows report
    the seconds of the whole fit)."""
    import copy

    from sklearn.pipeline import Pipeline

    from ncpkit.estimators import AxisAligner, ClusterwiseMatcher, DescriptorMatcher

    a = bench.args
    pipe = make_pipe(a)
    aligner = AxisAligner(matcher=MemoMatcher(DescriptorMatcher(
        "wks", n_fmap=30, solver="energy", lam_orient=1.0)), n_partners=a.n_partners,
        n_references=a.n_references, random_state=a.seed)
    full = Pipeline([("align", aligner), *pipe.steps])
    n_clusters = a.n_clusters if a.n_clusters == "auto" else int(a.n_clusters)
    t0 = time.perf_counter()
    cw = ClusterwiseMatcher(full, n_clusters=n_clusters).fit(train)
    seconds = time.perf_counter() - t0
    src = np.array(bench.test.source)
    test_clusters = cw.assign(test)
    info = {"n_iter": a.n_iter, "train_vertices": a.train_vertices,
            "n_train_shapes": len(train), "aligner": "clusterwise (check)",
            "heading_check": a.heading_check, "n_clusters": cw.n_clusters_,
            "silhouettes": cw.silhouettes_, "train_clusters": cw.clusters_.tolist(),
            "test_clusters": test_clusters.tolist(),
            "steps": [[int(step.n_iter_) for _, step in p.steps[1:]] for p in cw.estimators_],
            # per cluster and stage: the heading check's limit and separation (new shapes)
            **{key: [[round(float(getattr(p[s], attr, np.nan)), 3)
                      for s in ("stage1", "stage2")] for p in cw.estimators_]
               for key, attr in (("heading_limit", "heading_limit_"),
                                 ("heading_separation", "heading_separation_"))}}
    print(f"  clusterwise: {cw.n_clusters_} clusters, train {cw.clusters_.tolist()} "
          f"(sources {list(train_source)}), test "
          f"{test_clusters.tolist()} (sources {src.tolist()}); {seconds:.0f} s", flush=True)
    stage1 = copy.copy(cw)
    stage1.estimators_ = [p[:2] for p in cw.estimators_]  # aligner -> stage 1
    bench.evaluate("stage 1", stage1, test, seconds, **info)
    # aligner -> stage 1 -> stage 2 -> its rounds: each round's rows match through the
    # pipelines cut after it (the fitted steps are shared, nothing is refitted)
    for r in range(1, a.stage2_rounds + 1):
        upto = copy.copy(cw)
        upto.estimators_ = [p[:2 + r] for p in cw.estimators_]
        bench.evaluate(f"{stage2_label(r)} (NN)", upto, test, seconds, **info, round=r)
    with_zoomout(bench, [p[-1] for p in cw.estimators_], cw, test, seconds, **info,
                 round=a.stage2_rounds)


def with_zoomout(bench: Bench, last_steps, matcher, test, seconds: float, **info) -> None:
    """The last round's maps refined by ZoomOut ``--zoomout`` (its ``zoomout=``), as the
    axiomatic row's are: a like-for-like row (nothing is refitted)."""
    zo = bench.args.zoomout
    if not zo:
        return
    before = [step.zoomout for step in last_steps]
    for step in last_steps:
        step.set_params(zoomout=zo)
    try:
        bench.evaluate(f"{stage2_label(bench.args.stage2_rounds)} + ZoomOut {zo}", matcher,
                       test, seconds, **info)
    finally:
        for step, value in zip(last_steps, before):
            step.set_params(zoomout=value)


def make_pipe(a):
    from ncpkit.estimators import make_ncp_pipeline

    return make_ncp_pipeline(k=128, train_vertices=a.train_vertices, random_state=a.seed,
                             n_iter=a.n_iter, heading_check=a.heading_check,
                             stage2_rounds=a.stage2_rounds,
                             stage2=dict(max_train_pairs=a.max_train_pairs,
                                         heading_check=a.heading_check and a.stage2_heading))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--quick", action="store_true", help="3 shapes per dataset, 20 steps")
    p.add_argument("--n-train", type=int, default=8, help="training shapes per dataset")
    p.add_argument("--n-test", type=int, default=5, help="test shapes per dataset")
    p.add_argument("--turn", type=float, default=0.5, help="share of shapes turned about +y")
    p.add_argument("--n-iter", type=int, default=300, help="steps per stage")
    p.add_argument("--train-vertices", type=int, default=1000)
    p.add_argument("--max-train-pairs", type=int, default=150)
    p.add_argument("--zoomout", type=int, default=100)
    p.add_argument("--aligners", default="none,check,clusters",
                   help="any of none,check,clusters,blind")
    p.add_argument("--n-partners", type=int, default=4, help="AxisAligner n_partners")
    p.add_argument("--n-references", type=int, default=4, help="AxisAligner n_references")
    p.add_argument("--no-axiomatic", dest="axiomatic", action="store_false")
    p.add_argument("--clusterwise", action="store_true",
                   help="also NCP-UN per kind of shape (ClusterwiseMatcher: one aligner + "
                        "stage 1 + stage 2 per cluster of the spectra)")
    p.add_argument("--n-clusters", default="2", help="ClusterwiseMatcher n_clusters (or auto)")
    p.add_argument("--heading-check", action="store_true",
                   help="both stages check each shape's heading (half turns about +y)")
    p.add_argument("--no-stage2-heading-check", dest="stage2_heading", action="store_false",
                   help="with --heading-check: stage 1 only")
    p.add_argument("--stage2-rounds", type=int, default=1,
                   help="rounds of stage 2 (make_ncp_pipeline stage2_rounds=): each a fresh "
                        "network on the previous round's maps; a row per round")
    p.add_argument("--datasets", default="FAUST_r,SCAPE_r,SMAL_r",
                   help="the source datasets of the collection (load_mixed datasets=)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--name", default=None)
    args = p.parse_args(argv)
    if not start_run(args):
        return 2
    if args.quick:
        args.n_train, args.n_test, args.n_iter = 3, 3, min(args.n_iter, 20)
    from ncpkit.datasets import load_mixed
    from ncpkit.estimators import AxisAligner, DescriptorMatcher

    t_start = time.perf_counter()
    datasets = args.datasets.split(",")
    train = load_mixed(args.data, "train", n_per_dataset=args.n_train, turn=args.turn,
                       random_state=args.seed, datasets=datasets)
    test = load_mixed(args.data, "test", n_per_dataset=args.n_test, turn=args.turn,
                      random_state=args.seed + 1, datasets=datasets)
    print(f"train {train.names}\ntest {test.names}\nturned (deg) train "
          f"{np.round(np.degrees(train.angles)).tolist()} test "
          f"{np.round(np.degrees(test.angles)).tolist()}", flush=True)
    bench = Bench(args, test)
    if args.axiomatic:
        axiomatic(bench, test.shapes)
    as_loaded = heading_share(test.shapes, test.pairs)
    plain = None
    for name in filter(None, args.aligners.split(",")):
        if name == "none":
            ncp(bench, train.shapes, test.shapes, "none", 0.0)
            plain = [r for r in bench.rows if r.get("aligner") == "none"]
            continue
        t0 = time.perf_counter()
        al = AxisAligner(matcher=MemoMatcher(DescriptorMatcher(
                             "wks", n_fmap=30, solver="energy", lam_orient=1.0)),
                         n_partners=args.n_partners, n_references=args.n_references,
                         random_state=args.seed, **MIXED_VARIANTS[name])
        tr = al.fit_transform(train.shapes)
        te = al.transform(test.shapes)
        t_align = time.perf_counter() - t0
        turned = bool(np.any(al.angles_ != 0) or np.any(al.angles(test.shapes) != 0))
        bench.rows.append({
            "dataset": "mixed", "method": f"AxisAligner ({name})",
            "metric": "share of within-dataset test pairs within 20 degrees",
            "value": round(heading_share(te, test.pairs), 3), "seconds": round(t_align, 1),
            "as_loaded": round(as_loaded, 3),
            "train_as_loaded": round(heading_share(train.shapes, train.pairs), 3),
            "train_after": round(heading_share(tr, train.pairs), 3),
            "agreement_before": round(al.agreement_before_, 3),
            "agreement_after": round(al.agreement_after_, 3),
            "clusters": al.clusters_.tolist(), "aligned_clusters": al.aligned_clusters_.tolist(),
            "cluster_agreement": np.round(al.cluster_agreement_, 3).tolist()})
        print(f"  aligner {name}: {bench.rows[-1]}", flush=True)
        if not turned and plain is not None:  # nothing turned: the same inputs as "none"
            bench.rows += [{**r, "aligner": name, "note": "aligner turned nothing: rows of "
                            "'none'"} for r in plain if r["method"].startswith("stage")]
            continue
        ncp(bench, tr, te, name, t_align)
    if args.clusterwise:
        ncp_clusterwise(bench, train.shapes, test.shapes, train.source)
    total = time.perf_counter() - t_start
    for r in bench.rows:
        r.setdefault("total_wall_minutes", round(total / 60, 1))
    print(f"total {total / 60:.1f} min wall")
    print_table([{k: v for k, v in r.items() if k not in ("clusters", "cluster_agreement",
                                                          "aligned_clusters")}
                 for r in bench.rows])
    name = args.name or "mixed_collection" + ("_quick" if args.quick else "")
    print(write_results(name, bench.rows, argv=[sys.argv[0], *(argv or sys.argv[1:])]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
