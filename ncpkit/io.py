"""Files people share: fitted models and point-to-point maps.

Model files
    One file written with :func:`torch.save` holding only plain data: the estimator's class
    name, its parameters as JSON, small fitted attributes as JSON, and the network weights
    as tensors. :func:`load_model` reads it with ``torch.load(..., weights_only=True)``, so a
    model file cannot run code when it is loaded; a file with anything else in it is refused.

Map files
    Text, one integer per line, preceded by a ``#`` header that states the shapes, the vertex
    counts and the indexing base::

        # ncpkit point-to-point map v1
        # from: A.off (5000 vertices)
        # to: B.off (4800 vertices)
        # indexing: 0-based
        # line i below is the vertex of 'to' matched to vertex i of 'from'
        17
        ...

    :func:`load_map` honours the ``indexing`` line (``1-based`` files are converted) and
    accepts headerless files (0-based unless told otherwise).
"""

from __future__ import annotations

import json
import os
import pickle
import re
import zipfile
from pathlib import Path
from typing import Any, Optional

import numpy as np

from .estimators import NCPRefiner, UnsupervisedFMapMatcher

__all__ = ["save_model", "load_model", "save_map", "load_map", "ModelFileError"]

MODEL_FORMAT = "ncpkit-model"
MODEL_VERSION = 1
#: Names a model file may set on the estimator: scikit-learn's fitted attributes (``name_``).
_FITTED_NAME = re.compile(r"[a-z][a-z0-9_]*_")


class ModelFileError(ValueError):
    """A model file that is not an ncpkit model, is damaged, or holds unsafe content."""


def _registry() -> dict[str, type]:
    return {c.__name__: c for c in (NCPRefiner, UnsupervisedFMapMatcher)}


