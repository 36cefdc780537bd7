"""The kernel alone: ``mi.render`` of a scene's own film with Mitsuba's ``path`` and ``pss_guided``
(unguided: ``sample()``), with NEE's shadow ray cast for every emitter sample (as ``path`` does)
and only where the BSDF can use it (the default; pss_guided.shadow_test).

    .venv/bin/python benchmarks/experiments/kernel_timings.py ../shared/scenes/veach-ajar/scene.xml 4 [REPEATS]

Each integrator renders a warm frame, then REPEATS (5) timed frames at SPP, interleaved with
the others so that a slow spell of the machine touches all of them; prints each time and the
median. The same max_depth for all: the scene's integrator's, else 8.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path



def main() -> None:
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    from worker.engine.mitsuba_env import init_mitsuba

    mi = init_mitsuba("llvm_ad_rgb", 0)
    import drjit as dr

    import worker.engine.integrators.pss_guided  # noqa: F401 - registers pss_guided
    from worker.engine.tile_runner import _scene_max_depth

    scene_path, spp = sys.argv[1], int(sys.argv[2])
    repeats = int(sys.argv[3]) if len(sys.argv) > 3 else 5
    scene = mi.load_file(scene_path)
    max_depth = _scene_max_depth(scene) or 8
    integrators = {
        "path": mi.load_dict({"type": "path", "max_depth": max_depth}),
        "pss_guided, every shadow ray": mi.load_dict({"type": "pss_guided", "max_depth": max_depth,
                                                      "every_shadow_ray": True}),
        "pss_guided": mi.load_dict({"type": "pss_guided", "max_depth": max_depth}),
    }

    def render(integrator, seed):
        image = mi.render(scene, integrator=integrator, spp=spp, seed=seed)
        dr.eval(image)
        dr.sync_thread()

    times = {name: [] for name in integrators}
    for name, integrator in integrators.items():
        render(integrator, 0)  # compiles
    for repeat in range(repeats):
        for name, integrator in integrators.items():
            start = time.perf_counter()
            render(integrator, 1 + repeat)
            times[name].append(time.perf_counter() - start)
    base = statistics.median(times["path"])
    print(f"{Path(scene_path).parent.name}: film {scene.sensors()[0].film().size()}, {spp} spp, max_depth {max_depth}")
    for name, values in times.items():
        median = statistics.median(values)
        print(f"  {name:30s} {' '.join(f'{v:6.2f}' for v in values)}  median {median:6.2f} s  {median / base:5.2f}x path")


if __name__ == "__main__":
    main()
