"""Per-shape precompute cost of ncpkit.geometry, cold and cached, and geodesic accuracy.

Measured for shapes of ~1k, ~5k and ~20k vertices (FAUST_r ``tr_reg_080`` from
``--data``: simplified to 1k, as is at 5k, midpoint-subdivided to 20k; without the data,
a bumpy icosphere decimated to those sizes):

* seconds of each step, cold: Laplacian + mass, ``k`` eigenpairs, tangent frames +
  gradient operators, HKS + WKS (100 channels each);
* ``compute_operators`` cold (empty disk and memory cache), from the in-process cache
  (second call) and from the disk cache (memory cleared);
* peak memory of a cold ``compute_operators`` in a fresh process (peak resident set,
  ``VmHWM``, and its growth over the process after imports) and the peak of Python/numpy
  allocations (tracemalloc);
* the gradient operators built with a naive per-vertex Python loop vs the vectorised
  build, at ~5k vertices (same matrices, checked);
* the median / 95th-percentile relative error of each geodesic method against
  great-circle distances on a unit icosphere (2562 and 10242 vertices).

Usage::

    python benchmarks/operators.py [--data ../shared/data] [--quick] [--k 128]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import ncpkit  # noqa: E402
from ncpkit import Shape  # noqa: E402
from ncpkit.geometry import (  # noqa: E402
    GeodesicSolver,
    clear_laplacian_cache,
    clear_operator_cache,
    compute_operators,
    eigendecomposition,
    gradient_operators,
    hks,
    laplacian_and_mass,
    simplify,
    tangent_frames,
    wks,
)

from _common import DEFAULT_DATA, print_table, write_results  # noqa: E402


# ---------------------------------------------------------------------- shapes
def _bumpy_sphere(sub: int) -> Shape:
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=sub)
    v = np.asarray(m.vertices)
    r = 1 + 0.15 * np.sin(3 * v[:, 0]) * np.cos(2 * v[:, 1]) + 0.3 * v[:, 2] ** 2
    return Shape(v * r[:, None], m.faces, name="bumpy_sphere")


def make_shapes(data: Path, sizes):
    """``[(dataset label, Shape)]`` at roughly the requested vertex counts."""
    import trimesh

    src = data / "FAUST_r" / "vtx_5k" / "tr_reg_080.off"
    out = []
    if src.is_file():
        base = ncpkit.load_shape(src).normalized()
        for n in sizes:
            if n < base.n_vertices * 0.8:
                s, _ = simplify(base, n)
            elif n > base.n_vertices * 1.5:
                v, f = np.asarray(base.vertices), np.asarray(base.faces)
                while len(v) < 0.8 * n:
                    v, f = trimesh.remesh.subdivide(v, f)
                s = Shape(v, f, name=base.name)
            else:
                s = base
            out.append((f"FAUST_r/tr_reg_080 n={s.n_vertices}", s))
    else:
        base = _bumpy_sphere(6).normalized()  # 40962 vertices
        for n in sizes:
            s, _ = simplify(base, n)
            out.append((f"bumpy_sphere n={s.n_vertices}", s))
    return out


# ---------------------------------------------------------------------- timings
_LAST_CPU = [0.0]


def _t(fn, *a, **kw):
    """Call ``fn``; return (result, wall seconds). CPU seconds go to ``_LAST_CPU``."""
    c0 = time.process_time()
    t0 = time.perf_counter()
    res = fn(*a, **kw)
    _LAST_CPU[0] = time.process_time() - c0
    return res, time.perf_counter() - t0


def _vm_hwm_mib() -> float:
    """Peak resident set of this process (VmHWM; ru_maxrss survives exec on Linux and
    would report the parent's peak)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _peak_child(vertices, faces, k, queue):
    """Cold compute_operators in a fresh process: peak RSS before and after (MiB)."""
    ncpkit.set_cache_dir(None)
    shape = Shape(vertices, faces, name="child", validate=False)
    base = _vm_hwm_mib()
    compute_operators(shape, k, cache=False)
    queue.put((base, _vm_hwm_mib()))


def peak_rss_mib(shape: Shape, k: int):
    """(RSS peak before, RSS peak after) a cold compute_operators, in MiB."""
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_peak_child,
                    args=(np.array(shape.vertices), np.array(shape.faces), k, q))
    p.start()
    before, after = q.get()
    p.join()
    return float(before), float(after)