def _unpickling_reason(exc: BaseException) -> str:
    """The telling part of torch's weights-only refusal (it names the refused global)."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc))
    m = re.search(r"Unsupported global: GLOBAL (\S+)", text)
    if m:
        return f"it names {m.group(1)}"
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return lines[-1][:120] if lines else type(exc).__name__


def _refuse_existing(path: Path, overwrite: bool) -> None:
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True (--force) to replace it")


def save_model(estimator: Any, path: "str | os.PathLike[str]", *, overwrite: bool = False) -> Path:
    """Write a fitted :class:`~ncpkit.estimators.NCPRefiner` or
    :class:`~ncpkit.estimators.UnsupervisedFMapMatcher` to ``path``.

    Never overwrites an existing file unless ``overwrite=True``. The estimator's
    parameters are stored as they are (``verbose`` included: set it on a clone before
    saving for a quiet model); the estimator is not modified.

    Parameters
    ----------
    estimator : NCPRefiner or UnsupervisedFMapMatcher
        Fitted.
    path : path-like
        The file to write (written to ``path.part`` first, then renamed).
    overwrite : bool, default=False
        Replace an existing file.

    Returns
    -------
    Path
        ``path``.
    """
    import torch

    path = Path(path)
    _refuse_existing(path, overwrite)
    name = type(estimator).__name__
    if name not in _registry():
        raise TypeError(f"save_model: cannot save a {name}; supported: {sorted(_registry())}")
    fitted = estimator.get_fitted_state()
    payload = {
        "format": MODEL_FORMAT,
        "version": MODEL_VERSION,
        "class": name,
        "params_json": json.dumps(estimator.get_params(deep=False)),
        "extra_json": json.dumps(fitted["attributes"]),
        "state_dict": {k: v.detach().cpu() for k, v in fitted["weights"].items()},
    }
    tmp = path.with_name(path.name + ".part")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def load_model(path: "str | os.PathLike[str]", *, device: Optional[str] = None) -> Any:
    """Read a model written by :func:`save_model`; runs no code from the file.

    Parameters
    ----------
    path : path-like
        A file written by :func:`save_model`.
    device : str, optional
        Overrides the stored ``device`` parameter (e.g. ``"cuda"``).

    Returns
    -------
    NCPRefiner or UnsupervisedFMapMatcher
        Fitted, with the stored parameters.

    Raises
    ------
    FileNotFoundError
        If there is no such file.
    ModelFileError
        If the file holds anything but plain data (e.g. a pickled object), is damaged, is
        not an ncpkit model, has parameters the estimator does not know, or weights that
        do not fit its parameters.
    """
    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such model file")
    if not zipfile.is_zipfile(path):  # save_model writes torch's zip format
        raise ModelFileError(f"{path}: not a readable ncpkit model (not a torch zip file)")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise ModelFileError(
            f"{path}: refused, the file holds objects other than plain data and tensors "
            f"(it may have been tampered with): {_unpickling_reason(exc)}") from None
    except Exception as exc:  # zip/format errors
        raise ModelFileError(f"{path}: not a readable ncpkit model ({type(exc).__name__}: "
                             f"{exc})") from None
    if not isinstance(payload, dict) or payload.get("format") != MODEL_FORMAT:
        raise ModelFileError(f"{path}: not an ncpkit model file")
    if payload.get("version") != MODEL_VERSION:
        raise ModelFileError(f"{path}: model format version {payload.get('version')!r} is not "
                             f"supported (this ncpkit reads version {MODEL_VERSION})")
    cls = _registry().get(payload.get("class"))
    if cls is None:
        raise ModelFileError(f"{path}: unknown estimator class {payload.get('class')!r}")
    try:
        params = json.loads(payload["params_json"])
        extra = json.loads(payload["extra_json"])
        state = payload["state_dict"]
    except (KeyError, TypeError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"{path}: damaged model file ({exc})") from None
    if not isinstance(params, dict) or not isinstance(extra, dict) or \
            not isinstance(state, dict):
        raise ModelFileError(f"{path}: damaged model file (parameters, attributes and "
                             "weights must be dicts)")
    known = set(cls._get_param_names())
    unknown = sorted(str(p) for p in params if p not in known)
    if unknown:
        raise ModelFileError(f"{path}: {cls.__name__} has no parameter"
                             f"{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} "
                             "(written by another version of ncpkit?)")
    odd = sorted(str(a) for a in extra if not _FITTED_NAME.fullmatch(str(a)) or a == "network_")
    if odd:
        raise ModelFileError(f"{path}: damaged model file ({', '.join(map(repr, odd[:3]))} "
                             "are not fitted attributes)")
    if device is not None:
        params["device"] = device
    try:
        est = cls(**params)
        est.set_fitted_state({"weights": state, "attributes": extra})
    except (ValueError, TypeError, KeyError, RuntimeError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ModelFileError(f"{path}: the stored weights or attributes do not fit a "
                             f"{cls.__name__} with the stored parameters ({reason})") from None
    return est


def save_map(p2p: Any, path: "str | os.PathLike[str]", *, source: str = "source",
             target: str = "target", n_target: Optional[int] = None, one_based: bool = False,
             overwrite: bool = False) -> Path:
    """Write a map (``p2p[i]`` = vertex of ``target`` matched to vertex ``i`` of ``source``)."""
    path = Path(path)
    _refuse_existing(path, overwrite)
    p2p = np.asarray(p2p, dtype=np.int64).ravel()
    base = 1 if one_based else 0
    n_t = f"{n_target} vertices" if n_target is not None else "vertex count not stated"
    header = "\n".join([
        "ncpkit point-to-point map v1",
        f"from: {source} ({len(p2p)} vertices)",
        f"to: {target} ({n_t})",
        f"indexing: {base}-based",
        "line i below is the vertex of 'to' matched to vertex i of 'from'",
    ])
    np.savetxt(path, p2p + base, fmt="%d", header=header, comments="# ")
    return path


def load_map(path: "str | os.PathLike[str]", *, one_based: Optional[bool] = None) -> np.ndarray:
    """Read a map file into a 0-based int64 array (see the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such map file")
    base_from_header = None
    with open(path) as fh:
        for line in fh:
            if not line.startswith("#"):
                break
            if "indexing:" in line:
                base_from_header = 1 if "1-based" in line else 0
    try:
        values = np.loadtxt(path, dtype=np.int64, comments="#", ndmin=1)
    except ValueError as exc:
        raise ValueError(f"{path}: a map file holds one integer per line ({exc})") from None
    base = base_from_header if one_based is None else int(one_based)
    base = base or 0
    values = values - base
    if values.size and values.min() < 0:
        raise ValueError(f"{path}: negative vertex index after {base}-based conversion")
    return values
