"""Assembling a frame from its tiles, and writing a frame's outputs.

:func:`assemble_frame` is pure (numpy in, numpy out) and shared by the farm's
compositor and the local ``pssfarm render``, so a farm frame and a one-process
frame are put together by the same code. :func:`write_frame` writes the
products of one frame into a job's folder::

    frame_NNNN.exr           R, G, B (+ variance, spp) with pssfarm header attributes
    frame_NNNN.preview.png   tonemapped 8-bit sRGB
    frame_NNNN.stats.json    the frame's summary and one object per tile
    frame_NNNN.regions.npz   the guiding regions' statistics, one column per field
                             (compositor/frame_stats.py)
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from compositor.frame_stats import regions_path, split_rows, write_regions
from services.imageio import software, write_exr, write_heatmap_png, write_preview_png
from services.tile_result import FRAME_DECISION_KEYS, TileResult, develop


class AssembledFrame(tuple):
    """``(rgb, spp, variance, stats_rows)``, as :func:`assemble_frame` always returned, and the
    frame's ``alpha`` (H, W) float32 (the film's alpha channel) and ``aovs`` (EXR channel name ->
    (H, W) float32, in the tiles' order; empty without AOVs) as attributes."""

    alpha: np.ndarray
    aovs: dict[str, np.ndarray]

    def __new__(cls, rgb, spp, variance, rows, alpha, aovs=None):
        frame = super().__new__(cls, (rgb, spp, variance, rows))
        frame.alpha = alpha
        frame.aovs = aovs or {}
        return frame


class AssemblyError(ValueError):
    """The tiles do not make up the frame (a gap, an overlap, a tile outside it or of the wrong shape)."""


def assemble_frame(width: int, height: int, tile_results: list[TileResult]) -> AssembledFrame:
    """Put tiles together into (rgb (H,W,3) float32, spp (H,W) uint32, variance (H,W) float32, stats_rows).

    Every pixel must come from exactly one tile. Its value is the sum of every tile's
    filter-weighted sums there (its own tile's and, within the film filter's radius, the
    neighbours' margins: ``TileResult.sums``), added in tile order and divided once by the sum
    of weights, as Mitsuba develops its film (worker/engine/film_filter.py). ``stats_rows`` has one row per
    (tile, guiding region), ordered by tile index then region: the tile's rectangle
    and timings and the region's own statistics;
    a tile without regions gives one row with ``region`` = None. Tile-level values carry a
    ``tile_`` prefix (``tile_total_s``, ``tile_compile_s``, ...).
    """
    margins = {result.margin for result in tile_results}
    if len(margins) > 1:
        raise AssemblyError(f"the tiles were filtered with different margins {sorted(margins)}")
    m = margins.pop() if margins else 0
    rgb_sum = np.zeros((height + 2 * m, width + 2 * m, 3))  # the frame and its margin, as in a tile
    alpha_sum = np.zeros((height + 2 * m, width + 2 * m))
    weight_sum = np.zeros((height + 2 * m, width + 2 * m))
    spp = np.zeros((height, width), np.uint32)
    variance = np.zeros((height, width), np.float32)
    covered = np.zeros((height, width), bool)
    rows: list[dict] = []
    # The AOVs (worker/engine/aov_pass.py): every tile has the same channels, or none has.
    aov_layouts = {tuple(result.aov_channels or ()) for result in tile_results}
    if len(aov_layouts) > 1:
        raise AssemblyError(f"the tiles carry different AOVs {sorted(aov_layouts)}")
    aov_channels = list(aov_layouts.pop()) if aov_layouts else []
    aov_sum = np.zeros((height + 2 * m, width + 2 * m, len(aov_channels))) if aov_channels else None
    aov_weight_sum = np.zeros((height + 2 * m, width + 2 * m)) if aov_channels else None
    for result in sorted(tile_results, key=lambda r: r.tile.index):
        t = result.tile
        if t.x0 < 0 or t.y0 < 0 or t.x0 + t.width > width or t.y0 + t.height > height:
            raise AssemblyError(f"tile {t.index} ({t.width}x{t.height} at {t.x0},{t.y0}) lies outside "
                                f"the {width}x{height} frame")
        tile_rgb_sum, tile_weight_sum = result.sums()
        tile_alpha_sum = result.alpha_sums()
        shapes = {"rgb": (result.rgb.shape, (t.height, t.width, 3)),
                  "spp": (result.spp.shape, (t.height, t.width)),
                  "variance": (result.variance.shape, (t.height, t.width)),
                  "rgb_sum": (tile_rgb_sum.shape, (t.height + 2 * m, t.width + 2 * m, 3)),
                  "weight_sum": (tile_weight_sum.shape, (t.height + 2 * m, t.width + 2 * m)),
                  "alpha_sum": (tile_alpha_sum.shape, (t.height + 2 * m, t.width + 2 * m))}
        if aov_channels:
            shapes["aov_sum"] = (result.aov_sum.shape, (t.height + 2 * m, t.width + 2 * m, len(aov_channels)))
            shapes["aov_weight_sum"] = (result.aov_weight_sum.shape, (t.height + 2 * m, t.width + 2 * m))
        for name, (got, want) in shapes.items():
            if tuple(got) != want:
                raise AssemblyError(f"tile {t.index}: {name} has shape {tuple(got)}, expected {want}")
        window = (slice(t.y0, t.y0 + t.height), slice(t.x0, t.x0 + t.width))
        if covered[window].any():
            raise AssemblyError(f"tile {t.index} overlaps another tile")
        covered[window] = True
        # (The tile's block starts m pixels before the tile: at (x0, y0) in the padded frame.)
        block = (slice(t.y0, t.y0 + t.height + 2 * m), slice(t.x0, t.x0 + t.width + 2 * m))
        rgb_sum[block] += tile_rgb_sum
        alpha_sum[block] += tile_alpha_sum
        weight_sum[block] += tile_weight_sum
        if aov_channels:
            aov_sum[block] += result.aov_sum
            aov_weight_sum[block] += result.aov_weight_sum
        spp[window] = result.spp
        variance[window] = result.variance

        base = {"tile": t.index, "tile_x0": t.x0, "tile_y0": t.y0, "tile_width": t.width, "tile_height": t.height}
        base.update({f"tile_{k}": v for k, v in sorted(result.timings.items())})
        if not result.regions:
            rows.append({**base, "region": None})
        for index, region in enumerate(result.regions):
            rows.append({**base, "region": index, **region})
    if not covered.all():
        missing = int((~covered).sum())
        raise AssemblyError(f"the tiles leave {missing} of {width * height} pixels of the frame uncovered")
    inside = (slice(m, m + height), slice(m, m + width))
    rgb = develop(rgb_sum[inside], weight_sum[inside]).astype(np.float32)
    alpha = develop(alpha_sum[inside], weight_sum[inside]).astype(np.float32)
    aovs = {}
    if aov_channels:
        developed = develop(aov_sum[inside], aov_weight_sum[inside]).astype(np.float32)
        aovs = {name: developed[..., k] for k, name in enumerate(aov_channels)}
    return AssembledFrame(rgb, spp, variance, rows, alpha, aovs)


@dataclass(frozen=True)
class FramePaths:
    exr: Path
    preview: Path
    stats: Path
    regions: Path  # the regions' statistics as columns (compositor/frame_stats.py)
    denoised_preview: Path  # written only for a job that asks for denoising
    spp_map: Path  # a heat map of each pixel's samples, written only for adaptive sampling


def frame_paths(out_dir: str | Path, frame: int) -> FramePaths:
    """The files of one frame in a job's (or a local render's) output folder."""
    out_dir = Path(out_dir)
    stem = f"frame_{frame:04d}"
    stats = out_dir / f"{stem}.stats.json"
    return FramePaths(out_dir / f"{stem}.exr", out_dir / f"{stem}.preview.png", stats, regions_path(stats),
                      out_dir / f"{stem}.denoised.png", out_dir / f"{stem}.spp.png")


def summarize(rows: list[dict]) -> dict:
    """Frame-level numbers from the stats rows: tile time, the mean zero-radiance ratio of the
    regions on the first and the last iteration (how often a path found no light, before and
    after guiding has learnt), and what drew each region's render iteration."""
    tiles = {r["tile"]: r for r in rows}
    summary: dict = {"tiles": len(tiles), "regions": sum(1 for r in rows if r.get("region") is not None),
                     "tile_total_s": sum(float(r.get("tile_total_s", 0.0)) for r in tiles.values())}
    # Regions whose ratio was measured on both iterations (None: not measured, e.g. Mitsuba's `path`).
    ratios = [r["zero_radiance_ratio_per_iteration"] for r in rows
              if r.get("zero_radiance_ratio_per_iteration")]
    ratios = [r for r in ratios if r[0] is not None and r[-1] is not None]
    if ratios:
        summary["zero_radiance_ratio_first_iteration"] = float(np.mean([r[0] for r in ratios]))
        summary["zero_radiance_ratio_last_iteration"] = float(np.mean([r[-1] for r in ratios]))
    # Relative variance per sample of the first (uniform) and the render iteration, mean over
    # regions weighted by pixels: their ratio is what guiding bought per sample.
    pairs = [(r["iterations"][0].get("relvar_per_sample"), r["iterations"][-1].get("relvar_per_sample"),
              r.get("width", 1) * r.get("height", 1)) for r in rows if r.get("iterations")]
    pairs = [p for p in pairs if p[0] is not None and p[1] is not None]
    if pairs:
        pixels = sum(p[2] for p in pairs)
        summary["relvar_per_sample_first_iteration"] = sum(p[0] * p[2] for p in pairs) / pixels
        summary["relvar_per_sample_last_iteration"] = sum(p[1] * p[2] for p in pairs) / pixels
    # What drew the render iteration, in how many regions: guided, uniform or Mitsuba's path
    # (adaptive guiding chooses per region; see worker/engine/adaptive.py).
    samplers = [r["iterations"][-1].get("sampler") for r in rows if r.get("iterations")]
    if samplers:
        summary["render_iteration_samplers"] = {name: samplers.count(name) for name in sorted(set(samplers))}
    # Tiles that saw only the background, rendered at background_spp (worker/engine/scene_features.py).
    summary["background_tiles"] = sum(1 for r in tiles.values() if r.get("tile_background_only"))
    # Tiles whose kernel Dr.Jit could not record (traced anew per wavefront: slower, same bits).
    summary["unrecorded_tiles"] = sum(1 for r in tiles.values() if r.get("tile_kernel_unrecorded"))
    # The relay preset's decision for the frame (worker/engine/frame_guide.py): every tile carries it.
    for key in FRAME_DECISION_KEYS:
        if rows and f"tile_{key}" in rows[0]:
            summary[key] = rows[0][f"tile_{key}"]
    return summary


def write_frame(out_dir: str | Path, frame: int, rgb: np.ndarray, spp: np.ndarray, variance: np.ndarray,
                rows: list[dict], attributes: dict | None = None, half: bool | None = None,
                compression: str = "zip", alpha: np.ndarray | None = None,
                aovs: dict[str, np.ndarray] | None = None, denoise: bool = False,
                adaptive: bool = False) -> FramePaths:
    """Write a frame's EXR, preview and stats into ``out_dir``; returns their paths. The EXR's
    header gets ``attributes`` and the render's provenance: the software (``pssfarm_software``)
    and, where its tiles said, the film's reconstruction filter (``pssfarm_film_filter``). Its
    channels are the film's ``pixel_format`` (with ``alpha``), its type the film's
    ``component_format`` unless ``half`` says (True: half floats, False: float32), as the tiles
    reported them (services.film_format; rgb in float32 where they did not). ``aovs`` (channel name
    -> (H, W)) become layers of the EXR; with ``denoise`` the beauty denoised with the albedo and
    normal AOVs (compositor/denoise.py) is the ``denoised`` layer and has a preview of its own, and
    the stats' summary says how long it took (``denoise_s``). The summary has the spp each pixel
    got (min, mean, max); with ``adaptive`` (noise_threshold) a heat map of it is written too."""
    paths = frame_paths(out_dir, frame)
    summary = summarize(rows)
    attributes = {"pssfarm_software": software(), **(attributes or {})}
    if "film_filter" in summary:
        attributes["pssfarm_film_filter"] = summary["film_filter"]
    if half is None:
        half = summary.get("film_component_format") == "float16"
    layers = dict(aovs or {})
    denoised = None
    if denoise:
        from compositor.denoise import denoise as run_denoiser
        denoised, summary["denoise_s"] = run_denoiser(rgb, layers)
        layers.update({f"denoised.{c}": denoised[..., k] for k, c in enumerate("RGB")})
    write_exr(paths.exr, rgb, variance, spp, attributes=attributes, half=half, compression=compression,
              alpha=alpha, pixel_format=summary.get("film_pixel_format", "rgb"), layers=layers)
    write_preview_png(paths.preview, rgb)
    summary.update(spp_min=int(spp.min()), spp_mean=float(spp.mean()), spp_max=int(spp.max()))
    if adaptive:
        write_heatmap_png(paths.spp_map, spp)
    if denoised is not None:
        write_preview_png(paths.denoised_preview, denoised)
    # The regions' columns first: a reader that finds the stats finds their regions.
    tiles, region_rows = split_rows(rows)
    columns = write_regions(paths.regions, region_rows)
    document = {"frame": frame, "width": int(rgb.shape[1]), "height": int(rgb.shape[0]),
                "attributes": attributes or {}, "summary": summary, "tiles": tiles,
                "regions": {"file": paths.regions.name, "count": len(region_rows), "columns": columns}}
    tmp = paths.stats.with_suffix(".tmp")
    tmp.write_text(json.dumps(document, indent=1, default=_json_default))
    tmp.replace(paths.stats)
    return paths


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")
