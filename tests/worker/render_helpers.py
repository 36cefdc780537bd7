"""Helpers shared by the rendering tests: whole-frame renders through the tile runner, and statistics."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.metrics import relmse  # noqa: F401 - re-exported for the tests
from services.render_spec import RenderSpec, split_tiles
from worker.engine.accumulate import LUMINANCE
from worker.engine.tile_runner import FrameRenderer

REPO = Path(__file__).resolve().parents[2]
SCENES = REPO / "scenes"
SHARED_SCENES = REPO.parent / "shared" / "scenes"


def render_frame(scene, spec: RenderSpec, params=None, seed_key=("test", 0), renderer=None):
    """Render every tile of a frame; returns (rgb, variance of the pixel means, list of TileResult)."""
    r = renderer or FrameRenderer(scene, spec, params)
    rgb = np.zeros((r.height, r.width, 3))
    var = np.zeros((r.height, r.width))
    results = []
    for tile in split_tiles(r.width, r.height, spec.tile_size):
        res = r.render_tile(tile, seed_key)
        rgb[tile.y0:tile.y0 + tile.height, tile.x0:tile.x0 + tile.width] = res.rgb
        var[tile.y0:tile.y0 + tile.height, tile.x0:tile.x0 + tile.width] = res.variance
        results.append(res)
    return rgb, var, results


def block_z_scores(rgb_a, var_a, rgb_b, var_b, block=16):
    """z-scores of the difference of block-mean luminances of two independent renders.

    Each pixel's variance-of-mean comes from its own samples, so a block mean's
    variance is the sum of its pixels' over the pixel count squared. Returns the
    z of the whole image mean first, then one per block.
    """
    lum_a, lum_b = rgb_a @ LUMINANCE, rgb_b @ LUMINANCE
    h, w = lum_a.shape
    zs = []
    boxes = [(0, h, 0, w)] + [(y, min(y + block, h), x, min(x + block, w))
                              for y in range(0, h, block) for x in range(0, w, block)]
    for y0, y1, x0, x1 in boxes:
        n = (y1 - y0) * (x1 - x0)
        diff = lum_a[y0:y1, x0:x1].mean() - lum_b[y0:y1, x0:x1].mean()
        se = np.sqrt((var_a[y0:y1, x0:x1].sum() + var_b[y0:y1, x0:x1].sum())) / n
        zs.append(0.0 if se == 0 and diff == 0 else diff / se if se > 0 else np.inf)
    return np.array(zs)
