"""Fireflies: a guided frame has no more outlier pixels than Mitsuba's path at equal spp.

``scenes/sun-room`` is built to provoke them: the sun (a tiny, very bright part of the sky)
shines through a window onto a glossy floor and a metal sphere, and most of the room sees it
only through other surfaces. A path that finds the sun from a glossy vertex by BSDF sampling
carries a huge weight; a guide that sends paths there more often, or weighs them more (its
mixture's density, the PSS trees' 1/q, the guide-driven roulette), makes more such pixels.

An outlier is a pixel whose luminance exceeds the reference's there by more than
``OUTLIER_FACTOR`` times (the reference's value plus ``FLOOR`` of the frame's mean: a dark pixel
is not an outlier for a small absolute excess). The yardstick is ``path``'s own outliers over the
same number of frames at the same spp: the default preset may have at most ``ALLOWED_RATIO`` times
as many plus ``ALLOWED_EXTRA`` (counts of rare events are Poisson-like: with a few expected, one
or two more is chance). Every pixel must be finite.
"""

import numpy as np
import pytest

from services.render_spec import RenderSpec
from tests.worker.render_helpers import SCENES, render_frame
from worker.engine.accumulate import LUMINANCE
from worker.engine.tile_runner import FrameRenderer

SUN_ROOM = SCENES / "sun-room" / "scene.xml"
RES = (64, 48)
SPP = 64
SEEDS = 4
OUTLIER_FACTOR = 3.0
FLOOR = 0.1
ALLOWED_RATIO = 1.5
ALLOWED_EXTRA = 3


@pytest.fixture(scope="module")
def reference() -> np.ndarray:
    rgb, _, _ = render_frame(SUN_ROOM, RenderSpec(spp=1024, resolution=RES, integrator="path"), None, ("ref", 0))
    return rgb @ LUMINANCE


def outliers(frames: list[np.ndarray], reference: np.ndarray) -> int:
    bound = OUTLIER_FACTOR * (reference + FLOOR * reference.mean())
    return int(sum(((frame @ LUMINANCE) - reference > bound).sum() for frame in frames))


def frames(spec: RenderSpec) -> list[np.ndarray]:
    renderer = FrameRenderer(SUN_ROOM, spec)
    return [render_frame(SUN_ROOM, spec, None, ("fireflies", seed), renderer)[0] for seed in range(SEEDS)]


def test_the_default_preset_makes_no_more_fireflies_than_path_on_the_sun_room(reference):
    path = frames(RenderSpec(spp=SPP, resolution=RES, tile_size=32, integrator="path"))
    guided = frames(RenderSpec(spp=SPP, resolution=RES, tile_size=32))
    assert all(np.isfinite(frame).all() for frame in guided)
    n_path, n_guided = outliers(path, reference), outliers(guided, reference)
    print(f"outlier pixels over {SEEDS} frames at {SPP} spp: path {n_path}, default preset {n_guided}")
    assert n_path > 0, "the scene no longer provokes fireflies: the test would pass whatever the guide does"
    assert n_guided <= ALLOWED_RATIO * n_path + ALLOWED_EXTRA, (n_guided, n_path)
