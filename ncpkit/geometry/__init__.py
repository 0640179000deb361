"""Geometry core: Laplacian and mass, spectra, gradients, descriptors, geodesics,
simplification, alignment about an up axis or by full rotations and the per-shape operator
cache.

See ``doc/operators.md`` for a user guide.
"""

from .alignment import (
    align_about_axis,
    axis_angles_from_maps,
    axis_rotation,
    estimate_axis_rotation,
    estimate_rotation,
    rotate_shape,
    rotation_angle,
    synchronize_axis_rotations,
    synchronize_rotations,
    vote_angle,
)
from .descriptors import hks, hks_times, shape_dna, wks, wks_energies
from .geodesics import (GEODESIC_METHODS, GeodesicCache, GeodesicSolver, geodesic_distances,
                        paired_distances)
from .gradients import gradient_operators, tangent_frames, vertex_normals
from .laplacian import (clear_laplacian_cache, eigendecomposition, laplacian_and_mass,
                        shift_invert_factor, spectral_projection)
from .simplify import farthest_point_sampling, simplify, subsample_shape
from .operators import (
    ShapeOperators,
    clear_operator_cache,
    compute_operators,
    precompute_operators,
    shape_descriptors,
)

__all__ = [
    "axis_rotation",
    "estimate_axis_rotation",
    "synchronize_axis_rotations",
    "vote_angle",
    "axis_angles_from_maps",
    "align_about_axis",
    "estimate_rotation",
    "synchronize_rotations",
    "rotation_angle",
    "rotate_shape",
    "laplacian_and_mass",
    "clear_laplacian_cache",
    "eigendecomposition",
    "shift_invert_factor",
    "spectral_projection",
    "vertex_normals",
    "tangent_frames",
    "gradient_operators",
    "hks",
    "wks",
    "hks_times",
    "wks_energies",
    "shape_dna",
    "GeodesicSolver",
    "GeodesicCache",
    "paired_distances",
    "geodesic_distances",
    "GEODESIC_METHODS",
    "ShapeOperators",
    "compute_operators",
    "precompute_operators",
    "shape_descriptors",
    "clear_operator_cache",
    "simplify",
    "farthest_point_sampling",
    "subsample_shape",
]
