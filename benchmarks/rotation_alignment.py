"""How well ``RotationAligner`` (and, for comparison, the up-axis ``AxisAligner``) brings
SCAPE_r's shapes, each with its own 3-D rotation, into one frame.

For every unordered pair of shapes, the ground-truth relative rotation is the Kabsch fit
between their template-corresponding points (``estimate_rotation`` on the ``.vts`` rows;
SCAPE_r's ``.vts`` are themselves derived by a fit, see its ``PROVENANCE.md``). A pair
counts as aligned when that rotation is within ``--tol`` degrees of the identity. Rows:
as loaded, after ``RotationAligner().fit_transform`` and after
``AxisAligner(orient).fit_transform``; both aligners are label-free (the ground truth
only scores). ``off`` names the shapes whose median angle to the others exceeds ``--tol``.

Usage::

    python benchmarks/rotation_alignment.py [--data ../shared/data] [--split test]
        [--threads 1] [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import DEFAULT_DATA, axis_aligner, print_table, start_run, write_results


def _pair_angles(shapes) -> np.ndarray:
    """(n, n) ground-truth angle (degrees) of the relative rotation of each pair."""
    from ncpkit.geometry.alignment import estimate_rotation, rotation_angle

    n = len(shapes)
    A = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            a, b = shapes[i], shapes[j]
            R = estimate_rotation(a.vertices[a.correspondence], b.vertices[b.correspondence])[0]
            A[i, j] = A[j, i] = np.degrees(rotation_angle(R))
    return A


def _row(method, shapes, seconds, tol):
    A = _pair_angles(shapes)
    pairs = A[np.triu_indices(len(shapes), 1)]
    per_shape = np.nanmedian(np.where(np.eye(len(shapes), dtype=bool), np.nan, A), axis=1)
    return {"dataset": "SCAPE_r", "method": method,
            "metric": f"share of pairs within {tol:g} degrees",
            "value": round(float(np.mean(pairs <= tol)), 3), "seconds": round(seconds, 1),
            "median_deg": round(float(np.median(pairs)), 1),
            "max_deg": round(float(pairs.max()), 1), "n_shapes": len(shapes),
            "ground_truth": "Kabsch on the .vts rows (SCAPE_r's .vts are derived by a fit)",
            "off": [f"{s.name} ({a:.0f})" for s, a in zip(shapes, per_shape) if a > tol]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--split", default="test", choices=["test", "train"])
    p.add_argument("--tol", type=float, default=20.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--quick", action="store_true", help="4 shapes, for a smoke run")
    p.add_argument("--name", default=None)
    args = p.parse_args(argv)
    if not start_run(args):
        return 2
    from ncpkit.datasets import load_scape_r
    from ncpkit.estimators import RotationAligner

    shapes = load_scape_r(args.data / "SCAPE_r", split=args.split).shapes
    if args.quick:
        shapes = shapes[:4]
    rows = [_row("as loaded", shapes, 0.0, args.tol)]
    for method, aligner in [("RotationAligner", RotationAligner(random_state=args.seed)),
                            ("AxisAligner (orient)", axis_aligner("orient", seed=args.seed))]:
        t0 = time.perf_counter()
        out = aligner.fit_transform(shapes)
        rows.append(_row(method, out, time.perf_counter() - t0, args.tol))
        print(f"  {method:<22} {rows[-1]['value']:.3f}  off: {rows[-1]['off']}", flush=True)
    print_table([{k: v for k, v in r.items() if k not in ("off", "ground_truth")}
                 for r in rows])
    name = args.name or ("rotation_alignment" + ("" if args.split == "test" else "_train")
                         + ("_quick" if args.quick else ""))
    print(write_results(name, rows, argv=[sys.argv[0], *(argv or sys.argv[1:])]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
