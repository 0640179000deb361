"""Noise impedance (paper Fig. 2 right): a network trained on a noisy map passes by a
better one.

One test pair of FAUST_r (default ``tr_reg_080 -> tr_reg_081``) or, with ``--dataset
SCAPE_r``, of SCAPE_r (whose ground truth is derived by a fit, see its PROVENANCE; the
supplement repeats the 50 % case on pairs of both). The supervision is the ground
truth on the vertices that carry it (the ``.vts`` rows: template point ``k`` matches
``s.correspondence[k]`` to ``t.correspondence[k]``), with 0 / 25 / 50 / 75 % of the rows
sent to uniformly random target vertices. A fresh DiffusionNet (xyz input, no
augmentation) is trained with PointInfoNCE on each (on ``--train-vertices`` simplified
copies, one thread); every ``--every`` steps the map induced on the full-resolution shapes
(nearest neighbours in feature space) is evaluated against the ground truth. The effect to
see: with noise, the error drops well below the input map's error before the network
starts to fit the noise and the error rises back.

``--denoise`` instead runs :class:`~ncpkit.estimators.PairDenoiser` (stopping on the cycle
loss, no ground truth) on a dense version of each noisy map (vertices without ground truth
take the target of their nearest vertex with it) and writes
``noise_impedance_denoiser.json``: does the cycle loss stop near the early minimum?

Rows: per noise level, ``input error`` (the supervision's own error), ``best error`` (the
lowest error along the way, and its step) and ``final error``; the curves (loss and error
against steps) are in each row's ``curve``. Also writes ``doc/noise_impedance.png``.

Usage::

    python benchmarks/noise_impedance.py [--data ../shared/data] [--n-iter 1000] [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import DEFAULT_DATA, print_table, start_run, write_results  # noqa: E402

#: Noise levels, drawn in this order from one RandomState(seed): --denoise draws them all so
#: that its noisy maps are the ones the curves were trained on.
DEFAULT_NOISE = [0.0, 0.25, 0.5, 0.75]
FIGURE = Path(__file__).resolve().parent.parent / "doc" / "noise_impedance.png"


def noisy_supervision(idx_t: np.ndarray, n_t: int, fraction: float,
                      rng: np.random.RandomState) -> np.ndarray:
    """The ground-truth targets with ``fraction`` of the rows sent to random vertices."""
    out = idx_t.copy()
    rows = rng.choice(len(out), int(round(fraction * len(out))), replace=False)
    out[rows] = rng.randint(0, n_t, len(rows))
    return out


def train_one(args, ts, tt, full_s, full_t, sup_s, sup_t, evaluate, seed: int) -> dict:
    """Train a fresh network with NCE on the pairs ``(sup_s, sup_t)`` (training resolution);
    ``evaluate(F_s, F_t)`` gives the error of the features on the full shapes."""
    import torch

    from ncpkit.nn import DiffusionNet, fit_network, point_info_nce_loss

    net = DiffusionNet(3, args.width, width=args.width, n_blocks=args.n_blocks,
                       random_state=seed)
    gen = torch.Generator().manual_seed(seed)
    sup_s, sup_t = torch.as_tensor(sup_s), torch.as_tensor(sup_t)
    errors = []

    def step(it: int):
        if it % args.every == 0 or it == args.n_iter - 1:  # the weights before this update
            with torch.no_grad():
                errors.append((it, evaluate(net(full_s.xyz, full_s).numpy(),
                                            net(full_t.xyz, full_t).numpy())))
        F_s, F_t = net(ts.xyz, ts), net(tt.xyz, tt)
        return point_info_nce_loss(F_s, F_t, sup_s, sup_t, tau=args.tau,
                                   n_samples=args.n_samples, generator=gen)

    res = fit_network(net, step, n_iter=args.n_iter, lr=args.lr, n_threads=args.threads)
    return {"loss": res.losses, "error": errors, "seconds": res.seconds}


def denoiser_rows(args, s, t, idx_s, targets_of, error) -> list[dict]:
    """PairDenoiser on the dense noisy maps: its stopping step and its map's error."""
    from scipy.spatial import cKDTree

    from ncpkit.estimators import PairDenoiser

    has_gt = np.unique(idx_s)
    nearest = has_gt[cKDTree(s.vertices[has_gt]).query(s.vertices)[1]]  # vertex -> gt vertex
    rows = []
    for fraction in args.noise:
        p2p = np.zeros(s.n_vertices, dtype=np.int64)
        p2p[idx_s] = targets_of[fraction]
        p2p = p2p[nearest]
        den = PairDenoiser(n_iter=args.n_iter, patience=args.patience, k=args.k,
                           width=args.width, n_blocks=args.n_blocks,
                           train_vertices=args.train_vertices, n_samples=args.n_samples,
                           tau=args.tau, lr=args.lr, random_state=args.seed,
                           n_threads=args.threads, track_error=True, track_every=args.every)
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            out = den.fit([s, t], {(0, 1): p2p}).match([s, t])[(0, 1)]
        tr = den.traces_[(0, 1)]
        it, err = np.asarray(tr["error"]).T
        row = {"dataset": args.dataset, "pair": f"{args.source} -> {args.target}",
               "method": f"PairDenoiser (NCE, cycle-loss stopping), {int(100 * fraction)} % "
                         "noise", "noise": fraction, "metric": "denoised map geodesic error x100",
               "value": error(out[idx_s]), "input_error": error(p2p[idx_s]),
               "stopped_at": tr["n_iter"], "best_iteration": tr["best_iteration"],
               "kept_input": tr["kept_input"],
               "best_error_along_the_way": float(err.min()),
               "best_error_iteration": int(it[int(np.argmin(err))]),
               "seconds": time.perf_counter() - t0,
               "curve": {"cycle_loss": tr["cycle_loss"], "loss": tr["loss"],
                         "error": [[int(a), float(b)] for a, b in tr["error"]]}}
        rows.append(row)
        print(f"noise {fraction:.2f}: input {row['input_error']:.2f}, denoised "
              f"{row['value']:.2f} (kept step {tr['best_iteration']}, stopped at "
              f"{tr['n_iter']}; best along the way {row['best_error_along_the_way']:.2f} at "
              f"{row['best_error_iteration']})", flush=True)
    return rows


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ncpkit.viz import save_figure

    fig, (ax_l, ax_e) = plt.subplots(1, 2, figsize=(10, 4))
    for r, color in zip(rows, plt.rcParams["axes.prop_cycle"].by_key()["color"]):
        label = f"{int(100 * r['noise'])} % noise (input {r['value']:.1f})"
        loss = np.asarray(r["curve"]["loss"])
        ax_l.plot(np.arange(len(loss)), loss, color=color, label=label, lw=1)
        it, err = np.asarray(r["curve"]["error"]).T
        ax_e.plot(it, err, color=color, label=label)
        ax_e.axhline(r["value"], color=color, ls=":", lw=1)
    ax_l.set_xlabel("iteration")
    ax_l.set_ylabel("NCE loss")
    ax_l.set_yscale("log")
    ax_e.set_xlabel("iteration")
    ax_e.set_ylabel("geodesic error x100 of the induced map")
    ax_e.set_yscale("log")
    for ax in (ax_l, ax_e):
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    fig.suptitle(f"Noise impedance, {rows[0]['pair']} (dotted: the input map's error)")
    save_figure(fig, path, overwrite=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--dataset", default="FAUST_r", choices=("FAUST_r", "SCAPE_r"),
                   help="test split the pair comes from (SCAPE_r: ground truth by a fit)")
    p.add_argument("--source", default="tr_reg_080")
    p.add_argument("--target", default="tr_reg_081")
    p.add_argument("--noise", type=float, nargs="+", default=DEFAULT_NOISE)
    p.add_argument("--n-iter", type=int, default=1000)
    p.add_argument("--every", type=int, default=20, help="steps between error evaluations")
    p.add_argument("--train-vertices", type=int, default=1000)
    p.add_argument("--k", type=int, default=128)
    p.add_argument("--width", type=int, default=128)
    p.add_argument("--n-blocks", type=int, default=4)
    p.add_argument("--n-samples", type=int, default=1000, help="NCE pairs per step")
    p.add_argument("--tau", type=float, default=0.07)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--quick", action="store_true", help="100 steps, 2 noise levels")
    p.add_argument("--no-figure", action="store_true")
    p.add_argument("--denoise", action="store_true",
                   help="PairDenoiser rows instead (noise_impedance_denoiser.json)")
    p.add_argument("--patience", type=int, default=100, help="PairDenoiser's (--denoise)")
    p.add_argument("--name", default=None,
                   help="results file stem (default noise_impedance[_quick|_denoiser])")
    args = p.parse_args(argv)
    if args.quick:
        args.n_iter, args.every, args.noise = 100, 10, [0.0, 0.5]
    if not start_run(args):
        return 2

    from ncpkit.datasets import load_faust_r, load_scape_r
    from ncpkit.fmaps import features_to_p2p
    from ncpkit.geometry import GeodesicCache, compute_operators, simplify
    from ncpkit.metrics import geodesic_errors_from_gt, ground_truth_pairs
    from ncpkit.nn import ShapeTensors

    t0 = time.perf_counter()
    loader = {"FAUST_r": load_faust_r, "SCAPE_r": load_scape_r}[args.dataset]
    data = loader(args.data / args.dataset, split="test")
    by_name = dict(zip(data.names, data.shapes))
    s, t = by_name[args.source], by_name[args.target]
    idx_s, idx_t = ground_truth_pairs(s, t)
    cache = GeodesicCache()

    def error(targets: np.ndarray) -> float:
        """Mean geodesic error x100 of ``targets`` for the template rows."""
        return 100.0 * float(geodesic_errors_from_gt(targets, idx_t, t, solver=cache).mean())

    def evaluate(F_s: np.ndarray, F_t: np.ndarray) -> float:
        return error(features_to_p2p(F_t, F_s)[idx_s])

    rng = np.random.RandomState(args.seed)
    if args.denoise:
        targets_of = {f: noisy_supervision(idx_t, t.n_vertices, f, rng)
                      for f in dict.fromkeys(DEFAULT_NOISE + args.noise)}
        rows = denoiser_rows(args, s, t, idx_s, targets_of, error)
        print_table([{k: v for k, v in r.items() if k != "curve"} for r in rows])
        write_results(args.name or "noise_impedance_denoiser", rows, argv)
        print(f"total {time.perf_counter() - t0:.0f} s")
        return 0
    small, tensors, from_orig = [], [], []
    for shape in (s, t):
        sm, _, f_o = simplify(shape, args.train_vertices, random_state=args.seed,
                              return_from_original=True)
        small.append(sm)
        from_orig.append(f_o)
        tensors.append(ShapeTensors.from_operators(compute_operators(sm, k=args.k),
                                                   sm.vertices))
    full = [ShapeTensors.from_operators(compute_operators(x, k=args.k), x.vertices)
            for x in (s, t)]
    prep = time.perf_counter() - t0
    print(f"prepared in {prep:.1f} s ({s.n_vertices} / {t.n_vertices} vertices, trained on "
          f"{small[0].n_vertices} / {small[1].n_vertices}, {len(idx_s)} ground-truth rows)")

    rows = []
    for fraction in args.noise:
        targets = noisy_supervision(idx_t, t.n_vertices, fraction, rng)
        input_error = error(targets)
        # the supervision at training resolution: each vertex to its simplified vertex
        run = train_one(args, tensors[0], tensors[1], full[0], full[1], from_orig[0][idx_s],
                        from_orig[1][targets], evaluate, args.seed)
        it, err = np.asarray(run["error"]).T
        best = int(np.argmin(err))
        row = {"dataset": args.dataset, "pair": f"{args.source} -> {args.target}",
               "method": f"NCE, {int(100 * fraction)} % noise", "noise": fraction,
               "metric": "input map geodesic error x100", "value": input_error,
               "best_error": float(err[best]), "best_iteration": int(it[best]),
               "final_error": float(err[-1]), "first_error": float(err[0]),
               "final_loss": float(run["loss"][-1]), "seconds": run["seconds"],
               "curve": {"loss": [float(x) for x in run["loss"]],
                         "error": [[int(a), float(b)] for a, b in run["error"]]}}
        rows.append(row)
        print(f"noise {fraction:.2f}: input {input_error:.2f}, best {err[best]:.2f} at step "
              f"{int(it[best])}, final {err[-1]:.2f} ({run['seconds']:.0f} s)", flush=True)
    print_table([{k: v for k, v in r.items() if k != "curve"} for r in rows])
    write_results(args.name or ("noise_impedance_quick" if args.quick else "noise_impedance"),
                  rows, argv)
    if not args.no_figure and not args.quick:
        plot(rows, FIGURE)
        print(f"wrote {FIGURE}")
    print(f"total {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
