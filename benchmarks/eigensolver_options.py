"""Where the eigensolve's time goes, and what other solvers would cost (issue 11, speed).

The operators' time at 5k vertices is about 80-90 % the ``k=128`` shift-invert eigensolve
(``doc/operators.md``), and halving it is the issue's speed goal. On FAUST_r
``tr_reg_080`` (one thread, ``--repeats`` runs, the fastest kept), this measures:

* ``ncpkit.geometry.laplacian.eigendecomposition`` as shipped (ARPACK ``eigsh`` handed a
  SuperLU solve of ``L - sigma M``, minimum-degree ordering);
* inside it: the number of solves ARPACK asks for and their total time (the rest is
  ARPACK's own Lanczos work: reorthogonalisation, restarts, Ritz vectors), and the time
  without eigenvectors (``return_eigenvectors=False``);
* ARPACK with more Lanczos vectors (``ncv``) and looser tolerances;
* a block Krylov solver without restarts (block size ``b``, full reorthogonalisation by
  matrix-matrix products, stopped when every wanted Ritz pair's residual is below 1e-10
  of its value): BLAS-3 where ARPACK is BLAS-2, but it needs more solves.

Each row gives the largest relative difference of the eigenvalues from the shipped
solver's (``eval_rel_diff``) and the smallest singular value of the M-inner products of
the two bases (``subspace_cos``: 1 when they span the same space). A figure below the
shipped solver's time at equal accuracy would be a candidate; see the note in
``doc/operators.md`` for what was found.

Usage::

    python benchmarks/eigensolver_options.py [--data ../shared/data] [--repeats 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as sla

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from _common import DEFAULT_DATA, print_table, start_run, write_results  # noqa: E402

from ncpkit.datasets.loaders import load_faust_r  # noqa: E402
from ncpkit.geometry import (eigendecomposition, laplacian_and_mass,  # noqa: E402
                             shift_invert_factor)

K = 128


def fastest(fn: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    """The fastest of ``repeats`` calls and the last result."""
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def arpack(L, mass, sigma, *, ncv=None, tol=0.0, vectors=True, counter=None):
    """ARPACK shift-invert as ``eigendecomposition`` calls it, optionally counting solves."""
    n = L.shape[0]
    lu = shift_invert_factor(L, mass, sigma)

    def solve(x):
        t0 = time.perf_counter()
        y = lu.solve(x)
        if counter is not None:
            counter[0] += 1
            counter[1] += time.perf_counter() - t0
        return y

    op = sla.LinearOperator((n, n), matvec=solve, dtype=np.float64)
    v0 = np.random.default_rng(0).uniform(0.5, 1.5, size=n)
    return sla.eigsh(L.tocsc(), k=K, M=sp.diags(mass, format="csc"), sigma=sigma,
                     which="LM", tol=tol, v0=v0, OPinv=op, ncv=ncv,
                     return_eigenvectors=vectors)


def block_krylov(L, mass, sigma, block, tol=1e-10, stats=None):
    """The ``K`` eigenpairs nearest ``sigma`` from one block Krylov space of the
    symmetric operator ``M^1/2 (L - sigma M)^-1 M^1/2`` (no restarts), grown until every
    wanted Ritz pair's residual is below ``tol`` times its value or the space reaches
    ``4 K + 2 block`` vectors."""
    n = L.shape[0]
    lu = shift_invert_factor(L, mass, sigma)
    sq = np.sqrt(mass)[:, None]
    n_blocks = min(n, 4 * K + 2 * block) // block
    U = np.empty((n, (n_blocks + 1) * block))
    T = np.zeros(((n_blocks + 1) * block,) * 2)
    U[:, :block] = np.linalg.qr(np.random.default_rng(0).standard_normal((n, block)))[0]
    solves = 0
    for j in range(n_blocks):
        a, b = j * block, (j + 1) * block
        W = sq * lu.solve(sq * U[:, a:b])
        solves += block
        H = U[:, :b].T @ W
        W -= U[:, :b] @ H
        H2 = U[:, :b].T @ W  # second pass: full reorthogonalisation
        W -= U[:, :b] @ H2
        Q, R = np.linalg.qr(W)
        T[:b, a:b] = H + H2
        T[b:b + block, a:b] = R
        U[:, b:b + block] = Q
        if b < K + 2 * block:
            continue
        Tb = 0.5 * (T[:b, :b] + T[:b, :b].T)
        theta, Y = scipy.linalg.eigh(Tb, subset_by_index=[b - K, b - 1])
        residual = np.linalg.norm(R @ Y[a:b], axis=0) / np.abs(theta)
        if residual.max() <= tol:
            break
    if stats is not None:
        stats.update(solves=solves, krylov_dim=b, max_residual=float(residual.max()))
    evals = sigma + 1.0 / theta
    return evals, (U[:, :b] @ Y) / sq


def compare(evals, evecs, ref_evals, ref_evecs, mass) -> dict:
    order = np.argsort(evals)
    evals = evals[order]
    rel = np.abs(evals - ref_evals) / np.maximum(ref_evals, 1e-2 * ref_evals[-1])
    out = {"eval_rel_diff": float(f"{rel.max():.2e}")}
    if evecs is not None:
        evecs = evecs[:, order]
        gram = ref_evecs.T @ (mass[:, None] * evecs)
        gram /= np.linalg.norm(evecs * np.sqrt(mass)[:, None], axis=0)[None, :]
        out["subspace_cos"] = float(np.linalg.svd(gram, compute_uv=False).min())
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--name", default="eigensolver_options")
    args = p.parse_args(argv)
    if not start_run(args):
        return 2
    from threadpoolctl import threadpool_limits

    shape = {s.name: s for s in load_faust_r(args.data / "FAUST_r").shapes}["tr_reg_080"]
    label = f"FAUST_r tr_reg_080 ({shape.n_vertices} vertices)"
    rows: list[dict] = []

    def row(method, seconds, **kw):
        rows.append({"dataset": label, "method": method, "metric": "seconds",
                     "value": round(seconds, 4), "seconds": round(seconds, 4), "k": K,
                     "threads": args.threads, "repeats": args.repeats, **kw})
        print(f"{method:<58} {seconds:7.3f} s  {kw}", flush=True)

    with threadpool_limits(args.threads):
        L, mass = laplacian_and_mass(shape)
        L = sp.csc_matrix(L)
        scale = float(np.median(L.diagonal() / mass))
        sigma = -1e-8 * scale  # eigendecomposition's first shift
        t_ref, (ref_evals, ref_evecs) = fastest(lambda: eigendecomposition(L, mass, K),
                                                args.repeats)
        row("eigendecomposition (shipped: ARPACK + SuperLU MMD)", t_ref)
        t_lu, lu = fastest(lambda: shift_invert_factor(L, mass, sigma), args.repeats)
        row("  its factorisation alone", t_lu, factor_nnz=int(lu.L.nnz + lu.U.nnz))
        counter = [0, 0.0]
        t, _ = fastest(lambda: arpack(L, mass, sigma, counter=counter), 1)
        row("  ARPACK eigsh, solves counted", t, solves=counter[0],
            solve_seconds=round(counter[1], 4),
            arpack_own_seconds=round(t - counter[1], 4))
        t, ev = fastest(lambda: arpack(L, mass, sigma, vectors=False), args.repeats)
        row("  ARPACK eigsh without eigenvectors", t, **compare(ev, None, ref_evals, None, mass))
        for ncv in (300, 384):
            t, (ev, V) = fastest(lambda: arpack(L, mass, sigma, ncv=ncv), args.repeats)
            row(f"ARPACK ncv={ncv} (default 2k+1 = {2 * K + 1})", t,
                **compare(ev, V, ref_evals, ref_evecs, mass))
        for tol in (1e-10, 1e-6):
            t, (ev, V) = fastest(lambda: arpack(L, mass, sigma, tol=tol), args.repeats)
            row(f"ARPACK tol={tol:g} (shipped: 0, machine precision)", t,
                **compare(ev, V, ref_evals, ref_evecs, mass))
        for block in (16, 32, 48):
            stats: dict = {}
            t, (ev, V) = fastest(lambda: block_krylov(L, mass, sigma, block, stats=stats),
                                 args.repeats)
            row(f"block Krylov b={block}, no restarts", t, **stats,
                **compare(ev, V, ref_evals, ref_evecs, mass))
    for r in rows:
        r["ratio_to_shipped"] = round(r["seconds"] / t_ref, 3)
    print_table(rows, columns=["method", "seconds", "ratio_to_shipped"])
    path = write_results(args.name, rows)
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