def bench_shape(label: str, shape: Shape, k: int, rows: list, cache_root: Path) -> None:
    n = shape.n_vertices
    extra = {"n_vertices": n, "k": k}

    def row(method, metric, value, seconds, cpu=None, **more):
        # "seconds" is wall time; "cpu_seconds" (this process, all threads) is steadier
        # on a machine shared with other jobs.
        r = {"dataset": label, "method": method, "metric": metric,
             "value": round(float(value), 6), "seconds": round(float(seconds), 6),
             **extra, **more}
        if cpu is not None:
            r["cpu_seconds"] = round(float(cpu), 6)
        rows.append(r)

    clear_laplacian_cache()
    (L, mass), t_lap = _t(laplacian_and_mass, shape)
    row("laplacian_and_mass", "seconds", t_lap, t_lap, _LAST_CPU[0])
    (evals, evecs), t_eig = _t(eigendecomposition, L, mass, k)
    row(f"eigendecomposition k={k}", "seconds", t_eig, t_eig, _LAST_CPU[0])
    frames, t_fr = _t(tangent_frames, shape)
    c_fr = _LAST_CPU[0]
    (gx, gy), t_gr = _t(gradient_operators, shape, frames)
    row("tangent_frames + gradient_operators", "seconds", t_fr + t_gr, t_fr + t_gr,
        c_fr + _LAST_CPU[0])
    _, t_desc = _t(lambda: (hks(evals, evecs, n_times=100), wks(evals, evecs, n_energies=100)))
    row("hks + wks (100 each)", "seconds", t_desc, t_desc, _LAST_CPU[0])

    # compute_operators: cold, memory hit, disk hit (fresh cache folder)
    ncpkit.set_cache_dir(cache_root / f"n{n}")
    clear_operator_cache()
    clear_laplacian_cache()
    ops, t_cold = _t(compute_operators, shape, k)
    row("compute_operators cold", "seconds", t_cold, t_cold, _LAST_CPU[0])
    ops2, t_mem = _t(compute_operators, shape, k)
    assert ops2 is ops
    row("compute_operators cached (memory)", "seconds", t_mem, t_mem, _LAST_CPU[0])
    clear_operator_cache()
    ops3, t_disk = _t(compute_operators, shape, k)
    assert np.array_equal(ops3.evecs, ops.evecs)
    row("compute_operators cached (disk)", "seconds", t_disk, t_disk, _LAST_CPU[0])
    row("compute_operators cold/disk", "speedup", t_cold / t_disk, t_cold)

    # memory: tracemalloc (numpy + Python) in this process, RSS growth in a fresh one
    clear_operator_cache()
    clear_laplacian_cache()
    tracemalloc.start()
    t0 = time.perf_counter()
    compute_operators(shape, k, cache=False)
    t_tm = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    row("compute_operators cold", "peak_tracemalloc_mib", peak / 2**20, t_tm)
    t0 = time.perf_counter()
    before, after = peak_rss_mib(shape, k)
    secs = time.perf_counter() - t0
    row("compute_operators cold (fresh process)", "peak_rss_mib", after, secs,
        rss_after_imports_mib=round(before, 1))
    row("compute_operators cold (fresh process)", "peak_rss_growth_mib", after - before, secs)


# ---------------------------------------------------------------------- naive gradients
def naive_gradient_operators(shape: Shape, frames: np.ndarray, regularization=1e-5):
    """The obvious per-vertex loop (what DiffusionNet's reference code does)."""
    import scipy.sparse as sp

    n = shape.n_vertices
    e = shape.edges
    nbrs = [[] for _ in range(n)]
    for i, j in e:
        nbrs[i].append(j)
        nbrs[j].append(i)
    v = shape.vertices
    rows, cols, vx, vy = [], [], [], []
    for i in range(n):
        nb = np.array(nbrs[i])
        vec = v[nb] - v[i]
        A = np.stack([vec @ frames[i, 0], vec @ frames[i, 1]], axis=1)
        AtA = A.T @ A
        AtA += regularization * 0.5 * np.trace(AtA) * np.eye(2)
        W = np.linalg.solve(AtA, A.T)  # (2, deg)
        rows += [i] * (len(nb) + 1)
        cols += list(nb) + [i]
        vx += list(W[0]) + [-W[0].sum()]
        vy += list(W[1]) + [-W[1].sum()]
    gx = sp.csr_matrix((vx, (rows, cols)), shape=(n, n))
    gy = sp.csr_matrix((vy, (rows, cols)), shape=(n, n))
    return gx, gy


