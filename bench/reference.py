"""High-spp references with Mitsuba's native ``path``, cached on disk.

A reference is rendered through the same tile runner as the methods (integrator
``path``, same ``max_depth`` and ``rr_depth``, same rays and box filter), so the
only difference between a method and its reference is noise and the estimator.

Cache: ``<data_dir>/references/<key>.exr``, ``data_dir`` = ``$PSSFARM_DATA_DIR``
(default ``data``). The key is the SHA-256 of the scene file and the files it
names (meshes, textures), the scene parameters, the resolution, spp, max_depth
and rr_depth. The EXR holds R, G, B, ``variance`` and ``spp`` plus the render time;
it is always read back with ``read_exr`` so a fresh render and a cache hit hand
out the same pixels.
"""

from __future__ import annotations

import hashlib
import json
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.frames import base_spec, open_renderer, render_frame, standard_method
from services.imageio import read_exr, write_exr

REFERENCE_SEED = ("bench-reference", 0)  # no method's rung uses this job key
CACHE_VERSION = 2                        # bump when the way references are rendered changes (2: the film's filter)


@dataclass
class Reference:
    rgb: np.ndarray         # (H, W, 3) float32
    variance: np.ndarray    # (H, W) variance of each pixel's mean luminance
    path: Path
    key: str
    spp: int
    resolution: tuple[int, int]
    max_depth: int
    render_s: float         # how long the render took (when it was rendered, also for a cache hit)
    cached: bool            # True: read from the cache, False: rendered now

    def summary(self) -> dict:
        return {"path": str(self.path), "key": self.key, "spp": self.spp, "resolution": list(self.resolution),
                "max_depth": self.max_depth, "render_s": self.render_s, "cached": self.cached}


def scene_digest(scene: str | Path) -> str:
    """SHA-256 of the scene XML and of every file it names that exists next to it (sorted by name)."""
    scene = Path(scene)
    data = scene.read_bytes()
    h = hashlib.sha256(data)
    try:
        names = sorted({el.get("value") for el in ET.fromstring(data).iter()
                        if el.get("name") == "filename" and el.get("value")})
    except ET.ParseError:
        names = []
    for name in names:
        path = scene.parent / name
        if path.is_file():
            h.update(name.encode() + b"\0")
            with path.open("rb") as f:
                for chunk in iter(lambda: f.read(1 << 20), b""):
                    h.update(chunk)
    return h.hexdigest()


def reference_key(scene: str | Path, params: dict[str, str], resolution: tuple[int, int], spp: int,
                  max_depth: int, rr_depth: int) -> str:
    """The cache key: what the reference's pixels depend on."""
    identity = {"version": CACHE_VERSION, "scene": scene_digest(scene), "params": dict(sorted(params.items())),
                "resolution": list(resolution), "spp": int(spp), "max_depth": int(max_depth),
                "rr_depth": int(rr_depth), "seed": list(REFERENCE_SEED)}
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()


def reference_dir(data_dir: str | Path) -> Path:
    return Path(data_dir) / "references"


def get_reference(scene: str | Path, *, spp: int, resolution: tuple[int, int] | None, params: dict[str, str],
                  max_depth: int | None, data_dir: str | Path, variant: str = "llvm_ad_rgb", threads: int = 0,
                  rr_depth: int = 5, tile_size: int = 64, progress=None, force: bool = False) -> Reference:
    """The cached reference, rendered first when missing (or when ``force``)."""
    spec = standard_method("path", base_spec(resolution, max_depth, tile_size)).spec
    spec = spec.model_copy(update={"rr_depth": rr_depth})
    renderer = open_renderer(scene, spec, params, variant, threads)  # resolves the film size and max_depth
    res = (renderer.width, renderer.height)
    key = reference_key(scene, params, res, spp, renderer.max_depth, rr_depth)
    path = reference_dir(data_dir) / f"{key}.exr"
    cached = path.is_file() and not force
    if not cached:
        start = time.perf_counter()
        frame = render_frame(renderer, spp, REFERENCE_SEED, progress,
                             f"reference {res[0]}x{res[1]} {spp} spp")
        seconds = time.perf_counter() - start
        attributes = {"pssfarm_reference_key": key, "pssfarm_spp": int(spp), "pssfarm_integrator": "path",
                      "pssfarm_max_depth": int(renderer.max_depth), "pssfarm_render_time_s": float(seconds),
                      "pssfarm_scene": str(scene), "pssfarm_params": json.dumps(params, sort_keys=True)}
        write_exr(path, frame.rgb, frame.variance, frame.spp, attributes=attributes)
    channels, header = read_exr(path)
    if channels["RGB"].shape[:2] != (res[1], res[0]):
        raise RuntimeError(f"cached reference {path} is {channels['RGB'].shape[1]}x{channels['RGB'].shape[0]}, "
                           f"expected {res[0]}x{res[1]}: delete it and run again")
    return Reference(rgb=channels["RGB"], variance=channels.get("variance", np.zeros(res[::-1], np.float32)),
                     path=path, key=key, spp=int(spp), resolution=res, max_depth=int(renderer.max_depth),
                     render_s=float(header.get("pssfarm_render_time_s", float("nan"))), cached=cached)
