"""What a learning part costs in one process, per iteration, for two part heights (issue #30).

    .venv/bin/python benchmarks/experiments/part_cost.py [ROWS,ROWS ...]   # default 12,32

door-gap frame 5 at 320x180, a 64-spp frame's learning pass (iterations of 1, 2, 4, 9 spp), one
Dr.Jit thread: per iteration the mean time of ``LearningPass.trace_part``, of a part's bytes
(``guide_bytes`` + ``pixel_bytes``, zlib'd) and of reading them back, and the merge. Each height
runs three times, alternating; a part's fixed cost is what the small parts of the 1-spp iteration
take beyond their samples' share of the larger ones. Then the pass's finish: the learning image
(``finish_learning``), the frame's blob (``LearntFrame.to_bytes``) and another worker's load of it
(``FrameRenderer.load_frame_guide``): what the other learners no longer wait for.
"""

from __future__ import annotations

import sys
import time
import zlib
from pathlib import Path

import worker.engine.learning_pass as learning_pass
from bench.frames import base_spec, open_renderer, standard_method
from worker.engine.frame_guide import finish_learning

SCENE = Path(__file__).resolve().parents[2] / "scenes" / "door-gap" / "scene.xml"


def main() -> None:
    heights = [int(v) for v in (sys.argv[1] if len(sys.argv) > 1 else "12,32").split(",")]
    spec = standard_method("relay", base_spec((320, 180), None)).spec
    renderer = open_renderer(SCENE, spec, {"frame": "5"}, "llvm_ad_rgb", 1)
    for rows in heights * 3:
        learning_pass.PART_ROWS = rows  # (the experiment's own setting: the farm's parts are fixed)
        learning = learning_pass.LearningPass(renderer, ("part-cost", rows), 64)
        while not learning.done:
            count, traced, wrote, read, parts = len(learning.parts()), 0.0, 0.0, 0.0, []
            for index in range(count):
                t = time.perf_counter()
                part = learning.trace_part(index)
                traced += time.perf_counter() - t
                t = time.perf_counter()
                guide, pixels = zlib.compress(part.guide_bytes(), 1), zlib.compress(part.pixel_bytes(), 1)
                wrote += time.perf_counter() - t
                t = time.perf_counter()
                parts.append(learning_pass.LearningPart.from_bytes(learning, zlib.decompress(guide),
                                                                   zlib.decompress(pixels)))
                read += time.perf_counter() - t
            t = time.perf_counter()
            learning.merge(parts)
            merged = time.perf_counter() - t
            print(f"rows {rows} iteration {learning.iteration} ({count} parts): trace {traced * 1e3 / count:.1f} ms "
                  f"a part (sum {traced:.3f} s), bytes {wrote * 1e3 / count:.1f} ms, read back "
                  f"{read * 1e3 / count:.1f} ms, merge {merged * 1e3:.0f} ms", flush=True)
        t0 = time.perf_counter()
        learnt = finish_learning(learning)
        t1 = time.perf_counter()
        blob = learnt.to_bytes()
        t2 = time.perf_counter()
        renderer.load_frame_guide(blob)
        t3 = time.perf_counter()
        print(f"rows {rows} finish {(t1 - t0) * 1e3:.0f} ms, blob {(t2 - t1) * 1e3:.0f} ms ({len(blob) // 1024} kB), "
              f"load {(t3 - t2) * 1e3:.0f} ms", flush=True)


if __name__ == "__main__":
    main()
