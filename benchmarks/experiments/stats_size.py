"""How big a frame's statistics are, and what writing them costs, at a given resolution (issue #14).

    .venv/bin/python benchmarks/experiments/stats_size.py SCENE WxH SPP [KEY=VALUE...]

Renders one frame of SCENE at WxH and SPP with the default preset through the tile runner (as a
worker would), then times the compositor's part: ``assemble_frame`` and ``write_frame`` (EXR,
preview, stats.json and the regions' columns, compositor/frame_stats.py), and prints the size of
each file it wrote, the number of tiles and regions, how long reading the stats back takes (the
JSON alone, and every region's row rebuilt from the columns), and how large the same rows would
be as the one-JSON-object-per-region document of before.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path


from compositor.assembly import assemble_frame, write_frame  # noqa: E402
from compositor.frame_stats import frame_rows  # noqa: E402
from services.render_spec import RenderSpec, split_tiles  # noqa: E402
from worker.engine.tile_runner import FrameRenderer  # noqa: E402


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
        document = json.loads(paths.stats.read_text())
        t_read = time.perf_counter() - t0
        t0 = time.perf_counter()
        rebuilt = frame_rows(paths.stats)
        t_rows = time.perf_counter() - t0
        sizes = {p.name: p.stat().st_size for p in Path(out).iterdir()}
    assert len(rebuilt) == len(rows)
    old_json = len(json.dumps({"summary": document["summary"], "rows": rows}, indent=1, default=float))
    print(f"{w}x{h} {spp} spp: {len(document['tiles'])} tiles, {document['regions']['count']} regions; "
          f"assemble {t_assemble:.2f} s, write {t_write:.2f} s; stats.json read back {t_read:.3f} s, "
          f"every region's row rebuilt {t_rows:.2f} s")
    for name, size in sorted(sizes.items()):
        print(f"  {name:28s} {size / 1e6:8.2f} MB")
    print(f"  the same rows as one JSON object per region (the format before): {old_json / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
