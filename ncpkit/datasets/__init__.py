"""Datasets: the generated default collection (``make_*``) and loaders of benchmark layouts.

Generated data needs no download and carries exact ground truth, so it is what examples
and tests use. Loaders read the usual research layouts (FAUST_r, SMAL_r, SCAPE_a,
SHREC'19, the pyFM cat/lion pair, KeypointNet) from a folder you provide; nothing is
downloaded. :mod:`.clouds` draws point clouds from meshes with exact ground truth,
:mod:`.templates` defines the template keypoints and parts of FAUST_r, SCAPE_r, SMAL_r.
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
from .clouds import CLOUD_DATASETS, load_clouds, sample_clouds
from .keypointnet import KEYPOINTNET_CATEGORIES, keypointnet_pairs, load_keypointnet, read_pcd
from .synthetic import LIMB_DIRECTIONS, as_point_clouds, make_creature_pair, make_creatures
from .templates import (TEMPLATE_ANNOTATIONS, TemplateAnnotation, carry_keypoints, carry_labels,
                        farthest_template_rows, template_row_labels)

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
    "CLOUD_DATASETS",
    "load_clouds",
    "sample_clouds",
    "KEYPOINTNET_CATEGORIES",
    "keypointnet_pairs",
    "load_keypointnet",
    "read_pcd",
    "TEMPLATE_ANNOTATIONS",
    "TemplateAnnotation",
    "carry_keypoints",
    "carry_labels",
    "farthest_template_rows",
    "template_row_labels",
]
