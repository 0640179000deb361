"""The paper's mesh experiments on real data: neural bias and NCP-UN (stage 1 -> stage 2).

Experiments (``--experiment``):

* ``neural_bias``: untrained DiffusionNet features (3 seeds) + NN and + FMAP on the FAUST_r
  test set (shapes 80-99, 190 pairs). Paper Fig. 2 left: 17.8 +- 0.1 and 8.9 +- 0.02.
* ``neural_bias_solvers``: the same untrained features (seed 0) + FMAP under several fmap
  solves (mask, ``lam``, fmap size), to see what the FMAP figure depends on.
* ``smal``: NCP-UN on SMAL_r (train ``shapes_train``, test ``shapes_test``, all test pairs):
  stage 1, stage 2 (NN), stage 2 + fmap. Paper: 7.8, 6.0, 5.8.
* ``faust``: NCP-UN trained on FAUST_r 0-79, tested on 80-99, on SCAPE_r (test 052-071)
  and on SCAPE_a: stage 1, stage 2, each + ZoomOut. Paper (supplement Table ncp_faust): F on
  F 3.8 / 3.0, + ZoomOut 1.9 / 1.9; F on S (SCAPE_r) 4.8 / 4.2, + ZoomOut 2.7 / 2.6.
  SCAPE_a (anisotropic remeshing, shapes facing different ways) has no paper figure.
* ``scape``: NCP-UN trained on SCAPE_r 000-050, tested on SCAPE_r 052-071 (S on S: 4.4 /
  3.5, + ZoomOut 2.6 / 2.4) and on FAUST_r 80-99 (S on F: 3.6 / 2.9, + ZoomOut 1.9 / 1.9).
  SCAPE_r's ground truth is derived by a fit (its PROVENANCE.md) and its shapes are not
  consistently oriented: use ``--rotation-align`` (then ``--align``), ``--rotate`` or
  ``--input wks``.

Errors are mean geodesic errors x100 on unit-area shapes (heat-method geodesics), over
unordered test pairs ``s < t`` (map from s to t). Each row records wall seconds and the
CPU minutes the process had used by then.

Usage::

    python benchmarks/ncp_meshes.py --experiment smal [--data ../shared/data] [--quick]
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from ncpkit.cli import parse_projections

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (DEFAULT_DATA, axis_aligner, mean_by_shape, print_table,  # noqa: E402
                     save_maps, stage2_label, start_run, write_results)

PAPER = {
    ("FAUST_r", "DiffusionNet rand. init + NN"): "17.8 +- 0.1",
    ("FAUST_r", "DiffusionNet rand. init + FMAP"): "8.9 +- 0.02",
    ("SMAL_r", "stage 1"): 7.8, ("SMAL_r", "stage 2 (NN)"): 6.0,
    ("SMAL_r", "stage 2 + fmap"): 5.8,
    ("FAUST_r", "stage 1"): 3.8, ("FAUST_r", "stage 2 (NN)"): 3.0,
    ("FAUST_r", "stage 1 + ZoomOut"): 1.9, ("FAUST_r", "stage 2 + ZoomOut"): 1.9,
    # supplement Table ncp_faust, F on S, S on S, S on F: on SCAPE_r (BCICP remeshing,
    # 5k vertices). SCAPE_a is another, anisotropic remeshing whose shapes face different
    # ways: a harder setting, so its rows carry no paper figure (see paper_note).
    ("SCAPE_r (trained on FAUST_r)", "stage 1"): 4.8,
    ("SCAPE_r (trained on FAUST_r)", "stage 2 (NN)"): 4.2,
    ("SCAPE_r (trained on FAUST_r)", "stage 1 + ZoomOut"): 2.7,
    ("SCAPE_r (trained on FAUST_r)", "stage 2 + ZoomOut"): 2.6,
    ("SCAPE_r", "stage 1"): 4.4, ("SCAPE_r", "stage 2 (NN)"): 3.5,
    ("SCAPE_r", "stage 1 + ZoomOut"): 2.6, ("SCAPE_r", "stage 2 + ZoomOut"): 2.4,
    ("FAUST_r (trained on SCAPE_r)", "stage 1"): 3.6,
    ("FAUST_r (trained on SCAPE_r)", "stage 2 (NN)"): 2.9,
    ("FAUST_r (trained on SCAPE_r)", "stage 1 + ZoomOut"): 1.9,
    ("FAUST_r (trained on SCAPE_r)", "stage 2 + ZoomOut"): 1.9,
}
#: What the paper's figure next to a row is, where it is not the same setting.
PAPER_NOTES = {
    "SCAPE_a (trained on FAUST_r)": "no paper figure: the paper's F on S (4.8 / 4.2) is on "
                                    "SCAPE_r, not on the anisotropic SCAPE_a remeshing",
    "SMAL_r": "paper: 25/25 split with species held out of training; here the staged DUO-FM "
              "split (32/17, the same animals on both sides): easier",
}


#: Thresholds of the Princeton curves stored with each row (unit-area geodesic units).
PRINCETON_THRESHOLDS = np.linspace(0.0, 0.25, 26)


def cpu_minutes() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return (r.ru_utime + r.ru_stime) / 60.0


def test_pairs(n: int) -> list[tuple[int, int]]:
    return [(s, t) for s in range(n) for t in range(s + 1, n)]


class Runner:
    def __init__(self, args):
        from ncpkit.metrics import GeodesicCache

        self.args = args
        self.rows: list[dict] = []
        self.cache = GeodesicCache(max_bytes=4 * 2**30, disk=True)
        #: (dataset, method) -> (shape names, {pair: map}), kept for --save-maps
        self.maps: dict = {}
        #: (dataset, method) -> (shape names, per-shape features), kept for --save-maps
        self.features: dict = {}

    def evaluate(self, dataset: str, method: str, matcher, shapes, seconds_fit: float,
                 pairs=None, **extra) -> float:
        from ncpkit.metrics import match_maps, point_errors, princeton_curve

        if pairs is None:
            pairs = test_pairs(len(shapes))
            if self.args.max_pairs:
                pairs = pairs[:: max(1, len(pairs) // self.args.max_pairs)][: self.args.max_pairs]
        t0 = time.perf_counter()
        # per-point errors: their means are metrics.pair_errors, all of them the curve
        maps = match_maps(matcher, shapes, pairs)  # a matcher, or a Pipeline ending in one
        if self.args.save_maps:
            self.maps[(dataset, method)] = ([sh.name for sh in shapes],
                                            {p: maps[p] for p in pairs})
        points = point_errors(maps, shapes, pairs=pairs, cache=self.cache)
        errs = {p: float(100.0 * e.mean()) for p, e in points.items()}
        thr, frac = princeton_curve(np.concatenate(list(points.values())), PRINCETON_THRESHOLDS)
        seconds = seconds_fit + time.perf_counter() - t0
        e = np.array(list(errs.values()))
        err = float(e.mean())
        # per shape, the mean over its pairs: names the shapes a large mean comes from
        per_shape = {shapes[i].name: round(v, 2) for i, v in mean_by_shape(errs).items()}
        worst = sorted(per_shape.items(), key=lambda kv: -kv[1])[:3]
        row = {"dataset": dataset, "method": method, "metric": "geodesic_error_x100",
               "value": round(err, 3), "seconds": round(seconds, 1), "n_pairs": len(pairs),
               "median": round(float(np.median(e)), 3),
               "share_above_20": round(float(np.mean(e > 20)), 3),
               "cpu_minutes_so_far": round(cpu_minutes(), 1), "geodesics": "heat",
               "paper": PAPER.get((dataset, method)),
               **({"paper_note": PAPER_NOTES[dataset]} if dataset in PAPER_NOTES else {}),
               **extra,
               "worst_shapes": worst, "pair_errors": [round(float(v), 2) for v in e],
               "princeton": [round(float(f), 4) for f in frac]}
        self.rows.append(row)
        print(f"  {dataset:<30} {method:<34} {err:7.2f}  ({seconds:.0f} s)", flush=True)
        return err


def _same_template(shape_s, shape_t) -> bool:
    """Whether the two shapes' ground truth refers to one template (a scorable pair)."""
    return (shape_s.correspondence is not None and shape_t.correspondence is not None
            and len(shape_s.correspondence) == len(shape_t.correspondence))


