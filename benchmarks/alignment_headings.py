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


def _deg(a):
    return np.degrees((np.asarray(a) + np.pi) % (2 * np.pi) - np.pi)


def _gt(a, b) -> float:
    from ncpkit.geometry.alignment import estimate_axis_rotation

    return estimate_axis_rotation(a.vertices[a.correspondence], b.vertices[b.correspondence])


def _row(dataset, solver, setting, err_deg, names, seconds, tol):
    err_deg = np.abs(err_deg)
    return {"dataset": dataset, "method": f"AxisAligner ({solver})", "setting": setting,
            "metric": f"share within {tol:g} degrees", "value": round(float(np.mean(err_deg < tol)), 3),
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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--matchers", default="closed_form,energy,orient")
    p.add_argument("--datasets", default="smal,faust", help="any of smal,faust,scape")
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
            rows.append({"smal": smal, "faust": faust, "scape": scape}[dataset](args, solver))
            print(f"  {rows[-1]['dataset']:<8} {solver:<12} {rows[-1]['value']:.3f}  "
                  f"off: {rows[-1]['off']}", flush=True)
    print_table([{k: v for k, v in r.items() if k != "off"} for r in rows])
    name = args.name or "alignment_headings" + ("_quick" if args.quick else "")
    print(write_results(name, rows, argv=[sys.argv[0], *(argv or sys.argv[1:])]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
