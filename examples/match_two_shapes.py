"""Match two generated creatures with axiomatic descriptors and save a colour transfer.

WKS descriptors -> functional map (k=30) -> ZoomOut (k=60), compared with plain nearest
neighbours in WKS space. The target is coloured by its coordinates and the colours are
pulled back to the source through each map.

Usage::

    python examples/match_two_shapes.py [--out match_two_shapes.png]
"""

from __future__ import annotations

import argparse

from ncpkit.datasets import make_creatures
from ncpkit.estimators.baselines import DescriptorMatcher
from ncpkit.metrics import mean_geodesic_error
from ncpkit.viz import plot_map


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", default="match_two_shapes.png")
    p.add_argument("--n-vertices", type=int, default=1000)
    args = p.parse_args()

    shapes = make_creatures(2, args.n_vertices, random_state=0)
    src, tgt = shapes
    results = {}
    for label, matcher in [
        ("WKS + NN", DescriptorMatcher("wks", k=60, method="nn")),
        ("WKS + FMAP + ZoomOut", DescriptorMatcher("wks", k=60, n_fmap=30, zoomout=60)),
    ]:
        p2p_st = matcher.fit(shapes).match(shapes, pairs=[(0, 1)])[(0, 1)]
        err = mean_geodesic_error(p2p_st, src, tgt)
        results[label] = (p2p_st, err)
        print(f"{label:<22} mean geodesic error x100: {err:.2f}")

    label, (p2p_st, err) = min(results.items(), key=lambda kv: kv[1][1])
    fig = plot_map(src, tgt, p2p_st, titles=(f"{src.name} ({label}, err {err:.1f})", tgt.name))
    fig.savefig(args.out, dpi=120, bbox_inches="tight")
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
