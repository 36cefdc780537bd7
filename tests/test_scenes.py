"""The project's own scenes load and render with Mitsuba's native `path` integrator."""

import numpy as np
import pytest

from tests.worker.render_helpers import SCENES
from worker.engine.mitsuba_env import init_mitsuba


@pytest.mark.parametrize("name, params", [
    ("door-gap", {"resx": "64", "resy": "36"}),
    ("door-gap", {"resx": "64", "resy": "36", "frame": "3"}),
    ("direct", {"resx": "32", "resy": "32"}),
])
def test_scene_renders_finite_and_not_black(name, params):
    mi = init_mitsuba()
    scene = mi.load_file(str(SCENES / name / "scene.xml"), **params)
    image = np.array(mi.render(scene, spp=16, seed=1))
    assert image.shape == (int(params["resy"]), int(params["resx"]), 3)
    assert np.isfinite(image).all()
    assert image.mean() > 1e-3


def test_door_angle_follows_the_frame_parameter():
    mi = init_mitsuba()
    means = []
    for frame in ("2", "20"):
        scene = mi.load_file(str(SCENES / "door-gap" / "scene.xml"), resx="64", resy="36", frame=frame)
        means.append(np.array(mi.render(scene, spp=64, seed=1)).mean())
    # A wider door lets more light into the camera's room.
    assert means[1] > 1.5 * means[0]
