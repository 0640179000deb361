"""ncpkit: unsupervised 3D shape correspondence with the Neural Correspondence Prior.

Estimators follow scikit-learn's conventions; shapes are :class:`ncpkit.Shape` objects
and collections are plain lists of them. See ``DEVELOPERS.md`` for the map conventions
(``p2p_21[i]`` sends vertex ``i`` of shape 2 to shape 1, ``C_12`` is ``(k2, k1)``).
"""

__version__ = "0.1.0"

from ._cache import clear_caches
from ._config import get_cache_dir, set_cache_dir
from .shape import Shape, ShapeError, ShapeWarning, Similarity, load_shape

__all__ = [
    "Shape",
    "ShapeError",
    "ShapeWarning",
    "Similarity",
    "load_shape",
    "get_cache_dir",
    "set_cache_dir",
    "clear_caches",
    "__version__",
]
