"""Milliseconds per DiffusionNet training step, and where they go.

Wall times are medians over interleaved steps; ``step_cpu`` is the process CPU time of
a step, which stays meaningful when other processes share the machine (for the 1-thread
setups it is the work itself; for 2 threads it includes spinning).

One step = two shapes through DiffusionNet (width 128, 4 blocks, k=128, xyz input, 128-d
output), a loss, backward and an Adam update, as in NCP training. Measured per step:
forward, loss, backward and optimizer time (medians over the timed steps).

Setups compared at 1k / 2k / 5k vertices:

* ``sparse``: how the tangent-gradient products are done: ``coo`` (stacked COO, torch's
  autograd, the reference code's choice), ``csr`` (stacked CSR, torch's autograd) and
  ``csr+T`` (stacked CSR with the transpose stored for the backward pass: ncpkit's).
* ``loss``: ``fmap`` (unsupervised stage 1: fmap solve both ways + bijectivity +
  orthogonality), ``lie-full`` (LIE loss with the full n x n soft map, the naive way) and
  ``lie-sampled`` (1024 sampled rows in checkpointed chunks of 256: ncpkit's default),
  ``nce`` (PointInfoNCE on 2048 pairs).
* ``threads``: torch intra-op threads 1 or 2.
* ``batch``: the two shapes one after the other (``loop``) or concatenated (``forward_many``).
* ``resolution``: training on ~2k simplified copies of 5k shapes (needs
  ``ncpkit.geometry.simplify``; the network is applied to the full shapes at the end).

Usage::

    python benchmarks/training_speed.py [--data ../shared/data] [--quick] [--steps 6]
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import ncpkit  # noqa: E402
from ncpkit.nn import (DiffusionNet, ShapeTensors, bijectivity_loss, lie_loss,  # noqa: E402
                       orthogonality_loss, point_info_nce_loss, solve_fmap_torch)


# ---------------------------------------------------------------------- data
def load_shapes(data: Path, sizes, log):
    """Two shapes per size: FAUST_r 080/081 at 5k and simplified copies, else generated."""
    from ncpkit.geometry import compute_operators

    out = {}
    faust = None
    if (data / "FAUST_r").is_dir():
        from ncpkit.datasets.loaders import load_faust_r

        b = load_faust_r(data / "FAUST_r", split="test")
        faust = b.shapes[:2]
        log(f"FAUST_r: {[s.n_vertices for s in faust]} vertices")
    simplify = getattr(__import__("ncpkit.geometry", fromlist=["x"]), "simplify", None)
    for n in sizes:
        if faust is not None and n >= 4900:
            shapes, src = faust, "FAUST_r"
        elif faust is not None and simplify is not None:
            shapes = [simplify(s, n)[0] for s in faust]
            src = "FAUST_r simplified"
        else:
            from ncpkit.datasets import make_creatures

            shapes = list(make_creatures(2, n_vertices=n, random_state=0))
            shapes = [s if isinstance(s, ncpkit.Shape) else s for s in shapes]
            src = "make_creatures"
        t0 = time.perf_counter()
        tens = [ShapeTensors.from_operators(compute_operators(s, k=128), s) for s in shapes]
        log(f"{n}: {src}, {[s.n_vertices for s in shapes]} vertices, operators "
            f"{time.perf_counter() - t0:.1f} s")
        out[n] = (src, shapes, tens)
    return out


class _TorchSparse(ShapeTensors):
    """ShapeTensors whose stacked gradient is a plain torch sparse tensor (torch autograd)."""

    layout = "coo"

    @property
    def grad_xy(self):  # type: ignore[override]
        op = ShapeTensors.grad_xy.fget(self)  # SparseOperator (CSR)
        if self.layout == "csr":
            return op.matrix
        if not hasattr(self, "_coo"):
            self._coo = op.matrix.to_sparse_coo().coalesce()
        return self._coo


def variant(st: ShapeTensors, sparse: str) -> ShapeTensors:
    if sparse == "csr+T":
        return st
    cls = type(f"_TS_{sparse}", (_TorchSparse,), {"layout": "coo" if sparse == "coo" else "csr"})
    kw = {f: getattr(st, f) for f in st.__dataclass_fields__}
    return cls(**kw)


# ---------------------------------------------------------------------- one setup
def make_loss(kind, gen):
    k = 30  # fmap size of the unsupervised stage

    def loss_fn(F1, F2, st1, st2, p2p_12):
        if kind == "fmap":
            A1, A2 = st1.evecs_trans[:k] @ F1, st2.evecs_trans[:k] @ F2
            C12 = solve_fmap_torch(A1, A2, st1.evals[:k], st2.evals[:k], lam=1e-3)
            C21 = solve_fmap_torch(A2, A1, st2.evals[:k], st1.evals[:k], lam=1e-3)
            return (bijectivity_loss(C12, C21) + bijectivity_loss(C21, C12)
                    + orthogonality_loss(C12) + orthogonality_loss(C21))
        if kind == "lie-full":
            return lie_loss(F1, F2, p2p_12, st2.xyz, n_samples=None, chunk=None)
        if kind == "lie-sampled":
            return lie_loss(F1, F2, p2p_12, st2.xyz, n_samples=1024, chunk=256, generator=gen)
        if kind == "nce":
            return point_info_nce_loss(F1, F2, torch.arange(F1.shape[0]), p2p_12,
                                       n_samples=2048, generator=gen)
        raise ValueError(kind)

    return loss_fn


class Setup:
    """One configuration, stepped on demand (so that setups can be interleaved)."""

    def __init__(self, tens, sparse="csr+T", loss="fmap", threads=2, batch="loop"):
        from scipy.spatial import cKDTree

        self.threads, self.batch = threads, batch
        self.st1, self.st2 = (variant(t, sparse) for t in tens)
        self.net = DiffusionNet(random_state=0)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=1e-3)
        self.gen = torch.Generator().manual_seed(0)
        # a fixed "map" from shape 1 to shape 2 (nearest point in xyz), for p2p losses
        self.p2p = torch.as_tensor(cKDTree(self.st2.xyz.numpy()).query(self.st1.xyz.numpy())[1])
        self.loss_fn = make_loss(loss, self.gen)
        self.rec = {"forward": [], "loss": [], "backward": [], "optimizer": [], "step": [],
                    "step_cpu": []}

    def step(self, record=True):
        old = torch.get_num_threads()
        torch.set_num_threads(self.threads)
        try:
            net, st1, st2 = self.net, self.st1, self.st2
            self.opt.zero_grad(set_to_none=True)
            c0 = time.process_time()
            t0 = time.perf_counter()
            if self.batch == "loop":
                F1, F2 = net(None, st1), net(None, st2)
            else:
                F1, F2 = net.forward_many([(None, st1), (None, st2)])
            t1 = time.perf_counter()
            L = self.loss_fn(F1, F2, st1, st2, self.p2p)
            t2 = time.perf_counter()
            L.backward()
            t3 = time.perf_counter()
            self.opt.step()
            t4 = time.perf_counter()
            c4 = time.process_time()
        finally:
            torch.set_num_threads(old)
        if record:
            for key, v in zip(self.rec, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0, c4 - c0)):
                self.rec[key].append(1000 * v)

    def summary(self):
        return {k: statistics.median(v) for k, v in self.rec.items()}


def time_setups(tens, configs, steps=6, warmup=1):
    """Round-robin over the setups: step 1 of every setup, then step 2, ... so that a
    change of machine load (other processes) affects all of them alike."""
    setups = [Setup(tens, **cfg) for cfg in configs]
    for _ in range(warmup):
        for s in setups:
            s.step(record=False)
    for _ in range(steps):
        for s in setups:
            s.step()
    return [s.summary() for s in setups]


# ---------------------------------------------------------------------- accuracy
def accuracy_check(data_dir: Path, iters: int, train_vertices: int, log):
    """Train on a FAUST_r pair with the LIE loss on the ground-truth map, at full
    resolution and on simplified copies, then evaluate both at full resolution.

    Error: mean Euclidean distance x100 (unit-area shapes) between the nearest-neighbour
    feature map and the ground truth, over the 5000 template points.
    """
    from ncpkit.datasets.loaders import load_faust_r
    from ncpkit.geometry import compute_operators, simplify

    shapes = load_faust_r(data_dir / "FAUST_r", split="test").shapes[:2]
    full = [ShapeTensors.from_operators(compute_operators(s, k=128), s) for s in shapes]
    cs, ct = (torch.as_tensor(np.array(s.correspondence)) for s in shapes)
    rows = []
    for label, res in (("full", None), (f"simplified-{train_vertices}", train_vertices)):
        if res is None:
            tr, src_idx, tgt_idx = full, cs, ct
        else:
            small = [simplify(s, res, return_from_original=True) for s in shapes]
            tr = [ShapeTensors.from_operators(compute_operators(sm, k=128), sm)
                  for sm, _, _ in small]
            src_idx = torch.as_tensor(small[0][2])[cs]
            tgt_idx = torch.as_tensor(small[1][2])[ct]
        net = DiffusionNet(random_state=0)
        opt = torch.optim.Adam(net.parameters(), lr=1e-3)
        gen = torch.Generator().manual_seed(0)
        t0 = time.perf_counter()
        for _ in range(iters):
            opt.zero_grad(set_to_none=True)
            F1, F2 = net(None, tr[0]), net(None, tr[1])
            loss = lie_loss(F1[src_idx], F2, tgt_idx, tr[1].xyz, n_samples=1024, chunk=256,
                            generator=gen)
            loss.backward()
            opt.step()
        secs = time.perf_counter() - t0
        net.eval()
        with torch.no_grad():
            F1, F2 = net(None, full[0]), net(None, full[1])
            d = torch.cdist(F1[cs], F2)
            pred = d.argmin(1)
            X = full[1].xyz
            err = 100 * float((X[pred] - X[ct]).norm(dim=1).mean())
        log(f"accuracy  train={label:<16} iters={iters}  error x100 (eucl., full res) "
            f"{err:.2f}  train time {secs:.0f} s ({1000 * secs / max(iters, 1):.0f} ms/step)")
        rows.append({"dataset": "FAUST_r 080->081", "method": f"lie train={label}",
                     "metric": "mean_euclidean_error_x100_full_res", "value": round(err, 3),
                     "seconds": round(secs, 2), "iters": iters,
                     "ms_per_step": round(1000 * secs / max(iters, 1), 1)})
    return rows


# ---------------------------------------------------------------------- main
def machine_info():
    try:
        sys.path.insert(0, str(HERE))
        from _common import machine_info as mi  # type: ignore

        return mi()
    except Exception:
        return {"platform": platform.platform(), "cpu_count": os.cpu_count(),
                "python": platform.python_version(), "torch": torch.__version__}


def write_results(name, rows, argv):
    try:
        sys.path.insert(0, str(HERE))
        from _common import write_results as wr  # type: ignore

        return wr(name, rows, argv)
    except ImportError:
        out = HERE / "results" / f"{name}.json"
        out.parent.mkdir(exist_ok=True)
        out.write_text(json.dumps({
            "command": " ".join(["python"] + [os.path.relpath(a, HERE.parent)
                                               if a.endswith(".py") else a for a in argv]),
            "machine": machine_info(), "date": _dt.datetime.now().isoformat(timespec="seconds"),
            "rows": rows}, indent=1))
        return out


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=str(HERE.parent.parent / "shared" / "data"))
    ap.add_argument("--quick", action="store_true", help="1k shapes, few setups")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--accuracy-iters", type=int, default=None,
                    help="iterations of the full-vs-simplified accuracy check (0: skip)")
    ap.add_argument("--only-accuracy", action="store_true")
    args = ap.parse_args(argv)
    steps = args.steps or 3
    log = lambda m: print(m, flush=True)  # noqa: E731
    sizes = [] if args.only_accuracy else ([1000] if args.quick else [1000, 2000, 5000])
    data = load_shapes(Path(args.data), sizes, log)

    def configs(quick, n):
        # threads=1 by default: on a shared 2-core machine two torch threads collapse
        # when other processes compete (see the threads=2 row)
        c = [dict(sparse="coo", loss="fmap"),            # naive (reference code's choices)
             dict(sparse="coo", loss="lie-full"),        # naive soft-map loss
             dict(sparse="csr+T", loss="fmap"),
             dict(sparse="csr+T", loss="lie-sampled")]
        if not quick:
            c += [dict(sparse="csr", loss="fmap"),
                  dict(sparse="csr+T", loss="lie-full"),
                  dict(sparse="csr+T", loss="nce"),
                  dict(sparse="csr+T", loss="fmap", batch="many")]
            if n <= 1000:  # slow under load: measured once, at 1k
                c.append(dict(sparse="csr+T", loss="fmap", threads=2))
        return [{"threads": 1, "batch": "loop", **x} for x in c]

    rows = []
    hdr = f"{'n':>5} {'source':<20} {'sparse':<6} {'loss':<12} {'thr':>3} {'batch':<5} " \
          f"{'step ms':>8} {'cpu ms':>7} {'fwd':>7} {'loss':>7} {'bwd':>7} {'opt':>6}"
    log(hdr)
    for n in sizes:
        src, shapes, tens = data[n]
        cfgs = configs(args.quick, n)
        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        results = time_setups(tens, cfgs, steps=steps)
        secs = time.perf_counter() - t0
        load1 = os.getloadavg()[0]
        log(f"      (load average {load0:.1f} -> {load1:.1f} on {os.cpu_count()} cores)")
        for cfg, r in zip(cfgs, results):
            log(f"{n:>5} {src:<20} {cfg['sparse']:<6} {cfg['loss']:<12} {cfg['threads']:>3} "
                f"{cfg['batch']:<5} {r['step']:>8.0f} {r['step_cpu']:>7.0f} {r['forward']:>7.0f} "
                f"{r['loss']:>7.0f} "
                f"{r['backward']:>7.0f} {r['optimizer']:>6.1f}")
            method = f"diffusionnet-w128-b4-k128 sparse={cfg['sparse']} loss={cfg['loss']} " \
                     f"threads={cfg['threads']} batch={cfg['batch']}"
            for metric in ("step", "step_cpu", "forward", "loss", "backward", "optimizer"):
                rows.append({"dataset": f"{src} n={int(np.mean([s.n_vertices for s in shapes]))}",
                             "method": method, "metric": f"{metric}_ms",
                             "value": round(r[metric], 2), "seconds": round(secs, 2),
                             "n_vertices": n, "steps": steps,
                             "load_average": [round(load0, 2), round(load1, 2)], **cfg})
    acc_iters = args.accuracy_iters if args.accuracy_iters is not None else \
        (0 if args.quick else 30)
    torch.set_num_threads(1)
    if acc_iters and (Path(args.data) / "FAUST_r").is_dir():
        import ncpkit.geometry as _g

        if hasattr(_g, "simplify"):
            rows += accuracy_check(Path(args.data), acc_iters, 2000, log)
    name = "training_speed" + ("_quick" if args.quick else "") + \
        ("_accuracy" if args.only_accuracy else "")
    out = write_results(name, rows, [str(HERE / "training_speed.py")] + list(argv))
    log(f"wrote {out}")


if __name__ == "__main__":
    main()
