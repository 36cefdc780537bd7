"""Generality: every scene in ../shared/scenes renders with pss_guided and agrees with native path.

These are other people's scenes (area lights, an environment map, textures,
dielectrics, rough conductors, many lights). Tolerance: the image-mean luminance
of the guided render and of Mitsuba's native ``path`` (same tiles, same rays,
independent seeds) differ by less than Z_MAX standard errors, the errors coming
from the per-pixel sample variances.
"""

import numpy as np
import pytest

from services.render_spec import RenderSpec
from tests.worker.render_helpers import SHARED_SCENES, block_z_scores, render_frame

Z_MAX = 4.5

SCENES = {
    "cornell-box": (32, 32), "mitsuba-cbox": (32, 32), "mitsuba-matpreview": (64, 48),
    "staircase2": (64, 36), "veach-ajar": (64, 36), "veach-bidir": (32, 32), "veach-mis": (64, 36),
}


@pytest.mark.parametrize("name", sorted(SCENES))
def test_shared_scene_agrees_with_native_path(name):
    scene = SHARED_SCENES / name / "scene.xml"
    if not scene.exists():
        pytest.skip(f"{scene} is absent: ../shared/scenes must lie beside the repository")
    res = SCENES[name]
    spp = 128
    native_rgb, native_var, _ = render_frame(
        scene, RenderSpec(spp=spp, resolution=res, integrator="path", tile_size=32), seed_key=("native", 0))
    rgb, var, results = render_frame(scene, RenderSpec(spp=spp, resolution=res, tile_size=32), seed_key=("ours", 0))
    assert np.isfinite(rgb).all() and np.isfinite(var).all()
    assert rgb.mean() > 0, "the guided render is black"
    z_image = block_z_scores(rgb, var, native_rgb, native_var)[0]
    assert abs(z_image) < Z_MAX, f"image mean differs by {z_image:.2f} standard errors"
    assert sum(reg["nonfinite"] for r in results for reg in r.regions) == 0
