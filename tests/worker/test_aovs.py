"""AOVs (worker/engine/aov_pass.py) and the denoised layer (compositor/denoise.py).

Known answers come from Mitsuba: ``mi.render`` of its ``aov`` integrator with the scene's own film
is what the farm's tiles, with their margins, must add up to; the denoiser is judged by its error
against a high-spp reference."""

from __future__ import annotations

import numpy as np
import pytest

from bench.metrics import relmse
from compositor.assembly import assemble_frame, write_frame
from services.imageio import read_exr
from services.render_spec import GuidingSpec, RenderSpec, split_tiles
from tests.worker.render_helpers import SCENES
from worker.engine.mitsuba_env import init_mitsuba
from services.tile_result import TileResult
from worker.engine.tile_runner import FrameRenderer

mi = init_mitsuba("llvm_ad_rgb", 0)

# Two diffuse planes of known albedo at different depths, their edge through the corner of the
# frame's four 8x8 tiles at 30 degrees; a gaussian filter (radius 2 pixels: margins matter).
EDGE_SCENE = """<scene version="3.0.0">
    <sensor type="perspective">
        <float name="fov" value="30"/>
        <transform name="to_world"><lookat origin="0, 0, 10" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm">
            <integer name="width" value="16"/><integer name="height" value="16"/>
            <rfilter type="{filter}"/>
        </film>
    </sensor>
    <shape type="rectangle">
        <transform name="to_world"><scale value="10"/><translate x="10"/><rotate z="1" angle="30"/><translate z="1"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.8, 0.2, 0.1"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="10"/><translate x="-10"/><rotate z="1" angle="30"/><translate z="-1"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.1, 0.5, 0.9"/></bsdf>
    </shape>
    <emitter type="constant"><rgb name="radiance" value="1"/></emitter>
</scene>
"""


def edge_scene(tmp_path, rfilter: str = "gaussian"):
    path = tmp_path / f"edge-{rfilter}.xml"
    path.write_text(EDGE_SCENE.format(filter=rfilter))
    return path


def render_frame(scene, spec, tile_size, seed_key=("aov", 1)):
    renderer = FrameRenderer(scene, spec.model_copy(update={"tile_size": tile_size}))
    results = [renderer.render_tile(t, seed_key) for t in split_tiles(renderer.width, renderer.height, tile_size)]
    return renderer, results


def test_aovs_through_tiles_are_mitsubas_aov_film(tmp_path):
    """albedo, normal and depth of four 8x8 tiles (with margins) and of one 16x16 tile against
    ``mi.render`` of Mitsuba's ``aov`` integrator with the same film (16384 spp): every pixel
    within 1.2% of each channel's range across the edge (measured: 0.7%, the noise of 4096 spp;
    the samples splatted as if at their pixel's centre missed by 1.7-2.4%); the same samples
    through a box filter miss by 12%."""
    scene = edge_scene(tmp_path)
    kinds = "albedo:albedo,normal:sh_normal,depth:depth"
    reference = np.array(mi.render(mi.load_file(str(scene)), integrator=mi.load_dict({"type": "aov", "aovs": kinds}),
                                   spp=16384, seed=3))
    names = ["albedo.R", "albedo.G", "albedo.B", "normal.X", "normal.Y", "normal.Z", "depth.Z"]
    contrast = reference.max(axis=(0, 1)) - reference.min(axis=(0, 1))
    assert contrast[0] > 0.5 and contrast[6] > 1.0  # the edge is in the frame: albedo 0.8 | 0.1, depth 9 | 11
    spec = RenderSpec(spp=16, aovs=["albedo", "normal", "depth"], aov_spp=4096, guiding=GuidingSpec(enabled=False))
    for tile_size in (8, 16):
        renderer, results = render_frame(scene, spec, tile_size)
        assert renderer.film_filter.margin >= 1
        frame = assemble_frame(16, 16, results)
        assert list(frame.aovs) == names
        for k, name in enumerate(names):
            error = np.abs(frame.aovs[name] - reference[..., k])
            assert error.max() <= 0.012 * max(contrast[k], 0.01), (tile_size, name, error.max())
    # The same samples with a box filter are another image: the filter is what made them match.
    box = render_frame(edge_scene(tmp_path, "box"), spec, 8)[1]
    box_albedo = assemble_frame(16, 16, box).aovs["albedo.R"]
    assert np.abs(box_albedo - reference[..., 0]).max() > 0.1 * contrast[0]


