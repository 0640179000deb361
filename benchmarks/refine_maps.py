"""Refinements of saved maps, screened without retraining (ZoomOut sizes, feature-aware ZoomOut).

``benchmarks/ncp_meshes.py --save-maps F.npz`` writes every map it scores and stage 2's
features of the scored shapes. This script reloads the shapes by name, refines the maps of
one method (``--source``, default ``stage 2 (NN)``) with each refinement of ``--methods``
and scores them (mean geodesic error x100, heat geodesics unless ``--geodesics`` says
otherwise, the disk cache all benchmarks share). Choose a refinement on the group of the
stage-2 *training* pairs (``... (stage-2 training pairs)``: shapes of the training split),
then read the test rows.

Refinements (``--methods``, comma-separated):

* ``none``: the source maps as saved;
* ``zoomout:K``: ZoomOut from 20 to ``K`` basis functions (2000 farthest-point samples per
  shape, then one dense conversion: what the estimators' ``zoomout=K`` does);
* ``zoomout:K:W``: the same, each conversion matching spectral embeddings and stage 2's
  features together, the features at RMS row norm ``W`` (:func:`ncpkit.fmaps.zoomout_refine`
  ``features=``, ``feature_weight=W``; the spectral rows' RMS norm is about ``sqrt(k)``);
* ``zoomout:S-K``: ZoomOut from ``S`` (instead of 20) to ``K`` basis functions;
  ``zoomout:K-K`` is one conversion, the map's projection onto ``K`` basis functions;
* ``zoomout:S-K/N``: then ``N`` more iterations at ``K`` (``n_final_iter=N``):
  ``zoomout:128-128/7@dense`` projects the map eight times onto 128 functions;
* ``bzoomout:K`` (and ``bzoomout:S-K/N``): bijective ZoomOut, both directions refined
  together (:func:`ncpkit.fmaps.zoomout` ``bijective=True``; about twice the cost);
* ``zoomout:K1xN1;K2xN2`` (and ``bzoomout:...``): a schedule, ``N1`` projections on ``K1``
  functions then ``N2`` on ``K2`` in one refinement (``sizes=`` of
  :func:`ncpkit.fmaps.zoomout`; bijective, both directions carried through, where the chain
  ``bzoomout:K1-K1/..+bzoomout:K2-K2/..`` restarts the second from a point map);
* ``consensus:R:V``: ``R`` rounds (default 1) of consensus over the group's shapes
  (:func:`ncpkit.consensus.consensus_maps`, at most ``V`` intermediates, default all): every
  map voted on by its compositions through the other shapes; the pairs not saved get the
  nearest neighbours of the saved features (:func:`all_ordered_maps`; without features
  only the saved maps vote). Transductive: it reads the maps among the group's own shapes;
* ``ncp:N``: test-time NCP, transductive: the group's shapes turned to one heading among
  themselves (``AxisAligner`` of ``--align``, about ``--up-axis``; with
  ``--ncp-rotation-align`` first into one frame in 3-D, ``RotationAligner`` fitted on them,
  as ``ncp_meshes.py --rotation-align`` turns SCAPE_r), then a fresh stage 2
  (:class:`ncpkit.estimators.NCPRefiner` with the recipe's parameters: k=128, NCE, 1000
  training vertices, at most 100 pairs, ``--seed``) fitted for ``N`` steps on the maps
  themselves as supervision, and its nearest-neighbour maps of the same pairs. No labels,
  but it learns from the shapes it scores: label such rows transductive;
* ``A+B``: refinement ``B`` applied to the maps of ``A`` (``consensus:1+zoomout:128``);
  a chain whose head ``A`` is listed before it reuses ``A``'s maps (``P,P+P,P+P+P+P``
  costs four refinements, not seven), its ``seconds`` count the whole chain;
* a suffix ``@N`` iterates on ``N`` samples per shape instead of 2000, ``@dense`` on all
  vertices (about 20 s a pair at 5k vertices), ``@sourceN`` on ``N`` samples of the source
  shape only, searched against every target vertex and area-weighted
  (:func:`ncpkit.fmaps.zoomout` ``sampling="source"``).

``--ensemble "stage 2,stage 2 repeated"`` refines instead the nearest neighbours of several
saved feature sets read together (:func:`ncpkit.fmaps.concatenate_features`, what
:class:`ncpkit.estimators.FeatureEnsemble` and :func:`~ncpkit.estimators.rounds_ensemble`
predict), on the pairs of ``--source``; the rows name the source ``ensemble of stage 2 +
stage 2 repeated (NN)``.

``--fallback-to "stage 1"`` first replaces the source maps on the shapes where they
disagree with that saved method's maps far more than elsewhere by the less distorted of
the two (:func:`ncpkit.consensus.fallback_maps`, what ``NCPRefiner(fallback="distortion")``
does; label-free); the rows name the source ``stage 2 (NN), fallback to stage 1``.

``--all-pairs`` screens every ordered pair of the group's shapes instead of the saved
pairs alone (the others read off the saved features, :func:`all_ordered_maps`): on the
stage-2 training group, a screen of a few hundred pairs of training shapes, most of them
not among the pairs stage 2 was fitted on (``--max-pairs N`` keeps ``N`` of them, evenly
spread).

``--geodesics heat,exact_near`` scores every refinement with each geodesic method (a row
each; ``exact_near``: exact MMP distances within a tenth of ``sqrt(area)``, heat beyond, see
:class:`ncpkit.geometry.GeodesicSolver`; needs ``tvb-gdist``, the ``exact`` extra).

With ``none`` listed first, every refinement's rows also count the pairs it made worse
than the saved maps (``pairs_worse_than_input``) and give the median gain per pair.
``--save-maps F.npz`` writes every refinement's maps (methods named as the rows name them)
and the features it read, in ``ncp_meshes.py``'s format: a later run refines them further
with ``--maps F.npz --source "<row's method>"`` without recomputing the chain.
``--per-pair F.npz`` also keeps every pair's error: arrays ``<group>|<method>|<geodesics>``
of shape ``(n_pairs, 3)`` (source index, target index, error x100) and ``<group>|names`` (the
shapes' names), for a look at which pairs a refinement helps.

Usage::

    python benchmarks/refine_maps.py --maps ~/.cache/ncpkit/maps/ncp_faust_steps_tv2000.npz \
        --methods none,zoomout:60,zoomout:100,zoomout:60:3 --threads 1
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (DEFAULT_DATA, axis_aligner, load_maps, print_table,  # noqa: E402
                     save_maps, start_run, write_results)

LOADERS = {"FAUST_r": "load_faust_r", "SMAL_r": "load_smal_r", "SCAPE_r": "load_scape_r"}
# test shapes only, loaded as ncp_meshes.py loads them (SCAPE_a in FAUST_r's frame)
UNSPLIT = {"SCAPE_a": ("load_scape_a", {"frame": "faust"})}


def dataset_key(label: str) -> str:
    """The staged dataset a group's label (``"FAUST_r (stage-2 training pairs)"``) names."""
    key = next((k for k in (*LOADERS, *UNSPLIT) if label.startswith(k)), None)
    if key is None:
        raise SystemExit(f"no loader for the maps of {label!r} (known: "
                         f"{sorted([*LOADERS, *UNSPLIT])})")
    return key


