"""Loaders for the usual shape-correspondence benchmark layouts.

Nothing is downloaded: every loader reads a folder you already have (the layouts of the
public FAUST_r, SMAL_r, SCAPE_r, SCAPE_a, SHREC'19 and pyFM releases). Each returns a
:class:`sklearn.utils.Bunch` with

``shapes``
    ``list[Shape]``; with ``normalize=True`` (the default) every shape is centred and
    scaled to unit total area (``shape.normalization`` records the transform).
``pairs``
    The usual test protocol: all unordered pairs ``(i, j)``, ``i < j``, of the split.
``name``, ``description``
    Short name and a one-paragraph description (source, split, ground truth).

Ground truth travels on the shapes (``Shape.correspondence``, the ``.vts`` convention:
``correspondence[k]`` is the vertex standing for template point ``k``, 0-based in memory,
1-based on disk).
"""

from __future__ import annotations

import os
import re
import warnings
from pathlib import Path
from typing import Optional, Sequence, Union

import numpy as np
from sklearn.utils import Bunch, check_random_state

from ..geometry.alignment import rotate_about_axis
from ..shape import Shape, ShapeError, load_shape
from .templates import TEMPLATE_ANNOTATIONS, carry_keypoints, carry_labels, template_row_labels

__all__ = [
    "default_data_dir",
    "read_vts",
    "read_off",
    "load_vts_collection",
    "load_faust_r",
    "load_smal_r",
    "load_scape_a",
    "load_scape_r",
    "load_mixed",
    "MIXED_DATASETS",
    "load_shrec19",
    "load_cat_lion",
]

PathLike = Union[str, "os.PathLike[str]"]


# ---------------------------------------------------------------------- locations
def default_data_dir() -> Path:
    """The folder holding the benchmark datasets.

    ``$NCPKIT_DATA`` when set, else ``../shared/data`` relative to the repository that
    holds this package (a development checkout), else ``../shared/data`` relative to the
    current directory.

    Raises
    ------
    FileNotFoundError
        When none of these folders exists.
    """
    env = os.environ.get("NCPKIT_DATA")
    if env:
        p = Path(env).expanduser()
        if not p.is_dir():
            raise FileNotFoundError(f"$NCPKIT_DATA={env} is not a folder")
        return p
    candidates = [Path(__file__).resolve().parents[2].parent / "shared" / "data",
                  Path.cwd().parent / "shared" / "data"]
    for p in candidates:
        if p.is_dir():
            return p
    raise FileNotFoundError(
        "no data folder found: set $NCPKIT_DATA or pass root= (looked in "
        + ", ".join(str(p) for p in candidates) + ")")


def _dataset_root(root: Optional[PathLike], folder: str, marker: str) -> Path:
    """Resolve ``root`` to the dataset's own folder.

    ``root`` may be the dataset folder itself or the data folder above it (holding
    ``folder``); ``None`` uses :func:`default_data_dir`. ``marker`` is a path that
    must exist inside the dataset folder.
    """
    base = default_data_dir() if root is None else Path(root).expanduser()
    if not base.exists():
        raise FileNotFoundError(f"dataset folder not found: {base}")
    for cand in (base, base / folder):
        if (cand / marker).exists():
            return cand
    raise FileNotFoundError(
        f"{base} does not look like {folder}: expected {base / marker} "
        f"or {base / folder / marker}")


