"""KeypointNet (You et al. 2020): point clouds with human-annotated semantic keypoints.

The official layout: ``annotations/<category>.json`` (or ``annotations/all.json``),
``splits/{train,val,test}.txt`` (``<class id>-<model id>`` per line) and
``pcds/<class id>/<model id>.pcd`` (ASCII PCD, 2048 points, ShapeNetCore.v2 coordinates:
unit bounding-box diagonal). Each annotation lists keypoints ``{semantic_id, pcd_info:
{point_index}, xyz, ...}``; ``pcd[point_index] == xyz``.

The staged copy (``../shared/data/KeypointNet``, see its PROVENANCE) has the complete
annotations of airplane (1022) and chair (999) and only 14 point clouds (13 airplanes, of
which 11 train and 2 test, and 1 chair): :func:`load_keypointnet` returns the models whose
cloud exists and says how many annotated models it dropped.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Mapping, Optional, Sequence

import numpy as np
from sklearn.utils import Bunch

from ..shape import Shape
from .loaders import PathLike, _dataset_root

__all__ = ["KEYPOINTNET_CATEGORIES", "read_pcd", "load_keypointnet", "keypointnet_pairs"]

#: ShapeNet class ids of the 16 KeypointNet categories.
KEYPOINTNET_CATEGORIES = {
    "airplane": "02691156", "bathtub": "02808440", "bed": "02818832", "bottle": "02876657",
    "cap": "02954340", "car": "02958343", "chair": "03001627", "guitar": "03467517",
    "helmet": "03513137", "knife": "03624134", "laptop": "03642806",
    "motorcycle": "03790512", "mug": "03797390", "skateboard": "04225987",
    "table": "04379243", "vessel": "04530566",
}


def read_pcd(path: PathLike) -> np.ndarray:
    """The ``x y z`` coordinates of an ASCII PCD file (KeypointNet's ``pcds/``).

    Parameters
    ----------
    path : path-like

    Returns
    -------
    ndarray of shape (n_points, 3), float64

    Raises
    ------
    FileNotFoundError, ValueError
        Missing file; binary data, missing ``x y z`` fields or a point count that differs
        from the header (the path is named).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"point cloud file not found: {path}")
    lines = path.read_text().splitlines()
    header, start = {}, None
    for i, line in enumerate(lines):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        header[parts[0].upper()] = parts[1:]
        if parts[0].upper() == "DATA":
            start = i + 1
            break
    if start is None or header.get("DATA", [""])[0].lower() != "ascii":
        raise ValueError(f"{path}: not an ASCII PCD file (expected a 'DATA ascii' line)")
    fields = [f.lower() for f in header.get("FIELDS", [])]
    if not {"x", "y", "z"} <= set(fields):
        raise ValueError(f"{path}: PCD fields {fields} lack x, y, z")
    try:
        data = np.array(" ".join(lines[start:]).split(), dtype=np.float64)
        data = data.reshape(-1, len(fields))
    except ValueError:
        raise ValueError(f"{path}: malformed PCD data ({len(fields)} numbers per point "
                         "expected)") from None
    n = int(header.get("POINTS", [len(data)])[0])
    if len(data) != n:
        raise ValueError(f"{path}: header announces {n} points, file has {len(data)}")
    return data[:, [fields.index("x"), fields.index("y"), fields.index("z")]]


def keypointnet_pairs(keypoints: Sequence[Mapping[int, int]]) -> list[tuple[int, int]]:
    """All ordered pairs of shapes with the same set of keypoint ids (CPAE's pair rule).

    Parameters
    ----------
    keypoints : sequence of mapping {keypoint id: vertex}

    Returns
    -------
    list of (s, t)
        ``s != t`` with ``set(keypoints[s]) == set(keypoints[t])``, sorted.

    Examples
    --------
    >>> keypointnet_pairs([{0: 5, 1: 7}, {1: 2, 0: 9}, {0: 1}])
    [(0, 1), (1, 0)]
    """
    groups = defaultdict(list)
    for i, kp in enumerate(keypoints):
        groups[frozenset(int(k) for k in kp)].append(i)
    return sorted((s, t) for members in groups.values() for s in members for t in members
                  if s != t)


def _read_annotations(base: Path, category: str, class_id: str) -> list[dict]:
    own, everything = base / "annotations" / f"{category}.json", base / "annotations" / "all.json"
    path = own if own.is_file() else everything
    if not path.is_file():
        raise FileNotFoundError(f"KeypointNet: no annotations for {category!r}: expected "
                                f"{own} or {everything}")
    try:
        records = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(records, list):
        raise ValueError(f"{path}: expected a list of model annotations")
    return [r for r in records if isinstance(r, dict) and r.get("class_id") == class_id]


