"""Evaluation of point-to-point maps: geodesic errors, Princeton curves, map quality and
scikit-learn scorers.

Topic modules: :mod:`.errors` (against the ground truth), :mod:`.keypoints` (UKPGAN's
keypoint IoU, keypoint-transfer errors), :mod:`.quality` (without ground truth),
:mod:`.scorers` (for cross-validation and grid search). Every public name is re-exported
here, as is :class:`~ncpkit.geometry.GeodesicCache` (it lives in
:mod:`ncpkit.geometry.geodesics`).

Convention (``DEVELOPERS.md``): a map from shape ``s`` to shape ``t`` is ``p2p_st``, an
int array of length ``n_s`` with values in ``[0, n_t)``. Errors are x100 on unit-area
shapes except the per-point :func:`geodesic_errors` (unit-area units).
"""

from ..geometry.geodesics import GeodesicCache
from .errors import (cloud_geodesic_errors, evaluate_maps, geodesic_errors,
                     geodesic_errors_from_gt, ground_truth_map, ground_truth_pairs,
                     keypoint_errors, label_transfer_iou, mean_geodesic_error, mean_iou, pair_errors, pck,
                     point_errors, princeton_auc, princeton_curve)
from .keypoints import (KEYPOINT_IOU_THRESHOLDS, keypoint_id_matches, keypoint_iou,
                        keypoint_iou_curve, keypoint_transfer_errors)
from .quality import (bijectivity, coverage, cycle_distances, cycle_error,
                      disagreeing_shapes, embedding_dirichlet, embedding_min_distance,
                      geodesic_distortion, map_disagreement, map_smoothness,
                      map_tears, torn_shapes)
from .scorers import cycle_consistency_scorer, geodesic_error_scorer, match_maps

from . import errors, keypoints, quality, scorers

__all__ = ["GeodesicCache", *errors.__all__, *keypoints.__all__, *quality.__all__,
           *scorers.__all__]