def load_by_name(data: Path, key: str) -> dict:
    """``{name: Shape}`` of both splits of a staged dataset (its one set for SCAPE_a)."""
    import ncpkit.datasets as ds

    if key in UNSPLIT:
        loader, kwargs = UNSPLIT[key]
        return {sh.name: sh for sh in getattr(ds, loader)(data / key, **kwargs).shapes}
    loader = getattr(ds, LOADERS[key])
    return {sh.name: sh for split in ("train", "test")
            for sh in loader(data / key, split=split).shapes}


def geodesic_methods(parser: argparse.ArgumentParser, text: str) -> list[str]:
    """The methods of a ``--geodesics`` list, or a usage error naming the unknown ones."""
    from ncpkit.geometry import GEODESIC_METHODS

    methods = text.split(",")
    unknown = sorted(set(methods) - set(GEODESIC_METHODS))
    if unknown:
        parser.error(f"--geodesics: unknown method(s) {unknown}; known: "
                     f"{list(GEODESIC_METHODS)}")
    return methods


def all_ordered_maps(maps, feats) -> dict:
    """The maps of every ordered pair of the shapes the saved pairs name: the saved maps,
    and for the other pairs nearest neighbours of the saved features (what stage 2's
    ``match_pair`` does; the features are saved in float16, so about 2-5 % of the vertices
    of a saved map would go elsewhere); without features, the saved maps alone."""
    from ncpkit.fmaps import features_to_p2p

    used = sorted({i for p in maps for i in p})
    if not feats or any(i not in feats for i in used):
        return dict(maps)
    return {(s, t): maps[(s, t)] if (s, t) in maps else features_to_p2p(feats[t], feats[s])
            for s in used for t in used if s != t}


