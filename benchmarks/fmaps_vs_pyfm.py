"""ncpkit's functional-map engine against pyFM (``pip install pyfmaps``, benchmark only).

Same pairs (FAUST_r test shapes), same spectra (ncpkit's 128 eigenpairs and lumped mass,
injected into pyFM's meshes), same descriptors (100 WKS, L2-normalised on the surface):

* **solve**: the same energy at k=30. pyFM: ``FunctionalMapping.fit`` with the weights of
  its README (``w_descr=1, w_lap=1e-2, w_dcomm=1e-1``, resolvent Laplacian mask, its
  per-term normalisation, L-BFGS); ncpkit: ``DescriptorMatcher(solver="energy")`` (the
  same energy, reimplemented, solved exactly). The timed ncpkit solve includes building
  the descriptor operators of both shapes (the per-shape memo is cleared), as pyFM's
  does. The fmap error of ncpkit's closed form (squared-difference mask, ``lam=0.1``, no
  commutativity, the default solver) is reported as well.
* **ZoomOut**: 30 -> 100, step 1, dense (no subsampling), each from its own fmap.
* **fmap -> p2p**: the conversion of the same 100 x 100 map (ncpkit's ZoomOut output)
  by both libraries (agreement reported).

Errors are mean geodesic errors x100 after fmap + ZoomOut; times are sums over pairs and
reported as ratios ncpkit / pyFM (< 1: ncpkit is faster). Both run single-threaded
(``n_jobs=1``; set ``OPENBLAS_NUM_THREADS=1`` for BLAS) in the same process.

Usage::

    python benchmarks/fmaps_vs_pyfm.py [--data ../shared/data] [--quick] [--n-pairs 10]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from _common import DEFAULT_DATA, print_table, write_results  # noqa: E402

from ncpkit.datasets.loaders import load_faust_r  # noqa: E402
from ncpkit.estimators.baselines import DescriptorMatcher  # noqa: E402
from ncpkit.fmaps import fmap_to_p2p, zoomout  # noqa: E402
from ncpkit.geometry import compute_operators, wks  # noqa: E402
from ncpkit.metrics import GeodesicCache, mean_geodesic_error  # noqa: E402

K_PROC, K_FMAP, K_ZO = 128, 30, 100


def _pyfm_mesh(shape, ops):
    from pyFM.mesh import TriMesh

    m = TriMesh(np.array(shape.vertices), np.array(shape.faces))
    m.eigenvalues = np.array(ops.evals)
    m.eigenvectors = np.array(ops.evecs)
    m.mass = sp.diags(np.array(ops.mass)).tocsc()
    return m


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--quick", action="store_true", help="3 pairs")
    p.add_argument("--n-pairs", type=int, default=10)
    args = p.parse_args(argv)
    try:
        import pyFM  # noqa: F401
        from pyFM.functional import FunctionalMapping
        from pyFM.refine.zoomout import zoomout_refine as pyfm_zoomout
        from pyFM.spectral import FM_to_p2p as pyfm_fm_to_p2p
    except ImportError:
        print("pyFM is not installed (pip install pyfmaps); nothing to compare")
        return 0
    if not args.data.is_dir():
        print(f"data folder {args.data} not found; nothing to do")
        return 0
    b = load_faust_r(args.data, "test")
    shapes = b.shapes
    all_pairs = [(s, t) for s in range(len(shapes)) for t in range(s + 1, len(shapes))]
    n_pairs = 3 if args.quick else args.n_pairs
    pick = np.unique(np.linspace(0, len(all_pairs) - 1, n_pairs).round().astype(int))
    pairs = [all_pairs[i] for i in pick]
    used = sorted({i for pr in pairs for i in pr})
    ops = {i: compute_operators(shapes[i], k=K_PROC, gradients=False) for i in used}
    feats = {i: wks(ops[i].evals, ops[i].evecs, 100) for i in used}
    ours = DescriptorMatcher("wks", k=K_PROC, n_fmap=K_FMAP, solver="energy").fit(shapes)
    closed = DescriptorMatcher("wks", k=K_PROC, n_fmap=K_FMAP).fit(shapes)
    cache = GeodesicCache(max_bytes=4 * 2**30, disk=True)
    T = {key: 0.0 for key in ("solve_ours", "solve_pyfm", "zo_ours", "zo_pyfm",
                              "conv_ours", "conv_pyfm")}
    err = {"ours_fmap": [], "pyfm_fmap": [], "ours_zo": [], "pyfm_zo": [], "closed_fmap": []}
    t_closed = [0.0]
    per_pair = []
    agree = []
    # warm-up (imports, first-call costs) on the first pair, untimed
    s0, t0_ = pairs[0]
    ours.fmap(shapes[s0], shapes[t0_], feats[s0], feats[t0_], ops_s=ops[s0], ops_t=ops[t0_])
    warm = FunctionalMapping(_pyfm_mesh(shapes[t0_], ops[t0_]), _pyfm_mesh(shapes[s0], ops[s0]))
    warm.add_descriptors(feats[t0_].copy(), feats[s0].copy(), normalize=True)
    warm.fit(K=(K_FMAP, K_FMAP), w_descr=1e0, w_lap=1e-2, w_dcomm=1e-1, w_orient=0)
    pyfm_fm_to_p2p(np.eye(K_FMAP), ops[t0_].evecs, ops[s0].evecs, n_jobs=1)
    fmap_to_p2p(np.eye(K_FMAP), ops[t0_].evecs, ops[s0].evecs)
    for s, t in pairs:
        S, Tt, os_, ot = shapes[s], shapes[t], ops[s], ops[t]
        # ---- solve (shape 1 = t, shape 2 = s: C_ts and p2p_st = p2p_21)
        ours.__dict__.pop("_memo", None)  # time the descriptor operators too, as pyFM's
        t0 = time.perf_counter()
        C_o = ours.fmap(S, Tt, feats[s], feats[t], ops_s=os_, ops_t=ot)
        T["solve_ours"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        C_c = closed.fmap(S, Tt, feats[s], feats[t], ops_s=os_, ops_t=ot)
        t_closed[0] += time.perf_counter() - t0
        err["closed_fmap"].append(mean_geodesic_error(fmap_to_p2p(C_c, ot.evecs, os_.evecs),
                                                      S, Tt, solver=cache))

        model = FunctionalMapping(_pyfm_mesh(Tt, ot), _pyfm_mesh(S, os_))
        model.add_descriptors(feats[t].copy(), feats[s].copy(), normalize=True)
        t0 = time.perf_counter()
        model.fit(K=(K_FMAP, K_FMAP), w_descr=1e0, w_lap=1e-2, w_dcomm=1e-1, w_orient=0)
        T["solve_pyfm"] += time.perf_counter() - t0
        C_p = model.FM_12
        err["ours_fmap"].append(mean_geodesic_error(fmap_to_p2p(C_o, ot.evecs, os_.evecs), S,
                                                    Tt, solver=cache))
        err["pyfm_fmap"].append(mean_geodesic_error(
            pyfm_fm_to_p2p(C_p, ot.evecs, os_.evecs, n_jobs=1), S, Tt, solver=cache))
        # ---- ZoomOut, dense, 30 -> 100 (both include the final dense conversion)
        t0 = time.perf_counter()
        Cz_o, p2p_o = zoomout(C_o, ot.evecs, os_.evecs, k_final=K_ZO, mass2=os_.mass)
        T["zo_ours"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        Cz_p, p2p_p = pyfm_zoomout(C_p, ot.evecs, os_.evecs, nit=K_ZO - K_FMAP, step=1,
                                   A2=sp.diags(os_.mass).tocsc(), return_p2p=True, n_jobs=1)
        T["zo_pyfm"] += time.perf_counter() - t0
        err["ours_zo"].append(mean_geodesic_error(p2p_o, S, Tt, solver=cache))
        err["pyfm_zo"].append(mean_geodesic_error(p2p_p, S, Tt, solver=cache))
        # ---- conversion of the same 100 x 100 map
        t0 = time.perf_counter()
        q_o = fmap_to_p2p(Cz_o, ot.evecs, os_.evecs)
        T["conv_ours"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        q_p = pyfm_fm_to_p2p(Cz_o, ot.evecs, os_.evecs, n_jobs=1)
        T["conv_pyfm"] += time.perf_counter() - t0
        agree.append(float(np.mean(q_o == q_p)))
        per_pair.append({k_: round(float(v[-1]), 2) for k_, v in err.items()})
        per_pair[-1].update(pair=f"{S.name}-{Tt.name}", rel_diff_C=round(float(
            np.linalg.norm(C_o - C_p) / np.linalg.norm(C_p)), 4))
        print(f"pair {S.name}-{Tt.name}: fmap {err['ours_fmap'][-1]:.2f} / "
              f"{err['pyfm_fmap'][-1]:.2f}, +ZoomOut {err['ours_zo'][-1]:.2f} / "
              f"{err['pyfm_zo'][-1]:.2f} (ncpkit energy / pyFM); closed-form fmap "
              f"{err['closed_fmap'][-1]:.2f}", flush=True)

    ds = "FAUST_r"
    thr = os.environ.get("OPENBLAS_NUM_THREADS", "default")
    common = dict(n_pairs=len(pairs), k_fmap=K_FMAP, k_zoomout=K_ZO, openblas_threads=thr)
    rows = []
    for name, key, secs in (("ncpkit closed form (lam=0.1) WKS + FMAP", "closed_fmap",
                             t_closed[0]),):
        rows.append(dict(dataset=ds, method=name, metric="mean geodesic error x100",
                         value=round(float(np.mean(err[key])), 2), seconds=round(secs, 2),
                         **common))
    for lib, key in (("ncpkit energy", "ours"), ("pyFM", "pyfm")):
        rows.append(dict(dataset=ds, method=f"{lib} WKS + FMAP", metric="mean geodesic error x100",
                         value=round(float(np.mean(err[f"{key}_fmap"])), 2),
                         seconds=round(T[f"solve_{key}"], 2), **common))
        rows.append(dict(dataset=ds, method=f"{lib} WKS + FMAP + ZoomOut",
                         metric="mean geodesic error x100",
                         value=round(float(np.mean(err[f"{key}_zo"])), 2),
                         seconds=round(T[f"zo_{key}"], 2), **common))
        rows.append(dict(dataset=ds, method=f"{lib} fmap->p2p (k=100)", metric="seconds",
                         value=round(T[f"conv_{key}"], 3), seconds=round(T[f"conv_{key}"], 3),
                         **common))
    for step in ("solve", "zo", "conv"):
        name = {"solve": "fmap solve", "zo": "ZoomOut 30->100", "conv": "fmap->p2p"}[step]
        rows.append(dict(dataset=ds, method=f"time ratio ncpkit/pyFM: {name}", metric="ratio",
                         value=round(T[f"{step}_ours"] / max(T[f"{step}_pyfm"], 1e-12), 3),
                         seconds=round(T[f"{step}_ours"] + T[f"{step}_pyfm"], 2), **common))
    rows.append(dict(dataset=ds, method="fmap->p2p agreement ncpkit vs pyFM", metric="fraction",
                     value=round(float(np.mean(agree)), 5), seconds=0.0, **common))
    rows.append(dict(dataset=ds, method="per-pair errors (fmap, +ZoomOut)", metric="list",
                     value=None, seconds=0.0, pairs=per_pair, **common))
    print()
    print_table(rows, columns=["dataset", "method", "metric", "value", "seconds"])
    path = write_results("fmaps_vs_pyfm_quick" if args.quick else "fmaps_vs_pyfm", rows)
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