def _split_models(base: Path, split: str, class_id: str) -> set[str]:
    names = ["train", "val", "test"] if split == "all" else [split]
    models = set()
    for name in names:
        path = base / "splits" / f"{name}.txt"
        if not path.is_file():
            raise FileNotFoundError(f"KeypointNet: split file not found: {path}")
        for line in path.read_text().split():
            cid, _, mid = line.partition("-")
            if cid == class_id:
                models.add(mid)
    return models


def load_keypointnet(root: Optional[PathLike] = None, category: str = "airplane",
                     split: str = "test") -> Bunch:
    """KeypointNet clouds of one category with their semantic keypoints.

    Parameters
    ----------
    root : path-like, optional
        The ``KeypointNet`` folder or the data folder above it; default
        ``default_data_dir()``.
    category : str, default="airplane"
        A key of :data:`KEYPOINTNET_CATEGORIES` (staged here: ``"airplane"``, ``"chair"``).
    split : {"test", "train", "val", "all"}, default="test"
        The official split (``splits/*.txt``); ``"all"`` joins the three.

    Returns
    -------
    Bunch
        ``shapes``: the clouds whose ``.pcd`` exists, in model-id order, named by model id,
        in the files' coordinates (no normalisation: the metric thresholds are in these
        units), without ``correspondence``; ``keypoints``: per cloud ``{semantic id: point
        index}``; ``pairs``: :func:`keypointnet_pairs` of them (ordered, same id sets);
        ``model_ids``; ``split_of``; ``symmetries`` (per cloud, as annotated);
        ``n_annotated`` (annotated models of the split) and ``n_dropped`` (those without a
        cloud); ``category``, ``class_id``, ``name``, ``description``.

    Raises
    ------
    ValueError
        Unknown category or split; an annotation whose point index is out of range of its
        cloud (the model is named).

    Examples
    --------
    >>> b = load_keypointnet(category="airplane", split="all")  # doctest: +SKIP
    >>> len(b.shapes), b.n_dropped, len(b.pairs)  # doctest: +SKIP
    (13, 1009, 38)
    """
    if category not in KEYPOINTNET_CATEGORIES:
        raise ValueError(f"category must be one of {sorted(KEYPOINTNET_CATEGORIES)}, got "
                         f"{category!r}")
    if split not in ("test", "train", "val", "all"):
        raise ValueError(f"split must be one of ['test', 'train', 'val', 'all'], got {split!r}")
    class_id = KEYPOINTNET_CATEGORIES[category]
    base = _dataset_root(root, "KeypointNet", "splits")
    in_split = _split_models(base, split, class_id)
    split_of = {}
    for name in ("train", "val", "test"):
        for mid in _split_models(base, name, class_id):
            split_of[mid] = name
    records = sorted((r for r in _read_annotations(base, category, class_id)
                      if r.get("model_id") in in_split), key=lambda r: r["model_id"])
    shapes, keypoints, symmetries = [], [], []
    for rec in records:
        mid = rec["model_id"]
        pcd = base / "pcds" / class_id / f"{mid}.pcd"
        if not pcd.is_file():
            continue
        points = read_pcd(pcd)
        try:
            kp = {int(k["semantic_id"]): int(k["pcd_info"]["point_index"])
                  for k in rec["keypoints"]}
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"KeypointNet {category} model {mid}: keypoints lack "
                             "semantic_id / pcd_info.point_index") from None
        bad = [k for k, v in kp.items() if not 0 <= v < len(points)]
        if bad:
            raise ValueError(f"KeypointNet {category} model {mid}: keypoints {bad} point "
                             f"outside its {len(points)}-point cloud")
        shapes.append(Shape(points, None, name=mid))
        keypoints.append(kp)
        symmetries.append(rec.get("symmetries", {}))
    model_ids = [s.name for s in shapes]
    n_dropped = len(records) - len(shapes)
    return Bunch(
        shapes=shapes, keypoints=keypoints, pairs=keypointnet_pairs(keypoints),
        model_ids=model_ids, names=model_ids, split_of=[split_of.get(m) for m in model_ids],
        symmetries=symmetries, n_annotated=len(records), n_dropped=n_dropped,
        category=category, class_id=class_id, name=f"KeypointNet-{category}-{split}",
        description=(f"KeypointNet {category} ({class_id}), split {split!r}: "
                     f"{len(records)} annotated models, {len(shapes)} with a point cloud "
                     f"({n_dropped} dropped: no .pcd); keypoints {{semantic id: point "
                     "index}}; pairs: ordered, same semantic-id set."))
