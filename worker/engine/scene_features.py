"""What a loaded scene can use, found once at load, so that tiles skip the work it cannot.

Three checks (issue #13, "skip work a scene does not need"), each exact, so that skipping never
changes what a pixel estimates:

- **No BSDF with a non-delta lobe** (every surface a mirror or clean glass): a guided direction
  is never drawn (delta lobes are not guided, and the PSS trees' numbers only choose among
  delta lobes), so the frame renders with Mitsuba's ``path`` and no learning at all.
- **No emitter**: nothing is lit; guiding has nothing to find and NEE nothing to sample, so the
  frame renders with Mitsuba's ``path`` too (black, with the alpha of its camera hits).
- **Background-only tiles**: a tile of a pinhole ``perspective`` camera whose view frustum
  misses the scene's bounding box sees only the environment (or nothing): no path of it has a
  second vertex, the pixel is the environment's radiance averaged over the pixel, and the only
  noise is that average's. Such a tile renders ``RenderSpec.background_spp`` samples per pixel
  with Mitsuba's ``path`` (its ``spp`` channel says so). The test is geometric, from the camera
  and the box alone, never from samples: a tile that might hit anything renders in full, and
  the decision is the same on every worker. (A thin-lens or orthographic camera is not tested:
  its rays do not share one origin.)

The frustum test: the tile's rays leave the camera's centre through its rectangle of the film,
so they lie inside the four planes through the centre and consecutive corner rays. A box that
lies wholly outside one of those planes, or wholly behind the camera, holds nothing any of the
rays can hit (every shape lies in the scene's box).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Margin of the frustum test, relative to a corner's distance from the camera: float rounding
#: may only make the test say "may hit" (render in full), never "misses".
PLANE_EPSILON = 1e-6


@dataclass(frozen=True)
class SceneFeatures:
    """What :func:`probe` found: ``smooth_bsdf`` (some surface has a non-delta lobe), ``emitters``
    (their count), and for a pinhole camera its centre and the box's corners (else None)."""

    smooth_bsdf: bool
    emitters: int
    camera_origin: np.ndarray | None
    box_corners: np.ndarray | None

    @property
    def skips(self) -> list[str]:
        """What the whole frame skips, in words (the frame's stats): empty for most scenes."""
        out = []
        if not self.smooth_bsdf:
            out.append("guiding: no BSDF has a non-delta lobe")
        if self.emitters == 0:
            out.append("guiding and NEE: the scene has no emitter")
        return out

    @property
    def nothing_to_guide(self) -> bool:
        """True when the frame renders with Mitsuba's path whatever the spec asks."""
        return not self.smooth_bsdf or self.emitters == 0


def probe(mi, scene, sensor) -> SceneFeatures:
    """The features of a loaded scene, seen through ``sensor``."""
    smooth = any(mi.has_flag(shape.bsdf().flags(), mi.BSDFFlags.Smooth)
                 for shape in scene.shapes() if shape.bsdf() is not None)
    origin = corners = None
    if sensor.class_name() == "PerspectiveCamera":
        box = scene.bbox()
        lo, hi = np.array(box.min, dtype=np.float64), np.array(box.max, dtype=np.float64)
        if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi >= lo):
            corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
            ray = sensor.sample_ray(0.0, 0.5, mi.Point2f(0.5, 0.5), mi.Point2f(0.5, 0.5))[0]
            origin = np.array(ray.o, dtype=np.float64).ravel()
    return SceneFeatures(smooth, len(scene.emitters()), origin, corners)


def corner_directions(mi, sensor, width: int, height: int, x0: int, y0: int, w: int, h: int) -> np.ndarray:
    """World-space directions of the camera rays through the four corners of a tile's rectangle
    (in order around it), for a film of ``width`` x ``height`` pixels."""
    xs = np.array([x0, x0 + w, x0 + w, x0], dtype=np.float64) / width
    ys = np.array([y0, y0, y0 + h, y0 + h], dtype=np.float64) / height
    rays = sensor.sample_ray(0.0, 0.5, mi.Point2f(xs, ys), mi.Point2f(0.5, 0.5))[0]
    return np.array(rays.d, dtype=np.float64).reshape(3, -1).T


def frustum_misses_box(origin: np.ndarray, corner_dirs: np.ndarray, box_corners: np.ndarray) -> bool:
    """True when no ray from ``origin`` inside the frustum of the four ``corner_dirs`` (in order
    around it) can reach a point of the box with ``box_corners``: the box lies wholly outside one
    side plane, or wholly behind the camera."""
    rel = box_corners - origin
    scale = np.linalg.norm(rel, axis=1) * PLANE_EPSILON + 1e-12
    centre = corner_dirs.sum(axis=0)
    if np.all(rel @ centre < -scale * np.linalg.norm(centre)):
        return True  # the whole box is behind the camera
    for i in range(4):
        normal = np.cross(corner_dirs[i], corner_dirs[(i + 1) % 4])
        if normal @ centre < 0:
            normal = -normal  # the plane's inside is the frustum's centre ray's side
        if np.all(rel @ normal < -scale * np.linalg.norm(normal)):
            return True
    return False
