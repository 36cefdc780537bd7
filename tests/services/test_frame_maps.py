"""compositor.frame_maps: a frame's stats as the monitor's heat-map columns (known answers)."""

import numpy as np

from compositor.assembly import write_frame
from compositor.frame_maps import frame_maps


def _maps(tmp_path, width, height, rows):
    image = np.zeros((height, width, 3), np.float32)
    paths = write_frame(tmp_path, 1, image, np.ones((height, width), np.uint32), image[..., 0], rows, {})
    return frame_maps(paths.stats)


def _row(tile, x0, region, rx0, samples, sampler, ratio, total_s):
    base = {"tile": tile, "tile_x0": x0, "tile_y0": 0, "tile_width": 32, "tile_height": 16,
            "tile_total_s": total_s, "tile_samples": 32 * 16 * 6}
    if region is None:
        return {**base, "region": None}
    return {**base, "region": region, "x0": rx0, "y0": 0, "width": 16, "height": 16,
            "iterations": [{"samples": 256, "sampler": "uniform", "zero_radiance_ratio": 0.9},
                           {"samples": samples, "sampler": sampler, "zero_radiance_ratio": ratio}]}


def test_one_value_per_tile_and_per_region_in_the_rectangles_order(tmp_path):
    maps = _maps(tmp_path, 64, 16, [
        _row(0, 0, 0, 0, 1024, "guided", 0.25, 2.0), _row(0, 0, 1, 16, 1024, "uniform", 0.5, 2.0),
        _row(1, 32, 0, 32, 512, "path", None, 0.5), _row(1, 32, 1, 48, 512, "path", None, 0.5)])
    assert (maps["frame"], maps["width"], maps["height"]) == (1, 64, 16)
    assert maps["tiles"] == {"x0": [0, 32], "y0": [0, 0], "width": [32, 32], "height": [16, 16],
                             "render_s": [2.0, 0.5], "samples_per_pixel": [6.0, 6.0]}
    regions = maps["regions"]
    assert regions["x0"] == [0, 16, 32, 48] and regions["width"] == [16] * 4
    assert regions["zero_radiance_ratio"] == [0.25, 0.5, None, None]  # the last iteration's; None: unmeasured
    assert regions["samples_per_pixel"] == [5.0, 5.0, 3.0, 3.0]  # (256 + samples) / 256 pixels
    assert regions["sampler"] == ["guided", "uniform", "path", "path"]


def test_a_tile_without_regions_has_its_tile_values_only(tmp_path):
    maps = _maps(tmp_path, 32, 16, [_row(0, 0, None, 0, 0, "", 0, 1.5)])
    assert maps["tiles"]["render_s"] == [1.5] and maps["regions"]["x0"] == []


def test_a_frame_written_before_the_region_columns_has_the_same_maps(tmp_path):
    """Frames of an earlier version kept every region as a row of the JSON: the maps, the rows
    and a client's download still work for them."""
    import json

    from compositor.frame_stats import frame_rows

    rows = [_row(0, 0, 0, 0, 1024, "guided", 0.25, 2.0), _row(0, 0, 1, 16, 1024, "uniform", 0.5, 2.0),
            _row(1, 32, 0, 32, 512, "path", None, 0.5), _row(1, 32, 1, 48, 512, "path", None, 0.5)]
    new = _maps(tmp_path / "new", 64, 16, rows)
    legacy = tmp_path / "old" / "frame_0001.stats.json"
    legacy.parent.mkdir()
    legacy.write_text(json.dumps({"frame": 1, "width": 64, "height": 16, "attributes": {}, "summary": {},
                                  "rows": rows}))
    assert frame_maps(legacy) == new
    assert frame_rows(legacy) == rows