def _stage1_maps(stage1, args) -> str:
    """What stage 1's maps are: with ``--supervision-zoomout`` they are ZoomOut-refined,
    with ``--supervision-projections`` projected (the maps stage 2 learns from, and the
    input its label-free check compares with)."""
    return _refined("stage 1" + (f" + ZoomOut {stage1.zoomout}" if stage1.zoomout else ""),
                    args)


def _projected(label: str, projections) -> str:
    """``label`` of maps refined by ``projections`` (a ``K:N[:b]`` triple, or None; a
    schedule ``K1:N1,K2:N2`` reads "N1 ... at K1 then N2 at K2")."""
    if not projections:
        return label
    k, n, both = projections
    rungs = zip(k, n) if isinstance(k, list) else [(k, n)]
    return (f"{label} + " + " then ".join(f"{nn} {'bijective ' if both else ''}projections "
                                          f"at {kk}" if i == 0 else f"{nn} at {kk}"
                                          for i, (kk, nn) in enumerate(rungs)))


def _refined(label: str, args) -> str:
    """``label`` of the maps a stage learns from, with ``--supervision-projections``."""
    return _projected(label, args.supervision_projections)


def _supervision(args, matcher, shapes):
    """The shapes and maps the next stage learns from: ``matcher.transform(shapes)``, with
    ``--supervision-projections K:N[:b]`` each map projected ``N`` times on ``K`` basis
    functions (a ``ZoomOutRefiner`` step, lazy: only the pairs the next stage reads)."""
    from ncpkit.estimators import iterated_projections

    given = matcher.transform(shapes)
    if not args.supervision_projections:
        return given
    k, n, both = args.supervision_projections
    refiner = iterated_projections(k, n, bijective=both)
    return refiner.fit(given).transform(given)


def _trusted(stage2) -> dict:
    """With ``--cycle-tolerance``: the tolerance and the share of supervision vertices kept."""
    if stage2.trusted_fraction_ is None:
        return {}
    return {"cycle_tolerance": stage2.cycle_tolerance,
            "trusted_fraction": round(stage2.trusted_fraction_, 3)}


