"""What a scene whose kernel cannot be recorded costs: the unfrozen trace (every wavefront traced
anew in Python, its kernel found in Dr.Jit's cache) against the recorded one (``dr.freeze``
replays), per sample, for Mitsuba's ``path`` and the default preset, on the same frames.

Each method's renderer (one at a time: one copy of the scene in the process) renders, per repeat,
an untimed recorded frame, a timed recorded one and a timed unfrozen one; the medians over the
repeats are the times. The
issue's target (#29): the fallback within 1.3x of the recorded kernel's time per sample.

    .venv/bin/python -m benchmarks.experiments.fallback_cost [--res 160x120] [--spp 64] [--scenes a,b]
"""

from __future__ import annotations

import argparse
import gc
import json
import statistics
from pathlib import Path

from services.render_spec import GuidingSpec, RenderSpec
from benchmarks.experiments.every_scene_recorded import frame
from worker.engine.tile_runner import FrameRenderer

SHARED = Path(__file__).resolve().parents[3] / "shared" / "scenes"


def many_shapes_scene(count: int, folder: Path) -> Path:
    """A generated room of ``count`` small shapes (spheres, cubes, rectangles) with 64 BSDFs among
    them (diffuse, rough plastic and conductors, a quarter textured), under one area light: the
    shape and BSDF counts of an exported interior, where tracing a kernel's virtual calls over
    every shape and BSDF is what an unfrozen trace repeats for every wavefront."""
    import numpy as np

    rng = np.random.default_rng(775)
    bsdfs = []
    for i in range(64):
        colour = ", ".join(f"{c:.2f}" for c in rng.uniform(0.1, 0.9, 3))
        kind = ("diffuse", "roughplastic", "roughconductor")[i % 3]
        slot = {"diffuse": "reflectance", "roughplastic": "diffuse_reflectance",
                "roughconductor": "specular_reflectance"}[kind]
        value = (f'<texture type="checkerboard" name="{slot}"><rgb name="color0" value="{colour}"/></texture>'
                 if i % 4 == 0 else f'<rgb name="{slot}" value="{colour}"/>')
        bsdfs.append(f'<bsdf type="{kind}" id="b{i}">{value}</bsdf>')
    shapes = []
    for i in range(count):
        x, y, z = rng.uniform(-3, 3), rng.uniform(0, 3), rng.uniform(-3, 3)
        kind = ("sphere", "cube", "rectangle")[i % 3]
        shapes.append(f'<shape type="{kind}"><transform name="to_world"><scale value="{rng.uniform(0.05, 0.2):.3f}"/>'
                      f'<rotate y="1" angle="{rng.uniform(0, 360):.1f}"/><translate x="{x:.3f}" y="{y:.3f}" z="{z:.3f}"/>'
                      f'</transform><ref id="b{i % 64}"/></shape>')
    path = folder / "scene.xml"
    path.write_text(f"""<scene version="3.0.0">
        <sensor type="perspective"><float name="fov" value="60"/>
            <transform name="to_world"><lookat origin="0, 1.6, 6" target="0, 1.2, 0" up="0, 1, 0"/></transform>
            <film type="hdrfilm"><integer name="width" value="160"/><integer name="height" value="120"/></film></sensor>
        {''.join(bsdfs)}{''.join(shapes)}
        <shape type="cube"><transform name="to_world"><scale value="4"/><translate y="3"/></transform>
            <bsdf type="twosided"><bsdf type="diffuse"/></bsdf></shape>
        <shape type="rectangle"><transform name="to_world"><scale value="0.8"/><rotate x="1" angle="90"/>
            <translate y="6.9"/></transform><emitter type="area"><rgb name="radiance" value="30"/></emitter></shape>
    </scene>""")
    return path


