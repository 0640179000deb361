"""Smoothness and injectivity of a randomly initialised DiffusionNet's features (supplement,
"smoothness of the embeddings"): the neural prior's embeddings are smoother than the
coordinates they start from, and no less injective.

On the 20 FAUST_r test shapes (as loaded: centred, unit area), for the coordinates (xyz) and
for the per-vertex features of a freshly initialised DiffusionNet (xyz input, 4 blocks of
width 128, 128 output channels, k = 128, on the full-resolution shapes), per shape:

* :func:`ncpkit.metrics.embedding_dirichlet`: the mean per-channel Rayleigh quotient
  ``G_i^T W G_i / G_i^T A G_i`` (robust-laplacian stiffness ``W`` and lumped mass ``A``;
  the paper uses the classical cotangent Laplacian);
* :func:`ncpkit.metrics.embedding_min_distance`: the smallest nearest-neighbour distance
  after centring and scaling each embedding into the unit sphere.

Both averaged over the shapes, for ``--seeds`` network initialisations. Paper: Dirichlet
47.2 (xyz) against 13.1 (network), minimum distance 0.0004 against 0.0015.

Usage::

    python benchmarks/embedding_smoothness.py [--data ../shared/data] [--seeds 0 1 2]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import DEFAULT_DATA, print_table, start_run, write_results  # noqa: E402

PAPER = {("xyz", "dirichlet"): 47.2, ("network", "dirichlet"): 13.1,
         ("xyz", "min_distance"): 0.0004, ("network", "min_distance"): 0.0015}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--k", type=int, default=128)
    p.add_argument("--width", type=int, default=128)
    p.add_argument("--n-blocks", type=int, default=4)
    p.add_argument("--out-channels", type=int, default=128)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--quick", action="store_true", help="3 shapes, one seed")
    args = p.parse_args(argv)
    if not start_run(args):
        return 2

    import torch

    from ncpkit.datasets import load_faust_r
    from ncpkit.geometry import compute_operators
    from ncpkit.metrics import embedding_dirichlet, embedding_min_distance
    from ncpkit.nn import DiffusionNet, ShapeTensors, torch_threads

    shapes = load_faust_r(args.data / "FAUST_r", split="test").shapes
    seeds = args.seeds
    if args.quick:
        shapes, seeds = shapes[:3], seeds[:1]
    t0 = time.perf_counter()
    tensors = [ShapeTensors.from_operators(compute_operators(s, k=args.k), s.vertices)
               for s in shapes]
    t_ops = time.perf_counter() - t0
    per = {"xyz": {"dirichlet": [], "min_distance": []}}
    t1 = time.perf_counter()
    for s in shapes:
        per["xyz"]["dirichlet"].append(embedding_dirichlet(s.vertices, s))
        per["xyz"]["min_distance"].append(embedding_min_distance(s.vertices))
    t_xyz = time.perf_counter() - t1
    t1 = time.perf_counter()
    with torch_threads(args.threads), torch.no_grad():
        for seed in seeds:
            net = DiffusionNet(3, args.out_channels, width=args.width, n_blocks=args.n_blocks,
                               random_state=seed).eval()
            key = f"network (seed {seed})"
            per[key] = {"dirichlet": [], "min_distance": []}
            for s, st in zip(shapes, tensors):
                F = net(st.xyz, st).numpy()
                per[key]["dirichlet"].append(embedding_dirichlet(F, s))
                per[key]["min_distance"].append(embedding_min_distance(F))
    t_net = time.perf_counter() - t1
    rows = []
    for name, values in per.items():
        kind = "xyz" if name == "xyz" else "network"
        for metric, vals in values.items():
            rows.append({"dataset": "FAUST_r", "method": name, "metric": metric,
                         "value": float(np.mean(vals)), "median": float(np.median(vals)),
                         "per_shape": [round(float(v), 6) for v in vals],
                         "n_shapes": len(vals), "paper": PAPER[(kind, metric)],
                         "seconds": round(t_xyz if kind == "xyz" else t_net / len(seeds), 2),
                         "laplacian": "robust-laplacian (intrinsic Delaunay cotangent)",
                         "operators_seconds": round(t_ops, 1)})
    print_table([{k: v for k, v in r.items() if k != "per_shape"} for r in rows])
    write_results("embedding_smoothness_quick" if args.quick else "embedding_smoothness",
                  rows, argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
