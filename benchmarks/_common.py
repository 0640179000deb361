"""Shared helpers of the benchmark scripts: machine description, results JSON, tables.

Every benchmark writes ``benchmarks/results/<name>.json``::

    {"command": "python benchmarks/x.py --quick", "machine": "...", "date": "ISO 8601",
     "rows": [{"dataset", "method", "metric", "value", "seconds", ...}, ...]}
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import sys
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional, Sequence

HERE = Path(__file__).resolve().parent
RESULTS_DIR = HERE / "results"
DEFAULT_DATA = HERE.parent.parent / "shared" / "data"
REQUIRED_KEYS = ("dataset", "method", "metric", "value", "seconds")

__all__ = ["machine_info", "write_results", "print_table", "start_run", "axis_aligner",
           "RESULTS_DIR", "DEFAULT_DATA"]


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _mem_gib() -> Optional[float]:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemTotal:"):
                    return int(line.split()[1]) / 2**20
    except OSError:
        pass
    return None


def machine_info() -> str:
    """One line describing the machine: CPU, cores, memory, OS, Python, numpy/scipy/torch."""
    parts = [_cpu_model(), f"{os.cpu_count()} cores"]
    mem = _mem_gib()
    if mem is not None:
        parts.append(f"{mem:.0f} GiB RAM")
    parts.append(f"{platform.system()} {platform.release()}")
    parts.append(f"Python {platform.python_version()}")
    for mod in ("numpy", "scipy", "torch"):
        try:
            parts.append(f"{mod} {__import__(mod).__version__}")
        except ImportError:
            pass
    try:
        import torch

        if torch.cuda.is_available():
            parts.append(f"GPU {torch.cuda.get_device_name(0)}")
    except ImportError:
        pass
    return ", ".join(parts)


def write_results(name: str, rows: Sequence[Mapping[str, Any]],
                  argv: Optional[Sequence[str]] = None) -> Path:
    """Write ``benchmarks/results/<name>.json`` and return its path.

    Parameters
    ----------
    name : str
        File stem, e.g. ``"operators"`` or ``"operators_quick"``.
    rows : sequence of dict
        Each with at least ``dataset``, ``method``, ``metric``, ``value``, ``seconds``.
    argv : sequence of str, optional
        The command line (default ``sys.argv``); recorded as ``python <argv...>``.
    """
    rows = [dict(r) for r in rows]
    for i, r in enumerate(rows):
        missing = [k for k in REQUIRED_KEYS if k not in r]
        if missing:
            raise ValueError(f"row {i} lacks {missing}: {r}")
    argv = list(sys.argv if argv is None else argv)
    if argv and argv[0].endswith(".py"):
        try:
            argv[0] = os.path.relpath(argv[0], HERE.parent)
        except ValueError:
            pass
        argv = ["python"] + argv
    payload = {
        "command": " ".join(argv),
        "machine": machine_info(),
        "date": _dt.datetime.now().isoformat(timespec="seconds"),
        "rows": rows,
    }
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    path = RESULTS_DIR / f"{name}.json"
    with open(path, "w") as fh:
        json.dump(payload, fh, indent=1, default=_json_default)
        fh.write("\n")
    return path


def _json_default(obj):
    try:
        import numpy as np

        if isinstance(obj, np.generic):
            return obj.item()
        if isinstance(obj, np.ndarray):
            return obj.tolist()
    except ImportError:
        pass
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if v != 0 and (abs(v) < 1e-3 or abs(v) >= 1e6):
            return f"{v:.3e}"
        return f"{v:.4g}"
    return str(v)


def print_table(rows: Iterable[Mapping[str, Any]],
                columns: Optional[Sequence[str]] = None, file=None) -> None:
    """Print rows as an aligned text table (columns: the required keys first, then
    any others in order of appearance)."""
    rows = list(rows)
    if not rows:
        print("(no rows)", file=file)
        return
    if columns is None:
        columns = [k for k in REQUIRED_KEYS if any(k in r for r in rows)]
        for r in rows:
            for k in r:
                if k not in columns:
                    columns.append(k)
    cells = [[_fmt(r.get(c, "")) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    print("  ".join(c.ljust(w) for c, w in zip(columns, widths)), file=file)
    print("  ".join("-" * w for w in widths), file=file)
    for row in cells:
        print("  ".join(x.ljust(w) for x, w in zip(row, widths)), file=file)


def start_run(args) -> bool:
    """Set torch's threads to ``args.threads``; False, with a message, when ``args.data``
    is not a folder (the caller then exits with status 2)."""
    import torch

    torch.set_num_threads(args.threads)
    if not Path(args.data).is_dir():
        print(f"data folder {args.data} not found (pass --data)")
        return False
    return True


def stage2_label(round_: int) -> str:
    """The name of stage 2's round ``round_`` (1-based) in result rows: ``"stage 2"``,
    ``"stage 2 repeated"``, ``"stage 2 repeated x2"``, ... (``report.py`` matches them)."""
    if round_ == 1:
        return "stage 2"
    return "stage 2 repeated" + (f" x{round_ - 1}" if round_ > 2 else "")


def axis_aligner(solver: str = "orient", axis: str = "y", seed: int = 0):
    """The ``AxisAligner`` of the benchmarks' ``--align``: WKS + fmap maps with the given
    fmap solve (``"energy"``, pyFM's, gives fewer left-right flips on FAUST_r's humans;
    ``"orient"``, the same with the orientation-preserving term, fewer still)."""
    from ncpkit.estimators import AxisAligner, DescriptorMatcher

    matcher = {"closed_form": DescriptorMatcher("wks", n_fmap=30),
               "energy": DescriptorMatcher("wks", n_fmap=30, solver="energy"),
               "orient": DescriptorMatcher("wks", n_fmap=30, solver="energy", lam_orient=1.0),
               }[solver]
    return AxisAligner(matcher=matcher, axis=axis, random_state=seed)


def save_maps(path: Path, maps: Mapping[tuple[str, str], tuple[list, Mapping]],
              features: Optional[Mapping[tuple[str, str], tuple[list, Mapping]]] = None
              ) -> Path:
    """Write scored maps to ``path`` (.npz): ``{(dataset, method): (shape names, {pair:
    p2p})}``, each group's maps concatenated with their pairs and lengths (no pickles);
    ``features``: ``{(dataset, method): (shape names, {shape index: (n, d) array})}``."""
    import numpy as np

    arrays: dict[str, Any] = {}
    index = []
    feature_index = []
    for g, ((dataset, method), (names, group)) in enumerate((features or {}).items()):
        feature_index.append({"dataset": dataset, "method": method, "names": list(names),
                              "shapes": [int(i) for i in group]})
        for i, f in group.items():
            arrays[f"features_{g}_{int(i)}"] = f
    for g, ((dataset, method), (names, group)) in enumerate(maps.items()):
        pairs = list(group)
        index.append({"dataset": dataset, "method": method, "names": list(names)})
        arrays[f"pairs_{g}"] = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        arrays[f"lengths_{g}"] = np.array([len(group[p]) for p in pairs], dtype=np.int64)
        arrays[f"maps_{g}"] = (np.concatenate([np.asarray(group[p], np.int64) for p in pairs])
                               if pairs else np.zeros(0, np.int64))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, index=np.array(json.dumps(index)),
                        feature_index=np.array(json.dumps(feature_index)), **arrays)
    return path


def load_maps(path: Path) -> tuple[dict, dict]:
    """Read what :func:`save_maps` wrote: ``(maps, features)``, as it took them."""
    import numpy as np

    with np.load(path) as z:
        feats = {}
        for g, entry in enumerate(json.loads(str(z["feature_index"]))):
            feats[(entry["dataset"], entry["method"])] = (
                entry["names"], {i: z[f"features_{g}_{i}"] for i in entry["shapes"]})
        out = {}
        for g, entry in enumerate(json.loads(str(z["index"]))):
            pairs, lengths = z[f"pairs_{g}"], z[f"lengths_{g}"]
            chunks = np.split(z[f"maps_{g}"], np.cumsum(lengths)[:-1]) if len(pairs) else []
            out[(entry["dataset"], entry["method"])] = (
                entry["names"], {(int(s), int(t)): m for (s, t), m in zip(pairs, chunks)})
    return out, feats


def mean_by_shape(values: Mapping[tuple[int, int], float]) -> dict[int, float]:
    """``{shape index: mean of the values of the pairs it is in (source or target)}``, in
    index order: which shapes a large mean over pairs comes from."""
    import numpy as np

    shapes = sorted({i for pair in values for i in pair})
    return {i: float(np.mean([v for pair, v in values.items() if i in pair])) for i in shapes}
