"""Seconds per training step of every backbone on point clouds of 1024 and 2048 points.

One step = a pair of clouds through the network (128-d output, xyz input), the LIE loss
of NCP's stage 2 (1024 sampled source rows in checkpointed chunks of 256, the default of
:func:`ncpkit.nn.lie_loss`) against a fixed map, backward and an Adam update: what one
iteration of ``NCPRefiner(backbone=...)`` costs (without its data augmentation).

Backbones: DiffusionNet (width 128, 4 blocks, k=128, on the clouds' point-cloud
Laplacian), PointMLP with ncpkit's slim default and with the authors' part-segmentation
configuration (``POINTMLP_AUTHORS_CONFIG``, the NCP supplement's), DGCNN and PointNet++
at their reference segmentation sizes, and the residual MLP of Litany et al. (7 blocks of
width 128). Clouds: two generated creatures (:func:`ncpkit.datasets.make_creatures`,
faces dropped), unit area. Wall times are medians over interleaved steps (every setup
does step 1, then every setup step 2, ...), so a change of machine load hits all alike;
``cpu_seconds_per_step`` is the process CPU time of a step.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/backbone_speed.py --threads 1 [--steps 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import torch
from scipy.spatial import cKDTree

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from _common import print_table, write_results  # noqa: E402

from ncpkit.datasets import as_point_clouds, make_creatures  # noqa: E402
from ncpkit.nn import POINTMLP_AUTHORS_CONFIG, ShapeTensors, build_network, lie_loss  # noqa: E402

#: (label, backbone, build_network keyword arguments)
SETUPS = [
    ("diffusionnet w128 b4 k128", "diffusionnet", {}),
    ("pointmlp slim default", "pointmlp", {}),
    ("pointmlp authors' segmentation config", "pointmlp",
     {"params": POINTMLP_AUTHORS_CONFIG}),
    ("dgcnn k20 emb1024", "dgcnn", {}),
    ("pointnet2 ssg", "pointnet2", {}),
    ("residual_mlp w128 b7", "residual_mlp", {"n_blocks": 7}),
]


class Setup:
    """One backbone on one pair of clouds, stepped on demand (to interleave setups)."""

    def __init__(self, backbone: str, kwargs: dict, tensors: list, p2p: torch.Tensor):
        self.net = build_network(backbone, 3, 128, random_state=0, **kwargs)
        self.n_parameters = sum(p.numel() for p in self.net.parameters())
        self.opt = torch.optim.Adam(self.net.parameters(), lr=1e-3)
        self.gen = torch.Generator().manual_seed(0)
        self.st1, self.st2 = tensors
        self.p2p = p2p
        self.rec: dict = {"step": [], "cpu": [], "forward": [], "backward": []}

    def step(self, record: bool = True) -> None:
        self.opt.zero_grad(set_to_none=True)
        c0, t0 = time.process_time(), time.perf_counter()
        F1, F2 = self.net(None, self.st1), self.net(None, self.st2)
        loss = lie_loss(F1, F2, self.p2p, self.st2.xyz, generator=self.gen)
        t1 = time.perf_counter()
        loss.backward()
        t2 = time.perf_counter()
        self.opt.step()
        t3, c3 = time.perf_counter(), time.process_time()
        if record:
            for key, v in zip(self.rec, (t3 - t0, c3 - c0, t1 - t0, t2 - t1)):
                self.rec[key].append(v)

    def summary(self) -> dict:
        return {k: statistics.median(v) for k, v in self.rec.items()}


def clouds(n: int):
    """Two generated creatures of ``n`` points as clouds, their tensors and a fixed map."""
    shapes = as_point_clouds(make_creatures(2, n, random_state=0))
    t0 = time.perf_counter()
    tensors = [ShapeTensors.from_shape(s, k=128) for s in shapes]  # with gradients
    ops_s = time.perf_counter() - t0
    p2p = torch.as_tensor(cKDTree(shapes[1].vertices).query(shapes[0].vertices)[1])
    return tensors, p2p, ops_s


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1024, 2048])
    ap.add_argument("--steps", type=int, default=5, help="timed steps per setup")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    rows = []
    for n in args.sizes:
        tensors, p2p, ops_s = clouds(n)
        print(f"n={n}: operators of the two clouds (k=128, for DiffusionNet) {ops_s:.1f} s",
              flush=True)
        setups = [Setup(bb, kw, tensors, p2p) for _, bb, kw in SETUPS]
        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        for s in setups:
            s.step(record=False)  # warm-up
        for _ in range(args.steps):
            for s in setups:
                s.step()
        secs = time.perf_counter() - t0
        load = [round(load0, 2), round(os.getloadavg()[0], 2)]
        for (label, backbone, _), s in zip(SETUPS, setups):
            r = s.summary()
            common = {"dataset": f"make_creatures clouds n={n}", "method": label,
                      "seconds": round(secs, 2), "backbone": backbone, "n_points": n,
                      "n_parameters": s.n_parameters, "steps": args.steps,
                      "threads": args.threads, "loss": "lie n_samples=1024 chunk=256",
                      "load_average": load}
            for metric, key in (("seconds_per_step", "step"),
                                ("cpu_seconds_per_step", "cpu"),
                                ("forward_seconds", "forward"),
                                ("backward_seconds", "backward")):
                rows.append({**common, "metric": metric, "value": round(r[key], 4)})
    print_table([{k: r[k] for k in ("dataset", "method", "metric", "value", "n_parameters")}
                 for r in rows if r["metric"] in ("seconds_per_step", "cpu_seconds_per_step")])
    out = write_results("backbone_speed", rows, [str(HERE / "backbone_speed.py"), *argv])
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
