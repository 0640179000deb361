"""Datasets: the generated default collection (``make_*``) and loaders of benchmark layouts.

Generated data needs no download and carries exact ground truth, so it is what examples
and tests use. Loaders read the usual research layouts (FAUST_r, SMAL_r, SCAPE_a,
SHREC'19, the pyFM cat/lion pair) from a folder you provide; nothing is downloaded.
"""

from .loaders import (
    MIXED_DATASETS,
    default_data_dir,
    load_cat_lion,
    load_faust_r,
    load_mixed,
    load_scape_a,
    load_scape_r,
    load_shrec19,
    load_smal_r,
    load_vts_collection,
    read_off,
    read_vts,
)
from .synthetic import LIMB_DIRECTIONS, as_point_clouds, make_creature_pair, make_creatures

__all__ = [
    "default_data_dir",
    "load_cat_lion",
    "load_faust_r",
    "load_mixed",
    "load_scape_a",
    "load_scape_r",
    "MIXED_DATASETS",
    "load_shrec19",
    "load_smal_r",
    "load_vts_collection",
    "read_off",
    "read_vts",
    "LIMB_DIRECTIONS",
    "as_point_clouds",
    "make_creature_pair",
    "make_creatures",
]
