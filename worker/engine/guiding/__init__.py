"""Primary sample space path guiding (Guo et al., EGSR 2018).

Public API: :class:`KDForest`, a forest of k-d trees over ``[0, 1)^D`` that
learns where path contributions are and warps uniform random numbers towards
them.  See :mod:`worker.engine.guiding.forest` for the design and
:mod:`worker.engine.guiding.kdtree_kernels` for the numba kernels.
"""

from .forest import KDForest

__all__ = ["KDForest"]