def bench_naive_gradients(label: str, shape: Shape, rows: list) -> None:
    frames = tangent_frames(shape)
    (gx, gy), t_vec = _t(gradient_operators, shape, frames)
    c_vec = _LAST_CPU[0]
    (nx, ny), t_loop = _t(naive_gradient_operators, shape, frames)
    c_loop = _LAST_CPU[0]
    diff = max(abs(gx - nx).max(), abs(gy - ny).max())
    common = {"dataset": label, "n_vertices": shape.n_vertices}
    rows.append({**common, "method": "gradient_operators (vectorised)", "metric": "seconds",
                 "value": round(t_vec, 4), "seconds": round(t_vec, 4),
                 "cpu_seconds": round(c_vec, 4)})
    rows.append({**common, "method": "gradient_operators (per-vertex loop)",
                 "metric": "seconds", "value": round(t_loop, 4), "seconds": round(t_loop, 4),
                 "cpu_seconds": round(c_loop, 4), "max_abs_diff": float(diff)})
    rows.append({**common, "method": "gradient_operators loop/vectorised", "metric": "speedup",
                 "value": round(t_loop / t_vec, 2), "seconds": round(t_loop + t_vec, 4),
                 "cpu_speedup": round(c_loop / max(c_vec, 1e-9), 2)})


# ---------------------------------------------------------------------- geodesics
def bench_geodesics(subs, n_sources: int, rows: list) -> None:
    import trimesh

    methods = ["heat", "dijkstra"]
    try:
        import gdist  # noqa: F401

        methods.append("exact")
    except ImportError:
        pass
    for sub in subs:
        m = trimesh.creation.icosphere(subdivisions=sub)
        s = Shape(m.vertices, m.faces, name="unit_sphere")
        unit = s.vertices / np.linalg.norm(s.vertices, axis=1)[:, None]
        src = np.linspace(0, s.n_vertices - 1, n_sources).astype(np.int64)
        gt = np.arccos(np.clip(unit[src] @ unit.T, -1, 1))
        far = gt > 1e-9
        for method in methods:
            if method == "exact" and s.n_vertices > 5000:
                src_m = src[:3]  # exact geodesics are slow: fewer sources
            else:
                src_m = src
            d, secs = _t(GeodesicSolver(s, method).rows, src_m)
            g = gt[:len(src_m)]
            f = far[:len(src_m)]
            rel = np.abs(d - g)[f] / g[f]
            label = f"unit icosphere n={s.n_vertices}"
            base = {"dataset": label, "method": f"geodesics {method}",
                    "seconds": round(secs, 4), "n_vertices": s.n_vertices,
                    "n_sources": int(len(src_m)),
                    "seconds_per_source": round(secs / len(src_m), 5)}
            rows.append({**base, "metric": "median_rel_error",
                         "value": round(float(np.median(rel)), 5)})
            rows.append({**base, "metric": "p95_rel_error",
                         "value": round(float(np.percentile(rel, 95)), 5)})


# ---------------------------------------------------------------------- main
def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--quick", action="store_true", help="1k vertices, k=32 only")
    parser.add_argument("--k", type=int, default=None, help="eigenpairs (default 128)")
    args = parser.parse_args(argv)
    k = args.k or (32 if args.quick else 128)
    sizes = [1000] if args.quick else [1000, 5000, 20000]
    rows: list = []
    with tempfile.TemporaryDirectory(prefix="ncpkit-bench-") as tmp:
        shapes = make_shapes(args.data, sizes)
        for label, shape in shapes:
            print(f"[operators] {label} k={k}", flush=True)
            bench_shape(label, shape, k, rows, Path(tmp))
        grad_shape = shapes[0] if args.quick else shapes[1]
        print(f"[gradients] naive loop vs vectorised on {grad_shape[0]}", flush=True)
        bench_naive_gradients(*grad_shape, rows)
        print("[geodesics] unit sphere", flush=True)
        bench_geodesics([3] if args.quick else [4, 5], 5 if args.quick else 20, rows)
    print_table(rows, columns=["dataset", "method", "metric", "value", "seconds",
                               "cpu_seconds"])
    name = "operators_quick" if args.quick else "operators"
    path = write_results(name, rows, sys.argv if argv is None else [__file__] + list(argv))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
