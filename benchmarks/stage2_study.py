"""Stage 2 from saved stage-1 maps: collection training (NCP-UN's stage 2 on the test
collection's own maps) against per-pair test-time denoising, the stage-2 loss ablation and
the independence from stage 1 (paper Sec. 4.1-4.2, 5.1.2; supplement ``indep_stage1``,
``indep_arch_loss``).

1. **Stage-1 maps, computed once and saved.** For ``--dataset`` (SMAL_r or FAUST_r) and
   ``--stage1``:

   * ``deep``: :class:`~ncpkit.estimators.UnsupervisedFMapMatcher` trained on the dataset's
     training split (``--n-iter1`` steps, ``clip_grad=1.0``, ``--train-vertices``), as in
     ``ncp_meshes.py``;
   * ``wks``: WKS + functional map (:class:`~ncpkit.estimators.DescriptorMatcher`, nothing
     trained);
   * ``wks_zoomout``: the same refined by ZoomOut to ``--zoomout``.

   Its maps of every test pair ``s < t`` (SMAL_r 136, FAUST_r 190) are written to
   ``<ncpkit cache>/benchmark_maps/`` with the command and seconds that made them, and
   read back by every later run with the same settings. With ``--align`` (the default) the
   shapes are first turned to one heading about the up axis by ``AxisAligner`` fitted on the
   training split (label-free, as ``ncp_meshes.py --align``); the aligned test vertices
   are saved with the maps.
2. **Stage 2 from those maps** (``--methods``), on the test collection itself, no labels
   (the paper's "first configuration", Sec. 4.1):

   * ``collection-<loss>``: :class:`~ncpkit.estimators.NCPRefiner` fitted on all the saved
     maps (``--n-iter2`` steps), maps by nearest neighbours;
   * ``pair-<loss>``: :class:`~ncpkit.estimators.PairDenoiser`, one fresh network per pair
     (at most ``--denoise-iter`` steps, patience ``--patience`` on the hard cycle loss).

   ``<loss>`` is ``nce``, ``lie`` or ``fmap``.

Scored on ``--eval-pairs`` (``all``, or ``20``: 20 evenly spread pairs of the sorted list,
the fixed subset the ablations use). Rows: the input maps ("supervision") and each method,
with the mean geodesic error x100 (heat geodesics, unit area), the Dirichlet energy of the
maps (:func:`~ncpkit.metrics.map_smoothness`, mean over pairs) and the wall seconds of the
method (training and maps; the stage-1 seconds are in the ``stage1_seconds`` field).

Usage::

    python benchmarks/stage2_study.py --dataset SMAL_r --stage1 deep \\
        --methods collection-nce pair-nce --eval-pairs all --threads 1 --name NAME
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import DEFAULT_DATA, print_table, start_run, write_results  # noqa: E402
from ncp_meshes import Runner, _Fixed, align  # noqa: E402

#: Paper figures (SMAL_r, from GeomFMaps' stage 1 at 7.8 except where stated).
PAPER = {("SMAL_r", "deep", "supervision"): 7.8, ("SMAL_r", "deep", "collection-lie"): 6.0,
         ("SMAL_r", "deep", "pair-nce"): 6.4}


def test_pairs(n: int) -> list[tuple[int, int]]:
    return [(s, t) for s in range(n) for t in range(s + 1, n)]


def eval_pairs(pairs: list, which: str) -> list:
    if which == "all":
        return pairs
    n = int(which)
    return [pairs[i] for i in np.unique(np.linspace(0, len(pairs) - 1, n).round().astype(int))]


def _load(args):
    from ncpkit.datasets import load_faust_r, load_smal_r

    loader = {"SMAL_r": load_smal_r, "FAUST_r": load_faust_r}[args.dataset]
    train = loader(args.data / args.dataset, split="train").shapes
    test = loader(args.data / args.dataset, split="test").shapes
    return train, test


def stage1_key(args) -> str:
    fields = {"dataset": args.dataset, "stage1": args.stage1, "align": args.align,
              "seed": args.seed, "version": 1}
    if args.stage1 == "deep":
        fields.update(n_iter1=args.n_iter1, train_vertices=args.train_vertices)
        if args.mask != "resolvent":  # the saved maps so far were all made with it
            fields.update(mask=args.mask)
    if args.stage1 == "wks_zoomout":
        fields.update(zoomout=args.zoomout)
    blob = json.dumps(fields, sort_keys=True).encode()
    return f"{args.dataset}_{args.stage1}_{hashlib.sha1(blob).hexdigest()[:10]}"


def stage1_maps(run: Runner, args):
    """The test shapes (aligned when asked) and the stage-1 maps of every pair s < t:
    computed once, then read from the cache folder."""
    from ncpkit import get_cache_dir
    from ncpkit.estimators import DescriptorMatcher, UnsupervisedFMapMatcher

    train, test = _load(args)
    folder = Path(get_cache_dir() or Path.home() / ".cache" / "ncpkit") / "benchmark_maps"
    path = folder / f"{stage1_key(args)}.npz"
    pairs = test_pairs(len(test))
    if path.exists():
        z = np.load(path, allow_pickle=False)
        info = json.loads(str(z["info"]))
        if args.align:
            test = [s.with_vertices(z[f"v{i}"]) for i, s in enumerate(test)]
        maps = {p: z[f"m{p[0]}_{p[1]}"] for p in pairs}
        print(f"stage-1 maps read from {path} (made by: {info['command']})", flush=True)
        return test, maps, info
    t0 = time.perf_counter()
    if args.align:
        train, (test,) = align(run, train, [test])
    t_align = time.perf_counter() - t0
    t0 = time.perf_counter()
    if args.stage1 == "deep":
        m = UnsupervisedFMapMatcher(n_iter=args.n_iter1, clip_grad=1.0, k=128,
                                    mask=args.mask, train_vertices=args.train_vertices,
                                    random_state=args.seed, n_threads=args.threads,
                                    verbose=args.verbose).fit(train)
    else:
        m = DescriptorMatcher(descriptor="wks", n_fmap=30, zoomout_subsample=2000,
                              zoomout=args.zoomout if args.stage1 == "wks_zoomout" else None
                              ).fit(test)
    got = m.match(test, pairs)
    maps = {p: np.asarray(got[p]) for p in pairs}
    seconds = time.perf_counter() - t0
    info = {"command": "python " + " ".join(sys.argv), "stage1": args.stage1,
            "stage1_seconds": round(seconds, 1), "align_seconds": round(t_align, 1),
            "n_iter": getattr(m, "n_iter_", 0)}
    folder.mkdir(parents=True, exist_ok=True)
    arrays = {f"m{s}_{t}": v for (s, t), v in maps.items()}
    if args.align:
        arrays.update({f"v{i}": s.vertices for i, s in enumerate(test)})
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, info=json.dumps(info), **arrays)
    tmp.replace(path)
    print(f"stage 1 ({args.stage1}) maps of {len(pairs)} pairs in {seconds:.0f} s, saved to "
          f"{path}", flush=True)
    return test, maps, info


def smoothness(maps, shapes, pairs) -> dict:
    """Row fields: the mean Dirichlet energy of the maps and its value per pair."""
    from ncpkit.metrics import map_smoothness

    e = [map_smoothness(maps[p], shapes[p[0]], shapes[p[1]]) for p in pairs]
    return {"dirichlet": float(np.mean(e)), "dirichlet_per_pair": [round(v, 3) for v in e]}


def run_method(method: str, args, test, maps, pairs):
    """Fit and match; returns (maps on ``pairs``, seconds, extra row fields)."""
    from ncpkit.estimators import NCPRefiner, PairDenoiser

    kind, loss = method.split("-")
    net = dict(k=128, train_vertices=args.train_vertices, random_state=args.seed,
               n_threads=args.threads, verbose=args.verbose)
    t0 = time.perf_counter()
    extra: dict = {"loss": loss}
    if kind == "collection":
        est = NCPRefiner(loss=loss, n_iter=args.n_iter2, **net).fit(test, maps)
        extra.update(n_iter=est.n_iter_, n_train_pairs=est.n_train_pairs_,
                     cycle_error=getattr(est, "cycle_error_", None),
                     supervision_cycle_error=getattr(est, "supervision_cycle_error_", None))
        got = est.match(test, pairs)
        out = {p: np.asarray(got[p]) for p in pairs}
    elif kind == "pair":
        est = PairDenoiser(loss=loss, n_iter=args.denoise_iter, patience=args.patience,
                           n_jobs=args.n_jobs, **net).fit(test, {p: maps[p] for p in pairs})
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            got = est.match(test, pairs)
            out = {p: np.asarray(got[p]) for p in pairs}
        tr = [est.traces_[p] for p in pairs]
        extra.update(patience=args.patience, max_iter=args.denoise_iter,
                     steps_per_pair=[t["n_iter"] for t in tr],
                     mean_steps=float(np.mean([t["n_iter"] for t in tr])),
                     best_iteration_per_pair=[t["best_iteration"] for t in tr],
                     pairs_kept_input=int(sum(t["kept_input"] for t in tr)),
                     warnings=len(caught), n_jobs=args.n_jobs)
    else:
        raise ValueError(method)
    return out, time.perf_counter() - t0, extra


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", choices=("SMAL_r", "FAUST_r"), required=True)
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--stage1", choices=("deep", "wks", "wks_zoomout"), default="deep")
    p.add_argument("--methods", nargs="+", default=["collection-nce", "pair-nce"])
    p.add_argument("--eval-pairs", default="all", help="'all' or a number of evenly spread pairs")
    p.add_argument("--n-iter1", type=int, default=2000)
    p.add_argument("--n-iter2", type=int, default=2500)
    p.add_argument("--denoise-iter", type=int, default=500, help="most steps per pair")
    p.add_argument("--patience", type=int, default=100)
    p.add_argument("--mask", default="resolvent", choices=("resolvent", "squared_difference"),
                   help="deep stage 1's regulariser mask (resolvent: what the recorded runs "
                        "used, the default until issue 11)")
    p.add_argument("--train-vertices", type=int, default=1000)
    p.add_argument("--zoomout", type=int, default=60)
    p.add_argument("--no-align", dest="align", action="store_false")
    p.add_argument("--align-matcher", default="orient")
    p.add_argument("--align-joint", action="store_true")
    p.add_argument("--up-axis", default="y")
    p.add_argument("--n-jobs", type=int, default=1)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--verbose", action="store_true")
    p.add_argument("--quick", action="store_true", help="3 pairs, few steps (smoke run)")
    p.add_argument("--name", default=None)
    args = p.parse_args(argv)
    args.max_pairs = None  # Runner reads it
    if args.quick:
        args.n_iter1, args.n_iter2, args.denoise_iter, args.patience = 20, 20, 20, 5
        args.eval_pairs = "3"
    for m in args.methods:
        kind, _, loss = m.partition("-")
        if kind not in ("collection", "pair") or loss not in ("nce", "lie", "fmap"):
            p.error(f"--methods: {m!r} is not collection-<loss> or pair-<loss>")
    if not start_run(args):
        return 2
    t_start = time.perf_counter()
    run = Runner(args)
    test, maps, info = stage1_maps(run, args)
    pairs = eval_pairs(test_pairs(len(test)), args.eval_pairs)
    common = {"stage1": args.stage1, "stage1_seconds": info["stage1_seconds"],
              "aligned": args.align, "eval_pairs": args.eval_pairs}
    run.evaluate(args.dataset, "supervision (stage-1 maps)", _Fixed(maps), test, 0.0,
                 pairs=pairs, **common, **smoothness(maps, test, pairs),
                 paper=PAPER.get((args.dataset, args.stage1, "supervision")))
    for method in args.methods:
        out, seconds, extra = run_method(method, args, test, maps, pairs)
        run.evaluate(args.dataset, method, _Fixed(out), test, seconds, pairs=pairs, **common,
                     **extra, **smoothness(out, test, pairs),
                     paper=PAPER.get((args.dataset, args.stage1, method)))
    for r in run.rows:
        r["total_wall_minutes"] = round((time.perf_counter() - t_start) / 60, 1)
    print_table([{k: v for k, v in r.items()
                  if k in ("dataset", "method", "value", "dirichlet", "seconds", "n_pairs",
                           "mean_steps", "pairs_kept_input")} for r in run.rows])
    name = args.name or f"stage2_study_{args.dataset}_{args.stage1}" + ("_quick" if args.quick
                                                                        else "")
    write_results(name, run.rows, argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