def _heading_limit(matcher) -> dict:
    """The heading check's limit and separation for new shapes, for the rows (empty when it
    is off)."""
    if getattr(matcher, "heading_angles_", None) is None:
        return {}
    return {"heading_limit": round(float(matcher.heading_limit_), 3),
            "heading_separation": round(float(matcher.heading_separation_), 3)}


def _features_of(matcher, shapes, indices) -> dict:
    """``{index: features}`` (float16) of ``shapes[index]``, as the matcher reads them."""
    indices = list(indices)
    feats = matcher.predict([shapes[i] for i in indices])
    return {i: np.asarray(f, dtype=np.float16) for i, f in zip(indices, feats)}


class _Fixed:
    """Given maps as a matcher (``match`` returns them): to score a supervision."""

    def __init__(self, maps) -> None:
        self.maps = maps

    def match(self, shapes, pairs):
        return self.maps


def neural_bias(run: Runner, data: Path) -> None:
    from ncpkit.datasets import load_faust_r
    from ncpkit.estimators import UnsupervisedFMapMatcher

    test = load_faust_r(data / "FAUST_r", split="test").shapes
    if run.args.quick:
        test = test[:5]
    if run.args.align:  # label-free, on the test shapes themselves (nothing is trained)
        test, _ = align(run, test, [])
    per_method: dict[str, list[float]] = {"nn": [], "fmap": []}
    for seed in range(3):
        for method in ("nn", "fmap"):
            t0 = time.perf_counter()
            m = UnsupervisedFMapMatcher(n_iter=0, map_method=method, random_state=seed,
                                        k=128, n_fmap=run.args.n_fmap, lam=run.args.lam)
            m.fit(test)
            label = f"DiffusionNet rand. init seed {seed} + {method.upper()}"
            per_method[method].append(run.evaluate("FAUST_r", label, m, test,
                                                   time.perf_counter() - t0, seed=seed))
    for method, errs in per_method.items():
        label = f"DiffusionNet rand. init + {method.upper()}"
        run.rows.append({"dataset": "FAUST_r", "method": label, "metric": "geodesic_error_x100",
                         "value": round(float(np.mean(errs)), 3),
                         "std": round(float(np.std(errs)), 3), "seconds": None,
                         "n_seeds": 3, "paper": PAPER.get(("FAUST_r", label))})
        print(f"  FAUST_r {label}: {np.mean(errs):.2f} +- {np.std(errs):.2f}")


SOLVER_GRID = [("resolvent", 1e-3, 30), ("resolvent", 1.0, 30), ("resolvent", 100.0, 30),
               ("squared_difference", 1e-3, 30), ("resolvent", 1e-3, 50),
               ("resolvent", 1e-3, 20)]


def neural_bias_solvers(run: Runner, data: Path) -> None:
    """Untrained features (seed 0) + FMAP under several fmap solves: mask, lam, n_fmap."""
    from ncpkit.datasets import load_faust_r
    from ncpkit.estimators import UnsupervisedFMapMatcher

    test = load_faust_r(data / "FAUST_r", split="test").shapes
    if run.args.quick:
        test = test[:4]
    for mask, lam, n_fmap in SOLVER_GRID:
        t0 = time.perf_counter()
        m = UnsupervisedFMapMatcher(n_iter=0, map_method="fmap", random_state=0, k=128,
                                    n_fmap=n_fmap, lam=lam, mask=mask).fit(test)
        run.evaluate("FAUST_r", f"rand. init seed 0 + FMAP ({mask}, lam={lam:g}, k={n_fmap})",
                     m, test, time.perf_counter() - t0, mask=mask, lam=lam, n_fmap=n_fmap)


