"""Neural networks for ncpkit (torch): DiffusionNet, the point-cloud backbones (PointMLP,
DGCNN, PointNet++, a residual MLP), the differentiable functional-map layer, the NCP
losses, losses on functional maps, the networks' input, augmentation, test-time denoising.

All of ncpkit's torch code lives here (and in the estimators that train networks).
Importing this package imports torch; nothing global (threads, seeds, default dtype or
device) is changed at import.
"""

from .augment import augment, random_rotation
from .backbones import BACKBONES, POINT_BACKBONES, build_network
from .denoise import DenoiseResult, denoise_map_network, map_cycle_loss
from .diffusion_net import (DiffusionNet, DiffusionNetBlock, LearnedTimeDiffusion, MiniMLP,
                            SpatialGradientFeatures)
from .fmap_layer import laplacian_mask_torch, soft_p2p_torch, solve_fmap_torch
from .fmap_losses import (bijectivity_loss, coupling_loss, laplacian_commutativity_loss,
                          orthogonality_loss, spectral_chamfer_loss)
from .losses import (cycle_loss, lie_loss, pairwise_distances, point_info_nce_loss,
                     soft_map_rows, supervised_fmap_loss)
from .point_nets import (DGCNN, POINTMLP_AUTHORS_CONFIG, PointMLP, PointNet2, ResidualMLP,
                         ball_group, farthest_point_sample, interpolate_features, knn)
from .objectives import (INPUT_FEATURES, NCP_LOSSES, descriptor_of, input_channels, ncp_loss,
                         network_input, reads_xyz, unsupervised_fmap_loss)
from .tensors import (ShapeBatch, ShapeTensors, SparseOperator, as_seed, seeded_global_rng,
                      sparse_mm, take_rows, torch_generator)
from .training import (TrainingDivergedWarning, TrainingResult, fit_network, resolve_device,
                       torch_threads)

__all__ = [
    "DiffusionNet", "DiffusionNetBlock", "LearnedTimeDiffusion", "MiniMLP",
    "SpatialGradientFeatures",
    "PointMLP", "DGCNN", "PointNet2", "ResidualMLP", "POINTMLP_AUTHORS_CONFIG",
    "farthest_point_sample", "knn", "ball_group", "interpolate_features",
    "BACKBONES", "POINT_BACKBONES", "build_network",
    "ShapeTensors", "ShapeBatch", "SparseOperator", "sparse_mm", "take_rows", "as_seed",
    "torch_generator",
    "seeded_global_rng",
    "augment", "random_rotation",
    "solve_fmap_torch", "laplacian_mask_torch", "soft_p2p_torch",
    "bijectivity_loss", "orthogonality_loss", "laplacian_commutativity_loss",
    "spectral_chamfer_loss", "coupling_loss",
    "point_info_nce_loss", "lie_loss", "cycle_loss", "soft_map_rows", "pairwise_distances",
    "supervised_fmap_loss",
    "INPUT_FEATURES", "NCP_LOSSES", "input_channels", "network_input", "ncp_loss",
    "reads_xyz", "descriptor_of", "unsupervised_fmap_loss",
    "TrainingDivergedWarning", "TrainingResult", "fit_network", "resolve_device",
    "torch_threads",
    "DenoiseResult", "denoise_map_network", "map_cycle_loss",
]
