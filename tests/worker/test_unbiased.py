"""The guided estimator is unbiased: its images agree with Mitsuba's native ``path`` in the mean.

Both renders go through the same tile runner (same rays, box filter, independent
seeds); only the estimator differs. Tolerance: every block-mean and the image
mean must agree within Z_MAX standard errors, the standard errors coming from
each pixel's own sample variance. With fixed seeds the outcome is
deterministic; Z_MAX = 4.5 leaves a false-alarm chance below 1e-4 for the ~100
z-scores of this file, while a missing 1/q weight shows up as |z| > 20.
"""

import functools

import numpy as np
import pytest

from services.render_spec import GuidingSpec, RenderSpec
from tests.worker.render_helpers import SCENES, SHARED_SCENES, block_z_scores, render_frame

Z_MAX = 4.5

OWN_SCENES = [
    pytest.param(SCENES / "door-gap" / "scene.xml", (64, 36), {"frame": "6"}, id="door-gap"),
    pytest.param(SCENES / "direct" / "scene.xml", (48, 48), {}, id="direct"),
    pytest.param(SHARED_SCENES / "mitsuba-cbox" / "scene.xml", (48, 48), {}, id="mitsuba-cbox"),
]


def _native(scene, res, params, spp):
    """Mitsuba's path frame every estimator of a scene is compared with (one render per scene)."""
    return _native_once(scene, res, tuple(sorted(params.items())), spp)


@functools.lru_cache(maxsize=None)
def _native_once(scene, res, params, spp):
    spec = RenderSpec(spp=spp, resolution=res, integrator="path", tile_size=32)
    rgb, var, _ = render_frame(scene, spec, dict(params), seed_key=("native", 1))
    rgb.setflags(write=False)
    var.setflags(write=False)
    return rgb, var, None


@pytest.mark.parametrize("scene, res, params", OWN_SCENES)
@pytest.mark.parametrize("guiding", [
    pytest.param(GuidingSpec.paper(), id="paper"),
    pytest.param(GuidingSpec(preset="farm"), id="farm"),
    pytest.param(GuidingSpec(enabled=False), id="unguided"),
    # No emitter sampling at any vertex: BSDF sampling alone finds the (area) lights.
    pytest.param(GuidingSpec(enabled=False, emitter_sampling=False), id="bsdf-only"),
    pytest.param(GuidingSpec.paper(nee_first_bounce=False, dims_per_bounce=3, collect_iterations=2),
                 id="paper-m3-nonee1"),
    pytest.param(GuidingSpec.paper(combine="all", guided_bounces=1, guide_prob=0.8, collect_fraction=0.25),
                 id="paper-1b-all"),
    # Some regions keep their trees, others go uniform or (whole tiles) to Mitsuba's path.
    pytest.param(GuidingSpec.paper(combine="all", adaptive=True, adaptive_cost=1.0), id="paper-adaptive"),
    # The relay: PSS trees at the first bounce, the world-space guide after it (a dense guide:
    # few cells, so that it learns from these small frames and is really sampled).
    pytest.param(GuidingSpec(preset="relay", world_scope="tile", adaptive=False, world_cells=8,
                             world_min_records=4, collect_fraction=0.25), id="relay-tile-guide"),
    pytest.param(GuidingSpec(preset="relay", world_scope="tile", pss_trees=False, adaptive=False, world_cells=8,
                             world_min_records=4, world_alpha=0.8, collect_fraction=0.25), id="world-from-bounce-0"),
    pytest.param(GuidingSpec(preset="relay", world_scope="tile", world_cells=8, world_min_records=4,
                             adaptive_cost=1.0), id="relay-tile-adaptive"),
    # Every tile starts from the frame's guide, learnt before them (worker/engine/frame_guide.py).
    # (world_auto off: these must sample the guide even where the frame would not need it.)
    pytest.param(GuidingSpec(preset="relay", world_cells=8, world_min_records=4, adaptive_cost=1.0,
                             world_auto=False), id="relay-frame-guide"),
    pytest.param(GuidingSpec(preset="relay", pss_trees=False, adaptive=False, world_cells=8, world_min_records=4,
                             world_alpha=0.8, world_auto=False), id="frame-guide-from-bounce-0"),
    # The relay preset as it is: door-gap keeps the frame's guide, direct and mitsuba-cbox
    # render as the farm preset (worker/engine/frame_guide.py).
    pytest.param(GuidingSpec(preset="relay", world_cells=8, world_min_records=4), id="relay-auto"),
    # ... deciding the directions by their measured efficiency (worker/engine/frame_guide.py): the
    # measuring iteration's BSDF lanes reach the image of a frame that drops the guide.
    pytest.param(GuidingSpec(preset="relay", world_cells=8, world_min_records=4, world_min_efficiency=1.0),
                 id="relay-measured"),
    pytest.param(GuidingSpec(preset="relay", world_cells=8, world_min_records=4, world_min_efficiency=1e3),
                 id="relay-measured-dropped"),
    # A path's guided weight bounded within 2x of BSDF sampling's: fewer vertices guided, unbiased.
    pytest.param(GuidingSpec(preset="relay", world_cells=8, world_min_records=4, world_auto=False,
                             world_weight_bound=2.0), id="relay-weight-bound"),
])
def test_agrees_with_native_path(scene, res, params, guiding):
    if not scene.exists():
        pytest.skip(f"{scene} is absent (../shared/scenes is not beside the repository)")
    spp = 512
    native_rgb, native_var, _ = _native(scene, res, params, spp)
    spec = RenderSpec(spp=spp, resolution=res, tile_size=32, guiding=guiding)
    rgb, var, results = render_frame(scene, spec, params, seed_key=("ours", 2))
    assert np.isfinite(rgb).all()
    z = block_z_scores(rgb, var, native_rgb, native_var, block=16)
    assert np.abs(z).max() < Z_MAX, f"block z-scores {np.round(z, 2)}"
    if guiding.enabled and guiding.pss_trees and results[0].timings.get("renders_as") != "path":
        # The trees really did something: some region left the uniform density.
        assert any(reg["tree"]["leaves"] > 1 for res in results for reg in res.regions)
    if guiding.enabled and guiding.world_guide and results[0].timings.get("renders_as", "relay") == "relay":
        # ... and so did the world guide: cells learnt a distribution.
        assert sum(res.timings["world_learnt_cells"] for res in results) > 0


