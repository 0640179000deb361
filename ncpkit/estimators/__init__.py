"""scikit-learn estimators over collections of shapes.

=============================  ======================================================
``UnsupervisedFMapMatcher``    stage 1: unsupervised deep functional maps
``NCPRefiner``                 stage 2: a fresh network fitted on noisy maps
``DescriptorMatcher``          axiomatic baselines: HKS / WKS / xyz + NN or FMAP
``ZoomOutRefiner``             ZoomOut refinement of any matcher's maps
``AxisAligner``                turn shapes to one heading about the up axis (no labels)
=============================  ======================================================

Every matcher has ``fit``, ``embed`` (per-vertex features), ``match`` (lazy maps),
``transform`` (shapes + features + maps for the next Pipeline step) and ``score``.
"""

from ._base import BaseMatcher
from .align import AxisAligner
from .baselines import DescriptorMatcher
from .ncp import NCPRefiner
from .refine import ZoomOutRefiner
from .stage1 import UnsupervisedFMapMatcher

__all__ = ["AxisAligner", "BaseMatcher", "DescriptorMatcher", "NCPRefiner",
           "UnsupervisedFMapMatcher", "ZoomOutRefiner"]