def ensemble_maps(features, dataset: str, sets: list[str], maps) -> tuple[dict, dict]:
    """The saved feature sets ``sets`` of ``dataset`` read together (unit RMS norm each,
    concatenated) and the nearest-neighbour maps they give on the pairs of ``maps``."""
    from ncpkit.fmaps import concatenate_features, features_to_p2p

    missing = [f for f in sets if (dataset, f) not in features]
    if missing:
        raise SystemExit(f"--ensemble: no saved features {missing} for {dataset!r} (saved: "
                         f"{sorted(m for d, m in features if d == dataset)})")
    groups = [features[(dataset, f)][1] for f in sets]
    shapes = sorted(set.intersection(*(set(g) for g in groups)))
    joined = concatenate_features([[g[i].astype(np.float64) for i in shapes] for g in groups])
    feats = dict(zip(shapes, joined))
    return feats, {(s, t): features_to_p2p(feats[t], feats[s]) for (s, t) in maps}


def test_time_ncp(shapes, maps, n_iter: int, up_axis: str = "y", seed: int = 0,
                  rotation_align: bool = False) -> dict:
    """The ``ncp:N`` refinement: a fresh stage 2 fitted on ``maps`` among ``shapes``
    (turned to one heading first, into one 3-D frame before that with ``rotation_align``)
    for ``n_iter`` steps, and its maps of the same pairs."""
    from ncpkit.estimators import NCPRefiner, RotationAligner

    if rotation_align:  # ncp_meshes.py's --rotation-align defaults (partners, references)
        shapes = RotationAligner(n_partners=8, n_references=6,
                                 random_state=seed).fit_transform(shapes)
    aligned = axis_aligner("orient", up_axis, seed).fit_transform(shapes)
    stage2 = NCPRefiner(k=128, train_vertices=1000, n_iter=n_iter, loss="nce",
                        mask="squared_difference", lam=1e-3, max_train_pairs=100,
                        heading_check="fitted", random_state=seed).fit(aligned, maps)
    print(f"  test-time NCP: {stage2.n_iter_} steps on {stage2.n_train_pairs_} pairs in "
          f"{stage2.fit_time_:.0f} s", flush=True)
    return dict(stage2.match(aligned, list(maps)))