def test_a_frame_that_reuses_another_frames_guide_agrees_with_native_path():
    # door-gap's door swings with `frame`: frame 6 draws from frame 3's guide (its key frame,
    # GuidingSpec.reuse), refreshed over frame 6. Any fixed guide keeps the estimator unbiased.
    from tests.worker.render_helpers import SCENES
    from worker.engine.tile_runner import FrameRenderer
    from services.render_spec import split_tiles

    scene, res, spp = SCENES / "door-gap" / "scene.xml", (64, 36), 512
    native_rgb, native_var, _ = _native(scene, res, {"frame": "6"}, spp)
    spec = RenderSpec(spp=spp, resolution=res, tile_size=32, guiding=GuidingSpec(
        world_cells=8, world_min_records=4, world_auto=False, reuse="previous_frame"))
    key_guide = FrameRenderer(scene, spec, {"frame": "3"}).frame_guide(("ours", 3), key_frame=True)
    renderer = FrameRenderer(scene, spec, {"frame": "6"})
    guide = renderer.reused_frame_guide(("ours", 6), key_guide)
    assert guide.world.learnt_cells > 0 and guide.world.records > key_guide.world.records
    rgb, var = np.zeros((36, 64, 3)), np.zeros((36, 64))
    for tile in split_tiles(64, 36, 32):
        result = renderer.render_tile(tile, ("ours", 6), frame_guide=guide)
        rgb[tile.y0:tile.y0 + tile.height, tile.x0:tile.x0 + tile.width] = result.rgb
        var[tile.y0:tile.y0 + tile.height, tile.x0:tile.x0 + tile.width] = result.variance
    assert np.isfinite(rgb).all()
    z = block_z_scores(rgb, var, native_rgb, native_var, block=16)
    assert np.abs(z).max() < Z_MAX, f"block z-scores {np.round(z, 2)}"
