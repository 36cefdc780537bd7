"""Scenes with textures inside nested BSDFs (bumpmap, normalmap, textured emitters), loaded by
several FrameRenderers in one process, as a worker serving a second job or a benchmark with
several methods does (issue #11: a second renderer of such a scene once failed its first tile in
Dr.Jit's frozen recording); and the unfrozen fallback when a recording fails."""

from __future__ import annotations

import logging
import struct
import zlib

import numpy as np
import pytest

from services.render_spec import GuidingSpec, RenderSpec, split_tiles
from tests.worker.render_helpers import SCENES
from worker.engine.tile_runner import FrameRenderer


def _png(path, size: int, seed: int, channels: int = 1) -> None:
    """A noise PNG (8-bit grey or RGB), written by hand: no imaging library needed."""
    pixels = (np.random.default_rng(seed).random((size, size, channels)) * 255).astype(np.uint8)
    raw = b"".join(b"\x00" + row.tobytes() for row in pixels)

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", size, size, 8, 0 if channels == 1 else 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw))
                     + chunk(b"IEND", b""))


TEXTURED = """
    <bsdf type="bumpmap" id="bumpy">
        <texture name="map" type="bitmap"><string name="filename" value="noise.png"/></texture>
        <bsdf type="twosided" id="inner"><bsdf type="diffuse"/></bsdf>
    </bsdf>
    <bsdf type="normalmap" id="normalled">
        <texture name="normalmap" type="bitmap"><string name="filename" value="normals.png"/>
            <boolean name="raw" value="true"/></texture>
        <bsdf type="roughconductor"><float name="alpha" value="0.3"/></bsdf>
    </bsdf>
    <shape type="sphere">
        <point name="center" x="0.4" y="0.5" z="0.3"/><float name="radius" value="0.3"/>
        <ref id="bumpy"/>
    </shape>
    <shape type="sphere">
        <point name="center" x="-0.5" y="0.4" z="0.5"/><float name="radius" value="0.2"/>
        <ref id="inner"/>
    </shape>
    <shape type="sphere">
        <point name="center" x="-0.3" y="1.2" z="-0.4"/><float name="radius" value="0.2"/>
        <ref id="normalled"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="0.2"/><rotate x="1" angle="90"/>
            <translate x="0.5" y="1.6" z="-0.5"/></transform>
        <emitter type="area">
            <texture name="radiance" type="bitmap"><string name="filename" value="glow.png"/></texture>
        </emitter>
    </shape>
</scene>"""


@pytest.fixture(scope="module")
def textured_scene(tmp_path_factory):
    folder = tmp_path_factory.mktemp("textured")
    _png(folder / "noise.png", 64, 1)
    _png(folder / "normals.png", 32, 2, channels=3)
    _png(folder / "glow.png", 16, 3, channels=3)
    xml = (SCENES / "direct" / "scene.xml").read_text().replace("</scene>", TEXTURED)
    (folder / "scene.xml").write_text(xml)
    return folder / "scene.xml"


@pytest.mark.parametrize("guiding", [GuidingSpec(preset="farm"), GuidingSpec(), GuidingSpec(enabled=False)],
                         ids=["farm", "relay", "unguided"])
def test_textured_nested_scenes_render_again_in_a_second_renderer(textured_scene, guiding):
    spec = RenderSpec(spp=16, resolution=(32, 32), tile_size=16, guiding=guiding)
    frames = []
    for _ in range(2):  # a second renderer of the same scene in the same process
        renderer = FrameRenderer(textured_scene, spec)
        tiles = [renderer.render_tile(tile, ("textured", 0)) for tile in split_tiles(32, 32, 16)]
        frames.append(np.concatenate([t.rgb.ravel() for t in tiles]))
        assert all(np.isfinite(t.rgb).all() for t in tiles)
    # Same scene, spec and seeds: the same bits from every renderer.
    for frame in frames[1:]:
        np.testing.assert_array_equal(frame, frames[0])
    assert frames[0].mean() > 0


def test_a_recording_that_fails_falls_back_to_the_unfrozen_trace_with_the_same_bits(textured_scene, caplog):
    spec = RenderSpec(spp=8, resolution=(32, 32), tile_size=16, guiding=GuidingSpec(preset="farm"))
    tile = split_tiles(32, 32, 16)[0]
    expected = FrameRenderer(textured_scene, spec, freeze=False).render_tile(tile, ("fallback", 0))
    renderer = FrameRenderer(textured_scene, spec)

    def failing_recording(*args):  # what Dr.Jit raises when it cannot record a kernel
        raise RuntimeError("record(): Variable r42 was created before recording was started, "
                           "but it was not specified as an input variable")

    renderer.tracer._body = failing_recording
    with caplog.at_level(logging.WARNING, logger="pssfarm.worker"):
        result = renderer.render_tile(tile, ("fallback", 0))
    np.testing.assert_array_equal(result.rgb, expected.rgb)
    assert "frozen recording failed" in caplog.text and "without dr.freeze" in caplog.text
