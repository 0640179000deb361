"""Datasets: the generated default collection (``make_*``) and loaders of benchmark layouts.

Generated data needs no download and carries exact ground truth, so it is what examples
and tests use. Loaders read the usual research layouts (FAUST_r, SMAL_r, SCAPE_a,
SHREC'19, the pyFM cat/lion pair) from a folder you provide; nothing is downloaded.
"""

from .synthetic import LIMB_DIRECTIONS, as_point_clouds, make_creature_pair, make_creatures

__all__ = [
    "LIMB_DIRECTIONS",
    "as_point_clouds",
    "make_creature_pair",
    "make_creatures",
]