def ncp_un(run: Runner, train, tests: dict, extra_rows: bool) -> None:
    """Stage 1 on ``train``, stage 2 on its maps, evaluated on every test collection."""
    from ncpkit.estimators import DescriptorMatcher, make_ncp_pipeline
    from ncpkit.geometry.alignment import axis_rotation_fit
    from ncpkit.maps import evenly_spread

    a = run.args
    pipe = make_ncp_pipeline(
        k=128, train_vertices=a.train_vertices, random_state=a.seed, verbose=a.verbose,
        augment=a.augment, rotate=a.rotate, max_angle=a.max_angle, up_axis=a.up_axis,
        input_features=a.input,
        n_input_descr=a.n_input_descr, dropout=a.dropout, n_fmap=a.n_fmap, lam=a.lam,
        mask=a.mask, lr_schedule=a.lr_schedule,
        heading_check={"all": True, "fitted": "fitted", None: False}[a.heading_check],
        stage1=dict(n_iter=a.n_iter1, max_time=a.max_time1 or a.max_time, lr=a.lr1,
                    clip_grad=a.clip_grad1 or None, w_couple=a.w_couple1),
        stage2=dict(n_iter=a.n_iter2, loss=a.loss, max_time=a.max_time,
                    max_train_pairs=a.max_train_pairs, select_every=a.select_every,
                    cycle_tolerance=a.cycle_tolerance,
                    validation_fraction=a.validation_fraction),
        stage2_rounds=1 + a.repeat_stage2)
    t0 = time.perf_counter()
    if a.stage1 == "deep":
        stage1 = pipe["stage1"].fit(train)
        steps = stage1.n_iter_
    else:  # the paper's "independence from stage 1" ablation: an axiomatic stage 1
        stage1 = DescriptorMatcher(descriptor="wks", n_fmap=a.n_fmap,
                                   zoomout_subsample=2000).fit(train)
        steps = 0
    t_stage1 = time.perf_counter() - t0
    if a.save_stage1:
        import joblib

        a.save_stage1.parent.mkdir(parents=True, exist_ok=True)
        joblib.dump({"stage1": stage1, "train": train, "tests": tests}, a.save_stage1)
        print(f"stage 1 and test shapes: {a.save_stage1}", flush=True)
    # the paper's figures are for its deep stage 1; with another stage 1 they don't apply
    ref = {} if a.stage1 == "deep" else {"paper": None}
    print(f"stage 1 ({a.stage1}) trained: {steps} steps in {t_stage1:.0f} s", flush=True)
    turned = getattr(stage1, "heading_angles_", None)
    if turned is not None:
        names = [sh.name for sh, ang in zip(train, turned) if ang]
        print(f"heading check turned {len(names)} training shapes: {names} (limit for new "
              f"shapes {stage1.heading_limit_:.2f}, separation "
              f"{stage1.heading_separation_:.2f})", flush=True)
        for shapes in tests.values():
            names = [sh.name for sh, ang in zip(shapes, stage1.headings(shapes)) if ang]
            print(f"  and {len(names)} test shapes: {names}", flush=True)
    for name, shapes in tests.items():
        run.evaluate(name, "stage 1", stage1, shapes, t_stage1, **ref, n_iter=steps,
                     stage1=a.stage1, **_heading_limit(stage1))
        if extra_rows and a.zoomout:
            stage1.set_params(zoomout=a.zoomout)
            run.evaluate(name, "stage 1 + ZoomOut", stage1, shapes, t_stage1, **ref)
            stage1.set_params(zoomout=None)
    if a.stage1_only:
        return
    t0 = time.perf_counter()
    if a.supervision_zoomout:  # stage 2 learns from the ZoomOut-refined stage-1 maps
        stage1.set_params(zoomout=a.supervision_zoomout)
    collection = train
    if a.stage2_on == "train+test":  # transductive: the test shapes too, without labels
        collection = list(train) + [sh for shapes in tests.values() for sh in shapes]
    supervision = _supervision(a, stage1, collection)
    stage2 = pipe["stage2"].fit(supervision)
    t_stage2 = time.perf_counter() - t0
    print(f"stage 2 trained: {stage2.n_iter_} steps on {stage2.n_train_pairs_} pairs in "
          f"{t_stage2:.0f} s", flush=True)
    if stage2.trusted_fraction_ is not None:
        print(f"  it learned from {stage2.trusted_fraction_:.1%} of the supervision vertices "
              f"(round trips within {stage2.cycle_tolerance:g})", flush=True)
    if getattr(stage2, "heading_angles_", None) is not None:
        print(f"  stage 2's heading check: limit {stage2.heading_limit_:.2f}, separation "
              f"{stage2.heading_separation_:.2f}", flush=True)
        for name, shapes in tests.items():
            names = [sh.name for sh, ang in zip(shapes, stage2.headings(shapes)) if ang]
            print(f"  stage 2's heading check turns {len(names)} {name} shapes: {names}",
                  flush=True)
    if stage2.selected_step_ is not None:
        print(f"  kept the weights of step {stage2.selected_step_}; cycle errors: "
              f"{[(i, round(v, 2)) for i, v in stage2.selection_curve_]}", flush=True)
    supervised_by = _stage1_maps(stage1, a)
    # pairs with ground truth: with --stage2-on train+test stage 2 also learns from pairs
    # across datasets, whose shapes share no template
    used = [(s, t) for s, t in stage2.train_pairs_
            if _same_template(collection[s], collection[t])]
    if a.supervision_pairs and used:  # stage 2 against the very maps it learned from
        used = evenly_spread(used, a.supervision_pairs)
        train_label = f"{a.train_name} (stage-2 training pairs)"
        # label-free: the rotation about the up axis each supervision map implies, next to
        # its error (a pair between shapes left facing different ways shows ~180 degrees)
        headings = [round(float(np.degrees(abs(axis_rotation_fit(
            supervision[s].vertices, supervision[t].vertices[supervision.maps[(s, t)]],
            a.up_axis)[0]))), 1) for s, t in used]
        run.evaluate(train_label, f"supervision ({supervised_by} maps)", _Fixed(supervision.maps),
                     collection, t_stage1, pairs=used, heading_deg=headings)
        run.evaluate(train_label, "stage 2 (NN)", stage2, collection, t_stage2, pairs=used)
        if a.save_maps:  # features of the shapes of the scored pairs, for refinements
            run.features[(train_label, "stage 2")] = (
                [sh.name for sh in collection],
                _features_of(stage2, collection, sorted({i for p in used for i in p})))
    for name, shapes in tests.items():
        run.evaluate(name, "stage 2 (NN)", stage2, shapes, t_stage2, **ref,
                     n_iter=stage2.n_iter_, supervision=supervised_by,
                     n_train_pairs=stage2.n_train_pairs_, stage2_on=a.stage2_on,
                     **_trusted(stage2),
                     **_heading_limit(stage2),
                     selected_step=stage2.selected_step_,
                     selection_curve=[(i, round(v, 3)) for i, v in stage2.selection_curve_])
        if a.save_maps:
            run.features[(name, "stage 2")] = ([sh.name for sh in shapes],
                                               _features_of(stage2, shapes, range(len(shapes))))
        given = _supervision(a, stage1, shapes)
        check_input(run, name, given, stage2, given_by=supervised_by)
        evaluate_as_pipeline(run, name, "stage 2", stage2, given, t_stage2, ref)
        stage2.set_params(map_method="fmap")
        run.evaluate(name, "stage 2 + fmap", stage2, shapes, t_stage2, **ref)
        stage2.set_params(map_method="nn")
        if extra_rows and a.zoomout:
            stage2.set_params(zoomout=a.zoomout)
            run.evaluate(name, "stage 2 + ZoomOut", stage2, shapes, t_stage2, **ref)
            stage2.set_params(zoomout=None)
    previous, previous_name = stage2, "stage 2"
    # the paper's optional further rounds: stage 2 on the previous round's maps (a fresh
    # network each time: the pipeline's "stage2_round2", ...)
    for r, (_, again) in enumerate(pipe.steps[2:], start=1):
        label = stage2_label(r + 1)
        t0 = time.perf_counter()
        given = _supervision(a, previous, collection)
        again.fit(given)
        t_again = time.perf_counter() - t0
        print(f"{label}: {again.n_iter_} steps in {t_again:.0f} s", flush=True)
        if a.supervision_pairs and used:  # against the maps it learned from
            if a.supervision_projections:  # refined, they are not the previous round's rows
                run.evaluate(train_label, f"supervision ({_refined(previous_name, a)} maps)",
                             _Fixed(given.maps), collection, t_again, pairs=used)
            run.evaluate(train_label, f"{label} (NN)",
                         again, collection, t_again, pairs=used,
                         supervision=_refined(previous_name, a))
            if a.save_maps:  # a screen on training shapes: refine_maps.py --all-pairs
                run.features[(train_label, label)] = (
                    [sh.name for sh in collection],
                    _features_of(again, collection, sorted({i for p in used for i in p})))
        for name, shapes in tests.items():
            run.evaluate(name, f"{label} (NN)", again, shapes, t_again, **ref,
                         n_iter=again.n_iter_, supervision=_refined(previous_name, a),
                         round=r + 1)
            if a.save_maps:  # refine_maps.py --features "stage 2 repeated" ...
                run.features[(name, label)] = ([sh.name for sh in shapes],
                                               _features_of(again, shapes, range(len(shapes))))
            given = _supervision(a, previous, shapes)
            check_input(run, name, given, again, given_by=_refined(previous_name, a),
                        fitted=label, versus=previous_name)
            evaluate_as_pipeline(run, name, label, again, given, t_again, ref)
        previous, previous_name = again, label
    if a.projections:  # the last round's maps, refined by iterated projections
        from ncpkit.estimators import projection_params

        k, n, both = a.projections
        refinement = projection_params(k, n, bijective=both)
        kept = {key: previous.get_params()[key] for key in refinement}
        previous.set_params(**refinement)
        label = _projected(previous_name, a.projections)
        spelled = (";".join(f"{kk}x{nn}" for kk, nn in zip(k, n)) if isinstance(k, list)
                   else f"{k}-{k}/{n - 1}")  # as refine_maps.py --methods spells it
        for name, shapes in tests.items():
            run.evaluate(name, label, previous, shapes, 0.0, **ref,
                         refinement=f"{'b' if both else ''}zoomout:{spelled}@dense")
        previous.set_params(**kept)
    if a.ensemble_rounds and a.repeat_stage2:  # every round's features, side by side
        from sklearn.pipeline import make_pipeline

        from ncpkit.estimators import iterated_projections, rounds_ensemble

        ensemble = rounds_ensemble(pipe)
        label = "stage 2 rounds ensemble"
        for name, shapes in tests.items():
            run.evaluate(name, f"{label} (NN)", ensemble, shapes, 0.0, **ref,
                         members=[stage2_label(r) for r in range(1, 2 + a.repeat_stage2)])
            if a.projections:
                k, n, both = a.projections
                refined = make_pipeline(ensemble, iterated_projections(k, n, bijective=both))
                run.evaluate(name, _projected(label, a.projections), refined.fit(shapes),
                             shapes, 0.0, **ref)


