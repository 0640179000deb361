"""Geometry core: Laplacian and mass, spectra, gradients, descriptors, geodesics,
simplification and the per-shape operator cache."""

from .laplacian import eigendecomposition, laplacian_and_mass, spectral_projection

__all__ = ["laplacian_and_mass", "eigendecomposition", "spectral_projection"]
