"""An alias-table lookup inside the kernel, shared by the world guide's and the light guide's kernels.

The Dr.Jit twin of ``worker.engine.guiding.distributions.alias_pick`` (the NumPy reference, tested
against it through the guides' samplers).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi


def alias_pick(threshold_table: mi.Float, alias_table: mi.UInt32, row: mi.UInt32, count: int, u: mi.Float,
               active) -> tuple[mi.UInt32, mi.Float]:
    """One alias-table lookup (Walker/Vose) in row ``row`` of tables of ``count`` entries a row:
    (the entry drawn, what is left of ``u``, uniform again in [0, 1))."""
    x = u * count
    k = dr.minimum(mi.UInt32(x), count - 1)
    frac = x - mi.Float(k)
    at = row * count + k
    threshold = dr.gather(mi.Float, threshold_table, at, active)
    keep = frac < threshold
    entry = dr.select(keep, k, dr.gather(mi.UInt32, alias_table, at, active & ~keep))
    within = dr.select(keep, frac / dr.maximum(threshold, 1e-30),
                       (frac - threshold) / dr.maximum(1.0 - threshold, 1e-30))
    return entry, dr.clip(within, 0.0, 0.99999994)
