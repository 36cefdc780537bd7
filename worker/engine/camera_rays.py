"""A camera ray for a position on the film, as the scene's sensor would make it, in a form that
Dr.Jit's frozen functions (``dr.freeze``) can record.

Mitsuba 3.9's ``orthographic`` camera keeps its sample-to-camera transform in a Dr.Jit variable
that its ``traverse`` does not list (it lists ``to_world``, the clip distances and the film's
sizes), so a frozen kernel that calls its ``sample_ray`` reads a variable it was not given
("created before recording was started, but it was not specified as an input variable") and
every orthographic scene rendered unfrozen, tracing each wavefront anew. Its ray is simple
enough to make here from what ``traverse`` does list, with the same numbers (tested against the
camera's own ``sample_ray``, crop windows included). Every other sensor makes its own.

Mitsuba's orthographic projection (``orthographic_projection`` in its ``sensor.h``) maps camera
space to the sample square: ``x`` in [1, -1] to [0, 1] and ``y`` in [1/a, -1/a] (``a`` the film's
aspect, width over height) likewise, ``z = near_clip`` to 0; a crop window is the part of the
full film at ``crop_offset / size`` of relative size ``crop_size / size``. So the sample ``s`` of
the (cropped) film starts its ray at camera point ``(1 - 2 f.x, (1 - 2 f.y) / a, near_clip)`` with
``f = s * crop_size / size + crop_offset / size``, and the ray runs along the camera's +z for
``far_clip - near_clip``; both go to the world by ``to_world``. Its importance weight is 1.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi


def camera_ray(sensor: mi.Sensor, time: mi.Float, film_pos: mi.Point2f, aperture: mi.Point2f):
    """(ray, weight) for ``film_pos`` in [0, 1]^2 of the sensor's film (its crop window, if any)."""
    if sensor.class_name() != "OrthographicCamera" or mi.is_spectral:
        return sensor.sample_ray(time, 0.0, film_pos, aperture)
    film = sensor.film()
    size, crop = mi.ScalarVector2f(film.size()), mi.ScalarVector2f(film.crop_size())
    offset = mi.ScalarVector2f(film.crop_offset())
    aspect = size.x / size.y
    full = film_pos * (crop / size) + offset / size
    near = mi.Point3f(1.0 - 2.0 * full.x, (1.0 - 2.0 * full.y) / aspect, sensor.near_clip())
    to_world = sensor.world_transform()
    ray = mi.Ray3f(to_world @ near, dr.normalize(to_world @ mi.Vector3f(0.0, 0.0, 1.0)))
    ray.maxt = mi.Float(sensor.far_clip() - sensor.near_clip())
    ray.time = time
    return ray, mi.Spectrum(1.0)
