"""How big a frame's statistics are, and what writing them costs, at a given resolution (issue #14).

    .venv/bin/python benchmarks/stats_size.py SCENE WxH SPP [KEY=VALUE...]

Renders one frame of SCENE at WxH and SPP with the default preset through the tile runner (as a
worker would), then times the compositor's part: ``assemble_frame`` and ``write_frame`` (EXR,
preview, stats.json), and prints the size of each file it wrote, the number of statistics rows
and the share of stats.json that repeats tile-level fields in every region's row.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.compositor import assemble_frame, write_frame  # noqa: E402
from services.render_spec import RenderSpec, split_tiles  # noqa: E402
from worker.tile_runner import FrameRenderer  # noqa: E402


def main() -> None:
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    scene, (w, h), spp = sys.argv[1], (int(v) for v in sys.argv[2].split("x")), int(sys.argv[3])
    params = dict(kv.split("=", 1) for kv in sys.argv[4:])
    spec = RenderSpec(spp=spp, resolution=(w, h))
    renderer = FrameRenderer(scene, spec, params)
    t0 = time.perf_counter()
    results = [renderer.render_tile(tile, ("stats", 0)) for tile in split_tiles(w, h, spec.tile_size)]
    print(f"rendered {len(results)} tiles in {time.perf_counter() - t0:.1f} s", flush=True)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        assembled = assemble_frame(w, h, results)
        t_assemble = time.perf_counter() - t0
        rgb, spp_img, variance, rows = assembled
        t0 = time.perf_counter()
        paths = write_frame(out, 1, rgb, spp_img, variance, rows, {}, alpha=assembled.alpha)
        t_write = time.perf_counter() - t0
        t0 = time.perf_counter()
        json.loads(paths.stats.read_text())
        t_read = time.perf_counter() - t0
        sizes = {p.name: p.stat().st_size for p in Path(out).iterdir()}
    tile_fields = sum(len(json.dumps({k: v for k, v in row.items() if k.startswith("tile")})) for row in rows)
    total = sum(len(json.dumps(row)) for row in rows)
    print(f"{w}x{h} {spp} spp: {len(rows)} rows; assemble {t_assemble:.2f} s, write {t_write:.2f} s, "
          f"stats.json read back {t_read:.2f} s")
    for name, size in sorted(sizes.items()):
        print(f"  {name:28s} {size / 1e6:8.2f} MB")
    print(f"  tile-level fields repeated in the rows: {tile_fields / total:.0%} of the rows' JSON")


if __name__ == "__main__":
    main()
