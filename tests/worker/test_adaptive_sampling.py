"""Adaptive sampling (worker/engine/adaptive_sampling.py, RenderSpec.noise_threshold): regions stop where
their noise is low, the noisy ones take the budget, and the frame agrees with Mitsuba's path."""

from __future__ import annotations

import numpy as np
import pytest

from services.render_spec import GuidingSpec, RenderSpec, split_tiles
from tests.worker.render_helpers import SCENES, SHARED_SCENES, block_z_scores, render_frame
from worker.engine.accumulate import PixelSums
from types import SimpleNamespace

from worker.engine.adaptive_sampling import region_relative_error, sample_adaptively
from worker.engine.schedule import plan_iterations
from worker.engine.tile_runner import FrameRenderer

Z_MAX = 4.5  # as tests/worker/test_unbiased.py

SCENE = """<scene version="3.0.0">
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0, 0, 5" target="0, 0, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="64"/><integer name="height" value="32"/>
      <rfilter type="box"/></film>
  </sensor>
  <emitter type="constant"><rgb name="radiance" value="0.5"/></emitter>
  <!-- Two spheres in the left tile, each hiding some of the sky from the other: noise there. -->
  <shape type="sphere"><point name="center" x="-0.9" y="-0.2" z="0"/><float name="radius" value="0.5"/>
    <bsdf type="diffuse"/></shape>
  <shape type="sphere"><point name="center" x="-0.9" y="0.5" z="0.3"/><float name="radius" value="0.25"/>
    <bsdf type="diffuse"/></shape>
</scene>"""


def test_the_relative_error_of_a_region_has_known_answers():
    # Two regions of two pixels, 4 samples each: region 0 flat (error 0), region 1's pixels
    # alternate 0 and 2 in luminance (mean 1, per-sample variance 4/3, of the mean 1/3),
    # relative to each pixel's mean squared (1) plus relMSE's 0.01.
    sums = PixelSums(4)
    grey = np.ones(3)
    samples = np.array([grey] * 8 + [0 * grey, 2 * grey] * 4)
    sums.add(samples, 4)
    error = region_relative_error(sums, np.array([0, 0, 1, 1]), 2)
    assert error[0] == 0.0
    assert error[1] == pytest.approx(np.sqrt((4 / 3 / 4) / (1 + 0.01)))
    # Pixels with samples of their own count (adaptive passes): pixel 2 gets 4 more of 1.
    sums.add_extra_band(2, np.array([grey] * 4), 4, np.ones((1, 4), dtype=bool))
    assert list(sums.pixel_count) == [4, 4, 8, 4]
    np.testing.assert_allclose(sums.mean() @ [0.2126, 0.7152, 0.0722], [1, 1, 1, 1])


