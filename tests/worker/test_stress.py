"""Numerical stress: hostile scenes must give finite images, bounded weights and sane statistics."""

import numpy as np
import pytest

from services.render_spec import GuidingSpec, RenderSpec
from tests.worker.render_helpers import render_frame

CAMERA = """
    <sensor type="perspective">
        <float name="fov" value="60"/>
        <transform name="to_world"><lookat origin="0, 1, 3" target="0, 1, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="32"/><integer name="height" value="32"/></film>
    </sensor>"""
ROOM = """
    <shape type="cube">
        <transform name="to_world"><scale x="1.5" y="1.5" z="4"/><translate y="1.5"/></transform>
        <bsdf type="twosided"><bsdf type="diffuse"><rgb name="reflectance" value="{albedo}"/></bsdf></bsdf>
    </shape>"""
SMALL_BRIGHT_LIGHT = """
    <shape type="rectangle">  <!-- area 1e-4 m^2, radiance 1e6 -->
        <transform name="to_world"><scale x="0.005" y="0.005"/><rotate x="1" angle="90"/><translate y="2.9"/></transform>
        <emitter type="area"><rgb name="radiance" value="1e6"/></emitter>
    </shape>"""
BIG_LIGHT = """
    <shape type="sphere">
        <point name="center" x="0" y="1" z="0"/><float name="radius" value="0.8"/>
        <emitter type="area"><rgb name="radiance" value="2"/></emitter>
    </shape>"""

SCENES = {
    "tiny-bright-light": ROOM.format(albedo="0.8") + SMALL_BRIGHT_LIGHT,
    "all-black": ROOM.format(albedo="0.0"),
    "emitters-only": BIG_LIGHT,
    "zero-albedo-lit": ROOM.format(albedo="0.0") + SMALL_BRIGHT_LIGHT,
}


def _write(tmp_path, name, body):
    path = tmp_path / f"{name}.xml"
    path.write_text(f"<scene version='3.0.0'>{CAMERA}{body}</scene>")
    return path


@pytest.mark.parametrize("name", list(SCENES))
@pytest.mark.parametrize("max_depth", [1, 8])
def test_hostile_scenes_stay_finite(tmp_path, name, max_depth):
    guiding = GuidingSpec.paper(guide_prob=0.5, collect_iterations=2, collect_fraction=0.25, split_threshold=8)
    spec = RenderSpec(spp=64, max_depth=max_depth, tile_size=32, guiding=guiding)
    rgb, var, results = render_frame(_write(tmp_path, name, SCENES[name]), spec)
    assert np.isfinite(rgb).all() and np.isfinite(var).all()
    assert (rgb >= 0).all() and (var >= 0).all()
    for res in results:
        if name == "all-black":  # no emitter: nothing to guide, Mitsuba's path (worker/engine/scene_features.py)
            assert res.timings["scene_skips"] == ["guiding and NEE: the scene has no emitter"]
            continue
        for region in res.regions:
            assert region["nonfinite"] == 0
            assert region["max_guided_weight"] <= 1.0 / (1.0 - guiding.guide_prob) + 1e-6
            assert all(0 <= z <= 1 for z in region["zero_radiance_ratio_per_iteration"])
            assert np.isfinite(region["tree"]["mass"])
    if name == "all-black":
        assert (rgb == 0).all()
    if name == "emitters-only":
        # The camera sees the sphere's emission directly: radiance 2 in its middle, 0 around it.
        assert rgb[16, 16] == pytest.approx([2, 2, 2], rel=1e-5)
        assert (rgb[0, 0] == 0).all()


def test_guide_prob_close_to_one_bounds_weights(tmp_path):
    guiding = GuidingSpec.paper(guide_prob=0.95, collect_iterations=3, collect_fraction=0.5, split_threshold=4)
    spec = RenderSpec(spp=64, tile_size=32, guiding=guiding)
    rgb, var, results = render_frame(_write(tmp_path, "bright", SCENES["tiny-bright-light"]), spec)
    assert np.isfinite(rgb).all()
    weights = [reg["max_guided_weight"] for res in results for reg in res.regions]
    assert max(weights) <= 1 / 0.05 + 1e-4
    assert max(weights) > 2.0  # the trees really peaked


@pytest.mark.parametrize("name", list(SCENES))
def test_hostile_scenes_stay_finite_with_the_world_guide(tmp_path, name):
    # The relay with a dense guide (few cells, few records needed) and a wide Russian roulette
    # window: the guide really samples (on every frame: world_auto off), its records meet zero
    # and huge radiance alike.
    guiding = GuidingSpec(preset="relay", adaptive=False, collect_iterations=2, collect_fraction=0.25,
                          world_cells=8, world_min_records=2, world_alpha=0.9, world_rr=100.0, world_auto=False)
    spec = RenderSpec(spp=64, max_depth=8, tile_size=32, guiding=guiding)
    rgb, var, results = render_frame(_write(tmp_path, name, SCENES[name]), spec)
    assert np.isfinite(rgb).all() and np.isfinite(var).all()
    assert (rgb >= 0).all() and (var >= 0).all()
    assert all(region["nonfinite"] == 0 for res in results for region in res.regions)
    if name == "tiny-bright-light":
        assert sum(res.timings["world_learnt_cells"] for res in results) > 0
    if name == "all-black":
        assert (rgb == 0).all()
