"""Discrete distributions the guides share: alias tables and shrinkage toward coarser blocks.

The world guide (worker/engine/guiding/world_guide.py) keeps one distribution over direction bins per
grid cell and orientation; the light guide (worker/engine/guiding/light_guide.py) one over the scene's
emitters per cell. Both build Walker/Vose alias tables from them and regularise a cell's estimate
toward its neighbourhood's, with the functions here. ``alias_pick`` is the NumPy reference of the
kernel's lookup (worker/engine/integrators/alias_kernel.py).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def build_alias(prob, threshold, alias):
    """Vose's alias method for each row of ``prob`` (cells, B), rows summing to 1."""
    cells, bins = prob.shape
    small = np.empty(bins, dtype=np.int64)
    large = np.empty(bins, dtype=np.int64)
    scaled = np.empty(bins, dtype=np.float64)
    for c in range(cells):
        ns = 0
        nl = 0
        for b in range(bins):
            scaled[b] = prob[c, b] * bins
            alias[c, b] = b
            if scaled[b] < 1.0:
                small[ns] = b
                ns += 1
            else:
                large[nl] = b
                nl += 1
        while ns > 0 and nl > 0:
            ns -= 1
            s = small[ns]
            l = large[nl - 1]
            threshold[c, s] = scaled[s]
            alias[c, s] = l
            scaled[l] = (scaled[l] + scaled[s]) - 1.0
            if scaled[l] < 1.0:
                nl -= 1
                small[ns] = l
                ns += 1
        for i in range(nl):
            threshold[c, large[i]] = 1.0
        for i in range(ns):  # round-off leftovers
            threshold[c, small[i]] = 1.0


def alias_pick(threshold: np.ndarray, alias: np.ndarray, row: np.ndarray, count: int,
               u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One alias-table lookup per number ``u`` in row ``row`` of flat tables of ``count``
    entries a row, as the kernel does it: (the entry drawn, what is left of ``u``, uniform again)."""
    x = np.asarray(u, dtype=np.float64) * count
    k = np.minimum(x.astype(np.int64), count - 1)
    frac = x - k
    at = np.asarray(row, dtype=np.int64) * count + k
    thr = threshold[at].astype(np.float64)
    keep = frac < thr
    entry = np.where(keep, k, alias[at].astype(np.int64))
    within = np.where(keep, frac / np.maximum(thr, 1e-30), (frac - thr) / np.maximum(1.0 - thr, 1e-30))
    return entry, np.clip(within, 0.0, np.nextafter(1.0, 0.0))


def shrink_toward_blocks(energy: np.ndarray, lit: np.ndarray, shrinkage: float,
                         fallback: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each grid cell's distribution, shrunk toward its neighbourhood's.

    ``energy`` (dz, dy, dx, o, b): what the records brought per cell, orientation and entry
    (direction bin, or emitter); ``lit`` (dz, dy, dx, o): records that carried light. A cell's
    own estimate from n lit records is noisy when n is small, and a guide that samples noise
    does worse than not guiding. So, as a Bayesian estimate with the coarser level as prior,
    ``p = (n * p_own + k * p_parent) / (n + k)`` (k = ``shrinkage``), where the parent of a
    cell is the block of 2 x 2 x 2 grid cells around it (same orientation), and the block's
    parent the whole grid; a distribution with no energy is ``fallback`` (b,). Returns (p, the
    lit records of each cell's block).
    """
    dz, dy, dx = lit.shape[:3]

    def normalise(e):
        total = e.sum(axis=-1, keepdims=True)
        return np.where(total > 0, e / np.where(total > 0, total, 1.0), fallback)

    def blocks(a):  # sum over 2 x 2 x 2 blocks of the first three axes (odd sizes padded)
        pad = [(0, s % 2) for s in a.shape[:3]] + [(0, 0)] * (a.ndim - 3)
        a = np.pad(a, pad)
        z, y, x = (s // 2 for s in a.shape[:3])
        return a.reshape(z, 2, y, 2, x, 2, *a.shape[3:]).sum(axis=(1, 3, 5))

    def up(a):  # a block value back at each of its cells
        a = a.repeat(2, axis=0).repeat(2, axis=1).repeat(2, axis=2)
        return a[:dz, :dy, :dx]

    k = shrinkage
    e1, n1 = blocks(energy), blocks(lit)
    p2 = normalise(energy.sum(axis=(0, 1, 2)))                           # (o, b): whole grid
    p1 = (n1[..., None] * normalise(e1) + k * p2) / (n1[..., None] + k)   # blocks
    p0 = (lit[..., None] * normalise(energy) + k * up(p1)) / (lit[..., None] + k)
    return p0, up(n1)
