"""How well ``AxisAligner`` recovers the ground-truth headings, per rough-map matcher.

Two settings, both label-free (the ground truth only scores the result):

- ``SMAL_r``: fit on all 49 animals (``--smal-partners`` partners each); a shape counts as
  aligned when its angle is within ``--tol`` degrees of the ground-truth heading, up to
  one turn of the whole collection.
- ``FAUST_r``: fit on every ``--faust-step``-th training shape, then turn the 20 test
  shapes through their maps to the references (``transform``); each test shape is scored
  by the median of its ground-truth heading against the references.
- ``SCAPE_a`` (``--datasets scape``): 10 shapes turned through their maps to an aligner
  fitted on FAUST_r, scored against their own consensus (no ground truth across datasets).
- ``mixed`` (``--datasets mixed``): :func:`ncpkit.datasets.load_mixed` (``--mixed-n``
  training shapes each of FAUST_r, SCAPE_r, SMAL_r, a share ``--mixed-turn`` turned about
  +y), fitted with
  each of ``--mixed-variants`` (``check``: the label-free check with the share margin
  ``min_gain=0.05``, the default before the sign test; ``clusters``:
  ``clusters="auto"``; ``blind``: ``min_gain=None``, no check; ``significant``:
  ``min_gain="significant"``, the sign test). Scored by the share of
  within-dataset pairs whose ground-truth headings are within ``--tol`` degrees, as
  loaded (``as_loaded``) and after the aligner (``value``). The maps are computed once
  and shared by the variants (same pairs: same seed).

The ground-truth heading of a pair is the 2-D Procrustes rotation between its
template-corresponding points (``estimate_axis_rotation`` on the ``.vts`` rows).

Usage::

    python benchmarks/alignment_headings.py [--data ../shared/data]
        [--matchers closed_form,energy,orient] [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import DEFAULT_DATA, axis_aligner, print_table, start_run, write_results  # noqa
from sklearn.base import BaseEstimator  # noqa: E402

_MAPS: dict = {}  # (matcher repr, content hash s, content hash t) -> p2p_st


class MemoMatcher(BaseEstimator):
    """``matcher``'s maps, memoised by shape content across clones (shared by variants)."""

    def __init__(self, matcher=None):
        self.matcher = matcher

    def fit(self, shapes, y=None):
        from sklearn.base import clone

        self.matcher_ = clone(self.matcher).fit(shapes)
        return self

    def match(self, shapes, pairs):
        key = repr(self.matcher)
        todo = [(s, t) for s, t in pairs if (key, shapes[s].content_hash(),
                                              shapes[t].content_hash()) not in _MAPS]
        if todo:
            maps = self.matcher_.match(shapes, todo)
            for s, t in todo:
                _MAPS[(key, shapes[s].content_hash(), shapes[t].content_hash())] = \
                    np.asarray(maps[(s, t)])
        return {(s, t): _MAPS[(key, shapes[s].content_hash(), shapes[t].content_hash())]
                for s, t in pairs}


def _deg(a):
    return np.degrees((np.asarray(a) + np.pi) % (2 * np.pi) - np.pi)


def _gt(a, b) -> float:
    from ncpkit.geometry.alignment import estimate_axis_rotation

    return estimate_axis_rotation(a.vertices[a.correspondence], b.vertices[b.correspondence])


def _row(dataset, solver, setting, err_deg, names, seconds, tol):
    err_deg = np.abs(err_deg)
    return {"dataset": dataset, "method": f"AxisAligner ({solver})", "setting": setting,
            "metric": f"share within {tol:g} degrees",
            "value": round(float(np.mean(err_deg < tol)), 3),
            "seconds": round(seconds, 1), "n_shapes": len(names),
            "median_deg": round(float(np.median(err_deg)), 1),
            "max_deg": round(float(err_deg.max()), 1),
            "off": [f"{n} ({e:.0f})" for n, e in zip(names, err_deg) if e >= tol]}


def smal(args, solver):
    from ncpkit.datasets import load_smal_r
    from ncpkit.geometry.alignment import vote_angle

    shapes = load_smal_r(args.data / "SMAL_r", split="all").shapes
    if args.quick:
        shapes = shapes[:8]
    t0 = time.perf_counter()
    al = axis_aligner(solver)
    al.set_params(n_partners=args.smal_partners).fit(shapes)
    seconds = time.perf_counter() - t0
    d = al.angles_ - np.array([_gt(s, shapes[0]) for s in shapes])
    err = _deg(d - vote_angle(d))  # the collection may come out turned as a whole
    return _row("SMAL_r", solver, f"fit on {len(shapes)}, n_partners={args.smal_partners}",
                err, [s.name for s in shapes], seconds, args.tol)


def faust(args, solver):
    from ncpkit.datasets import load_faust_r

    train = load_faust_r(args.data / "FAUST_r", split="train").shapes[:: args.faust_step]
    test = load_faust_r(args.data / "FAUST_r", split="test").shapes
    if args.quick:
        train, test = train[:5], test[:3]
    t0 = time.perf_counter()
    al = axis_aligner(solver).fit(train)
    out = al.transform(test)
    seconds = time.perf_counter() - t0
    err = [np.median(_deg([_gt(s, r) for r in al.references_])) for s in out]
    return _row("FAUST_r", solver, f"fit on {len(train)} training shapes, "
                f"{len(test)} test shapes transformed", np.array(err),
                [s.name for s in test], seconds, args.tol)