# ---------------------------------------------------------------------- files
def read_vts(path: PathLike, n_vertices: Optional[int] = None, *,
             one_based: bool = True) -> np.ndarray:
    """Read a ``.vts`` correspondence file (one vertex index per line).

    Parameters
    ----------
    path : path-like
    n_vertices : int, optional
        Vertex count of the shape the indices refer to; checked when given.
    one_based : bool, default=True
        ``.vts`` files are 1-based on disk; the result is always 0-based.

    Returns
    -------
    ndarray of shape (n_rows,), int64, 0-based

    Raises
    ------
    FileNotFoundError, ValueError
        Missing file, non-integer entries, or indices out of range (the path is named).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"correspondence file not found: {path}")
    text = path.read_text()
    try:
        vals = np.array(text.split(), dtype=np.float64)
    except ValueError:
        raise ValueError(f"{path}: not a list of integer vertex indices") from None
    if vals.size == 0:
        raise ValueError(f"{path}: empty correspondence file")
    if not np.all(np.isfinite(vals)) or np.any(vals != np.round(vals)):
        raise ValueError(f"{path}: entries must be integer vertex indices")
    idx = vals.astype(np.int64) - (1 if one_based else 0)
    lo = 0
    if idx.min() < lo:
        raise ValueError(f"{path}: index {idx.min() + (1 if one_based else 0)} is below "
                         f"{1 if one_based else 0} (the file is expected to be "
                         f"{'1' if one_based else '0'}-based)")
    if n_vertices is not None and idx.max() >= n_vertices:
        raise ValueError(f"{path}: index {idx.max() + (1 if one_based else 0)} exceeds the "
                         f"shape's {n_vertices} vertices")
    return idx


_OFF_HEADER = re.compile(r"^\s*(C?N?OFF)\s*", re.IGNORECASE)


def read_off(path: PathLike, *, name: Optional[str] = None, **kwargs) -> Shape:
    """Read an ASCII OFF mesh quickly (numpy parsing), falling back on trimesh.

    Parameters
    ----------
    path : path-like
    name : str, optional
        Defaults to the file's stem.
    **kwargs
        Passed to :class:`Shape` (``correspondence``, ``unreferenced``, ...).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"shape file not found: {path}")
    name = name or path.stem
    try:
        text = path.read_text()
    except UnicodeDecodeError:  # binary OFF: let trimesh deal with it
        return load_shape(path, name=name, **kwargs)
    lines = [ln.split("#", 1)[0] for ln in text.splitlines()]
    tokens = " ".join(lines).split()
    if not tokens or not tokens[0].upper().endswith("OFF"):
        raise ShapeError(f"{path}: not an OFF file (first token {tokens[:1]})")
    if tokens[0].upper() != "OFF":  # COFF, NOFF...: per-vertex extras, use trimesh
        return load_shape(path, name=name, **kwargs)
    try:
        nv, nf = int(tokens[1]), int(tokens[2])
        body = np.array(tokens[4:], dtype=np.float64)
    except (IndexError, ValueError):
        raise ShapeError(f"{path}: malformed OFF header or non-numeric entries") from None
    if body.size < 3 * nv:
        raise ShapeError(f"{path}: header announces {nv} vertices, file is too short")
    verts = body[:3 * nv].reshape(nv, 3)
    rest = body[3 * nv:]
    if rest.size == 4 * nf and np.all(rest.reshape(nf, 4)[:, 0] == 3):
        faces = rest.reshape(nf, 4)[:, 1:]
    else:  # polygons or colours: trimesh triangulates
        return load_shape(path, name=name, **kwargs)
    try:
        return Shape(verts, faces.astype(np.int64), name=name, **kwargs)
    except ShapeError as exc:
        raise ShapeError(f"{path}: {exc}") from None


def _read_shape(path: Path, **kwargs) -> Shape:
    if path.suffix.lower() == ".off":
        return read_off(path, **kwargs)
    return load_shape(path, **kwargs)


def _all_pairs(n: int) -> list[tuple[int, int]]:
    return [(i, j) for i in range(n) for j in range(i + 1, n)]


def _finish(shape: Shape, normalize: bool) -> Shape:
    return shape.normalized() if normalize else shape


