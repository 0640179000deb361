"""The ``ncpkit`` command: ``demo``, ``info``, ``fit`` and ``match``.

Run ``ncpkit COMMAND --help`` for each command's options. A problem with the input (a
missing or unreadable file, a bad model file, shapes a method cannot use) is reported as
one line on stderr, ``ncpkit: error: <file>: <problem>``, with exit status 2.
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import time
from pathlib import Path
from typing import Optional, Sequence, Union

import numpy as np

from .datasets import make_creatures
from .estimators import (DescriptorMatcher, NetworkMatcher, iterated_projections,
                         make_ncp_pipeline, projection_params, rounds_ensemble)
from .geometry import precompute_operators
from .io import ModelFileError, load_model, save_map, save_model
from .metrics import evaluate_maps
from .shape import Shape, ShapeError, load_shape, shape_problems

#: The feature networks ``ncpkit fit --backbone`` offers (the estimators' ``backbone``).
BACKBONE_CHOICES = tuple(sorted(NetworkMatcher._parameter_constraints["backbone"][0].options))
INPUT_CHOICES = tuple(sorted(NetworkMatcher._parameter_constraints["input_features"][0].options))
_INPUT_HELP = ("network input (default xyz, the paper's; xyz+wks adds WKS beside the "
               "positions: doc/estimators.md)")

#: Point sets read as text, one point ``x y z`` a line (``.xyz`` goes through trimesh).
POINT_TEXT_EXTENSIONS = (".txt", ".pts")
SHAPE_EXTENSIONS = (".off", ".ply", ".obj", ".stl", ".xyz") + POINT_TEXT_EXTENSIONS


class CommandError(Exception):
    """A problem with the user's input, printed as one line (exit status 2).

    Parameters
    ----------
    problem : str
        What is wrong.
    path : str, optional
        The file or folder concerned; the message reads ``<path>: <problem>``.
    """

    def __init__(self, problem: str, path: Optional[str] = None) -> None:
        super().__init__(f"{path}: {problem}" if path is not None else problem)


def _print(*args) -> None:
    print(*args, flush=True)


# ---------------------------------------------------------------------- demo
def cmd_demo(args: argparse.Namespace) -> int:
    """NCP-UN on the generated default data: stage 1 vs stage 2 error on held-out shapes."""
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
    pipe = make_ncp_pipeline(k=args.k, width=args.width, n_blocks=4, n_iter=args.n_iter,
                             random_state=args.seed, verbose=args.verbose,
                             n_threads=args.threads, stage2_rounds=args.stage2_rounds,
                             input_features=args.input)
    t0 = time.perf_counter()
    stage1 = pipe.named_steps["stage1"].fit(train)
    report("stage 1 (unsup. deep fmaps)", stage1, time.perf_counter() - t0)
    t0 = time.perf_counter()
    stage2 = pipe.named_steps["stage2"].fit(stage1.transform(train))
    report("stage 2 (NCP, nearest nb.)", stage2, time.perf_counter() - t0)
    for r, (_, again) in enumerate(pipe.steps[2:], start=2):  # on the previous round's maps
        t0 = time.perf_counter()
        stage2 = again.fit(stage2.transform(train))
        report(f"stage 2, round {r}", stage2, time.perf_counter() - t0)
    gain = 100 * (rows[1][1] - rows[-1][1]) / rows[1][1]
    if args.stage2_rounds > 1:  # the rounds' features read together: no training added
        report("rounds read together", rounds_ensemble(pipe), 0.0)
    _print(f"\nstage 2 vs stage 1: {abs(gain):.0f}% {'lower' if gain >= 0 else 'higher'} "
           "error")
    return 0


# ---------------------------------------------------------------------- info
def cmd_info(args: argparse.Namespace) -> int:
    """Vertices, faces, area, components and problems of shape files."""
    status = 0
    for path in args.files:
        try:
            s = load_shape(path, validate=False, unreferenced="keep")
        except FileNotFoundError:
            _print(f"{path}: no such file")
            status = 1
            continue
        except ShapeError as exc:
            _print(f"{path}: {_shape_problem(path, exc)}")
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
                raise CommandError(f"no shape files ({', '.join(SHAPE_EXTENSIONS)}) in this "
                                   "folder", item)
            files += found
        elif os.path.isfile(item):
            files.append(item)
        else:
            raise CommandError("no such file or folder", item)
    return files


def _short_reason(exc: Optional[BaseException], fallback: str) -> str:
    """A few words on why a reader failed (no module names, no tracebacks)."""
    if exc is None:
        return fallback
    if isinstance(exc, (ImportError, UnicodeError)):
        # trimesh decodes unknown bytes as text (and may need an optional codec module)
        return "neither text nor a known binary mesh format"
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return text if len(text) <= 100 else text[:97] + "..."


def _shape_problem(path: str, exc: ShapeError) -> str:
    """What is wrong with a shape file, without the path (the caller names it once)."""
    msg = str(exc)
    if msg.startswith(f"{path}: "):
        msg = msg[len(path) + 2:]
    return msg


def _read_points(path: str) -> Shape:
    """A point cloud from a text file holding ``x y z`` (more columns are ignored) a line."""
    try:
        a = np.loadtxt(path, ndmin=2, comments="#")
    except ValueError as exc:  # UnicodeDecodeError is a ValueError
        raise CommandError(f"not a readable point cloud ({_short_reason(exc, '')})",
                           path) from None
    if a.shape[0] == 0 or a.shape[1] < 3:
        raise CommandError(f"not a readable point cloud (expected 'x y z' on each line, "
                           f"got {a.shape[1] if a.size else 0} numbers)", path)
    return Shape(a[:, :3], None, name=Path(path).stem)


def _load_normalized_one(path: str) -> Shape:
    """Read one shape file and normalise it as the API does: unit area for a mesh,
    unit mass (``scale="mass"``) for a point cloud."""

    if not os.path.isfile(path):
        raise CommandError("no such file", path)
    try:
        if path.lower().endswith(POINT_TEXT_EXTENSIONS):
            shape = _read_points(path)
        else:
            shape = load_shape(path)
        return shape.normalized(scale="area" if shape.is_mesh else "mass")
    except ShapeError as exc:
        raise CommandError(_shape_problem(path, exc), path) from None


def _load_normalized(paths: Sequence[str]) -> list[Shape]:
    return [_load_normalized_one(p) for p in paths]


def _refuse_existing_out(out: Path, force: bool) -> None:
    if out.exists() and not force:
        raise CommandError("exists; pass --force to overwrite it", str(out))


def cmd_fit(args: argparse.Namespace) -> int:
    """Train NCP-UN (stage 1 then stage 2) on a folder of shapes and save stage 2."""
    out = Path(args.out)
    _refuse_existing_out(out, args.force)
    files = _shape_files(args.inputs)
    if len(files) < 2:
        raise CommandError(f"fit needs at least two shapes, got {len(files)}")
    shapes = _load_normalized(files)
    n1 = args.n_iter if args.n_iter_stage1 is None else args.n_iter_stage1
    n2 = args.n_iter if args.n_iter_stage2 is None else args.n_iter_stage2
    _print(f"fitting NCP-UN on {len(shapes)} shapes ({n1} + {n2} steps)")
    refiner = None
    if args.refine_supervision:
        k, n, both = args.refine_supervision
        refiner = iterated_projections(k, n, bijective=both)
    pipe = make_ncp_pipeline(stage1={"n_iter": n1},
                             stage2={"n_iter": n2, "map_method": args.map_method},
                             stage2_rounds=args.stage2_rounds, supervision_refiner=refiner,
                             k=args.k, width=args.width, backbone=args.backbone,
                             input_features=args.input, random_state=args.seed,
                             verbose=True, train_vertices=args.train_vertices,
                             max_time=args.max_time, n_threads=args.threads)
    pipe.fit(shapes)
    stage2 = pipe.steps[-1][1]  # the last round of stage 2
    stage2.set_params(verbose=False)  # the saved model predicts quietly
    if args.refine:  # its maps refined when it matches
        k, n, both = args.refine
        stage2.set_params(**projection_params(k, n, bijective=both))
    save_model(stage2, out, overwrite=args.force)
    _print(f"saved {out}")
    return 0


def cmd_match(args: argparse.Namespace) -> int:
    """Map shape A to shape B with a saved model; writes a map file (see ncpkit.io)."""
    out = Path(args.out)
    _refuse_existing_out(out, args.force)
    a, b = _load_normalized([args.a, args.b])
    model = load_model(args.model)
    p2p_ab = model.match([a, b], pairs=[(0, 1)])[(0, 1)]
    save_map(p2p_ab, out, source=os.path.basename(args.a), target=os.path.basename(args.b),
             n_target=b.n_vertices, one_based=args.one_based, overwrite=args.force)
    _print(f"wrote {out}: line i is the vertex of {args.b} matched to vertex i of {args.a} "
           f"({'1' if args.one_based else '0'}-based)")
    return 0


# ---------------------------------------------------------------------- parser
def _positive_int(text: str) -> int:
    """argparse type: an int >= 1 (its message names the value)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {value}")
    return value


