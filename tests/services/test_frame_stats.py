"""compositor.frame_stats: a frame's stats as a small JSON document plus region columns, read back
exactly as the compositor's rows, from frames the tile runner really rendered."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from compositor.assembly import assemble_frame, write_frame
from compositor.frame_stats import frame_rows, read_columns, read_region_rows, read_stats, split_rows, write_regions
from services.render_spec import GuidingSpec, RenderSpec, split_tiles

DOOR_GAP = Path(__file__).resolve().parents[2] / "scenes" / "door-gap" / "scene.xml"


def _same(a, b) -> bool:
    """Equal, with NaN equal to None (the columns keep no difference between them)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and math.isnan(a):
        return b is None or (isinstance(b, float) and math.isnan(b))
    return a == b and type(a) is type(b) or (isinstance(a, (int, float)) and not isinstance(a, bool)
                                              and isinstance(b, (int, float)) and not isinstance(b, bool) and a == b)


@pytest.fixture(scope="module", params=["relay", "farm"])
def rendered(request):
    from worker.engine.tile_runner import FrameRenderer

    spec = RenderSpec(spp=16, resolution=(64, 36), tile_size=32, guiding=GuidingSpec(preset=request.param))
    renderer = FrameRenderer(DOOR_GAP, spec, {"frame": "5"})
    results = [renderer.render_tile(tile, ("frame-stats", 0)) for tile in split_tiles(64, 36, 32)]
    return assemble_frame(64, 36, results)


def test_the_rows_come_back_exactly_from_the_json_and_the_columns(rendered, tmp_path):
    rgb, spp, variance, rows = rendered
    paths = write_frame(tmp_path, 1, rgb, spp, variance, rows, {}, alpha=rendered.alpha)
    assert paths.regions.name == "frame_0001.regions.npz" and paths.regions.is_file()
    document = read_stats(paths.stats)
    assert "rows" not in document and [t["tile"] for t in document["tiles"]] == [0, 1, 2, 3]
    # Each tile's own numbers once, without the prefix; its regions counted.
    assert document["tiles"][1]["x0"] == 32 and document["tiles"][1]["width"] == 32
    assert document["tiles"][0]["regions"] == 4 and "total_s" in document["tiles"][0]
    assert document["regions"] == {"file": "frame_0001.regions.npz", "count": len(rows),
                                   "columns": document["regions"]["columns"]}
    back = frame_rows(paths.stats)
    assert len(back) == len(rows)
    for original, read in zip(rows, back):
        assert _same(read, original), (original, read)


def test_columns_hold_one_value_per_region_typed(rendered, tmp_path):
    *_, rows = rendered
    _, regions = split_rows(rows)
    names = write_regions(tmp_path / "r.npz", regions)
    columns, kinds = read_columns(tmp_path / "r.npz")
    assert set(columns) == set(names) and all(len(c) == len(regions) for c in columns.values())
    assert kinds["x0"] == "int" and columns["x0"].dtype == np.float64
    assert kinds["iterations[0].sampler"] == "str" and kinds["iterations#"] == "int"
    assert list(columns["tile"]) == [r["tile"] for r in regions]
    assert "zero_radiance_ratio_per_iteration" not in json.dumps(names)  # derived, not stored


def test_nested_fields_none_flags_and_lists_round_trip(tmp_path):
    regions = [
        {"tile": 0, "region": 0, "tree": {"depth": 3, "leaves": 9}, "adaptive": {"guided": True, "error": 0.5},
         "iterations": [{"spp": 4, "sampler": "uniform", "zero_radiance_ratio": 0.5}], "max_guided_weight": None},
        {"tile": 0, "region": 1, "tree": None, "adaptive": {"guided": False, "error": 0.25},
         "iterations": [{"spp": 4, "sampler": "uniform", "zero_radiance_ratio": None},
                        {"spp": 8, "sampler": "guided", "zero_radiance_ratio": 0.125}], "max_guided_weight": 2.5},
        {"tile": 1, "region": 0, "tree": None, "adaptive": None, "iterations": [], "max_guided_weight": None},
    ]
    write_regions(tmp_path / "r.npz", regions)
    back = read_region_rows(tmp_path / "r.npz")
    expected = [dict(r, zero_radiance_ratio_per_iteration=[it["zero_radiance_ratio"] for it in r["iterations"]])
                for r in regions]
    assert back == expected


def test_the_1080p_frames_stats_are_small(tmp_path):
    """About 8000 regions of four iterations each: the JSON stays per tile, the columns compress."""
    tiles = split_tiles(1920, 1080, 64)
    rows = []
    rng = np.random.default_rng(1)
    for t in tiles:
        base = {"tile": t.index, "tile_x0": t.x0, "tile_y0": t.y0, "tile_width": t.width, "tile_height": t.height,
                "tile_total_s": float(rng.random()), "tile_film_filter": "box", "tile_samples": 4096 * 16}
        for r in range((t.width // 16) * (t.height // 16)):
            rows.append({**base, "region": r, "x0": t.x0, "y0": t.y0, "width": 16, "height": 16,
                         "iterations": [{"spp": 4, "samples": 1024, "sampler": "guided",
                                         "zero_radiance_ratio": float(rng.random()),
                                         "relvar_per_sample": float(rng.random())} for _ in range(4)],
                         "nonfinite": 0, "tree": {"depth": int(rng.integers(20)), "leaves": 40}})
    rgb = np.zeros((1080, 1920, 3), np.float32)
    paths = write_frame(tmp_path, 1, rgb, np.ones((1080, 1920), np.uint32), rgb[..., 0], rows, {})
    assert len(read_stats(paths.stats)["tiles"]) == len(tiles) == 510
    assert paths.stats.stat().st_size < 400_000 and paths.regions.stat().st_size < 2_000_000
    assert len(frame_rows(paths.stats)) == len(rows) > 8000