# ---------------------------------------------------------------------- generic
def load_vts_collection(
    shape_files: Sequence[PathLike],
    vts_files: Optional[Sequence[Optional[PathLike]]] = None,
    *,
    names: Optional[Sequence[str]] = None,
    normalize: bool = True,
    one_based: bool = True,
    name: str = "collection",
    description: str = "",
) -> Bunch:
    """Load meshes with their template correspondences (``.vts`` files).

    Parameters
    ----------
    shape_files : sequence of path-like
        Mesh files (OFF is parsed directly; other formats through trimesh).
    vts_files : sequence of path-like or None, optional
        One correspondence file per shape (``None`` entries, or ``vts_files=None``, give
        shapes without ground truth). All files must have the same number of rows.
    names : sequence of str, optional
        Shape names; default the file stems.
    normalize : bool, default=True
        Centre and scale every shape to unit area.
    one_based : bool, default=True
        Whether the ``.vts`` indices are 1-based on disk.
    name, description : str
        Stored in the returned Bunch.

    Returns
    -------
    Bunch
        ``shapes``, ``pairs`` (all ``i < j``), ``names``, ``name``, ``description``.
    """
    shape_files = [Path(p) for p in shape_files]
    if not shape_files:
        raise ValueError("load_vts_collection: no shape files given")
    if vts_files is None:
        vts_files = [None] * len(shape_files)
    if len(vts_files) != len(shape_files):
        raise ValueError(f"load_vts_collection: {len(shape_files)} shape files but "
                         f"{len(vts_files)} vts files")
    if names is not None and len(names) != len(shape_files):
        raise ValueError(f"load_vts_collection: {len(shape_files)} shape files but "
                         f"{len(names)} names")
    shapes = []
    n_rows = None
    for i, (sf, vf) in enumerate(zip(shape_files, vts_files)):
        nm = names[i] if names is not None else sf.stem
        shape = _read_shape(sf, name=nm)
        if vf is not None:
            corr = read_vts(vf, shape.n_vertices, one_based=one_based)
            if n_rows is None:
                n_rows = len(corr)
            elif len(corr) != n_rows:
                raise ValueError(f"{vf}: {len(corr)} rows, but earlier correspondence "
                                 f"files have {n_rows} (rows must refer to one template)")
            shape = Shape(shape.vertices, shape.faces, name=nm, correspondence=corr,
                          validate=False)
        shapes.append(_finish(shape, normalize))
    return Bunch(shapes=shapes, pairs=_all_pairs(len(shapes)),
                 names=[s.name for s in shapes], name=name, description=description)


# ---------------------------------------------------------------------- datasets
def _check_split(split: str, allowed: Sequence[str]) -> str:
    if split not in allowed:
        raise ValueError(f"split must be one of {list(allowed)}, got {split!r}")
    return split