def evaluate_as_pipeline(run: Runner, dataset: str, label: str, stage2, given,
                         seconds: float, ref: dict) -> None:
    """The row ``<label> (NN, fallback)``: the maps ``stage2.match`` gives on the previous
    stage's ``MatchedShapes`` of the new shapes (``given``), as in a Pipeline: with the
    default ``fallback="distortion"``, the pairs of the shapes where they disagree far
    more than elsewhere keep the less distorted of the two maps (the same as the NN row
    when no shape is flagged). Its warnings are the check rows' (``check_input``)."""
    from ncpkit.estimators import CycleConsistencyWarning, MapDisagreementWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MapDisagreementWarning)
        warnings.simplefilter("ignore", CycleConsistencyWarning)
        run.evaluate(dataset, f"{label} (NN, fallback)", stage2, given, seconds, **ref,
                     fallback=stage2.fallback)


def check_input(run: Runner, dataset: str, given, stage2, *, given_by: str,
                fitted: str = "stage 2", versus: str = "stage 1") -> None:
    """The label-free check a Pipeline runs: stage 2's maps against the maps it was given
    (``given``: the previous stage's ``MatchedShapes`` of the new shapes, as stage 2's
    supervision was made) by cycle error (``NCPRefiner.compare_with_input``; no ground
    truth). ``fitted`` / ``versus`` name the two in the row's method (a repeated stage 2
    against stage 2), ``given_by`` the input maps as made (refined or not); with refined
    input maps the fitted maps are refined the same way before the comparison
    (``MatchedShapes.refiners``; the row's ``refined_both``). The row also says whether
    the shape-by-shape check warned (``disagreement_warns``, its message beside it:
    shapes where the two sets of maps disagree far more than on the others)."""
    from ncpkit.estimators import MapDisagreementWarning

    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", MapDisagreementWarning)
        result = stage2.compare_with_input(given, warn=True)
    disagreement = [str(w.message) for w in caught
                    if issubclass(w.category, MapDisagreementWarning)]
    if result is None:
        return
    own, given_error, n = result
    method = f"label-free check: {fitted} vs {versus}"
    run.rows.append({"dataset": dataset, "method": method,
                     "metric": "cycle_error_x100", "value": round(own, 3),
                     "input_value": round(given_error, 3), "input": given_by, "n_pairs": n,
                     "both_ways": True, "refined_both": bool(given.refiners),
                     "warns": bool(own > given_error),
                     "disagreement_warns": bool(disagreement),
                     "disagreement": disagreement[0] if disagreement else None,
                     "seconds": round(time.perf_counter() - t0, 1)})
    both = " (both refined)" if given.refiners else ""
    print(f"  {dataset:<30} cycle error {fitted}{both} {own:.2f} / {given_by} {given_error:.2f} "
          f"on {n} pairs both ways{' (a Pipeline warns)' if own > given_error else ''}",
          flush=True)
    if disagreement:
        print(f"  {dataset:<30} {disagreement[0]}", flush=True)