def fallback_to(maps, names, saved, dataset: str, method: str, shapes,
                tears: bool | str = False) -> dict:
    """``--fallback-to``: ``maps`` with the less distorted of theirs and the saved maps of
    ``method`` on the pairs of the shapes where the two disagree far more than elsewhere
    (and, with ``tears`` (``--fallback-tears``), where ``maps`` tear far more)."""
    from ncpkit.consensus import fallback_maps
    from ncpkit.geometry import GeodesicCache

    if (dataset, method) not in saved:
        raise SystemExit(f"--fallback-to: no saved maps {method!r} for {dataset!r} (saved: "
                         f"{sorted(m for d, m in saved if d == dataset)})")
    other_names, other = saved[(dataset, method)]
    if list(other_names) != list(names):
        raise SystemExit(f"--fallback-to: {method!r} of {dataset!r} names other shapes")
    out, flagged = fallback_maps(maps, other, shapes, tears=tears,
                                 cache=GeodesicCache(max_bytes=2**30))
    changed = sum(not np.array_equal(out[p], maps[p]) for p in maps)
    print(f"  fallback to {method}: flagged {[shapes[i].name for i in flagged]}, "
          f"{changed} of {len(maps)} maps replaced", flush=True)
    return out


def refine(method: str, shapes, maps, feats, memo: dict | None = None,
           options: dict | None = None):
    """The refined maps of one ``--methods`` entry (``A+B``: ``B`` refines ``A``'s maps;
    ``memo`` holds the maps of the entries refined before, which a chain's head reuses;
    ``options``: ``up_axis`` and ``seed`` of ``ncp:N``)."""
    from ncpkit.consensus import consensus_maps
    from ncpkit.fmaps import zoomout_refine

    if memo is not None and method in memo:
        return memo[method]
    if "+" in method:
        head, _, last = method.rpartition("+")
        return refine(last, shapes, refine(head, shapes, maps, feats, memo, options), feats,
                      options=options)
    if method == "none":
        return dict(maps)
    if method.split(":")[0] == "ncp":
        try:
            n_iter = int(method.partition(":")[2])  # ncp:N exactly: "ncp:5:3" is refused
        except ValueError:
            raise SystemExit(f"refinement {method!r}: test-time NCP is ncp:N, N steps") from None
        return test_time_ncp(shapes, maps, n_iter, **(options or {}))
    if method.split(":")[0] == "consensus":
        parts = method.split(":")
        rounds = int(parts[1]) if len(parts) > 1 else 1
        max_via = int(parts[2]) if len(parts) > 2 else None
        return consensus_maps(all_ordered_maps(maps, feats), shapes, list(maps),
                              n_rounds=rounds, max_via=max_via)
    method, _, sub = method.partition("@")
    sampling = "source" if sub.startswith("source") else "both"
    sub = sub.removeprefix("source")
    n_subsample = None if sub == "dense" else int(sub or 2000)
    parts = method.split(":")
    bijective = parts[0] == "bzoomout" and len(parts) == 2
    if not bijective and (parts[0] != "zoomout" or len(parts) not in (2, 3)):
        raise SystemExit(f"unknown refinement {method!r}: none, zoomout:K, zoomout:S-K/N, "
                         "zoomout:K:W, bzoomout:K, consensus:R:V, ncp:N or A+B")
    extra = {"bijective": True} if bijective else {"sampling": sampling}
    if "x" in parts[1]:  # a schedule K1xN1;K2xN2: N1 projections on K1, then N2 on K2
        try:
            rungs = [tuple(map(int, rung.split("x"))) for rung in parts[1].split(";")]
            extra["sizes"] = [k for k, n in rungs for _ in range(n)]
        except ValueError:
            raise SystemExit(f"refinement {method!r}: a schedule is K1xN1;K2xN2;...") from None
        k_init = k_final = max(extra["sizes"])
        n_final_iter = 0
    else:
        sizes, _, n_final_iter = parts[1].partition("/")
        k_init, _, k_final = sizes.rpartition("-")
        k_init, k_final, n_final_iter = int(k_init or 20), int(k_final), int(n_final_iter or 0)
    if not 1 <= k_init <= k_final:
        raise SystemExit(f"refinement {method!r}: ZoomOut's sizes must satisfy "
                         f"1 <= start <= end, got {k_init}-{k_final}")
    out = {}
    for (s, t), p2p in maps.items():
        if len(parts) == 3:
            extra = {"features": (feats[s], feats[t]), "feature_weight": float(parts[2]),
                     "sampling": sampling}
        out[(s, t)] = zoomout_refine(shapes[s], shapes[t], p2p, k_init=k_init,
                                     k_final=k_final, k=max(128, k_final),
                                     n_subsample=n_subsample, n_final_iter=n_final_iter,
                                     **extra)
    return out


