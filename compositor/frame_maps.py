"""A frame's statistics as heat maps: one value per tile or per guiding region, in flat columns.

The monitor (api/monitor/) draws each map as rectangles over the frame; a column holds one value
per rectangle, in the order of the rectangles' own columns (``x0``, ``y0``, ``width``,
``height``). Built from the frame's stats document (its ``tiles``) and its regions' columns
(compositor/frame_stats.py), as the compositor wrote them.

Maps, and where their values come from:

- per tile: ``render_s`` (the tile's whole time on its worker, ``total_s``) and
  ``samples_per_pixel`` (the samples of every iteration of the tile over its pixels);
- per region: ``zero_radiance_ratio`` (the paper's statistic on the region's last iteration:
  paths and NEE sub-paths that brought back nothing; None where it was not measured, e.g. with
  Mitsuba's ``path``), ``samples_per_pixel`` (the region's samples over its pixels) and
  ``sampler`` (what drew the region's last iteration: guided, uniform or path, adaptive guiding's
  choice per region).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from compositor.frame_stats import tiles_and_columns

TILE_MAPS = ("render_s", "samples_per_pixel")
REGION_MAPS = ("zero_radiance_ratio", "samples_per_pixel", "sampler")


def _json_number(value: float) -> float | int | None:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    return int(value) if float(value).is_integer() else float(value)


def frame_maps(stats_path: str | Path) -> dict:
    """``{"frame", "width", "height", "tiles": columns, "regions": columns}`` of one frame
    (written either way: compositor.frame_stats.tiles_and_columns)."""
    stats, tile_rows, columns, _ = tiles_and_columns(stats_path)
    tiles = {name: [] for name in ("x0", "y0", "width", "height", *TILE_MAPS)}
    for tile in tile_rows:
        for key in ("x0", "y0", "width", "height"):
            tiles[key].append(tile[key])
        tiles["render_s"].append(tile.get("total_s"))
        tiles["samples_per_pixel"].append(tile.get("samples", 0) / max(tile["width"] * tile["height"], 1))

    count = len(columns["x0"]) if columns else 0
    regions: dict[str, list] = {name: [] for name in ("x0", "y0", "width", "height", *REGION_MAPS)}
    if count:
        for key in ("x0", "y0", "width", "height"):
            regions[key] = [int(v) for v in columns[key]]
        lengths = np.nan_to_num(columns.get("iterations#", np.zeros(count)), nan=0).astype(int)
        samples = np.zeros(count)
        for k in range(int(lengths.max(initial=0))):
            samples += np.nan_to_num(columns.get(f"iterations[{k}].samples", np.zeros(count)), nan=0)
        pixels = np.maximum(columns["width"] * columns["height"], 1)
        regions["samples_per_pixel"] = [_json_number(v) for v in samples / pixels]
        for index, n in enumerate(lengths):  # the region's last iteration
            last = f"iterations[{n - 1}]"
            ratio = columns.get(f"{last}.zero_radiance_ratio")
            sampler = columns.get(f"{last}.sampler")
            regions["zero_radiance_ratio"].append(None if n == 0 or ratio is None else _json_number(ratio[index]))
            regions["sampler"].append(None if n == 0 or sampler is None else (str(sampler[index]) or None))
    return {"frame": stats.get("frame"), "width": stats.get("width"), "height": stats.get("height"),
            "tiles": tiles, "regions": regions}