def rotation_align(run: Runner, train, test_sets):
    """Turn every shape into one frame in 3-D (RotationAligner, label-free): fitted on the
    first ``--rotation-align`` training shapes (all with 0), the frame of the first; the
    other training shapes and every test set turned through their maps to them."""
    from ncpkit.estimators import RotationAligner

    a = run.args
    t0 = time.perf_counter()
    n_fit = a.rotation_align or len(train)
    aligner = RotationAligner(n_partners=a.rotation_partners,
                              n_references=a.rotation_references, random_state=a.seed)
    aligner.fit(train[:n_fit])
    train = aligner.transform(train)
    test_sets = [aligner.transform(shapes) for shapes in test_sets]
    print(f"rotation-aligned ({n_fit} shapes fitted, {aligner.n_reflected_pairs_} reflected "
          f"pairs left out) in {time.perf_counter() - t0:.0f} s", flush=True)
    return train, test_sets


def align(run: Runner, train, test_sets):
    """Turn every shape to one heading about the up axis (AxisAligner, label-free):
    fitted on the training shapes, then each test shape through its maps to them."""
    t0 = time.perf_counter()
    aligner = axis_aligner(run.args.align_matcher, run.args.up_axis, run.args.seed)
    aligner.set_params(joint_transform=run.args.align_joint)
    train = aligner.fit_transform(train)
    test_sets = [aligner.transform(shapes) for shapes in test_sets]
    print(f"aligned about {run.args.up_axis} in {time.perf_counter() - t0:.0f} s", flush=True)
    return train, test_sets


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--experiment", required=True,
                   choices=("neural_bias", "neural_bias_solvers", "smal", "faust", "scape"))
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--quick", action="store_true", help="few shapes and steps (a smoke run)")
    p.add_argument("--n-iter1", type=int, default=2000)
    p.add_argument("--n-iter2", type=int, default=2000)
    p.add_argument("--max-time", type=float, default=None, help="seconds per stage")
    p.add_argument("--max-time1", type=float, default=None, help="seconds for stage 1")
    p.add_argument("--lr1", type=float, default=1e-3, help="stage 1 learning rate")
    p.add_argument("--clip-grad1", type=float, default=1.0,
                   help="stage 1 gradient-norm clipping (0: none)")
    p.add_argument("--w-couple1", type=float, default=0.0,
                   help="stage 1 coupling loss weight (ULRSSM's fmap / soft-map coupling)")
    p.add_argument("--stage1", choices=("deep", "wks"), default="deep",
                   help="deep: UnsupervisedFMapMatcher; wks: WKS + fmap (DescriptorMatcher)")
    p.add_argument("--supervision-zoomout", type=int, default=None,
                   help="refine the stage-1 maps given to stage 2 with ZoomOut to this size")
    p.add_argument("--train-vertices", type=int, default=2000)
    p.add_argument("--n-fmap", type=int, default=30)
    p.add_argument("--lam", type=float, default=1e-3)
    p.add_argument("--loss", default="lie")
    p.add_argument("--input", default="xyz", choices=("xyz", "hks", "wks", "xyz+hks", "xyz+wks"),
                   help="the networks' input (both stages): positions, a descriptor, or both")
    p.add_argument("--no-augment", dest="augment", action="store_false")
    p.add_argument("--rotate", default=None, choices=("up", "so3"))
    p.add_argument("--max-angle", type=float, default=180.0,
                   help="with --rotate up: the largest random rotation, degrees")
    p.add_argument("--up-axis", default="y")
    p.add_argument("--align", action="store_true",
                   help="turn all shapes to one heading about --up-axis first (AxisAligner: "
                        "WKS + fmap maps, angular synchronisation; no labels)")
    p.add_argument("--align-matcher", choices=("closed_form", "energy", "orient"),
                   default="orient",
                   help="fmap solve of the WKS maps the alignment reads (energy: pyFM's, "
                        "with descriptor commutativity; orient, AxisAligner's default for "
                        "meshes: energy plus the orientation-preserving term, fewest "
                        "left-right flips on humans)")
    p.add_argument("--align-joint", action="store_true",
                   help="align each test set among itself first, then turn it as a whole "
                        "(AxisAligner(joint_transform=True); for SCAPE_a)")
    p.add_argument("--rotation-align", nargs="?", type=int, const=0, default=None,
                   metavar="N",
                   help="first turn every shape into one frame in 3-D (RotationAligner: "
                        "WKS + fmap maps, rotation synchronisation; no labels), fitted on "
                        "N training shapes (0, the default: all) and the others and the "
                        "test sets turned through their maps to them; for collections "
                        "that share no up axis (SCAPE_r). Before --align")
    p.add_argument("--rotation-partners", type=int, default=8,
                   help="with --rotation-align: partners per fitted shape")
    p.add_argument("--rotation-references", type=int, default=12,
                   help="with --rotation-align: fitted shapes each other shape is matched to")
    p.add_argument("--zoomout", type=int, default=100, help="0: no ZoomOut rows")
    p.add_argument("--projections", type=parse_projections, default=None, metavar="K:N[:b]",
                   help="also score the last round's maps projected N times on K basis "
                        "functions (dense; the network matchers' zoomout=K, zoomout_init=K, "
                        "zoomout_final_iter=N-1; ':b' both directions together, "
                        "zoomout_bijective=True): a label-free refinement, to be chosen on "
                        "the training pairs (refine_maps.py --all-pairs)")
    p.add_argument("--supervision-projections", type=parse_projections, default=None,
                   metavar="K:N[:b]",
                   help="refine the maps each stage-2 round learns from (stage 1's, then each "
                        "round's) by N projections on K basis functions (dense, ':b' "
                        "bijective; ZoomOutRefiner): label-free, a deviation from the paper "
                        "that the rows name ('supervision')")
    p.add_argument("--supervision-pairs", type=int, default=20,
                   help="score the stage-1 maps stage 2 was trained on, and stage 2, on this "
                        "many of its training pairs (evenly spread; 0: skip)")
    p.add_argument("--skip-scape-a", action="store_true",
                   help="faust: leave SCAPE_a out of the test sets")
    p.add_argument("--skip-scape-r", action="store_true",
                   help="faust: leave SCAPE_r out of the test sets")
    p.add_argument("--mask", default="resolvent", choices=("resolvent", "squared_difference"),
                   help="regulariser mask of the fmap solves (both stages)")
    p.add_argument("--dropout", type=float, default=0.0)
    p.add_argument("--heading-check", nargs="?", const="all", default=None,
                   choices=("all", "fitted"),
                   help="both stages check each shape's heading with their trained network "
                        "(half turns about the up axis; label-free); 'fitted': the training "
                        "shapes only, test shapes read as they come (heading_check='fitted')")
    p.add_argument("--lr-schedule", default="constant", choices=("constant", "cosine"))
    p.add_argument("--select-every", type=int, default=None,
                   help="stage 2 keeps the weights with the lowest label-free cycle error, "
                        "measured every this many steps")
    p.add_argument("--validation-fraction", type=float, default=0.0,
                   help="with --select-every: measure it on this share of the training "
                        "shapes, held out of stage 2's training")
    p.add_argument("--n-input-descr", type=int, default=16,
                   help="HKS/WKS input channels (--input hks/wks)")
    p.add_argument("--max-train-pairs", type=int, default=None)
    p.add_argument("--cycle-tolerance", type=float, default=None,
                   help="stage 2 learns only from supervision vertices whose round trip "
                        "through the reverse map stays within this (unit-area units)")
    p.add_argument("--stage2-on", choices=("train", "train+test"), default="train",
                   help="the shapes whose stage-1 maps supervise stage 2: the training split "
                        "(the paper's protocol) or also the test shapes (transductive, no "
                        "labels: a user fitting stage 2 on the collection to be matched)")
    p.add_argument("--max-pairs", type=int, default=None, help="evaluate a subset of pairs")
    p.add_argument("--test-shapes", type=int, default=None,
                   help="evaluate on this many test shapes of each set, evenly spaced "
                        "(all pairs between them): geodesics on 5k-vertex targets are most "
                        "of the evaluation cost")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--verbose", action="store_true")
    p.add_argument("--stage1-only", action="store_true", help="train and evaluate stage 1 only")
    p.add_argument("--repeat-stage2", type=int, nargs="?", const=1, default=0,
                   help="rounds of stage 2 after the first, each trained on the previous "
                        "round's maps (paper: optional; bare flag = 1)")
    p.add_argument("--ensemble-rounds", action="store_true",
                   help="also score the rounds of stage 2 read together "
                        "(ncpkit.estimators.rounds_ensemble; with --projections, refined too)")
    p.add_argument("--name", default=None, help="results file stem (default ncp_<experiment>)")
    p.add_argument("--save-maps", type=Path, default=None,
                   help="also write every scored map to this .npz (for "
                        "benchmarks/refine_maps.py: refinements screened without retraining)")
    p.add_argument("--save-stage1", type=Path, default=None,
                   help="also joblib-dump the fitted stage 1 and the (aligned) shapes "
                        "here (for benchmarks/heading_study.py)")
    args = p.parse_args(argv)

    if not start_run(args):
        return 2
    if args.quick:
        args.n_iter1 = min(args.n_iter1, 20)
        args.n_iter2 = min(args.n_iter2, 20)
    run = Runner(args)
    t0 = time.perf_counter()
    if args.experiment == "neural_bias":
        neural_bias(run, args.data)
    elif args.experiment == "neural_bias_solvers":
        neural_bias_solvers(run, args.data)
    elif args.experiment == "smal":
        from ncpkit.datasets import load_smal_r

        train = load_smal_r(args.data / "SMAL_r", split="train").shapes
        test = load_smal_r(args.data / "SMAL_r", split="test").shapes
        if args.quick:
            train, test = train[:4], test[:3]
        if args.align:
            train, (test,) = align(run, train, [test])
        args.train_name = "SMAL_r"
        ncp_un(run, train, {"SMAL_r": test}, extra_rows=False)
    else:
        from ncpkit.datasets import load_faust_r, load_scape_a, load_scape_r

        faust_test = load_faust_r(args.data / "FAUST_r", split="test").shapes
        scape_test = load_scape_r(args.data / "SCAPE_r", split="test").shapes
        if args.experiment == "faust":
            train = load_faust_r(args.data / "FAUST_r", split="train").shapes
            tests = {"FAUST_r": faust_test, "SCAPE_r (trained on FAUST_r)": scape_test,
                     "SCAPE_a (trained on FAUST_r)": load_scape_a(args.data / "SCAPE_a",
                                                                     frame="faust").shapes}
            if args.skip_scape_a:
                del tests["SCAPE_a (trained on FAUST_r)"]
            if args.skip_scape_r:
                del tests["SCAPE_r (trained on FAUST_r)"]
        else:
            train = load_scape_r(args.data / "SCAPE_r", split="train").shapes
            tests = {"SCAPE_r": scape_test, "FAUST_r (trained on SCAPE_r)": faust_test}
        if args.quick:
            train = train[:4]
            tests = {k: v[:3] for k, v in tests.items()}
        if args.test_shapes:
            tests = {k: v[::max(1, len(v) // args.test_shapes)][: args.test_shapes]
                     for k, v in tests.items()}
        if args.rotation_align is not None:
            train, aligned = rotation_align(run, train, list(tests.values()))
            tests = dict(zip(tests, aligned))
        if args.align:
            train, aligned = align(run, train, list(tests.values()))
            tests = dict(zip(tests, aligned))
        args.train_name = "FAUST_r" if args.experiment == "faust" else "SCAPE_r"
        ncp_un(run, train, tests, extra_rows=True)
    total = time.perf_counter() - t0
    print(f"total {total / 60:.1f} min wall, {cpu_minutes():.1f} CPU min")
    name = args.name or f"ncp_{args.experiment}" + ("_quick" if args.quick else "")
    for r in run.rows:
        r.setdefault("total_wall_minutes", round(total / 60, 1))
        r.setdefault("aligned", (args.align_matcher + (" joint" if args.align_joint else ""))
                     if args.align else False)
        if args.rotation_align is not None:
            r.setdefault("rotation_aligned", args.rotation_align or "all training shapes")
        if args.input != "xyz":
            r.setdefault("input_features", args.input)
    print_table([{k: v for k, v in r.items() if k not in ("pair_errors", "worst_shapes")}
                 for r in run.rows])
    print(write_results(name, run.rows, argv=[sys.argv[0], *(argv or sys.argv[1:])]))
    if args.save_maps:
        print(f"maps: {save_maps(args.save_maps, run.maps, run.features)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