def _set_frozen(renderer: FrameRenderer, freeze: bool, bodies: dict | None = None) -> dict:
    """Switch every tracer of ``renderer`` to its recorded body (``bodies``: what an earlier call
    returned) or to the unfrozen trace; returns the bodies it replaced."""
    from worker.engine.wavefront import _FrozenPerMode, _trace_body

    renderer._freeze = freeze  # (a tracer made during the frame, e.g. Mitsuba's path for a region)
    tracers = [t for t in (renderer.tracer, renderer._path_tracer) if t is not None]
    replaced = {id(t): t._body for t in tracers}
    for tracer in tracers:
        if not freeze:
            tracer._body = _trace_body
        elif id(tracer) in (bodies or {}):
            tracer._body = bodies[id(tracer)]
        elif tracer._body is _trace_body:  # made unfrozen during an unfrozen frame
            tracer._body = _FrozenPerMode()
    return replaced


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--res", default="160x120")
    parser.add_argument("--spp", type=int, default=64)
    parser.add_argument("--tile-size", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--scenes", default="cornell-box,veach-ajar,sponza",
                        help="shared scenes' folder names, or generated-N: a generated room of N shapes")
    parser.add_argument("--out", default=None, help="write the rows as JSON here")
    args = parser.parse_args()
    width, height = (int(v) for v in args.res.split("x"))
    rows = []
    print(f"{'scene':14s} {'method':8s} {'recorded':>10s} {'unfrozen':>10s} {'ratio':>6s} {'more a frame':>13s}",
          flush=True)
    import tempfile

    for name in args.scenes.split(","):
        scene = (many_shapes_scene(int(name.split("-")[1]), Path(tempfile.mkdtemp()))
                 if name.startswith("generated-") else SHARED / name / "scene.xml")
        for method, integrator, guiding in (("path", "path", GuidingSpec(enabled=False)),
                                            ("default", "pss_guided", GuidingSpec())):
            # One renderer (one copy of the scene in the process) whose tracers switch between the
            # recorded and the unfrozen body frame by frame: an unfrozen trace dispatches its
            # virtual calls over every loaded scene's objects, so a second copy alive would double
            # its cost (as a farm worker's cache of renderers does).
            spec = RenderSpec(spp=args.spp, resolution=(width, height), tile_size=args.tile_size,
                              integrator=integrator, guiding=guiding)
            renderer = FrameRenderer(scene, spec)
            seconds = {True: [], False: []}
            # Per repeat: a recorded frame that is not timed (after an unfrozen frame the recording
            # is made anew: the unfrozen trace changes the sampler's state that it was keyed on),
            # a timed recorded frame, a timed unfrozen one.
            for repeat in range(args.repeats):
                for freeze, timed in ((True, False), (True, True), (False, True)):
                    frozen_bodies = _set_frozen(renderer, freeze)
                    spent, samples, recorded = frame(renderer, repeat)  # (every_scene_recorded's: the whole frame, learning and tiles)
                    _set_frozen(renderer, True, frozen_bodies)
                    assert recorded or not freeze, (name, method, "a recording failed")
                    if timed:
                        seconds[freeze].append(spent / samples)
            frozen, unfrozen = (statistics.median(seconds[f]) for f in (True, False))
            rows.append({"scene": name, "method": method, "recorded_s_per_sample": frozen,
                         "unfrozen_s_per_sample": unfrozen, "ratio": unfrozen / frozen,
                         "unfrozen_runs": seconds[False], "recorded_runs": seconds[True]})
            # (a frame of few samples, e.g. --res 8x8 --spp 4 --tile-size 8, makes "more a frame" the
            # cost of tracing its wavefronts anew: one for `path`)
            more_ms = (unfrozen - frozen) * samples * 1e3
            print(f"{name:14s} {method:8s} {frozen * 1e6:10.3f} {unfrozen * 1e6:10.3f} {unfrozen / frozen:6.2f} "
                  f"{more_ms:10.1f} ms  (microseconds per sample, then the unfrozen frame's extra time)", flush=True)
            del renderer
            gc.collect()
    if args.out:
        Path(args.out).write_text(json.dumps({"args": vars(args), "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
