"""The ``ncpkit`` command: ``demo``, ``info``, ``fit`` and ``match``.

Run ``ncpkit COMMAND --help`` for each command's options.
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

SHAPE_EXTENSIONS = (".off", ".ply", ".obj", ".stl")


def _print(*args) -> None:
    print(*args, flush=True)


# ---------------------------------------------------------------------- demo
def cmd_demo(args: argparse.Namespace) -> int:
    """NCP-UN on the generated default data: stage 1 vs stage 2 error on held-out shapes."""
    from .datasets import make_creatures
    from .estimators import DescriptorMatcher, NCPRefiner, UnsupervisedFMapMatcher
    from .geometry import precompute_operators
    from .metrics import evaluate_maps

    n_train, n_test = args.n_train, args.n_test
    t0 = time.perf_counter()
    shapes = make_creatures(n_train + n_test, args.n_vertices, random_state=args.seed)
    train, test = shapes[:n_train], shapes[n_train:]
    _print(f"generated {len(shapes)} shapes ({args.n_vertices} vertices each, exact ground "
           f"truth, different connectivity) in {time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    precompute_operators(shapes, k=args.k, gradients=True, verbose=args.verbose)
    _print(f"operators (Laplacian, {args.k} eigenpairs, gradients) in "
           f"{time.perf_counter() - t0:.1f} s (cached for the next run)")
    _print(f"{'shape':>10} {'vertices':>9} {'faces':>7} {'area':>6} {'components':>10}")
    for s in shapes:
        _print(f"{s.name:>10} {s.n_vertices:>9} {s.n_faces:>7} {s.area:>6.3f} {s.n_components:>10}")
    pairs = [(i, j) for i in range(len(test)) for j in range(len(test)) if i != j]
    rows = []

    def report(label: str, matcher, seconds: float) -> None:
        err = evaluate_maps(matcher.match(test, pairs), test)
        rows.append((label, err, seconds))
        _print(f"  {label:<28} geodesic error x100: {err:6.2f}   ({seconds:.0f} s)")

    _print(f"\nmatching the {n_test} held-out shapes ({len(pairs)} ordered pairs):")
    t0 = time.perf_counter()
    base = DescriptorMatcher(descriptor="wks", method="fmap", k=args.k).fit(train)
    report("WKS + FMAP (axiomatic)", base, time.perf_counter() - t0)
    common = dict(k=args.k, width=args.width, n_blocks=4, random_state=args.seed,
                  verbose=args.verbose, n_threads=args.threads)
    t0 = time.perf_counter()
    stage1 = UnsupervisedFMapMatcher(n_iter=args.n_iter, **common).fit(train)
    report("stage 1 (unsup. deep fmaps)", stage1, time.perf_counter() - t0)
    t0 = time.perf_counter()
    stage2 = NCPRefiner(n_iter=args.n_iter, **common).fit(stage1.transform(train))
    report("stage 2 (NCP, nearest nb.)", stage2, time.perf_counter() - t0)
    gain = 100 * (rows[1][1] - rows[2][1]) / rows[1][1]
    _print(f"\nstage 2 vs stage 1: {gain:+.0f}% (lower error is better)")
    return 0


# ---------------------------------------------------------------------- info
def cmd_info(args: argparse.Namespace) -> int:
    """Vertices, faces, area, components and problems of shape files."""
    from .shape import Shape, ShapeError, load_shape, shape_problems

    status = 0
    for path in args.files:
        try:
            s = load_shape(path, validate=False, unreferenced="keep")
        except (ShapeError, FileNotFoundError) as exc:
            _print(f"{path}: {exc}")
            status = 1
            continue
        kind = "mesh" if s.is_mesh else "point cloud"
        problems = shape_problems(s.vertices, s.faces)
        _print(f"{path}")
        _print(f"  kind        {kind}")
        _print(f"  vertices    {s.n_vertices}")
        if s.is_mesh:
            _print(f"  faces       {s.n_faces}")
            finite = np.isfinite(s.vertices).all()
            _print(f"  area        {s.area:.6g}" if finite else "  area        (not finite)")
            _print(f"  components  {s.n_components}")
        lo, hi = np.nanmin(s.vertices, axis=0), np.nanmax(s.vertices, axis=0)
        _print(f"  bounds      {np.round(lo, 4).tolist()} .. {np.round(hi, 4).tolist()}")
        if problems:
            status = 1
            _print("  problems    " + "\n              ".join(problems))
        else:
            _print("  problems    none found")
    return status


# ---------------------------------------------------------------------- fit / match
def _shape_files(inputs: Sequence[str]) -> list[str]:
    files: list[str] = []
    for item in inputs:
        if os.path.isdir(item):
            found = sorted(f for f in glob.glob(os.path.join(item, "*"))
                           if f.lower().endswith(SHAPE_EXTENSIONS))
            if not found:
                raise SystemExit(f"ncpkit: no shape files ({', '.join(SHAPE_EXTENSIONS)}) in {item}")
            files += found
        elif os.path.isfile(item):
            files.append(item)
        else:
            raise SystemExit(f"ncpkit: {item}: no such file or folder")
    return files


def _load_normalized(paths: Sequence[str]):
    from .shape import load_shape

    return [load_shape(p).normalized() for p in paths]


def cmd_fit(args: argparse.Namespace) -> int:
    """Train NCP-UN (stage 1 then stage 2) on a folder of meshes and save stage 2."""
    from .estimators import NCPRefiner, UnsupervisedFMapMatcher
    from .io import save_model

    out = Path(args.out)
    if out.exists() and not args.force:
        raise SystemExit(f"ncpkit: {out} exists; pass --force to overwrite it")
    files = _shape_files(args.inputs)
    if len(files) < 2:
        raise SystemExit("ncpkit fit: needs at least two shapes")
    shapes = _load_normalized(files)
    _print(f"fitting NCP-UN on {len(shapes)} shapes")
    common = dict(k=args.k, random_state=args.seed, verbose=True,
                  train_vertices=args.train_vertices, max_time=args.max_time)
    stage1 = UnsupervisedFMapMatcher(n_iter=args.n_iter_stage1, **common).fit(shapes)
    stage2 = NCPRefiner(n_iter=args.n_iter_stage2, map_method=args.map_method,
                        **common).fit(stage1.transform(shapes))
    save_model(stage2, out, overwrite=args.force)
    _print(f"saved {out}")
    return 0


def cmd_match(args: argparse.Namespace) -> int:
    """Map shape A to shape B with a saved model; writes a map file (see ncpkit.io)."""
    from .io import load_model, save_map

    out = Path(args.out)
    if out.exists() and not args.force:
        raise SystemExit(f"ncpkit: {out} exists; pass --force to overwrite it")
    model = load_model(args.model)
    a, b = _load_normalized([args.a, args.b])
    p2p_ab = model.match([a, b], pairs=[(0, 1)])[(0, 1)]
    save_map(p2p_ab, out, source=os.path.basename(args.a), target=os.path.basename(args.b),
             n_target=b.n_vertices, one_based=args.one_based, overwrite=args.force)
    _print(f"wrote {out}: line i is the vertex of {args.b} matched to vertex i of {args.a} "
           f"({'1' if args.one_based else '0'}-based)")
    return 0


# ---------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ncpkit", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="NCP-UN on the generated default data")
    d.add_argument("--n-train", type=int, default=8)
    d.add_argument("--n-test", type=int, default=4)
    d.add_argument("--n-vertices", type=int, default=1000)
    d.add_argument("--n-iter", type=int, default=300, help="training steps per stage")
    d.add_argument("--k", type=int, default=64, help="eigenpairs per shape")
    d.add_argument("--width", type=int, default=64)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--threads", type=int, default=None,
                   help="torch threads (default: torch's; 1 on a busy machine)")
    d.add_argument("--verbose", action="store_true")
    d.set_defaults(func=cmd_demo)

    i = sub.add_parser("info", help="facts and problems of shape files")
    i.add_argument("files", nargs="+")
    i.set_defaults(func=cmd_info)

    f = sub.add_parser("fit", help="train NCP-UN on meshes and save the model")
    f.add_argument("inputs", nargs="+", help="a folder of meshes or mesh files")
    f.add_argument("--out", required=True, help="model file to write")
    f.add_argument("--force", action="store_true", help="overwrite an existing --out")
    f.add_argument("--n-iter-stage1", type=int, default=1000)
    f.add_argument("--n-iter-stage2", type=int, default=1000)
    f.add_argument("--k", type=int, default=128)
    f.add_argument("--train-vertices", type=int, default=2000)
    f.add_argument("--map-method", choices=("nn", "fmap"), default="nn")
    f.add_argument("--max-time", type=float, default=None, help="seconds per stage")
    f.add_argument("--seed", type=int, default=0)
    f.set_defaults(func=cmd_fit)

    m = sub.add_parser("match", help="map shape A to shape B with a saved model")
    m.add_argument("model")
    m.add_argument("a")
    m.add_argument("b")
    m.add_argument("--out", required=True, help="map file to write")
    m.add_argument("--force", action="store_true", help="overwrite an existing --out")
    m.add_argument("--one-based", action="store_true", help="write 1-based indices")
    m.set_defaults(func=cmd_match)
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
