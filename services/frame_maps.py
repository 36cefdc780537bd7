"""A frame's statistics as heat maps: one value per tile or per guiding region, in flat columns.

The monitor (api/monitor/) draws each map as rectangles over the frame; a column holds one value
per rectangle, in the order of the rectangles' own columns (``x0``, ``y0``, ``width``,
``height``). Built from the frame's stats document (services.compositor.write_frame): its rows
are one per (tile, region), each repeating its tile's fields.

Maps, and where their values come from:

- per tile: ``render_s`` (the tile's whole time on its worker, ``tile_total_s``) and
  ``samples_per_pixel`` (the samples of every iteration of the tile over its pixels);
- per region: ``zero_radiance_ratio`` (the paper's statistic on the region's last iteration:
  paths and NEE sub-paths that brought back nothing; None where it was not measured, e.g. with
  Mitsuba's ``path``), ``samples_per_pixel`` (the region's samples over its pixels) and
  ``sampler`` (what drew the region's last iteration: guided, uniform or path, adaptive guiding's
  choice per region).
"""

from __future__ import annotations

TILE_MAPS = ("render_s", "samples_per_pixel")
REGION_MAPS = ("zero_radiance_ratio", "samples_per_pixel", "sampler")


def _columns(names: tuple[str, ...]) -> dict[str, list]:
    return {name: [] for name in ("x0", "y0", "width", "height", *names)}


def frame_maps(stats: dict) -> dict:
    """``{"width", "height", "tiles": columns, "regions": columns}`` of one frame's stats."""
    tiles, regions = _columns(TILE_MAPS), _columns(REGION_MAPS)
    seen_tiles: set[int] = set()
    for row in stats["rows"]:
        if row["tile"] not in seen_tiles:
            seen_tiles.add(row["tile"])
            pixels = max(row["tile_width"] * row["tile_height"], 1)
            for key, value in (("x0", row["tile_x0"]), ("y0", row["tile_y0"]), ("width", row["tile_width"]),
                               ("height", row["tile_height"]), ("render_s", row.get("tile_total_s")),
                               ("samples_per_pixel", row.get("tile_samples", 0) / pixels)):
                tiles[key].append(value)
        if row.get("region") is None:
            continue
        iterations = row.get("iterations") or [{}]
        last = iterations[-1]
        pixels = max(row["width"] * row["height"], 1)
        for key, value in (("x0", row["x0"]), ("y0", row["y0"]), ("width", row["width"]),
                           ("height", row["height"]), ("zero_radiance_ratio", last.get("zero_radiance_ratio")),
                           ("samples_per_pixel", sum(it.get("samples", 0) for it in iterations) / pixels),
                           ("sampler", last.get("sampler"))):
            regions[key].append(value)
    return {"frame": stats.get("frame"), "width": stats.get("width"), "height": stats.get("height"),
            "tiles": tiles, "regions": regions}
