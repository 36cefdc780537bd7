"""Where the camera's paths go: the box the world guide's grid spans.

The world guide's grid (``worker.engine.guiding.world_guide.GridLayout``) has a fixed number of
cells. Spread over the scene's bounding box, an interior exported with its surroundings (a ground
plane, terrain, a street, a sky dome) gets a handful of them: a room of 6 m inside a ground of
120 m shares one cell with the garden, so its guide knows no direction, and the frame pays for
a guide that cannot help. The cells belong where the paths' vertices are.

**The probe.** A fixed grid of camera rays (``PROBE_SIDE`` squared, through pixel centres) and
``PROBE_BOUNCES`` vertices of each, the next direction drawn by BSDF sampling from a sampler of
a fixed seed. Every vertex position goes into the box

    lo = per-axis quantile TRIM of the positions,  hi = quantile 1 - TRIM,

widened by ``MARGIN`` of its extent on each side and cut to the scene's box. A vertex outside
it still has a cell: positions clamp to the nearest boundary cell (``GridLayout.cell_of``, the
kernel's ``cell_index``), so nothing is lost but resolution there. TRIM keeps the box from being
stretched by the few vertices that reach the far outside (through a window, an open door): a
robustness choice, not a scene's threshold; a scene whose paths spread everywhere (an atrium, an
open landscape) gets nearly its whole box.

**Invariants.** The probe is a pure function of (scene, camera, film size): the same seed, the
same rays, so every worker derives the same grid, and the frame's guides are the same bits on
any worker. No vertex found (a camera that sees nothing): None, and the caller keeps the
scene's box.
"""

from __future__ import annotations

import numpy as np

#: Camera rays per side of the probe's grid (4096 rays).
PROBE_SIDE = 64
#: Vertices traced per probe ray (the world guide serves the bounces after the first hit).
PROBE_BOUNCES = 3
#: Share of the vertices left out on each side of each axis.
TRIM = 0.02
#: Widening of the trimmed box on each side, as a share of its extent.
MARGIN = 0.05
#: The probe sampler's seed (any fixed value: the probe must be the same on every worker).
PROBE_SEED = 0x9E3779B9


def path_vertices(mi, dr, scene, sensor) -> np.ndarray:
    """(N, 3) float64: the probe's vertex positions (module docstring)."""
    n = PROBE_SIDE * PROBE_SIDE
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(PROBE_SEED, n)
    index = dr.arange(mi.UInt32, n)
    row = index // PROBE_SIDE
    film = mi.Point2f((mi.Float(index - row * PROBE_SIDE) + 0.5) / PROBE_SIDE, (mi.Float(row) + 0.5) / PROBE_SIDE)
    ray, _ = sensor.sample_ray(mi.Float(sensor.shutter_open()), mi.Float(0.5), film, mi.Point2f(0.5))
    active = mi.Bool(True)
    context = mi.BSDFContext()
    points = []
    for _ in range(PROBE_BOUNCES):
        si = scene.ray_intersect(ray, active)
        active &= si.is_valid()
        bsdf = si.bsdf(ray)
        sample, weight = bsdf.sample(context, si, sampler.next_1d(active), sampler.next_2d(active), active)
        next_ray = si.spawn_ray(si.to_world(sample.wo))
        dr.eval(si.p, active, next_ray)
        hit = np.array(active, dtype=bool)
        points.append(np.stack([np.array(si.p.x), np.array(si.p.y), np.array(si.p.z)], axis=1)[hit])
        active &= (sample.pdf > 0) & dr.any(weight != 0)
        ray = next_ray
    found = np.concatenate(points).astype(np.float64)
    return found[np.isfinite(found).all(axis=1)]


def trimmed_box(points: np.ndarray, scene_min, scene_max) -> tuple[list[float], list[float]] | None:
    """The box the grid spans (module docstring) from vertex positions (N, 3); None without any."""
    if len(points) == 0:
        return None
    lo = np.quantile(points, TRIM, axis=0)
    hi = np.quantile(points, 1.0 - TRIM, axis=0)
    extent = np.maximum(hi - lo, 0.0)
    lo, hi = lo - MARGIN * extent, hi + MARGIN * extent
    scene_min, scene_max = np.asarray(scene_min, np.float64), np.asarray(scene_max, np.float64)
    lo, hi = np.maximum(lo, scene_min), np.minimum(hi, scene_max)
    flat = ~(hi > lo)  # (a flat scene: that axis keeps the scene's extent)
    lo[flat], hi[flat] = scene_min[flat], scene_max[flat]
    return [float(v) for v in lo], [float(v) for v in hi]