def scape(args, solver):
    """SCAPE_a turned through its maps to an aligner fitted on FAUST_r (the frame a network
    trained on FAUST_r expects). SCAPE_a has no ground truth to FAUST_r, so each shape is
    scored against the consensus heading of the SCAPE_a shapes themselves; the row's
    ``as_loaded_deg`` gives their ground-truth headings before alignment."""
    from ncpkit.datasets import load_faust_r, load_scape_a
    from ncpkit.geometry.alignment import vote_angle

    train = load_faust_r(args.data / "FAUST_r", split="train").shapes[:: 2 * args.faust_step]
    shapes = load_scape_a(args.data / "SCAPE_a", frame="faust").shapes
    shapes = shapes[:: max(1, len(shapes) // 10)][:10]
    if args.quick:
        train, shapes = train[:5], shapes[:3]
    t0 = time.perf_counter()
    al = axis_aligner(solver).set_params(joint_transform=args.joint).fit(train)
    out = al.transform(shapes)
    seconds = time.perf_counter() - t0
    head = np.array([_gt(s, out[0]) for s in out])
    row = _row("SCAPE_a", solver, f"fit on {len(train)} FAUST_r training shapes, "
               f"{len(shapes)} SCAPE_a shapes transformed"
               + (" jointly" if args.joint else ""), _deg(head - vote_angle(head)),
               [s.name for s in shapes], seconds, args.tol)
    row["as_loaded_deg"] = [round(float(a), 1) for a in _deg([_gt(s, shapes[0]) for s in shapes])]
    return row


MIXED_VARIANTS = {"check": {}, "clusters": {"clusters": "auto"}, "blind": {"min_gain": None},
                  "significant": {"min_gain": "significant"}}


def mixed(args, solver):
    """Fit on the mixed collection; one row per variant (a list)."""
    from ncpkit.datasets import load_mixed

    n_each = 3 if args.quick else args.mixed_n
    b = load_mixed(args.data, "train", n_per_dataset=n_each, turn=args.mixed_turn,
                   random_state=args.seed)
    base = axis_aligner(solver)
    as_loaded = _within_share(b.shapes, b.pairs, args.tol)
    rows = []
    for variant in args.mixed_variants.split(","):
        t0 = time.perf_counter()
        al = base.set_params(matcher=MemoMatcher(base.matcher) if not isinstance(
            base.matcher, MemoMatcher) else base.matcher, n_partners=args.mixed_partners,
            min_gain=0.05, clusters=None).set_params(**MIXED_VARIANTS[variant])
        out = al.fit_transform(b.shapes)
        seconds = time.perf_counter() - t0
        src = np.array(b.source)
        rows.append({
            "dataset": "mixed", "method": f"AxisAligner ({solver}, {variant})",
            "setting": f"fit on {len(b.shapes)} ({n_each} per dataset, train splits, "
                       f"turn={args.mixed_turn:g}), n_partners={args.mixed_partners}",
            "metric": f"share of within-dataset pairs within {args.tol:g} degrees",
            "value": round(_within_share(out, b.pairs, args.tol), 3),
            "as_loaded": round(as_loaded, 3), "seconds": round(seconds, 1),
            "n_shapes": len(b.shapes), "n_pairs_scored": len(b.pairs),
            "per_dataset": {d: [round(_within_share(b.shapes, [p for p in b.pairs
                                                               if src[p[0]] == d], args.tol), 3),
                                round(_within_share(out, [p for p in b.pairs
                                                          if src[p[0]] == d], args.tol), 3)]
                            for d in dict.fromkeys(b.source)},
            "agreement_before": round(al.agreement_before_, 3),
            "agreement_after": round(al.agreement_after_, 3),
            "clusters": al.clusters_.tolist(),
            "aligned_clusters": al.aligned_clusters_.tolist(),
            "cluster_agreement": np.round(al.cluster_agreement_, 3).tolist(),
            "sources": b.source, "off": []})
    return rows


def _within_share(shapes, pairs, tol):
    return float(np.mean([abs(_deg(_gt(shapes[s], shapes[t]))) < tol for s, t in pairs]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--matchers", default="closed_form,energy,orient")
    p.add_argument("--datasets", default="smal,faust", help="any of smal,faust,scape,mixed")
    p.add_argument("--mixed-n", type=int, default=10, help="mixed: shapes per dataset")
    p.add_argument("--mixed-partners", type=int, default=4, help="mixed: n_partners")
    p.add_argument("--mixed-variants", default="check,clusters,blind")
    p.add_argument("--mixed-turn", type=float, default=0.5,
                   help="mixed: share of shapes turned about +y (0: all as loaded)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--smal-partners", type=int, default=4)
    p.add_argument("--faust-step", type=int, default=2)
    p.add_argument("--tol", type=float, default=20.0)
    p.add_argument("--joint", action="store_true",
                   help="SCAPE_a: AxisAligner(joint_transform=True), the new shapes "
                        "synchronised among themselves first")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--name", default=None)
    args = p.parse_args(argv)
    if not start_run(args):
        return 2
    rows = []
    for dataset in args.datasets.split(","):
        for solver in args.matchers.split(","):
            got = {"smal": smal, "faust": faust, "scape": scape,
                   "mixed": mixed}[dataset](args, solver)
            for row in got if isinstance(got, list) else [got]:
                rows.append(row)
                print(f"  {row['dataset']:<8} {row['method']:<30} {row['value']:.3f}  "
                      f"{'as loaded ' + str(row['as_loaded']) if 'as_loaded' in row else ''}"
                      f"  off: {row['off']}", flush=True)
    print_table([{k: v for k, v in r.items()
                  if k not in ("off", "clusters", "sources", "aligned_clusters",
                               "cluster_agreement", "per_dataset", "as_loaded_deg")}
                 for r in rows])
    name = args.name or ("alignment_headings" + ("_mixed" if args.datasets == "mixed" else "")
                         + ("_quick" if args.quick else ""))
    print(write_results(name, rows, argv=[sys.argv[0], *(argv or sys.argv[1:])]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
