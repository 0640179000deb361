"""Functional maps (numpy): energy terms, solvers, conversions and ZoomOut.

``C_12`` has shape ``(k2, k1)`` and ``p2p_21`` has length ``n2`` (see ``DEVELOPERS.md``).
The energy terms and the operators they use live in :mod:`.energy`, the solves in
:mod:`.solvers`, map conversions in :mod:`.convert` and ZoomOut in :mod:`.zoomout`. The
torch layer (differentiable solve, soft maps, losses on ``C``) is :mod:`ncpkit.nn`.
"""

from .convert import (check_weights, concatenate_features, features_to_p2p, fmap_to_p2p,
                      nearest_neighbors, p2p_to_fmap)
from .energy import (DescriptorPreservation, LaplacianCommutativity, OperatorCommutativity,
                     descriptor_operators, effective_n_descriptors, energy_normalizers,
                     fmap_energy, laplacian_mask, orientation_operators, quadratic_form,
                     spectral_descriptors)
from .solvers import constant_coefficient, solve_fmap
from .zoomout import check_sizes, sample_areas, zoomout, zoomout_refine

from . import convert, energy, solvers

__all__ = [*energy.__all__, *solvers.__all__, *convert.__all__, "check_sizes", "sample_areas",
           "zoomout", "zoomout_refine"]
