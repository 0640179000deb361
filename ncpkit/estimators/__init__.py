"""scikit-learn estimators over collections of shapes.

=============================  ======================================================
``UnsupervisedFMapMatcher``    stage 1: unsupervised deep functional maps
``NCPRefiner``                 stage 2: a fresh network fitted on noisy maps
``make_ncp_pipeline``          both stages in a ``Pipeline``, shared parameters once
``DescriptorMatcher``          axiomatic baselines: HKS / WKS / xyz + NN or FMAP
``ZoomOutRefiner``             ZoomOut refinement of any matcher's maps
``iterated_projections``       a ZoomOutRefiner projecting each map N times on K functions
``PairDenoiser``               test-time NCP: each map denoised by its own fresh network
``AxisAligner``                turn shapes to one heading about the up axis (no labels)
``RotationAligner``            turn shapes into one frame by full 3-D rotations (no labels)
``FewShotKeypointDetector``    FSKD: keypoints of a few labelled shapes carried by maps
``LabelTransfer``              per-vertex part labels carried by maps (one source or a vote)
``ClusterwiseMatcher``         one model per kind of shape (clusters of spectra, no labels)
``FeatureEnsemble``            several matchers' features side by side (``rounds_ensemble``)
=============================  ======================================================

One meaning per verb: matchers ``predict`` per-vertex features, ``match`` maps (lazy
:class:`~ncpkit.maps.PairMaps`) and ``transform`` shapes into
:class:`~ncpkit.maps.MatchedShapes` for the next ``Pipeline`` step; map refiners
(``ZoomOutRefiner``, ``PairDenoiser``) have no features and ``match`` / ``transform`` only.
"""

from ._base import BaseMapRefiner, BaseMatcher, unit_area
from ._network import NetworkMatcher
from .align import AxisAligner
from .baselines import DescriptorMatcher
from .clusterwise import ClusterwiseMatcher
from .denoise import PairDenoiser
from .ensemble import FeatureEnsemble, rounds_ensemble
from .ncp import (CycleConsistencyWarning, MapDisagreementWarning, NCPRefiner,
                  TornMapWarning, make_ncp_pipeline)
from .refine import ZoomOutRefiner, iterated_projections, projection_params
from .rotation_align import RotationAligner
from .stage1 import UnsupervisedFMapMatcher
from .transfer import FewShotKeypointDetector, LabelTransfer, default_transfer_matcher

__all__ = ["AxisAligner", "BaseMapRefiner", "BaseMatcher", "ClusterwiseMatcher",
           "CycleConsistencyWarning", "MapDisagreementWarning", "TornMapWarning",
           "DescriptorMatcher", "FeatureEnsemble", "FewShotKeypointDetector", "LabelTransfer",
           "NCPRefiner",
           "NetworkMatcher", "PairDenoiser", "RotationAligner", "UnsupervisedFMapMatcher",
           "ZoomOutRefiner",
           "default_transfer_matcher", "iterated_projections", "make_ncp_pipeline",
           "projection_params", "rounds_ensemble", "unit_area"]
