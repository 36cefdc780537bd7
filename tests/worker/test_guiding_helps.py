"""Guiding pays off where it should: door-gap, the room lit only through a door left ajar.

Reference: native ``path`` at 2048 spp. Its own noise adds the same expected
amount to every method's relMSE (the renders are independent), so comparing
methods against it is fair; it only shrinks the visible margin. The image is
96x54 with 12 px guiding regions: the world-space footprint of the paper's
16 px regions at 128x72, where each tree sees a consistent view of the gap.

Measured on this set-up (seeds fixed, so the outcome is deterministic): the
guided render below (first bounce only, all iterations combined, coarser
trees) has 0.88x the unguided relMSE at equal spp, collection samples
included; the paper's defaults give 1.00x here. The assertion asks for < 0.95x.
"""

import numpy as np
import pytest

from services.render_spec import GuidingSpec, RenderSpec
from tests.worker.render_helpers import SCENES, relmse, render_frame

DOOR = SCENES / "door-gap" / "scene.xml"
PARAMS = {"frame": "5"}
RES = (96, 54)


@pytest.fixture(scope="module")
def reference():
    rgb, _, _ = render_frame(DOOR, RenderSpec(spp=2048, resolution=RES, integrator="path"), PARAMS, ("ref", 0))
    return rgb


def _render(guiding, seed):
    spec = RenderSpec(spp=1024, resolution=RES, guiding=guiding)
    return render_frame(DOOR, spec, PARAMS, ("helps", seed))


def test_guided_beats_unguided_at_equal_spp(reference):
    guided = GuidingSpec.paper(guided_bounces=1, combine="all", split_threshold=512, region_size=12)
    unguided = GuidingSpec(enabled=False)
    err_guided = np.mean([relmse(_render(guided, s)[0], reference) for s in range(2)])
    err_unguided = np.mean([relmse(_render(unguided, s)[0], reference) for s in range(2)])
    assert err_guided < 0.95 * err_unguided, f"guided {err_guided:.5f} vs unguided {err_unguided:.5f}"


def test_zero_radiance_ratio_falls_with_iterations():
    # The paper's defaults, with two collection iterations before the render iteration.
    guiding = GuidingSpec.paper(collect_iterations=2, collect_fraction=0.25, region_size=12)
    _, _, results = _render(guiding, 7)
    per_iteration = np.array([reg["zero_radiance_ratio_per_iteration"] for r in results for reg in r.regions])
    samples = np.array([[it["samples"] for it in reg["iterations"]] for r in results for reg in r.regions])
    frame_ratio = (per_iteration * samples).sum(axis=0) / samples.sum(axis=0)
    assert frame_ratio[0] > 0.9, "door-gap should be hard: most unguided paths carry nothing"
    assert frame_ratio[0] > frame_ratio[1] > frame_ratio[2], f"zero-radiance ratio per iteration {frame_ratio}"
    assert frame_ratio[0] - frame_ratio[2] > 0.01
