"""A camera ray for a position on the film, as the scene's sensor would make it, in a form that
Dr.Jit's frozen functions (``dr.freeze``) can record.

Mitsuba 3.9's ``orthographic`` and ``thinlens`` cameras keep their sample-to-camera transform in
a Dr.Jit variable that their ``traverse`` does not list (it lists ``to_world``, the clip
distances, the film's sizes and, for the thin lens, ``x_fov``, ``aperture_radius`` and
``focus_distance``), so a frozen kernel that calls their ``sample_ray`` reads a variable it was
not given ("created before recording was started, but it was not specified as an input
variable") and every such scene rendered unfrozen, tracing each wavefront anew. Their rays are
simple enough to make here from what ``traverse`` lists, with the same numbers (tested against
the cameras' own ``sample_ray``, crop windows included). Every other sensor makes its own.

Both projections (``orthographic_projection`` and ``perspective_projection`` in Mitsuba's
``sensor.h``) map camera space to the sample square the same way after their own part: ``x`` in
[1, -1] to [0, 1] and ``y`` in [1/a, -1/a] likewise (``a`` the film's aspect, width over height);
a crop window is the part of the full film at ``crop_offset / size`` of relative size
``crop_size / size``. So a film sample ``s`` (of the cropped film) is the full-film position
``f = s * crop_size / size + crop_offset / size``, and with ``X = 1 - 2 f.x``, ``Y = (1 - 2 f.y) / a``:

- orthographic: the ray starts at camera point ``(X, Y, near_clip)`` and runs along +z for
  ``far_clip - near_clip``;
- thin lens (``c = cot(x_fov / 2)``): the point ``(X / c, Y / c, 1) * focus_distance`` is in focus;
  the ray leaves a point of the lens ``aperture_radius * disk(aperture sample)`` (Mitsuba's
  concentric square-to-disk warp) towards it, clipped to [near_clip, far_clip] in camera z.

Both go to the world by ``to_world``; the importance weight is 1.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi


def camera_inputs(sensor: mi.Sensor) -> dict | None:
    """What :func:`camera_ray` reads of a thin-lens camera, as fresh opaque Dr.Jit values made
    outside the kernel, to be passed to it (a frozen function's input). The camera's own members
    will not do, though ``mi.traverse`` lists them: the recording reaches a sensor's variables
    through its C++ traversal, which (Mitsuba 3.9) leaves them out. None for other sensors."""
    if sensor.class_name() != "ThinLensCamera" or mi.is_spectral:
        return None
    params = mi.traverse(sensor)
    scalar = {name: float(params[name][0]) for name in ("x_fov", "focus_distance", "aperture_radius")}
    return {"cot": dr.opaque(mi.Float, 1.0 / math.tan(math.radians(scalar["x_fov"]) / 2)),
            "focus": dr.opaque(mi.Float, scalar["focus_distance"]),
            "radius": dr.opaque(mi.Float, scalar["aperture_radius"])}


def camera_ray(sensor: mi.Sensor, time: mi.Float, film_pos: mi.Point2f, aperture: mi.Point2f,
               inputs: dict | None = None):
    """(ray, weight) for ``film_pos`` in [0, 1]^2 of the sensor's film (its crop window, if any);
    ``inputs``: :func:`camera_inputs` of the sensor (a thin lens needs them)."""
    kind = sensor.class_name()
    if kind not in ("OrthographicCamera", "ThinLensCamera") or mi.is_spectral:
        return sensor.sample_ray(time, 0.0, film_pos, aperture)
    film = sensor.film()
    size, crop = mi.ScalarVector2f(film.size()), mi.ScalarVector2f(film.crop_size())
    full = film_pos * (crop / size) + mi.ScalarVector2f(film.crop_offset()) / size
    x, y = 1.0 - 2.0 * full.x, (1.0 - 2.0 * full.y) * (size.y / size.x)
    to_world, near, far = sensor.world_transform(), sensor.near_clip(), sensor.far_clip()
    if kind == "OrthographicCamera":
        ray = mi.Ray3f(to_world @ mi.Point3f(x, y, near), dr.normalize(to_world @ mi.Vector3f(0.0, 0.0, 1.0)))
        ray.maxt = mi.Float(far - near)
    else:
        cot, focus = inputs["cot"], inputs["focus"]
        lens = inputs["radius"] * mi.warp.square_to_uniform_disk_concentric(aperture)
        lens_p = mi.Point3f(lens.x, lens.y, 0.0)
        direction = dr.normalize(mi.Vector3f(mi.Point3f(x / cot * focus, y / cot * focus, focus) - lens_p))
        inv_z = dr.rcp(direction.z)
        ray = mi.Ray3f(to_world @ lens_p, to_world @ direction)
        ray.o += ray.d * (near * inv_z)
        ray.maxt = (far - near) * inv_z
    ray.time = time
    return ray, mi.Spectrum(1.0)
