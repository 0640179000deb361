"""Princeton curves (fraction of correspondences within a geodesic error) of benchmark rows.

Reads a results file of ``benchmarks/ncp_meshes.py`` (rows carry a ``princeton`` curve at
the thresholds ``linspace(0, 0.25, 26)``) and draws the rows asked for, one figure per
dataset, into ``doc/<name>_<dataset>_princeton.png``.

Usage::

    python benchmarks/plot_princeton.py ncp_smal_steps_paper_reg [--methods "stage 1" ...]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
THRESHOLDS = np.linspace(0.0, 0.25, 26)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("name", help="results file stem in benchmarks/results/")
    p.add_argument("--methods", nargs="*", default=None, help="rows to draw (default: all)")
    p.add_argument("--out", type=Path, default=HERE.parent / "doc")
    p.add_argument("--overwrite", action="store_true")
    args = p.parse_args(argv)

    from ncpkit.viz import plot_princeton, save_figure

    data = json.loads((HERE / "results" / f"{args.name}.json").read_text())
    rows = [r for r in data["rows"] if "princeton" in r
            and (args.methods is None or r["method"] in args.methods)]
    if not rows:
        print(f"{args.name}: no rows with a princeton curve", file=sys.stderr)
        return 2
    for dataset in dict.fromkeys(r["dataset"] for r in rows):
        curves = {f"{r['method']} ({r['value']:.2f})": (THRESHOLDS, np.asarray(r["princeton"]))
                  for r in rows if r["dataset"] == dataset}
        fig = plot_princeton(curves, title=f"{dataset}: {args.name}")
        slug = re.sub(r"[^A-Za-z0-9]+", "_", dataset).strip("_")
        path = args.out / f"{args.name}_{slug}_princeton.png"
        save_figure(fig, path, overwrite=args.overwrite)
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