def parse_projections(text: str) -> tuple[Union[int, list[int]], Union[int, list[int]], bool]:
    """argparse type of ``K:N[:b]``: project each map ``N`` times on ``K`` basis
    functions, ``b`` both directions together (:func:`ncpkit.estimators.iterated_projections`);
    rungs joined by commas are a coarse-to-fine schedule (``128:4:b,256:2:b``: four
    projections on 128 functions, then two on 256), all with or all without ``b``.

    Examples
    --------
    >>> parse_projections("128:8:b")
    (128, 8, True)
    >>> parse_projections("128:4:b,256:2:b")
    ([128, 256], [4, 2], True)
    """
    rungs = []
    for rung in text.split(","):
        parts = rung.split(":")
        try:
            k, n = int(parts[0]), int(parts[1])
        except (ValueError, IndexError):
            raise argparse.ArgumentTypeError(f"expected K:N or K:N:b (rungs joined by "
                                             f"commas), got {text!r}") from None
        if k < 1 or n < 1 or len(parts) > 3 or parts[2:] not in ([], ["b"]):
            raise argparse.ArgumentTypeError(f"expected K:N or K:N:b with K, N >= 1, got "
                                             f"{rung!r} in {text!r}")
        rungs.append((k, n, len(parts) == 3))
    if len({both for _, _, both in rungs}) > 1:
        raise argparse.ArgumentTypeError(f"the rungs of {text!r} must all end in ':b' "
                                         "(both directions) or none")
    if len(rungs) == 1:
        return rungs[0]
    return [k for k, _, _ in rungs], [n for _, n, _ in rungs], rungs[0][2]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ncpkit", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="NCP-UN on the generated default data")
    d.add_argument("--n-train", type=int, default=8,
                   help="generated shapes both stages train on (default: %(default)s)")
    d.add_argument("--n-test", type=int, default=4,
                   help="held-out shapes matched and scored (default: %(default)s)")
    d.add_argument("--n-vertices", type=int, default=1000,
                   help="vertices per generated shape (default: %(default)s)")
    d.add_argument("--n-iter", type=int, default=300,
                   help="training steps per stage (default: %(default)s)")
    d.add_argument("--k", type=int, default=64,
                   help="eigenpairs per shape (default: %(default)s)")
    d.add_argument("--width", type=int, default=64,
                   help="network width (default: %(default)s)")
    d.add_argument("--seed", type=int, default=0,
                   help="seed of the generated shapes and of training (default: %(default)s)")
    d.add_argument("--threads", type=int, default=None,
                   help="torch threads (default: torch's; 1 on a busy machine)")
    d.add_argument("--input", choices=INPUT_CHOICES, default="xyz", help=_INPUT_HELP)
    d.add_argument("--stage2-rounds", type=_positive_int, default=1,
                   help="rounds of stage 2, each trained on the previous round's maps "
                        "(default: %(default)s)")
    d.add_argument("--verbose", action="store_true", help="show training progress")
    d.set_defaults(func=cmd_demo)

    i = sub.add_parser("info", help="facts and problems of shape files")
    i.add_argument("files", nargs="+", help="mesh or point-cloud files")
    i.set_defaults(func=cmd_info)

    f = sub.add_parser("fit", help="train NCP-UN on meshes or point clouds and save the model")
    f.add_argument("inputs", nargs="+", help="a folder of shape files, or shape files")
    f.add_argument("--out", required=True, help="model file to write")
    f.add_argument("--force", action="store_true", help="overwrite an existing --out")
    f.add_argument("--n-iter", type=int, default=1000,
                   help="training steps of each stage (default: %(default)s)")
    f.add_argument("--n-iter-stage1", type=int, default=None,
                   help="stage-1 steps (default: --n-iter)")
    f.add_argument("--n-iter-stage2", type=int, default=None,
                   help="stage-2 steps (default: --n-iter)")
    f.add_argument("--k", type=int, default=128,
                   help="eigenpairs per shape (default: %(default)s)")
    f.add_argument("--width", type=int, default=128, help="network width (default: %(default)s)")
    f.add_argument("--backbone", choices=BACKBONE_CHOICES, default="diffusionnet",
                   help="feature network (pointmlp: the paper's for point clouds; default: "
                        "%(default)s)")
    f.add_argument("--input", choices=INPUT_CHOICES, default="xyz", help=_INPUT_HELP)
    f.add_argument("--threads", type=int, default=None,
                   help="torch threads (default: torch's; 1 on a busy machine)")
    f.add_argument("--train-vertices", type=int, default=2000,
                   help="train on simplified copies of about this many vertices; maps are "
                        "made on the full shapes (default: %(default)s)")
    f.add_argument("--map-method", choices=("nn", "fmap"), default="nn",
                   help="how stage 2 reads maps off its features: nearest neighbours or "
                        "the fmap pipeline (default: %(default)s)")
    f.add_argument("--stage2-rounds", type=_positive_int, default=1,
                   help="rounds of stage 2, each trained on the previous round's maps "
                        "(the last one is saved; default: %(default)s)")
    f.add_argument("--refine-supervision", type=parse_projections, default=None,
                   metavar="K:N[:b]",
                   help="refine the maps every round of stage 2 learns from: N projections "
                        "on K basis functions, ':b' both directions together, rungs joined "
                        "by commas in turn (label-free; FAUST_r: 128:8:b, SMAL_r: 200:2:b)")
    f.add_argument("--refine", type=parse_projections, default=None, metavar="K:N[:b]",
                   help="the saved model refines its maps this way when it matches "
                        "(FAUST_r: 128:4:b,256:2:b)")
    f.add_argument("--max-time", type=float, default=None,
                   help="seconds per stage, if it ends before --n-iter steps (default: none)")
    f.add_argument("--seed", type=int, default=0, help="seed of training (default: %(default)s)")
    f.set_defaults(func=cmd_fit)

    m = sub.add_parser("match", help="map shape A to shape B with a saved model")
    m.add_argument("model", help="model file written by 'ncpkit fit'")
    m.add_argument("a", help="mesh or point cloud (.off .ply .obj .stl .xyz, or .txt/.pts "
                             "with 'x y z' a line)")
    m.add_argument("b", help="mesh or point cloud")
    m.add_argument("--out", required=True, help="map file to write")
    m.add_argument("--force", action="store_true", help="overwrite an existing --out")
    m.add_argument("--one-based", action="store_true", help="write 1-based indices")
    m.set_defaults(func=cmd_match)
    return p


def _error(message: str) -> int:
    first = message.strip().splitlines()[0] if message.strip() else "failed"
    print(f"ncpkit: error: {first}", file=sys.stderr, flush=True)
    return 2


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the ``ncpkit`` command; returns the exit status.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        0 on success, 1 when ``info`` found problems, 2 for a problem with the input (one
        line on stderr: ``ncpkit: error: <file>: <problem>``). Bad options exit through
        argparse, also with status 2.
    """
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (CommandError, ShapeError, ModelFileError, FileNotFoundError, FileExistsError,
            ValueError) as exc:  # ValueError: the library's validation of the inputs
        return _error(str(exc))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
