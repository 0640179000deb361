"""Functional maps: solvers, conversions, ZoomOut and structural losses.

``C_12`` has shape ``(k2, k1)`` and ``p2p_21`` has length ``n2`` (see ``DEVELOPERS.md``).
numpy functions live in :mod:`.solvers`, :mod:`.convert` and :mod:`.zoomout`; the torch
losses in :mod:`.losses` (torch is imported lazily, inside the functions).
"""

from .convert import features_to_p2p, fmap_to_p2p, nearest_neighbors, p2p_to_fmap, soft_p2p_torch
from .losses import (bijectivity_loss, coupling_loss, laplacian_commutativity_loss,
                     orthogonality_loss, spectral_chamfer_loss)
from .solvers import (constant_coefficient, descriptor_operators, effective_n_descriptors,
                      energy_normalizers, fmap_energy, laplacian_mask, orientation_operators,
                      solve_fmap, solve_fmap_torch, spectral_descriptors)
from .zoomout import zoomout, zoomout_refine

__all__ = [
    "laplacian_mask",
    "solve_fmap",
    "solve_fmap_torch",
    "fmap_energy",
    "energy_normalizers",
    "effective_n_descriptors",
    "constant_coefficient",
    "spectral_descriptors",
    "descriptor_operators",
    "orientation_operators",
    "fmap_to_p2p",
    "p2p_to_fmap",
    "features_to_p2p",
    "nearest_neighbors",
    "soft_p2p_torch",
    "zoomout",
    "zoomout_refine",
    "bijectivity_loss",
    "orthogonality_loss",
    "laplacian_commutativity_loss",
    "spectral_chamfer_loss",
    "coupling_loss",
]