def load_faust_r(root: Optional[PathLike] = None, split: str = "test", *,
                 normalize: bool = True, symmetry: bool = False, keypoints: bool = False,
                 parts: bool = False) -> Bunch:
    """FAUST_r: 100 human shapes remeshed to ~5k vertices (10 subjects x 10 poses).

    Parameters
    ----------
    root : path-like, optional
        The ``FAUST_r`` folder (holding ``vtx_5k/``) or the data folder above it;
        default :func:`default_data_dir`.
    split : {"test", "train", "all"}, default="test"
        The usual split of deep functional-map papers: train ``tr_reg_000..079``, test
        ``tr_reg_080..099``.
    normalize : bool, default=True
    symmetry : bool, default=False
        Also read the ``.sym.vts`` files (ground truth of the left-right symmetric map).
    keypoints, parts : bool, default=False
        Add the template keypoints / part labels (see :mod:`ncpkit.datasets.templates`).

    Returns
    -------
    Bunch
        ``shapes`` (with 5000-row ``correspondence``), ``pairs`` (all ``i < j``),
        ``names``, ``subjects`` (subject id = shape number // 10), ``symmetric_correspondence``
        (list of arrays, only with ``symmetry=True``), ``name``, ``description``; with
        ``keypoints=True``: ``keypoints`` (per shape ``{keypoint id: vertex}``, ids 0-19)
        and ``keypoint_rows``; with ``parts=True``: ``labels`` (per shape, one int per
        vertex, in ``[0, n_parts)``), ``row_labels`` and ``n_parts``.
    """
    _check_split(split, ("test", "train", "all"))
    base = _dataset_root(root, "FAUST_r", "vtx_5k")
    ids = {"train": range(0, 80), "test": range(80, 100), "all": range(0, 100)}[split]
    names = [f"tr_reg_{i:03d}" for i in ids]
    folder = base / "vtx_5k"
    out = load_vts_collection(
        [folder / f"{n}.off" for n in names], [folder / "corres" / f"{n}.vts" for n in names],
        names=names, normalize=normalize, name=f"FAUST_r-{split}",
        description=("FAUST remeshed to ~5k vertices (Ren et al. 2018), split "
                     f"{split!r} (train 000-079, test 080-099); ground truth: 5000 template "
                     "rows per shape (.vts)."))
    out.subjects = np.array([i // 10 for i in ids])
    if symmetry:
        out.symmetric_correspondence = [
            read_vts(folder / "corres" / f"{n}.sym.vts", s.n_vertices)
            for n, s in zip(names, out.shapes)]
    return _annotate(out, "FAUST_r", base, keypoints, parts)


def load_smal_r(root: Optional[PathLike] = None, split: str = "test", *,
                normalize: bool = True, keypoints: bool = False, parts: bool = False) -> Bunch:
    """SMAL_r: 49 remeshed animal shapes (32 train, 17 test, the DUO-FM split).

    Parameters
    ----------
    root : path-like, optional
        The ``SMAL_r`` folder (holding ``shapes_train/``, ``shapes_test/``, ``corres/``)
        or the data folder above it.
    split : {"test", "train", "all"}, default="test"
    normalize : bool, default=True
    keypoints, parts : bool, default=False
        Add the template keypoints / part labels, as in :func:`load_faust_r`.

    Returns
    -------
    Bunch
        ``shapes`` (3889-row ``correspondence``), ``pairs``, ``names``, ``split_of``
        (``"train"``/``"test"`` per shape), ``name``, ``description``; ``keypoints``,
        ``labels`` as in :func:`load_faust_r`.
    """
    return _load_split_folders(
        root, "SMAL_r", split, normalize, keypoints, parts,
        f"SMAL animals remeshed (DUO-FM release), split {split!r} (32 train / 17 test "
        "shapes); ground truth: 3889 template rows per shape (.vts).")


def _split_files(base: Path, folder: str, split: str) -> tuple[list[Path], list[str]]:
    """Mesh files of the ``shapes_train/``, ``shapes_test/`` layout, and their split."""
    files, split_of = [], []
    for part in (["train", "test"] if split == "all" else [split]):
        d = base / f"shapes_{part}"
        if not d.is_dir():
            raise FileNotFoundError(f"{folder}: folder not found: {d}")
        found = sorted(d.glob("*.off"))
        if not found:
            raise FileNotFoundError(f"{folder}: no .off files in {d}")
        files += found
        split_of += [part] * len(found)
    return files, split_of


def _load_split_folders(root: Optional[PathLike], folder: str, split: str, normalize: bool,
                        keypoints: bool, parts: bool, description: str) -> Bunch:
    """The ``shapes_train/``, ``shapes_test/``, ``corres/`` layout (SMAL_r, SCAPE_r)."""
    _check_split(split, ("test", "train", "all"))
    base = _dataset_root(root, folder, "corres")
    files, split_of = _split_files(base, folder, split)
    out = load_vts_collection(
        files, [base / "corres" / f"{f.stem}.vts" for f in files], normalize=normalize,
        name=f"{folder}-{split}", description=description)
    out.split_of = split_of
    return _annotate(out, folder, base, keypoints, parts)


def _template_files(dataset: str, base: Path) -> tuple[list[Path], list[Path]]:
    """Every mesh and ``.vts`` file of a template dataset (all splits), in file order."""
    if dataset == "FAUST_r":
        names = [f"tr_reg_{i:03d}" for i in range(100)]
        return ([base / "vtx_5k" / f"{n}.off" for n in names],
                [base / "vtx_5k" / "corres" / f"{n}.vts" for n in names])
    files, _ = _split_files(base, dataset, "all")
    return files, [base / "corres" / f"{f.stem}.vts" for f in files]


def _reference_shape(dataset: str, base: Path) -> Shape:
    """The shape a dataset's template annotations were defined on, as read from its file."""
    ref = TEMPLATE_ANNOTATIONS[dataset].reference
    offs, vts = _template_files(dataset, base)
    for off, vf in zip(offs, vts):
        if off.stem == ref:
            shape = read_off(off)
            return Shape(shape.vertices, shape.faces, name=ref, validate=False,
                         correspondence=read_vts(vf, shape.n_vertices))
    raise FileNotFoundError(f"{dataset}: the reference shape {ref!r} of its template "
                            f"keypoints and parts is not in {base}")


def _annotate(out: Bunch, dataset: str, base: Path, keypoints: bool, parts: bool) -> Bunch:
    """Add the template keypoints / part labels of ``dataset`` to a loader's Bunch."""
    ann = TEMPLATE_ANNOTATIONS[dataset]
    if keypoints:
        out.keypoint_rows = np.asarray(ann.keypoint_rows, dtype=np.int64)
        out.keypoints = [carry_keypoints(ann.keypoint_rows, s) for s in out.shapes]
    if parts:
        out.row_labels = template_row_labels(_reference_shape(dataset, base),
                                             ann.part_seed_rows)
        out.labels = [carry_labels(out.row_labels, s) for s in out.shapes]
        out.n_parts = ann.n_parts
    return out


def load_scape_a(root: Optional[PathLike] = None, *, normalize: bool = True,
                 frame: str = "original") -> Bunch:
    """SCAPE_a: the 20 SCAPE test shapes, anisotropically remeshed (DUO-FM release).

    Parameters
    ----------
    root : path-like, optional
        The ``SCAPE_a`` folder (holding ``shapes_test/`` and ``corres/``) or the data
        folder above it.
    normalize : bool, default=True
    frame : {"original", "faust"}, default="original"
        ``"original"`` keeps the files' axes (up is +x, front is +y). ``"faust"`` rotates
        the shapes into FAUST_r's frame (up +y, front +z) by the proper rotation
        ``(x, y, z) -> (z, x, y)``: needed to test a network with xyz input trained on
        FAUST_r (the paper's "F on S"). Read off the meshes (head at +x, raised knees at +y).

    Returns
    -------
    Bunch
        ``shapes`` (12500-row ``correspondence``: the original SCAPE vertices), ``pairs``,
        ``names``, ``name``, ``description``.
    """
    if frame not in ("original", "faust"):
        raise ValueError(f"frame must be 'original' or 'faust', got {frame!r}")
    base = _dataset_root(root, "SCAPE_a", "shapes_test")
    files = sorted((base / "shapes_test").glob("*.off"))
    if not files:
        raise FileNotFoundError(f"SCAPE_a: no .off files in {base / 'shapes_test'}")
    out = load_vts_collection(
        files, [base / "corres" / f"{f.stem}.vts" for f in files], normalize=normalize,
        name="SCAPE_a",
        description=("SCAPE test shapes (mesh052-071) with anisotropic remeshing (DUO-FM "
                     "release), test only; ground truth: 12500 template rows per shape."))
    if frame == "faust":
        out.shapes = [s.with_vertices(s.vertices[:, [2, 0, 1]]) for s in out.shapes]
    return out


def load_scape_r(root: Optional[PathLike] = None, split: str = "test", *,
                 normalize: bool = True, keypoints: bool = False, parts: bool = False) -> Bunch:
    """SCAPE_r: SCAPE remeshed to ~5k vertices (train mesh000-050, test mesh052-071).

    Parameters
    ----------
    root : path-like, optional
        The ``SCAPE_r`` folder or the data folder above it (layout as :func:`load_smal_r`).
    split : {"test", "train", "all"}, default="test"
    normalize : bool, default=True
    keypoints, parts : bool, default=False
        Add the template keypoints / part labels, as in :func:`load_faust_r`.

    Returns
    -------
    Bunch
        As :func:`load_smal_r`, with 12500-row ``correspondence``.

    Notes
    -----
    The ``.vts`` ground truth of the staged copy is **derived by a fit** (the original
    SCAPE meshes aligned to each remesh by a similarity transform, then nearest vertices;
    see the dataset's ``PROVENANCE.md``), not an official file: errors match the official
    ones to a fraction of an edge, not bit-exactly. The shapes are **not consistently
    oriented**: most stand along +y, but each carries its own rotation (signed axis
    permutations, some tilted up to about 45 degrees, ``mesh007`` upside down). They are
    returned as they are; ``corres_fit.txt`` (the fitted rotations) is ground-truth
    alignment and is not read.
    """
    return _load_split_folders(
        root, "SCAPE_r", split, normalize, keypoints, parts,
        "SCAPE remeshed to ~5k vertices (Ren et al. 2018; DV-Matcher copy), split "
        f"{split!r} (train mesh000-050, test mesh052-071); ground truth: 12500 template "
        "rows per shape, derived by a fit (not official); shapes not consistently oriented.")


#: The datasets of :func:`load_mixed`: loader and up axis as loaded (all ``"y"``).
MIXED_DATASETS = {"FAUST_r": (load_faust_r, "y"), "SCAPE_r": (load_scape_r, "y"),
                  "SMAL_r": (load_smal_r, "y")}


def load_mixed(root: Optional[PathLike] = None, split: str = "train", *,
               n_per_dataset: Optional[int] = 10,
               datasets: Sequence[str] = ("FAUST_r", "SCAPE_r", "SMAL_r"),
               turn: float = 0.5, random_state: Union[int, np.random.RandomState, None] = 0,
               normalize: bool = True) -> Bunch:
    """A mixed collection: humans (FAUST_r, SCAPE_r) and animals (SMAL_r) in one list.

    A held-out collection of several classes is what an unsupervised pipeline meets in
    practice; ground truth exists only within each source dataset, so ``pairs`` are the
    within-dataset pairs and every shape keeps its own ``correspondence``.

    Parameters
    ----------
    root : path-like, optional
        The data folder holding the dataset folders; default :func:`default_data_dir`.
    split : {"train", "test"}, default="train"
        Which split of each dataset the shapes are drawn from (FAUST_r 000-079 / 080-099,
        SCAPE_r mesh000-050 / mesh052-071, SMAL_r 32 / 17 DUO-FM shapes).
    n_per_dataset : int or None, default=10
        Shapes drawn from each dataset's split (without replacement, seeded, kept in file
        order); ``None`` or more than the split has: all of them.
    datasets : sequence of str, default=("FAUST_r", "SCAPE_r", "SMAL_r")
        Keys of :data:`MIXED_DATASETS`.
    turn : float in [0, 1], default=0.5
        Share of the shapes turned about the up axis (``+y``) by a random angle, uniform
        in ``[-pi, pi)``, about their vertex mean; ``angles`` records them (0 for the
        others).
    random_state : int, RandomState or None, default=0
        Seeds the subsets, which shapes are turned and the angles.
    normalize : bool, default=True

    Returns
    -------
    Bunch
        ``shapes``, ``names``, ``source`` (dataset name per shape), ``pairs`` (all
        within-dataset pairs ``i < j``: ground truth across datasets does not exist),
        ``angles`` (radians applied about ``axis``), ``axis`` (``"y"``), ``indices``
        (``{dataset: positions in its split}``), ``name``, ``description``.

    Notes
    -----
    Every dataset is up ``+y`` as loaded, but headings differ: FAUST_r faces +z except pose
    8 of each subject (about 90 degrees away), each SMAL_r animal has its own heading, and
    SCAPE_r's shapes are not consistently oriented at all (axis permutations, tilts,
    ``mesh007`` upside down; its ground truth was derived by a fit). Nothing is corrected
    with ground truth.

    Examples
    --------
    >>> b = load_mixed(n_per_dataset=8, random_state=0)  # doctest: +SKIP
    >>> len(b.shapes), sorted(set(b.source))  # doctest: +SKIP
    (24, ['FAUST_r', 'SCAPE_r', 'SMAL_r'])
    """
    _check_split(split, ("train", "test"))
    if not 0.0 <= float(turn) <= 1.0:
        raise ValueError(f"turn must be a share in [0, 1], got {turn!r}")
    unknown = [d for d in datasets if d not in MIXED_DATASETS]
    if unknown or not datasets:
        raise ValueError(f"datasets must be some of {sorted(MIXED_DATASETS)}, got "
                         f"{list(datasets)!r}")
    rng = check_random_state(random_state)
    base = default_data_dir() if root is None else Path(root).expanduser()
    shapes, source, indices = [], [], {}
    for d in datasets:
        bunch = MIXED_DATASETS[d][0](base, split=split, normalize=normalize)
        n = len(bunch.shapes)
        keep = np.arange(n) if n_per_dataset is None or n_per_dataset >= n else \
            np.sort(rng.choice(n, int(n_per_dataset), replace=False))
        indices[d] = keep
        shapes += [bunch.shapes[i] for i in keep]
        source += [d] * len(keep)
    turned = rng.rand(len(shapes)) < float(turn)
    angles = np.where(turned, rng.uniform(-np.pi, np.pi, len(shapes)), 0.0)
    shapes = [rotate_about_axis(s, a, "y") if a else s for s, a in zip(shapes, angles)]
    src = np.array(source)
    pairs = [(i, j) for i in range(len(shapes)) for j in range(i + 1, len(shapes))
             if src[i] == src[j]]
    return Bunch(
        shapes=shapes, names=[s.name for s in shapes], source=source, pairs=pairs,
        angles=angles, axis="y", indices=indices, name=f"mixed-{split}",
        description=(f"{' + '.join(datasets)} ({split} splits, {n_per_dataset} shapes each, "
                     f"seeded), {int(turned.sum())} of {len(shapes)} turned about +y by "
                     "random angles; within-dataset ground truth only (SCAPE_r's derived "
                     "by a fit)."))


def _read_pair_list(path: Path) -> list[tuple[int, int]]:
    if not path.is_file():
        raise FileNotFoundError(f"pair list not found: {path}")
    pairs = []
    for k, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        parts = re.split(r"[,\s]+", line)
        try:
            a, b = int(parts[0]), int(parts[1])
        except (IndexError, ValueError):
            raise ValueError(f"{path}, line {k}: expected 'a,b' shape ids, got {line!r}") from None
        pairs.append((a, b))
    return pairs


def _read_index_file(path: Path, n_rows: int, n_target: int, one_based: bool) -> np.ndarray:
    idx = read_vts(path, n_target, one_based=one_based)
    if len(idx) != n_rows:
        raise ValueError(f"{path}: {len(idx)} rows, expected {n_rows} (one per vertex of "
                         "the source shape)")
    return idx


def load_shrec19(root: Optional[PathLike] = None, *, normalize: bool = True,
                 load_gt: bool = True) -> Bunch:
    """SHREC'19 "Matching humans with different connectivity" (original meshes).

    Parameters
    ----------
    root : path-like, optional
        The ``SHREC19_orig`` folder (holding ``mat/``; ``matches/FARMgt_txt/`` for the
        ground-truth maps) or the data folder above it.
    normalize : bool, default=True
    load_gt : bool, default=True
        Read the FARM ground-truth maps of the staged pairs.

    Returns
    -------
    Bunch
        ``shapes``: one per ``mat/<id>.mat`` present, in increasing id order, with
        ``correspondence = smpl_matches - 1`` (6890 SMPL template vertices);
        ``ids``: the SHREC'19 shape id of each shape; ``names``: the name stored in the
        file; ``pairs``: the official pairs (``(i, j)`` indices into ``shapes``) whose two
        shapes are present, from ``staged_pairs.txt`` when it exists, else from
        ``PAIRS_list_SHREC19_connectivity.txt``; ``gt_maps``: ``{(i, j): p2p_ij}``, the
        FARM ground truth as a dense map from shape ``i`` to shape ``j`` (length ``n_i``,
        0-based) for the pairs whose file exists; ``name``, ``description``.

    Notes
    -----
    The official evaluation measures errors only at the ``smpl_matches`` vertices of
    the source shape: ``gt_maps[(i, j)][shapes[i].correspondence]``.
    """
    import scipy.io

    base = _dataset_root(root, "SHREC19_orig", "mat")
    mats = sorted((base / "mat").glob("*.mat"), key=lambda p: (len(p.stem), p.stem))
    mats = [m for m in mats if m.stem.isdigit()]
    if not mats:
        raise FileNotFoundError(f"SHREC'19: no <id>.mat files in {base / 'mat'}")
    shapes, ids, names = [], [], []
    for m in mats:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the opaque MATLAB graph object 'G'
                d = scipy.io.loadmat(str(m))
            sd = d["Shape_df"][0, 0]
            verts = np.asarray(sd["VERT"], dtype=np.float64)
            faces = np.asarray(sd["TRIV"], dtype=np.int64) - 1
            corr = np.asarray(d["smpl_matches"], dtype=np.int64).ravel() - 1
            raw_name = d.get("name")
            label = str(np.ravel(raw_name)[0]) if raw_name is not None and np.size(raw_name) else m.stem
        except (KeyError, IndexError, ValueError, TypeError) as exc:
            raise ValueError(f"{m}: not a SHREC'19 shape file (expected Shape_df.VERT/TRIV "
                             f"and smpl_matches; {type(exc).__name__}: {exc})") from None
        except Exception as exc:  # scipy raises various errors on corrupt files
            raise ValueError(f"{m}: could not read the MATLAB file ({exc})") from None
        if corr.size and (corr.min() < 0 or corr.max() >= len(verts)):
            raise ValueError(f"{m}: smpl_matches out of range [1, {len(verts)}]")
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # shape 19 has two components
                shape = Shape(verts, faces, name=f"shrec19_{m.stem}", correspondence=corr)
        except ShapeError as exc:
            raise ShapeError(f"{m}: {exc}") from None
        shapes.append(_finish(shape, normalize))
        ids.append(int(m.stem))
        names.append(label)
    pos = {sid: i for i, sid in enumerate(ids)}
    staged = base / "staged_pairs.txt"
    pair_file = staged if staged.is_file() else base / "PAIRS_list_SHREC19_connectivity.txt"
    pairs_ids = _read_pair_list(pair_file) if pair_file.is_file() else []
    pairs = [(pos[a], pos[b]) for a, b in pairs_ids if a in pos and b in pos]
    gt_maps = {}
    gt_dir = base / "matches" / "FARMgt_txt"
    if load_gt and gt_dir.is_dir():
        for i, j in pairs:
            f = gt_dir / f"{ids[i]}_{ids[j]}.txt"
            if f.is_file():
                gt_maps[(i, j)] = _read_index_file(f, shapes[i].n_vertices,
                                                   shapes[j].n_vertices, one_based=True)
    return Bunch(
        shapes=shapes, ids=ids, names=names, pairs=pairs, gt_maps=gt_maps,
        name="SHREC19",
        description=("SHREC'19 humans with different connectivity (original meshes), "
                     f"{len(shapes)} shapes; ground truth: smpl_matches (6890 SMPL vertices) "
                     "per shape and FARM dense maps for the official pairs; test only."))


def load_cat_lion(root: Optional[PathLike] = None, *, normalize: bool = True) -> Bunch:
    """The pyFM example pair: ``cat-00`` and ``lion-00``.

    Parameters
    ----------
    root : path-like, optional
        The ``pyFM_cat_lion`` folder or the data folder above it.
    normalize : bool, default=True

    Returns
    -------
    Bunch
        ``shapes = [cat, lion]`` (no template correspondence), ``pairs = [(0, 1)]``,
        ``gt_maps = {(1, 0): lion2cat}`` (approximate dense map from the lion to the cat,
        length 5000, 0-based), ``landmarks`` (20 x 2: column 0 cat vertex, column 1 lion
        vertex, 0-based), ``name``, ``description``.
    """
    base = _dataset_root(root, "pyFM_cat_lion", "cat-00.off")
    cat = _finish(read_off(base / "cat-00.off", name="cat-00"), normalize)
    lion = _finish(read_off(base / "lion-00.off", name="lion-00"), normalize)
    lion2cat = _read_index_file(base / "lion2cat", lion.n_vertices, cat.n_vertices,
                                one_based=False)
    lm_path = base / "landmarks.txt"
    if not lm_path.is_file():
        raise FileNotFoundError(f"landmark file not found: {lm_path}")
    try:
        landmarks = np.loadtxt(lm_path, dtype=np.int64, ndmin=2)
    except ValueError:
        raise ValueError(f"{lm_path}: expected rows 'cat_vertex lion_vertex'") from None
    if landmarks.shape[1] != 2:
        raise ValueError(f"{lm_path}: expected 2 columns, got {landmarks.shape[1]}")
    if (landmarks.min() < 0 or landmarks[:, 0].max() >= cat.n_vertices
            or landmarks[:, 1].max() >= lion.n_vertices):
        raise ValueError(f"{lm_path}: landmark indices out of range (0-based)")
    return Bunch(
        shapes=[cat, lion], names=["cat-00", "lion-00"], pairs=[(0, 1)],
        gt_maps={(1, 0): lion2cat}, landmarks=landmarks, name="cat_lion",
        description=("pyFM example pair cat-00 (7207 v) / lion-00 (5000 v); approximate "
                     "dense ground truth lion2cat and 20 landmarks (0-based)."))
