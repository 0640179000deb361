"""scikit-learn estimators over collections of shapes.

=============================  ======================================================
``UnsupervisedFMapMatcher``    stage 1: unsupervised deep functional maps
``NCPRefiner``                 stage 2: a fresh network fitted on noisy maps
=============================  ======================================================

Every matcher has ``fit``, ``embed`` (per-vertex features), ``match`` (lazy maps),
``transform`` (shapes + features + maps for the next Pipeline step) and ``score``.
"""

from ._base import BaseMatcher
from .ncp import NCPRefiner
from .stage1 import UnsupervisedFMapMatcher

__all__ = ["BaseMatcher", "NCPRefiner", "UnsupervisedFMapMatcher"]
