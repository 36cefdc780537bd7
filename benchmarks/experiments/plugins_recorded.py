"""Does each kind of Mitsuba plugin render with a recorded kernel (``dr.freeze``)? One small
scene per sensor, emitter, BSDF, shape and medium kind, one 16x16 tile of the default preset
each; prints whether the tile's kernel was recorded (a tile that falls back traces every
wavefront anew). Found this way: the thin-lens camera and textured area lights fell back
(worker/engine/camera_rays.py, worker/engine/lazy_emitters.py).

    .venv/bin/python -m benchmarks.experiments.plugins_recorded
"""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path

import numpy as np

from services.render_spec import GuidingSpec, RenderSpec, Tile
from worker.engine.tile_runner import FrameRenderer

LOOK = '<transform name="to_world"><lookat origin="1, 2, 5" target="0, 0, 0" up="0, 1, 0"/></transform>'
FILM = '<film type="hdrfilm"><integer name="width" value="32"/><integer name="height" value="32"/></film>'
PERSPECTIVE = f'<sensor type="perspective">{LOOK}{FILM}</sensor>'
GROUND = ('<shape type="rectangle"><transform name="to_world"><scale value="4"/><translate z="-1"/></transform>'
          '<bsdf type="diffuse"><texture type="checkerboard" name="reflectance"/></bsdf></shape>')
POINT = '<emitter type="point"><point name="position" x="2" y="3" z="2"/><rgb name="intensity" value="20"/></emitter>'
SPHERE = '<shape type="sphere"><float name="radius" value="0.8"/>{}</shape>'
CASES = {
    "sensor thinlens": f'<sensor type="thinlens"><float name="aperture_radius" value="0.1"/>'
                       f'<float name="focus_distance" value="5"/>{LOOK}{FILM}</sensor>' + SPHERE.format("") + POINT,
    "sensor orthographic": f'<sensor type="orthographic">{LOOK}{FILM}</sensor>' + SPHERE.format("") + POINT,
    "emitter constant": SPHERE.format("") + '<emitter type="constant"/>',
    "emitter spot": SPHERE.format("") + '<emitter type="spot"><transform name="to_world"><lookat origin="2, 3, 2" '
                                        'target="0, 0, 0"/></transform><rgb name="intensity" value="20"/></emitter>',
    "emitter directional": SPHERE.format("") + '<emitter type="directional"><vector name="direction" x="-1" y="-1" '
                                               'z="-1"/></emitter>',
    "emitter sunsky": SPHERE.format("") + '<emitter type="sunsky"/>',
    "emitter envmap": SPHERE.format("") + '<emitter type="envmap"><string name="filename" value="env.exr"/></emitter>',
    "emitter area": SPHERE.format("") + '<shape type="rectangle"><transform name="to_world"><translate z="3"/>'
                                        '</transform><emitter type="area"/></shape>',
    "emitter textured area": SPHERE.format("") + '<shape type="cube"><transform name="to_world"><translate z="3"/>'
                             '</transform><emitter type="area"><texture type="bitmap" name="radiance">'
                             '<string name="filename" value="tex.exr"/></texture></emitter></shape>',
    "shapes cube cylinder disk": '<shape type="cube"/><shape type="cylinder"/><shape type="disk"/>' + POINT,
    "shapes instances": '<shape type="shapegroup" id="g"><shape type="sphere"/></shape><shape type="instance">'
                        '<ref id="g"/></shape>' + POINT,
    "medium homogeneous": '<shape type="sphere"><bsdf type="null"/><medium type="homogeneous" name="interior"/>'
                          '</shape><emitter type="constant"/>',
    "bsdf bitmap texture": SPHERE.format('<bsdf type="diffuse"><texture type="bitmap" name="reflectance">'
                                         '<string name="filename" value="tex.exr"/></texture></bsdf>') + POINT,
}
for bsdf in ("diffuse", "conductor", "roughconductor", "dielectric", "roughdielectric", "thindielectric", "plastic",
             "roughplastic", "principled", "pplastic"):
    CASES[f"bsdf {bsdf}"] = SPHERE.format(f'<bsdf type="{bsdf}"/>') + POINT
CASES["bsdf blend"] = SPHERE.format('<bsdf type="blendbsdf"><float name="weight" value="0.3"/><bsdf type="diffuse"/>'
                                  '<bsdf type="conductor"/></bsdf>') + POINT
CASES["bsdf mask"] = SPHERE.format('<bsdf type="mask"><float name="opacity" value="0.5"/><bsdf type="diffuse"/></bsdf>') + POINT


def main() -> None:
    folder = Path(tempfile.mkdtemp())
    logging.disable(logging.WARNING)
    mi = None
    print(f"{'case':28s} recorded", flush=True)
    for name, body in CASES.items():
        sensor = "" if name.startswith("sensor") else PERSPECTIVE
        path = folder / f"{name.replace(' ', '_')}.xml"
        path.write_text(f'<scene version="3.0.0">{sensor}{body}{GROUND}</scene>')
        if mi is None:  # (the first renderer sets the variant: the textures can be written)
            mi = FrameRenderer(path, RenderSpec(spp=1)).mi
            rng = np.random.default_rng(0)
            mi.Bitmap(rng.random((16, 32, 3)).astype(np.float32)).write(str(folder / "env.exr"))
            mi.Bitmap(rng.random((16, 16, 3)).astype(np.float32)).write(str(folder / "tex.exr"))
        renderer = FrameRenderer(path, RenderSpec(spp=8, tile_size=16, guiding=GuidingSpec()))
        tile = renderer.render_tile(Tile(0, 0, 0, 16, 16), ("plugins", 0))
        print(f"{name:28s} {'NO' if tile.timings['kernel_unrecorded'] else 'yes'}", flush=True)


if __name__ == "__main__":
    main()