def test_aovs_are_the_same_bits_whatever_the_order_and_the_transport(tmp_path):
    spec = RenderSpec(spp=8, aovs=["position", "uv", "geo_normal"], aov_spp=16)
    _, results = render_frame(edge_scene(tmp_path), spec, 8)
    frame = assemble_frame(16, 16, results)
    shipped = [TileResult.from_bytes(r.to_bytes()) for r in reversed(results)]
    again = assemble_frame(16, 16, shipped)
    assert list(again.aovs) == ["position.X", "position.Y", "position.Z", "uv.U", "uv.V",
                                "geo_normal.X", "geo_normal.Y", "geo_normal.Z"]
    for name, values in frame.aovs.items():
        assert values.tobytes() == again.aovs[name].tobytes(), name
    # Another renderer (another worker) of the same tiles: the same bits.
    _, other = render_frame(edge_scene(tmp_path), spec, 8)
    for a, b in zip(results, other):
        assert a.aov_sum.tobytes() == b.aov_sum.tobytes()
    # Written and read back: depth and position keep float32, the rest the film's half floats.
    paths = write_frame(tmp_path / "out", 1, frame[0], frame[1], frame[2], frame[3], alpha=frame.alpha,
                        aovs=frame.aovs)
    channels, _ = read_exr(paths.exr)
    assert channels["position.X"].dtype == np.float32 and channels["uv.U"].dtype == np.float16
    np.testing.assert_array_equal(channels["position.Z"], frame.aovs["position.Z"])
    np.testing.assert_allclose(channels["geo_normal.Z"], frame.aovs["geo_normal.Z"], atol=1e-3)


def test_aovs_cost_nothing_when_not_asked_for(tmp_path):
    renderer, results = render_frame(edge_scene(tmp_path), RenderSpec(spp=8), 8)
    assert renderer.aov_pass is None
    assert all(r.aov_sum is None and r.aov_channels is None and r.timings["aov_s"] == 0.0 for r in results)
    frame = assemble_frame(16, 16, results)
    assert frame.aovs == {}
    paths = write_frame(tmp_path / "out", 1, frame[0], frame[1], frame[2], frame[3], alpha=frame.alpha)
    channels, _ = read_exr(paths.exr)
    assert not [name for name in channels if "." in name]
    # Tiles with and without AOVs do not make one frame.
    _, with_aovs = render_frame(edge_scene(tmp_path), RenderSpec(spp=8, aovs=["depth"]), 8)
    with pytest.raises(ValueError, match="different AOVs"):
        assemble_frame(16, 16, results[:2] + with_aovs[2:])


def test_the_denoised_layer_has_less_error_than_the_noisy_beauty_and_the_beauty_stays(tmp_path):
    """door-gap 64x36 at 16 spp (the default preset) denoised with its albedo and normal: the
    denoised layer's relMSE against a 2048-spp `path` frame is below half the noisy one's (it
    read 0.024 against 0.59, 0.04 of it); the beauty channels are the noisy frame's; the same input gives the
    same bits (OIDN on the CPU)."""
    door = SCENES / "door-gap" / "scene.xml"
    reference_spec = RenderSpec(spp=2048, resolution=(64, 36), tile_size=64, integrator="path",
                                guiding=GuidingSpec(enabled=False))
    _, reference_tiles = render_frame(door, reference_spec, 64, ("reference", 0))
    reference = assemble_frame(64, 36, reference_tiles)[0]

    spec = RenderSpec(spp=16, resolution=(64, 36), denoise=True)
    assert spec.rendered_aovs == ["albedo", "normal"] and spec.aov_samples() == 16
    _, results = render_frame(door, spec, 32)
    frame = assemble_frame(64, 36, results)
    paths = write_frame(tmp_path / "out", 5, frame[0], frame[1], frame[2], frame[3], alpha=frame.alpha,
                        aovs=frame.aovs, denoise=True)
    channels, _ = read_exr(paths.exr)
    denoised = np.stack([channels[f"denoised.{c}"] for c in "RGB"], axis=-1).astype(np.float32)
    np.testing.assert_array_equal(channels["RGB"], frame[0].astype(np.float16))  # the noisy beauty stays
    noisy_error, denoised_error = relmse(frame[0], reference), relmse(denoised, reference)
    assert denoised_error < 0.5 * noisy_error, (noisy_error, denoised_error)
    assert paths.denoised_preview.stat().st_size > 0
    import json
    assert json.loads(paths.stats.read_text())["summary"]["denoise_s"] > 0.0
    again = write_frame(tmp_path / "again", 5, frame[0], frame[1], frame[2], frame[3], alpha=frame.alpha,
                        aovs=frame.aovs, denoise=True)
    assert read_exr(again.exr)[0]["denoised.G"].tobytes() == channels["denoised.G"].tobytes()


def test_denoising_a_frame_without_albedo_and_normal_says_what_is_missing(tmp_path):
    from compositor.denoise import DenoiseError

    rgb = np.ones((4, 4, 3), np.float32)
    with pytest.raises(DenoiseError, match="needs the albedo and normal AOVs.*normal.X"):
        write_frame(tmp_path, 1, rgb, np.ones((4, 4)), np.zeros((4, 4)), [], aovs={
            "albedo.R": rgb[..., 0], "albedo.G": rgb[..., 1], "albedo.B": rgb[..., 2]}, denoise=True)