def refine_each(methods, shapes, maps, feats, options: dict | None = None):
    """``(method, refined maps, seconds)`` for each of ``methods`` in turn; a chain ``A+B``
    whose head ``A`` came before reuses ``A``'s maps, and its seconds count the chain."""
    done: dict = {}  # method -> its refined maps
    spent: dict = {}  # method -> seconds, its chain's head included
    for method in methods:
        head = method.rpartition("+")[0]
        t0 = time.perf_counter()
        done[method] = refine(method, shapes, maps, feats, done, options)
        spent[method] = time.perf_counter() - t0 + spent.get(head, 0.0)
        yield method, done[method], spent[method]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--maps", type=Path, required=True, help=".npz of ncp_meshes.py --save-maps")
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--source", default="stage 2 (NN)", help="the saved method to refine")
    p.add_argument("--features", default="stage 2", help="the saved features to use")
    p.add_argument("--methods", default="none,zoomout:60,zoomout:100")
    p.add_argument("--groups", default=None,
                   help="comma-separated dataset labels to refine (default: all saved)")
    p.add_argument("--geodesics", default="heat",
                   help="comma-separated geodesic methods to score with (heat, exact_near, ...)")
    p.add_argument("--per-pair", type=Path, default=None,
                   help="also save every pair's error to this .npz")
    p.add_argument("--save-maps", type=Path, default=None,
                   help="also write every refinement's maps (and the features read) to this .npz")
    p.add_argument("--ensemble", default=None,
                   help="comma-separated saved feature sets read together (replaces "
                        "--features; the source maps become their nearest neighbours)")
    p.add_argument("--fallback-to", default=None,
                   help="saved method whose maps the source falls back to on the shapes where "
                        "the two disagree (ncpkit.consensus.fallback_maps)")
    p.add_argument("--fallback-tears", nargs="?", const=True, default=False, choices=["more"],
                   help="--fallback-to also on the shapes where the source maps tear far "
                        "more than elsewhere (fallback_maps(tears=True)); '--fallback-tears "
                        "more': only where they also tear more than the --fallback-to maps "
                        "(tears='more'); default off")
    p.add_argument("--all-pairs", action="store_true",
                   help="every ordered pair of the group's shapes, not the saved pairs alone")
    p.add_argument("--max-pairs", type=int, default=None,
                   help="at most this many of the pairs, evenly spread (ncpkit.maps.evenly_spread)")
    p.add_argument("--up-axis", default="y", help="ncp:N: the up axis its alignment turns about")
    p.add_argument("--seed", type=int, default=0, help="ncp:N: seed of its alignment and network")
    p.add_argument("--ncp-rotation-align", action="store_true",
                   help="ncp:N: turn the shapes into one 3-D frame first (RotationAligner)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--name", default=None)
    args = p.parse_args(argv)
    geodesics = geodesic_methods(p, args.geodesics)
    if not start_run(args):
        return 2
    from ncpkit.maps import evenly_spread
    from ncpkit.metrics import GeodesicCache, pair_errors

    saved, features = load_maps(args.maps)
    caches = {g: GeodesicCache(g, max_bytes=4 * 2**30, disk=True) for g in geodesics}
    groups = [d for d, m in saved if m == args.source]
    if args.groups:
        groups = [g for g in groups if g in args.groups.split(",")]
    rows = []
    per_pair: dict = {}
    kept_maps: dict = {}  # (dataset, row method) -> (names, maps): --save-maps
    kept_features: dict = {}
    options = {"up_axis": args.up_axis, "seed": args.seed,  # of ncp:N
               "rotation_align": args.ncp_rotation_align}
    inputs: dict = {}  # (group, geodesics) -> the errors of "none", when it is listed first
    by_name: dict = {}
    source = (f"ensemble of {' + '.join(args.ensemble.split(','))} (NN)" if args.ensemble
              else args.source)
    if args.fallback_to:
        source += f", fallback to {args.fallback_to}"
    for dataset in groups:
        names, maps = saved[(dataset, args.source)]
        key = dataset_key(dataset)
        if key not in by_name:
            by_name[key] = load_by_name(args.data, key)
        shapes = [by_name[key][n] for n in names]
        per_pair[f"{dataset}|names"] = np.asarray(names)
        if args.ensemble:
            feats, maps = ensemble_maps(features, dataset, args.ensemble.split(","), maps)
        else:
            feats = {i: f.astype(np.float64) for i, f in
                     features.get((dataset, args.features), (None, {}))[1].items()}
        if args.fallback_to:
            maps = fallback_to(maps, names, saved, dataset, args.fallback_to, shapes,
                               tears=args.fallback_tears)
        if args.all_pairs:
            if not feats:
                raise SystemExit(f"--all-pairs: no saved features {args.features!r} for "
                                 f"{dataset!r}")
            maps = all_ordered_maps(maps, feats)
        if args.max_pairs:
            maps = {pair: maps[pair] for pair in evenly_spread(list(maps), args.max_pairs)}
        methods = []
        for method in args.methods.split(","):
            if not feats and any(m.startswith("zoomout") and m.partition("@")[0].count(":") == 2
                                 for m in method.split("+")):
                print(f"  {dataset}: no saved features, skipping {method}")
            else:
                methods.append(method)
        if feats:
            kept_features[(dataset, source.removesuffix(" (NN)") if args.ensemble
                           else args.features)] = (
                names, {i: f.astype(np.float16) for i, f in feats.items()})  # as ncp_meshes
        for method, refined, seconds in refine_each(methods, shapes, maps, feats, options):
            if args.save_maps is not None:
                kept_maps[(dataset, f"{source} + {method}")] = (names, refined)
            for geodesic, cache in caches.items():
                by_pair = pair_errors(refined, shapes, pairs=list(refined), cache=cache)
                errs = np.array(list(by_pair.values()))
                if method == "none":
                    inputs[(dataset, geodesic)] = errs
                per_pair[f"{dataset}|{method}|{geodesic}"] = np.array(
                    [(s, t, e) for (s, t), e in by_pair.items()], dtype=np.float64)
                rows.append({"dataset": dataset, "method": f"{source} + {method}",
                             "metric": "geodesic_error_x100",
                             "value": round(float(errs.mean()), 3),
                             "seconds": round(seconds, 1), "n_pairs": len(errs),
                             "median": round(float(np.median(errs)), 3),
                             "geodesics": geodesic, "maps": args.maps.name,
                             "pairs": "all ordered" if args.all_pairs else "saved"})
                if "ncp:" in method:
                    rows[-1]["transductive"] = "test-time NCP on the group's own shapes"
                    if args.ncp_rotation_align:
                        rows[-1]["ncp_rotation_aligned"] = "RotationAligner on the group"
                before = inputs.get((dataset, geodesic))
                if method != "none" and before is not None:  # against the maps as saved
                    rows[-1].update(pairs_worse_than_input=int((errs > before).sum()),
                                    median_gain=round(float(np.median(before - errs)), 3))
                print(f"  {dataset:<34} {method:<16} {geodesic:<10} {errs.mean():7.3f}  "
                      f"({seconds:.0f} s)", flush=True)
    print_table(rows)
    if args.per_pair is not None:
        np.savez_compressed(args.per_pair, **per_pair)
        print(f"per-pair errors: {args.per_pair}")
    if args.save_maps is not None:
        print(f"maps: {save_maps(args.save_maps, kept_maps, kept_features)}")
    name = args.name or f"refine_{args.maps.stem}"
    print(write_results(name, rows, argv=[sys.argv[0], *(argv or sys.argv[1:])]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
