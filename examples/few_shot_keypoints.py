"""Few-shot keypoint detection (FSKD) and part-label transfer on generated creatures.

Twelve keypoints are defined once on the template of :func:`ncpkit.datasets.make_creatures`
(template rows, carried to every shape by its exact correspondence); six labelled shapes
each carry a different random subset of them, as KeypointNet's shapes do.
``FewShotKeypointDetector`` fits a matcher on all shapes (no labels), picks the 3 labelled
shapes that cover the most ids, and predicts the keypoints of the other shapes; the same
is run without the cycle filter and without the merge. ``LabelTransfer`` then carries five
parts (template points grouped by their nearest of five template rows) from one source and
by a vote of three.

Errors are Euclidean, in bounding-box diagonals of the target (the unit in which FSKD's
``nu`` and ``sigma`` apply); "IoU" is the detector's id-aware score at 0.05 diagonals.

Usage::

    python examples/few_shot_keypoints.py                  # xyz + NN + ZoomOut maps, ~10 s
    python examples/few_shot_keypoints.py --matcher wks    # poor maps, ~20 s
    python examples/few_shot_keypoints.py --matcher ncp    # the default NCP-UN, ~3 min
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from sklearn.frozen import FrozenEstimator

from ncpkit.datasets import make_creatures
from ncpkit.estimators import (
    DescriptorMatcher,
    FewShotKeypointDetector,
    LabelTransfer,
    default_transfer_matcher,
)
from ncpkit.transfer import bounding_diagonal

N_KEYPOINTS = 12
N_LABELLED = 6


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--matcher", choices=["xyz", "wks", "ncp"], default="xyz",
                   help="xyz + NN + ZoomOut (default), WKS + fmap (poor maps on these "
                        "near-symmetric shapes: the filter has work), or the default NCP-UN")
    p.add_argument("--n-shapes", type=int, default=12)
    p.add_argument("--n-vertices", type=int, default=1000)
    args = p.parse_args()

    rng = np.random.default_rng(0)
    shapes = make_creatures(args.n_shapes, args.n_vertices, random_state=0)
    n_template = len(shapes[0].correspondence)
    rows = rng.choice(n_template, N_KEYPOINTS, replace=False)  # keypoint id -> template row

    def keypoints(shape, ids):
        return {int(k): int(shape.correspondence[rows[k]]) for k in ids}

    labelled = {i: keypoints(shapes[i], np.flatnonzero(rng.random(N_KEYPOINTS) < 0.6))
                for i in range(N_LABELLED)}
    test = shapes[N_LABELLED:]
    truth = [keypoints(t, range(N_KEYPOINTS)) for t in test]

    matcher = {"xyz": lambda: DescriptorMatcher("xyz", method="nn", k=60, zoomout=40),
               "wks": lambda: DescriptorMatcher("wks", k=60, n_fmap=30),
               "ncp": lambda: default_transfer_matcher(0)}[args.matcher]()
    t0 = time.time()
    fskd = FewShotKeypointDetector(matcher, n_sources=3).fit(shapes, labelled)
    print(f"fit: {time.time() - t0:.1f} s; sources {fskd.sources_} cover "
          f"{N_KEYPOINTS - len(fskd.uncovered_ids_)} of {N_KEYPOINTS} ids "
          f"(labelled ids: { {i: sorted(k) for i, k in labelled.items()} })")

    truth_list = [None] * N_LABELLED + truth
    print(f"{'variant':<28}{'predicted':>10}{'mean err':>10}{'IoU@0.05':>10}")
    # nu, sigma, cycle_filter and merge act in predict only: no refit needed
    for label, params in [("FSKD (filter + merge)", {}),
                          ("without the cycle filter", {"cycle_filter": False}),
                          ("without the merge", {"merge": False})]:
        fskd.set_params(**{"cycle_filter": True, "merge": True, **params})
        pred = fskd.predict(test)
        err = [np.linalg.norm(t.vertices[p[k]] - t.vertices[tr[k]]) / bounding_diagonal(t.vertices)
               for t, p, tr in zip(test, pred, truth) for k in p]
        iou = fskd.score(shapes, truth_list)
        print(f"{label:<28}{sum(map(len, pred)):>6}/{sum(map(len, truth)):<3}"
              f"{np.mean(err):>10.3f}{iou:>10.3f}")

    # parts: template points grouped by their nearest of five template rows (on shape 0)
    x0 = shapes[0].vertices[shapes[0].correspondence]
    centres = x0[rng.choice(n_template, 5, replace=False)]
    part = np.argmin(np.linalg.norm(x0[:, None] - centres[None], axis=2), axis=1)

    def labels(shape):  # vertices off the template take their nearest template point's part
        corr = shape.correspondence
        nearest = np.argmin(np.linalg.norm(shape.vertices[:, None] - shape.vertices[corr][None],
                                           axis=2), axis=1)
        return part[nearest]

    parts = {i: labels(shapes[i]) for i in range(N_LABELLED)}
    test_parts = {i: labels(t) for i, t in enumerate(test)}
    for n in (1, 3):  # the fitted matcher reused: FrozenEstimator is neither cloned nor refit
        lt = LabelTransfer(FrozenEstimator(fskd.matcher_), n_sources=n).fit(shapes, parts)
        print(f"label transfer, {n} source(s): mean IoU {lt.score(test, test_parts):.3f}")


if __name__ == "__main__":
    main()
