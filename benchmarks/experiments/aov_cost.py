"""What the AOV pass costs a frame (issue #12)

    .venv/bin/python benchmarks/experiments/aov_cost.py ../shared/scenes/veach-ajar/scene.xml 160x90 64

Three renderers of SCENE at RES and SPP with the default preset: without AOVs, with albedo and
normal, and with ``denoise`` (which renders the same two); each is warmed on one tile, then two
seeded frames of each are timed, interleaved. Prints the frames' seconds, the summed ``aov_s`` of
their tiles, and each one's time over the plain frames'.
"""

import sys
import time


from services.render_spec import RenderSpec, split_tiles  # noqa: E402
from worker.engine.tile_runner import FrameRenderer  # noqa: E402


def main() -> None:
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    scene, res, spp = sys.argv[1], tuple(int(v) for v in sys.argv[2].split("x")), int(sys.argv[3])
    specs = {"plain": RenderSpec(spp=spp, resolution=res),
             "aovs": RenderSpec(spp=spp, resolution=res, aovs=["albedo", "normal"]),
             "denoise": RenderSpec(spp=spp, resolution=res, denoise=True)}
    renderers = {name: FrameRenderer(scene, spec) for name, spec in specs.items()}
    for renderer in renderers.values():  # compiles
        renderer.render_tile(split_tiles(renderer.width, renderer.height, 64)[0], ("warm", 0))
    seconds = {name: [] for name in specs}
    aov_seconds = {name: [] for name in specs}
    for repeat in range(2):
        for name, renderer in renderers.items():
            renderer._frame_guides.clear()  # (each frame learns its own guide, inside its time)
            start = time.perf_counter()
            results = [renderer.render_tile(t, ("cost", repeat)) for t in split_tiles(renderer.width, renderer.height, 64)]
            seconds[name].append(time.perf_counter() - start)
            aov_seconds[name].append(sum(r.timings["aov_s"] for r in results))
    for name in specs:
        print(f"{name:8s} frames {', '.join(f'{t:.2f}' for t in seconds[name])} s, aov_s "
              f"{', '.join(f'{t:.2f}' for t in aov_seconds[name])} s, {sum(seconds[name]) / sum(seconds['plain']):.3f}x plain")


if __name__ == "__main__":
    main()