def test_a_region_stops_after_two_checks_below_the_threshold_or_one_check_when_all_but_flat():
    # A tile of three 16x16 regions in a row whose pixels' samples alternate 1 - a, 1 + a in
    # luminance: with n samples the error is e = a / sqrt((n - 1) * 1.01) (the sample variance
    # a^2 n / (n - 1), of the mean a^2 / (n - 1), over the mean 1 squared plus 0.01).
    threshold = 0.1
    error_at_4_samples = np.array([0.0005, 0.08, 1 / np.sqrt(3 * 1.01)])
    amplitude = error_at_4_samples * np.sqrt(3 * 1.01)  # 0.0009, 0.14, 1
    pixel_region = np.tile(np.arange(48) // 16, 16)
    grey = np.ones(3)

    def samples(x0, w, h, spp):
        x = np.tile(x0 + np.arange(w), h)
        signs = np.where(np.arange(spp) % 2 == 0, -1.0, 1.0)
        lum = 1 + amplitude[x // 16][:, None] * signs[None, :]
        return lum.reshape(-1, 1) * grey

    def trace(x0, y0, w, h, spp, wavefront):
        rgb = samples(x0, w, h, spp)
        return SimpleNamespace(rgb=rgb, film_offset=np.full((len(rgb), 2), 0.5, np.float32),
                               alpha=np.ones(len(rgb), np.float32))

    sums = PixelSums(48 * 16)
    sums.add(samples(0, 48, 16, 4), 4)  # the first 4 samples
    result = sample_adaptively(sums, 1000, 48, 16, 16, pixel_region, 3, threshold, trace, 1 << 20)
    # Region 0 is under a hundredth of the threshold (all but flat): it stops at once. Region 1
    # is below it but not far:
    # one more pass (4 samples, e = 0.052), below again, stops. Region 2 doubles from 4 samples
    # until it has been below at two checks (128 samples: e = 0.088; 256: 0.062).
    assert list(result.added_spp) == [0, 4, 252]
    np.testing.assert_allclose(result.relative_error,
                               amplitude / np.sqrt((np.array([4, 8, 256]) - 1) * 1.01), rtol=1e-9)


def test_flat_regions_stop_at_min_spp_and_noisy_ones_take_the_budget(tmp_path):
    path = tmp_path / "half.xml"
    path.write_text(SCENE)
    # background_spp off: the environment's regions are stopped by their noise, not by geometry.
    spec = RenderSpec(spp=256, min_spp=16, tile_size=32, noise_threshold=0.005, background_spp=None,
                      guiding=GuidingSpec(preset="farm"))
    renderer = FrameRenderer(path, spec)
    results = [renderer.render_tile(t, ("adaptive", 0)) for t in split_tiles(64, 32, 32)]
    again = [renderer.render_tile(t, ("adaptive", 0)) for t in split_tiles(64, 32, 32)]
    for a, b in zip(results, again):  # decisions come from samples alone: the same bits
        np.testing.assert_array_equal(a.rgb, b.rgb)
        np.testing.assert_array_equal(a.spp, b.spp)
    left, right = results  # the sphere is in the left tile; the right one sees the environment only
    # Flat: error 0 after min_spp, no pass. (Every pixel also has the collection iterations'
    # samples, 1/8 of sqrt(min_spp x spp) = 64: RenderSpec.learning_basis_spp.)
    assert all(reg["adaptive_sampling"]["added_spp"] == 0 for reg in right.regions)
    assert (right.spp == 8 + 16).all()
    np.testing.assert_allclose(right.rgb, 0.5, rtol=1e-6)
    assert (left.spp == 256).all()  # every region of it stayed above the threshold: the whole budget
    stopped = [reg["adaptive_sampling"] for reg in left.regions]
    assert all(s["relative_error"] <= 0.005 or s["added_spp"] == 256 - 24 for s in stopped)
    # Fewer samples traced than a fixed budget: what adaptive sampling is for.
    assert sum(r.timings["samples"] for r in results) < 0.7 * 64 * 32 * 256


# Thresholds that stop some regions early and not others (door-gap's regions end at errors of
# 0.05-0.21 with the whole budget, mitsuba-cbox's at 0.04-0.07).
@pytest.mark.parametrize("scene, res, params, threshold", [
    pytest.param(SCENES / "door-gap" / "scene.xml", (64, 36), {"frame": "6"}, 0.12, id="door-gap"),
    pytest.param(SHARED_SCENES / "mitsuba-cbox" / "scene.xml", (48, 48), {}, 0.05, id="mitsuba-cbox-gaussian-filter"),
])
def test_an_adaptively_sampled_frame_agrees_with_native_path(scene, res, params, threshold):
    if not scene.exists():
        pytest.skip(f"{scene} is absent (../shared/scenes is not beside the repository)")
    native = RenderSpec(spp=512, resolution=res, integrator="path", tile_size=32)
    native_rgb, native_var, _ = render_frame(scene, native, params, seed_key=("native", 1))
    spec = RenderSpec(spp=512, min_spp=32, resolution=res, tile_size=32, noise_threshold=threshold,
                      guiding=GuidingSpec(world_cells=8, world_min_records=4))
    rgb, var, results = render_frame(scene, spec, params, seed_key=("adaptive", 2))
    spp = np.concatenate([r.spp.ravel() for r in results])
    assert spp.min() < spp.max()  # some regions did stop early
    assert np.isfinite(rgb).all()
    z = block_z_scores(rgb, var, native_rgb, native_var, block=16)
    assert np.abs(z).max() < Z_MAX, f"block z-scores {np.round(z, 2)}"


def test_learning_and_collection_are_sized_for_the_geometric_mean_of_min_spp_and_the_cap():
    # A cap is not a budget: sized for it, a frame whose regions stop at a quarter of it would
    # spend most of its samples learning (BENCHMARKS.md, adaptive sampling on veach-ajar).
    assert RenderSpec(spp=2048).learning_basis_spp(2048) == 2048  # a fixed budget: itself
    adaptive = RenderSpec(spp=2048, noise_threshold=0.1)
    assert adaptive.learning_basis_spp(2048) == 512  # min_spp 2048 / 16 = 128: sqrt(128 x 2048)
    assert RenderSpec(spp=512, min_spp=32, noise_threshold=0.1).learning_basis_spp(512) == 128
    plan = plan_iterations(2048, GuidingSpec(preset="farm"), adaptive.learning_basis_spp(2048))
    assert [(it.spp, it.collect) for it in plan] == [(32, True), (32, True), (1984, False)]


def test_adaptive_sampling_settings_are_checked():
    with pytest.raises(ValueError, match="combine inverse_variance cannot weigh"):
        RenderSpec(noise_threshold=0.05, guiding=GuidingSpec(combine="inverse_variance"))
    with pytest.raises(ValueError, match="min_spp 128 is above spp 64"):
        RenderSpec(spp=64, min_spp=128, noise_threshold=0.05)
    assert RenderSpec(spp=1024, noise_threshold=0.05).adaptive_min_spp() == 64
    assert RenderSpec(spp=8, noise_threshold=0.05).adaptive_min_spp() == 8
    assert RenderSpec(spp=1, noise_threshold=0.05).adaptive_min_spp(512) == 32  # a benchmark's own budget
