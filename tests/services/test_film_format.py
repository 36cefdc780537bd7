"""The film's pixel and component formats in the frame's EXR, alpha included, as hdrfilm writes them."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from services.imageio import read_exr
from worker.engine.mitsuba_env import init_mitsuba

mi = init_mitsuba("llvm_ad_rgb", 0)

from services.film_format import FilmFormat  # noqa: E402

SPHERE = """<scene version="3.0.0">
    <integrator type="path"><integer name="max_depth" value="3"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm">
            <integer name="width" value="24"/><integer name="height" value="16"/>
            <rfilter type="gaussian"/>{formats}
        </film>
    </sensor>
    <shape type="sphere"><bsdf type="diffuse"/></shape>
    <emitter type="point"><point name="position" x="2" y="3" z="4"/><rgb name="intensity" value="30"/></emitter>
</scene>
"""


def test_formats_are_read_from_the_film():
    def of(**props):
        return FilmFormat.of_film(mi.load_dict({"type": "hdrfilm", "width": 4, "height": 4, **props}))

    assert of() == FilmFormat("rgb", "float16")  # hdrfilm's defaults
    assert of(pixel_format="rgba", component_format="float32") == FilmFormat("rgba", "float32")
    assert of(pixel_format="luminance").channels == ("Y",)
    assert of(pixel_format="xyza").channels == ("X", "Y", "Z", "A")


@pytest.mark.parametrize("formats, channels, dtype", [
    ("", ("R", "G", "B"), np.float16),
    ('<string name="pixel_format" value="rgba"/><string name="component_format" value="float32"/>',
     ("R", "G", "B", "A"), np.float32),
    ('<string name="pixel_format" value="luminance"/>', ("Y",), np.float16),
])
def test_a_frame_has_the_films_channels_and_alpha_as_mitsubas(tmp_path, formats, channels, dtype):
    """``pssfarm render`` of a sphere against nothing: the EXR's colour channels and their type
    are the film's; the alpha channel is 1 on the sphere, 0 beside it, and between the two along
    its filtered edge, within 0.08 of ``mi.render``'s alpha (4096 spp) in every pixel."""
    scene = tmp_path / "sphere.xml"
    scene.write_text(SPHERE.format(formats=formats))
    result = CliRunner().invoke(app, ["render", str(scene), "--spp", "256", "--tile-size", "8",
                                      "--integrator", "path", "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    exr, _ = read_exr(tmp_path / "out" / "frame_0000.exr")
    assert {name for name in exr if len(name) == 1} == set(channels)  # (read_exr adds RGB, RGBA views)
    for name in channels:
        assert exr[name].dtype == dtype, name
    reference = np.array(mi.render(mi.load_file(str(scene)), spp=4096, seed=2))
    if "A" in channels:
        alpha = exr["A"]
        assert np.abs(alpha - reference[..., 3]).max() < 0.08
        assert alpha.max() > 0.99 and alpha.min() < 0.01 and ((alpha > 0.05) & (alpha < 0.95)).any()
    if channels == ("Y",):
        assert np.abs(exr["Y"].astype(np.float64) - reference[..., 0]).mean() < 0.05 * reference[..., 0].mean()
