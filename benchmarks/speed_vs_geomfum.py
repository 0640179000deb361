"""ncpkit against geomfum 1.0 (``pip install geomfum``, benchmark only), side by side.

One process, ``--threads`` threads (torch and BLAS, default 1), on FAUST_r ``tr_reg_080``
(5k vertices) and a 1k-vertex simplified copy (``ncpkit.geometry.simplify``); the pair
for the maps is ``tr_reg_080 -> tr_reg_081`` (and its 1k copies). Each time is the
median of ``--repeats`` runs after one untimed warm-up (ZoomOut: ``--zoomout-repeats``
runs, no warm-up).

1. **operators** (k=128, with gradients): ``ncpkit.geometry.compute_operators`` with every
   cache off, plus ``ShapeTensors.from_operators`` (the tensors its DiffusionNet takes),
   against geomfum's ``DiffusionnetFeatureExtractor._get_operators`` on a fresh
   ``TriangleMesh`` (Laplacian, spectrum, gradient matrix, frames, torch tensors).
2. **one DiffusionNet training step** (4 blocks x 128, xyz input, 128 outputs, no dropout,
   loss = sum of squared outputs, forward + backward + Adam): ``ncpkit.nn.DiffusionNet``
   on ``ShapeTensors``; geomfum's ``DiffusionnetFeatureExtractor`` called on its mesh
   (operators cached on the mesh after the warm-up) and its network alone on the
   tensors it precomputed.
3. **fmap solve** (k=30 and 100) from the same 100 WKS descriptors (ncpkit's, projected
   on ncpkit's basis, injected into geomfum's meshes), the same energy
   ``1/2 ||C A - B||^2 + lam/2 sum_ij (mu2_i - mu1_j)^2 C_ij^2`` with ``lam = 0.1``:
   ``ncpkit.fmaps.solve_fmap`` (exact, row-separable) against geomfum's
   ``SpectralDescriptorPreservation + LBCommutativityEnforcing`` (its mask is normalised
   to sum 1, so its weight is ``lam * sum(mask)``) minimised with L-BFGS-B from zeros
   as its ``ScipyMinimize`` does (called through scipy directly: geomfum's optimisation
   module imports geomstats, which does not import with numpy >= 2.4). Reported: both
   energies, ``||C_gf - C_ncp|| / ||C_ncp||`` and
   the geodesic errors of both maps (ncpkit's conversion for both).
4. **ZoomOut 30 -> 100**, step 1, dense, from ncpkit's k=30 map, final p2p included:
   ``ncpkit.fmaps.zoomout`` against geomfum's ``ZoomOut`` (its defaults: least-squares
   fmap from p2p; and with ``FmFromP2pConverter(pseudo_inverse=True)``, the mass-weighted
   projection ncpkit uses) + ``P2pFromFmConverter``. Reported: geodesic errors (x100) of
   the maps, on the 5k pair with ground truth.

Rows: ``seconds`` is the median time; ratio rows give ncpkit / geomfum (the goal of
issue 11: <= 0.5). The machine may be shared: rerun for noise.

Usage::

    python benchmarks/speed_vs_geomfum.py [--data ../shared/data] [--threads 1] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings
from pathlib import Path
from typing import Any, Callable

import numpy as np
import scipy.sparse as sp
from scipy.optimize import minimize

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from _common import DEFAULT_DATA, print_table, start_run, write_results  # noqa: E402

import ncpkit  # noqa: E402
from ncpkit.datasets.loaders import load_faust_r  # noqa: E402
from ncpkit.fmaps import fmap_to_p2p, solve_fmap, zoomout  # noqa: E402
from ncpkit.geometry import compute_operators, simplify, wks  # noqa: E402
from ncpkit.geometry.laplacian import eigendecomposition, laplacian_and_mass  # noqa: E402
from ncpkit.metrics import GeodesicCache, mean_geodesic_error  # noqa: E402

K_OPS, LAM = 128, 0.1


def timed(fn: Callable[[], Any], repeats: int, warmup: bool = True) -> tuple[float, Any]:
    """Median seconds of ``repeats`` calls (after one untimed warm-up), the last result."""
    out = fn() if warmup else None
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def _row(rows, label, method, metric, value, seconds, **kw):
    rows.append(dict(dataset=f"FAUST_r {label}", method=method, metric=metric,
                     value=None if value is None else round(float(value), 6),
                     seconds=round(float(seconds), 5), **kw))


def _ratio(rows, label, what, ours, theirs, **kw):
    _row(rows, label, f"time ratio ncpkit/geomfum: {what}", "ratio", ours / theirs,
         ours + theirs, goal=0.5, **kw)


def _gf_mesh(shape, ops=None):
    """A geomfum TriangleMesh of ``shape``; with ``ops``, ncpkit's Laplacian, mass and
    eigenbasis injected (the same basis for both libraries)."""
    from geomfum.basis import LaplaceEigenBasis
    from geomfum.shape import TriangleMesh

    mesh = TriangleMesh(np.asarray(shape.vertices, dtype=np.float64),
                        np.asarray(shape.faces, dtype=np.int64))
    if ops is not None:
        mesh.laplacian._stiffness_matrix = sp.csc_matrix(ops.L)
        mesh.laplacian._mass_matrix = sp.diags(ops.mass).tocsc()
        mesh.set_basis(LaplaceEigenBasis(mesh, ops.evals, ops.evecs))
    return mesh


def bench_operators(rows, label, shape, repeats):
    from geomfum.wrap.diffusionnet import DiffusionnetFeatureExtractor

    from ncpkit.nn import ShapeTensors

    def ours():
        ncpkit.clear_caches()
        ops = compute_operators(shape, k=K_OPS, gradients=True, cache=False)
        return ShapeTensors.from_operators(ops, shape)

    ext = DiffusionnetFeatureExtractor(k=K_OPS, dropout=False)
    t_o, _ = timed(ours, repeats)
    # where ncpkit's time goes: the eigensolver (ARPACK shift-invert) against the rest
    L, mass = laplacian_and_mass(shape)
    t_eig, _ = timed(lambda: eigendecomposition(L, mass, K_OPS), repeats)
    _row(rows, label, "ncpkit eigendecomposition alone (k=128, shift-invert eigsh)", "seconds",
         t_eig, t_eig, share_of_operators=round(t_eig / t_o, 3))
    t_g, _ = timed(lambda: ext._get_operators(_gf_mesh(shape), k=K_OPS), repeats)
    _row(rows, label, "ncpkit compute_operators + ShapeTensors", "seconds", t_o, t_o)
    _row(rows, label, "geomfum DiffusionNet _get_operators", "seconds", t_g, t_g)
    _ratio(rows, label, "operators k=128 + gradients", t_o, t_g)


def bench_training(rows, label, shape, repeats):
    import torch
    from geomfum.wrap.diffusionnet import DiffusionnetFeatureExtractor

    from ncpkit.nn import DiffusionNet, ShapeTensors

    st = ShapeTensors.from_operators(compute_operators(shape, k=K_OPS), shape)
    torch.manual_seed(0)
    net = DiffusionNet(3, 128, width=128, n_blocks=4, dropout=False)
    ext = DiffusionnetFeatureExtractor(in_channels=3, out_channels=128, hidden_channels=128,
                                       n_block=4, dropout=False, k=K_OPS)
    mesh = _gf_mesh(shape)

    def step(model, forward):
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)

        def run():
            opt.zero_grad()
            loss = (forward() ** 2).sum()
            loss.backward()
            opt.step()
            return float(loss)
        return run

    t_o, _ = timed(step(net, lambda: net(None, st)), repeats)
    t_e, _ = timed(step(ext, lambda: ext(mesh)), repeats)
    frames, mass, L, evals, evecs, gx, gy = ext._get_operators(mesh, k=K_OPS)
    v = torch.as_tensor(mesh.vertices, dtype=torch.float32)[None]
    f = torch.as_tensor(mesh.faces, dtype=torch.float32)[None]
    args = [a.unsqueeze(0).to(torch.float32) for a in (frames, mass, L, evals, evecs, gx, gy)]
    t_n, _ = timed(step(ext.model, lambda: ext.model(v, f, None, *args)), repeats)
    _row(rows, label, "ncpkit DiffusionNet step", "seconds", t_o, t_o)
    _row(rows, label, "geomfum DiffusionnetFeatureExtractor step", "seconds", t_e, t_e)
    _row(rows, label, "geomfum DiffusionNet (network alone) step", "seconds", t_n, t_n)
    _ratio(rows, label, "training step vs feature extractor", t_o, t_e)
    _ratio(rows, label, "training step vs network alone", t_o, t_n)
    # the floor: the step's dense arithmetic against this machine's matmul rate
    n, C, k = shape.n_vertices, 128, K_OPS
    forward = 4 * (4 * n * k * C + 18 * n * C * C) + 2 * n * 3 * C + 2 * n * C * C
    flops = 3 * forward  # backward: about twice the forward's products
    a, b = torch.randn(n, 3 * C), torch.randn(3 * C, C)
    t_mm, _ = timed(lambda: [torch.mm(a, b) for _ in range(20)], repeats)
    rate = 20 * 2 * n * 3 * C * C / t_mm
    _row(rows, label, "dense matmul rate of this machine ((n, 384) x (384, 128), float32)",
         "GFLOP/s", rate / 1e9, t_mm)
    _row(rows, label, "ncpkit DiffusionNet step: dense arithmetic rate", "GFLOP/s",
         flops / t_o / 1e9, t_o, step_gflop=round(flops / 1e9, 2),
         share_of_matmul_rate=round(flops / t_o / rate, 3),
         seconds_at_matmul_rate=round(flops / rate, 4),
         seconds_for_half_of_geomfum=round(0.5 * t_e, 4))


def _spectral(ops, feats, k):
    return ops.evecs[:, :k].T @ (ops.mass[:, None] * feats)


def bench_fmaps(rows, label, pair, repeats, cache, zo_repeats):
    """Sections 3 and 4 on ``pair = (source, target)`` (shape 2 = source, 1 = target)."""
    from geomfum.convert import FmFromP2pConverter
    from geomfum.functional_map import (FactorSum, LBCommutativityEnforcing,
                                        SpectralDescriptorPreservation)
    from geomfum.convert import P2pFromFmConverter
    from geomfum.refine import ZoomOut

    src, tgt = pair
    o2, o1 = (compute_operators(s, k=K_OPS) for s in pair)
    f2, f1 = (wks(o.evals, o.evecs, 100) for o in (o2, o1))
    m2, m1 = _gf_mesh(src, o2), _gf_mesh(tgt, o1)
    gt = src.correspondence is not None and tgt.correspondence is not None
    C30 = None
    for k in (30, 100):
        A, B = _spectral(o1, f1, k), _spectral(o2, f2, k)
        mu1, mu2 = o1.evals[:k], o2.evals[:k]
        mask_sum = float(np.sum((mu2[:, None] - mu1[None, :]) ** 2))

        def ours():
            return solve_fmap(A, B, mu1, mu2, lam_lap=LAM, mask="squared_difference")

        b1, b2 = m1.basis.truncate(k), m2.basis.truncate(k)

        def theirs():
            objective = FactorSum([
                SpectralDescriptorPreservation(A.T, B.T, weight=1.0),
                LBCommutativityEnforcing.from_bases(b1, b2, weight=LAM * mask_sum)])
            # what geomfum's ScipyMinimize(method="L-BFGS-B").minimize does (that module
            # imports geomstats, which does not import with numpy >= 2.4)
            res = minimize(lambda x: objective(x.reshape(k, k)), np.zeros(k * k),
                           jac=lambda x: objective.gradient(x.reshape(k, k)).ravel(),
                           method="L-BFGS-B")
            return res.x.reshape(k, k), objective

        t_o, C_o = timed(ours, repeats)
        t_g, (C_g, objective) = timed(theirs, repeats)
        if k == 30:
            C30 = C_o
        rel = np.linalg.norm(C_g - C_o) / np.linalg.norm(C_o)
        extra = dict(k=k, rel_diff_C=round(float(rel), 6),
                     energy_ncpkit=float(objective(C_o)), energy_geomfum=float(objective(C_g)))
        if gt:
            for name, C in (("ncpkit", C_o), ("geomfum", C_g)):
                p2p = fmap_to_p2p(C, o1.evecs[:, :k], o2.evecs[:, :k])
                extra[f"error_{name}"] = round(mean_geodesic_error(p2p, src, tgt, solver=cache), 3)
        _row(rows, label, f"ncpkit solve_fmap k={k}", "seconds", t_o, t_o, **extra)
        _row(rows, label, f"geomfum fmap solve (L-BFGS-B) k={k}", "seconds", t_g, t_g, **extra)
        _ratio(rows, label, f"fmap solve k={k}", t_o, t_g, **extra)

    def ours_zo():
        return zoomout(C30, o1.evecs, o2.evecs, k_final=100, mass2=o2.mass)

    def gf_zo(pinv):
        def run():
            zo = ZoomOut(nit=70, step=1,
                         fm_from_p2p_converter=FmFromP2pConverter(pseudo_inverse=pinv))
            C = zo(C30, m1.basis, m2.basis)
            return C, np.asarray(P2pFromFmConverter()(C, m1.basis, m2.basis))
        return run

    t_o, (_, p_o) = timed(ours_zo, zo_repeats, warmup=False)
    errs = {}
    if gt:
        errs["error_ncpkit"] = round(mean_geodesic_error(p_o, src, tgt, solver=cache), 3)
    _row(rows, label, "ncpkit zoomout 30->100", "seconds", t_o, t_o, **errs)
    for pinv, name in ((False, "defaults (lstsq)"), (True, "pseudo_inverse=True")):
        t_g, (_, p_g) = timed(gf_zo(pinv), zo_repeats, warmup=False)
        e = dict(errs)
        if gt:
            e["error_geomfum"] = round(mean_geodesic_error(p_g, src, tgt, solver=cache), 3)
        e["p2p_agreement"] = round(float(np.mean(p_g == p_o)), 4)
        _row(rows, label, f"geomfum ZoomOut 30->100, {name}", "seconds", t_g, t_g, **e)
        _ratio(rows, label, f"ZoomOut 30->100 vs geomfum {name}", t_o, t_g, **e)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--zoomout-repeats", type=int, default=1,
                   help="ZoomOut runs (no warm-up: a dense 5k ZoomOut takes tens of s)")
    p.add_argument("--sizes", nargs="+", default=["5k", "1k"], choices=["5k", "1k"])
    p.add_argument("--sections", nargs="+", default=["operators", "training", "fmaps"],
                   choices=["operators", "training", "fmaps"])
    p.add_argument("--name", default="speed_vs_geomfum")
    args = p.parse_args(argv)
    if not start_run(args):
        return 2
    try:
        import geomfum
    except ImportError:
        print("geomfum is not installed: pip install geomfum (or the bench extra)")
        return 2
    from threadpoolctl import threadpool_limits

    warnings.filterwarnings("ignore")  # geomfum's sparse-tensor and logging chatter
    cache = GeodesicCache(max_bytes=4 * 2**30, disk=True)
    b = load_faust_r(args.data / "FAUST_r")
    by_name = {s.name: s for s in b.shapes}
    s5, t5 = by_name["tr_reg_080"], by_name["tr_reg_081"]
    shapes = {"5k": (s5, t5)}
    if "1k" in args.sizes:
        shapes["1k"] = tuple(simplify(s, 1000, random_state=0)[0] for s in (s5, t5))
    rows: list[dict] = []
    with threadpool_limits(args.threads):
        for label in args.sizes:
            src, tgt = shapes[label]
            label = f"{label} ({src.n_vertices} vertices)"
            print(f"== {label}", flush=True)
            if "operators" in args.sections:
                old = ncpkit.get_cache_dir()
                ncpkit.set_cache_dir(None)
                try:
                    bench_operators(rows, label, src, args.repeats)
                finally:
                    ncpkit.set_cache_dir(old)
            if "training" in args.sections:
                bench_training(rows, label, src, args.repeats)
            if "fmaps" in args.sections:
                bench_fmaps(rows, label, (src, tgt), args.repeats, cache,
                            args.zoomout_repeats)
            print_table([r for r in rows if r["dataset"] == f"FAUST_r {label}"],
                        columns=["method", "value", "seconds"])
    for r in rows:
        r.update(threads=args.threads, repeats=args.repeats,
                 geomfum=geomfum.__version__ if hasattr(geomfum, "__version__") else "1.0.0")
    path = write_results(args.name, rows)
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
