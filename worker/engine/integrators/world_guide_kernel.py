"""The world-space guide inside the kernel: cell lookup, direction bins, pdf and alias sampling.

The Dr.Jit twin of ``worker.engine.guiding.world_guide`` (whose NumPy ``pdf``/``sample`` are the
reference these must match, tested). The guide enters as a dict of flat arrays and opaque
scalars (:func:`kernel_inputs`), all of fixed size, so one frozen kernel serves every tile.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from worker.engine.integrators.alias_kernel import alias_pick

INV_FOUR_PI = 1.0 / (4.0 * math.pi)
INV_TWO_PI = 1.0 / (2.0 * math.pi)


def kernel_inputs(arrays, lane_alpha: np.ndarray, lane_pixel: np.ndarray, keep_alive: list, to_float,
                  to_uint, emitters=None) -> dict:
    """The dict ``pss_guided.sample_guided(world=...)`` reads: guide arrays and the grid layout,
    and the light guide's (``worker.engine.integrators.light_guide_kernel``, with the scene's
    ``EmitterTable`` ``emitters``) when the guide has one."""
    layout = arrays.layout
    lights = {}
    if arrays.lights is not None:
        from worker.engine.integrators.light_guide_kernel import kernel_inputs as light_inputs
        lights = light_inputs(emitters, arrays.lights, keep_alive, to_float, to_uint)
    return {
        **lights,
        "directions": bool(arrays.directions),
        "compare_lights": bool(arrays.compare_lights),
        "every_shadow_ray": bool(arrays.every_shadow_ray),
        "prob": to_float(arrays.prob, keep_alive),
        "threshold": to_float(arrays.threshold, keep_alive),
        "alias": to_uint(arrays.alias, keep_alive),
        "cell_alpha": to_float(arrays.cell_alpha, keep_alive),
        "lane_alpha": to_float(lane_alpha, keep_alive),
        "cell_radiance": to_float(arrays.cell_radiance, keep_alive),
        "lane_pixel": to_float(lane_pixel, keep_alive),
        "bbox_min": mi.Point3f(*(dr.opaque(mi.Float, v) for v in layout.bbox_min)),
        "cells_per_unit": mi.Vector3f(*(dr.opaque(mi.Float, v) for v in layout.cells_per_unit)),
        "dims": [dr.opaque(mi.Int32, d) for d in layout.dims],
    }


def normal_bucket(n: mi.Vector3f) -> mi.UInt32:
    """Which of 6 orientations n has: 2 * (axis of its largest component) + (that component < 0)."""
    a = dr.abs(n)
    axis = dr.select((a.x >= a.y) & (a.x >= a.z), 0, dr.select(a.y >= a.z, 1, 2))
    negative = dr.select(axis == 0, n.x < 0, dr.select(axis == 1, n.y < 0, n.z < 0))
    return mi.UInt32(axis * 2) + dr.select(negative, mi.UInt32(1), mi.UInt32(0))


def cell_index(world: dict, p: mi.Point3f, n: mi.Vector3f) -> mi.UInt32:
    """The guide cell of a vertex: its grid cell (points outside the box clamp to the nearest one)
    times 6, plus the orientation of its normal facing the incoming ray (see the host module)."""
    c = (p - world["bbox_min"]) * world["cells_per_unit"]
    dx, dy, dz = world["dims"]
    i = dr.clip(mi.Int32(dr.floor(c.x)), 0, dx - 1)
    j = dr.clip(mi.Int32(dr.floor(c.y)), 0, dy - 1)
    k = dr.clip(mi.Int32(dr.floor(c.z)), 0, dz - 1)
    return mi.UInt32((k * dy + j) * dx + i) * 6 + normal_bucket(n)


def direction_bin(d: mi.Vector3f, resolution: int) -> mi.UInt32:
    """The bin of a unit direction in the R x R cylindrical equal-area map (row: z, column: phi)."""
    u = dr.clip((d.z + 1.0) * 0.5, 0.0, 1.0)
    v = dr.atan2(d.y, d.x) * INV_TWO_PI
    v = dr.select(v < 0.0, v + 1.0, v)
    row = dr.minimum(mi.UInt32(u * resolution), resolution - 1)
    col = dr.minimum(mi.UInt32(v * resolution), resolution - 1)
    return row * resolution + col


def pdf(world: dict, cell: mi.UInt32, d: mi.Vector3f, resolution: int, active) -> mi.Float:
    """p_guide(d | cell) per steradian: the bin's probability times bins / 4 pi."""
    bins = resolution * resolution
    prob = dr.gather(mi.Float, world["prob"], cell * bins + direction_bin(d, resolution), active)
    return prob * (bins * INV_FOUR_PI)


def sample(world: dict, cell: mi.UInt32, u: mi.Point2f, resolution: int, active) -> mi.Vector3f:
    """A direction from the cell's alias table: u.x picks the bin (and its place in z), u.y phi."""
    b, within = alias_pick(world["threshold"], world["alias"], cell, resolution * resolution, u.x, active)
    row = b // resolution
    col = b - row * resolution
    z = 2.0 * (mi.Float(row) + within) / resolution - 1.0
    phi = (2.0 * math.pi / resolution) * (mi.Float(col) + u.y)
    r = dr.safe_sqrt(1.0 - z * z)
    s, c = dr.sincos(phi)
    return mi.Vector3f(r * c, r * s, z)


#: A lane guide probability that makes the lane the plain path tracer: no guided direction and no
#: guide-driven roulette (0 turns off the directions only). The learning pass's measuring lanes.
PLAIN_LANE = -1.0


def alpha(world: dict, cell: mi.UInt32, active) -> mi.Float:
    """The guide probability at this vertex: the cell's (0 where it learnt nothing) times the
    lane's (a negative lane's: 0)."""
    return dr.gather(mi.Float, world["cell_alpha"], cell, active) * dr.maximum(world["lane_alpha"], 0.0)


def survival(world: dict, cell: mi.UInt32, throughput_lum: mi.Float, window: float, active) -> mi.Float:
    """Guide-driven Russian roulette (after Vorba and Krivanek 2016, without splitting): the
    probability that a path is worth continuing, ``window * expected contribution / pixel``,
    where the contribution expected from here is the throughput times the cell's mean incident
    radiance and the pixel's value is its region's mean so far. 0 where either is unknown, and on
    a lane whose guide probability is negative (:data:`PLAIN_LANE`): such a lane is the plain path
    tracer (BSDF directions, Mitsuba's roulette), as the learning pass's measurement of the guide
    needs it."""
    radiance = dr.gather(mi.Float, world["cell_radiance"], cell, active)
    pixel = world["lane_pixel"]
    return dr.select((pixel > 0.0) & (world["lane_alpha"] >= 0.0), window * throughput_lum * radiance / pixel, 0.0)
