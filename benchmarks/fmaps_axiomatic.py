"""Axiomatic baselines of the NCP paper's Figure 2 on FAUST_r and SMAL_r.

HKS + NN, WKS + NN, HKS + FMAP, WKS + FMAP (100 log-spaced times / energies), each also
refined by ZoomOut, on the test sets: FAUST_r shapes 080-099 (all 190 pairs ``s < t``)
and the 17 SMAL_r test shapes (136 pairs). Geodesic error x100 on unit-area shapes,
averaged over pairs; the paper's numbers (FAUST column of Figure 2) are printed beside.

Operators are computed once per shape (and cached on disk by ncpkit), geodesic rows once
per target (one :class:`ncpkit.metrics.GeodesicCache`), descriptors once per shape.
``seconds`` is the matching time of all pairs (descriptors excluded, they are shared),
not the evaluation. ZoomOut goes from the fmap size (or 30 for NN starts) to 100 in steps
of 5 on 1000 farthest-point samples per shape, then one dense conversion: the dense
step-1 variant costs ~20x more and does not fit 2 cores in 20 minutes per dataset. The
samples are drawn once per shape (``DescriptorMatcher`` keeps them, and the descriptor
operators of ``solver="energy"``, per shape): farthest-point sampling was half of a
subsampled ZoomOut when it was redone for every pair.

Usage::

    python benchmarks/fmaps_axiomatic.py [--data ../shared/data] [--quick]
        [--datasets faust smal] [--k 128] [--n-fmap 30] [--zoomout 100]
        [--zoomout-step 5] [--zoomout-subsample 1000]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from _common import DEFAULT_DATA, print_table, write_results  # noqa: E402

from ncpkit.datasets.loaders import load_faust_r, load_smal_r  # noqa: E402
from ncpkit.estimators.baselines import DescriptorMatcher  # noqa: E402
from ncpkit.geometry import compute_operators  # noqa: E402
from ncpkit.metrics import GeodesicCache, mean_geodesic_error  # noqa: E402

# Figure 2 of the paper (FAUST column; SCAPE is the other column, SMAL is not in it)
PAPER = {
    ("FAUST_r", "HKS + NN"): 26.8, ("FAUST_r", "WKS + NN"): 24.8,
    ("FAUST_r", "HKS + FMAP"): 20.2, ("FAUST_r", "WKS + FMAP"): 20.1,
}


def _load(name: str, root: Path, quick: bool):
    if name == "faust":
        b = load_faust_r(root, "test")
        label = "FAUST_r"
    elif name == "smal":
        b = load_smal_r(root, "test")
        label = "SMAL_r"
    else:
        raise ValueError(f"unknown dataset {name!r}")
    shapes = b.shapes[:6] if quick else b.shapes
    pairs = [(s, t) for s in range(len(shapes)) for t in range(s + 1, len(shapes))]
    return label, shapes, pairs


def run_dataset(label, shapes, pairs, args):
    t0 = time.perf_counter()
    for s in shapes:
        compute_operators(s, k=args.k, gradients=False)
    t_ops = time.perf_counter() - t0
    print(f"{label}: {len(shapes)} shapes, {len(pairs)} pairs; operators (k={args.k}) "
          f"in {t_ops:.0f} s", flush=True)
    cache = GeodesicCache(max_bytes=4 * 2**30, disk=True)
    rows = []
    common = dict(k=args.k, n_fmap=args.n_fmap, lam=args.lam, mask=args.mask,
                  solver=args.solver, zoomout_init=args.n_fmap,
                  zoomout_step=args.zoomout_step, zoomout_subsample=args.zoomout_subsample)
    for descr in args.descriptors:
        base = DescriptorMatcher(descr, **common).fit(shapes)
        t0 = time.perf_counter()
        feats = base.predict(shapes)
        t_descr = time.perf_counter() - t0
        for method in args.methods:
            for zo in (None, args.zoomout):
                m = DescriptorMatcher(descr, method=method, zoomout=zo, **common).fit(shapes)
                name = f"{descr.upper()} + {method.upper()}" + (" + ZoomOut" if zo else "")
                if method == "fmap" and args.solver == "energy":
                    name = name.replace("FMAP", "FMAP (energy)")
                errs, secs = [], 0.0
                for s, t in pairs:
                    t1 = time.perf_counter()
                    p2p = m.match_pair(shapes[s], shapes[t], feats[s], feats[t])
                    secs += time.perf_counter() - t1
                    errs.append(mean_geodesic_error(p2p, shapes[s], shapes[t], solver=cache))
                row = dict(dataset=label, method=name, metric="mean geodesic error x100",
                           value=round(float(np.mean(errs)), 2), seconds=round(secs, 1),
                           paper=PAPER.get((label, name.replace(" (energy)", ""))),
                           median=round(float(np.median(errs)), 2),
                           n_pairs=len(pairs), descriptor_seconds=round(t_descr, 1))
                rows.append(row)
                print(f"  {name:<24} {row['value']:6.2f}  (paper {row['paper']})  "
                      f"{secs:6.1f} s", flush=True)
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--quick", action="store_true", help="6 shapes (15 pairs) per dataset")
    p.add_argument("--datasets", nargs="+", default=["faust", "smal"])
    p.add_argument("--k", type=int, default=128, help="eigenpairs per shape")
    p.add_argument("--n-fmap", type=int, default=30)
    p.add_argument("--solver", default="closed_form", choices=["closed_form", "energy"],
                   help="DescriptorMatcher fmap solver (energy: pyFM's normalised energy)")
    p.add_argument("--lam", type=float, default=None,
                   help="Laplacian weight (default: the solver's, 0.1 / 1e-2)")
    p.add_argument("--mask", default=None, help="default: the solver's")
    p.add_argument("--methods", nargs="+", default=["nn", "fmap"], choices=["nn", "fmap"])
    p.add_argument("--descriptors", nargs="+", default=["hks", "wks"], choices=["hks", "wks"])
    p.add_argument("--name", default=None, help="results name (default fmaps_axiomatic[_quick])")
    p.add_argument("--zoomout", type=int, default=100, help="ZoomOut final size")
    p.add_argument("--zoomout-step", type=int, default=5)
    p.add_argument("--zoomout-subsample", type=int, default=1000)
    args = p.parse_args(argv)
    if not args.data.is_dir():
        print(f"data folder {args.data} not found; nothing to do")
        return 0
    rows = []
    for name in args.datasets:
        label, shapes, pairs = _load(name, args.data, args.quick)
        rows += run_dataset(label, shapes, pairs, args)
    for r in rows:
        r.update(k=args.k, n_fmap=args.n_fmap, solver=args.solver, lam=args.lam, mask=args.mask,
                 zoomout_final=args.zoomout, zoomout_subsample=args.zoomout_subsample,
                 threads=os.environ.get("OPENBLAS_NUM_THREADS", "default"))
    print()
    print_table(rows, columns=["dataset", "method", "value", "paper", "median", "seconds",
                               "n_pairs"])
    name = args.name or ("fmaps_axiomatic_quick" if args.quick else "fmaps_axiomatic")
    path = write_results(name, rows)
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
