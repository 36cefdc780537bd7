"""The methods the benchmarks compare, and whole-frame renders through the farm's tile runner.

Every render here goes through ``worker.engine.tile_runner.FrameRenderer`` tile by tile and
``compositor.assembly.assemble_frame``, exactly as ``pssfarm render`` and the farm
do, so a benchmark measures the code that ships (same rays, box filter, seeds).

==================  ============  =======  ==================  ===================================
method              integrator    guiding  NEE at 1st vertex   what it is
==================  ============  =======  ==================  ===================================
path                path (C++)    -        yes                 Mitsuba's native path tracer
unguided            pss_guided    off      yes                 our kernel, uniform primary samples
bsdf_only           pss_guided    off      none at any vertex  BSDF sampling alone (literature's baseline)
guided              pss_guided    on       yes                 the paper's defaults (GuidingSpec)
unguided_nonee1     pss_guided    off      no                  the paper's protocol, unguided
guided_nonee1       pss_guided    on       no                  the paper's protocol, guided
farm                pss_guided    on       yes                 the farm preset (first-bounce trees, adaptive)
relay               pss_guided    on       yes                 the relay preset (the default)
NAME (--variant)    pss_guided    on       as given            the paper's, with GuidingSpec overrides
==================  ============  =======  ==================  ===================================
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.render_spec import GuidingSpec, RenderSpec, split_tiles
from services.tile_result import FRAME_DECISION_KEYS

STANDARD_METHODS = ("path", "path_again", "bsdf_only", "unguided", "guided", "unguided_nonee1", "guided_nonee1", "farm", "relay")
THROUGHPUT_METHODS = ("path", "unguided", "guided", "relay")


class BenchError(ValueError):
    """Bad benchmark input (a method name, a variant, a resolution); the message says how to fix it."""


@dataclass(frozen=True)
class Method:
    name: str
    spec: RenderSpec  # its spp is ignored: each render passes its own
    description: str


def base_spec(resolution: tuple[int, int] | None, max_depth: int | None, tile_size: int = 64) -> RenderSpec:
    """The settings every method shares; ``spp`` is set per render. Its guiding is the paper's
    method (the benchmarks' "guided"), not the farm preset."""
    return RenderSpec(spp=1, resolution=resolution, max_depth=max_depth, tile_size=tile_size,
                      guiding=GuidingSpec.paper())


def standard_method(name: str, base: RenderSpec) -> Method:
    """One of :data:`STANDARD_METHODS` on top of ``base``."""
    if name in ("path", "path_again"):
        # path_again: the same integrator, its own ladders' seeds. Its ratio to path is the
        # protocol's own noise (a null: 1 in expectation), measured in the same run.
        return Method(name, base.model_copy(update={"integrator": "path", "guiding": GuidingSpec(enabled=False)}),
                      "Mitsuba's native path integrator" + (" again, its own seeds (the run's null)"
                                                            if name == "path_again" else ""))
    table = {
        "unguided": (False, True, "pss_guided, uniform primary samples"),
        "guided": (True, True, "pss_guided, the paper's defaults"),
        "unguided_nonee1": (False, False, "pss_guided unguided, no NEE at the first vertex (paper protocol)"),
        "guided_nonee1": (True, False, "pss_guided guided, no NEE at the first vertex (paper protocol)"),
    }
    if name == "bsdf_only":
        guiding = GuidingSpec(enabled=False, emitter_sampling=False)
        return Method(name, base.model_copy(update={"integrator": "pss_guided", "guiding": guiding}),
                      "pss_guided, no emitter sampling at any vertex (BSDF-only path tracing)")
    if name in ("farm", "relay"):
        return Method(name, base.model_copy(update={"integrator": "pss_guided", "guiding": GuidingSpec(preset=name)}),
                      f"pss_guided, the {name} preset")
    if name not in table:
        raise BenchError(f"unknown method {name!r}; choose from {', '.join(STANDARD_METHODS)} "
                         "or add one with --variant NAME:JSON")
    enabled, nee1, text = table[name]
    guiding = GuidingSpec.paper(enabled=enabled, nee_first_bounce=nee1)
    return Method(name, base.model_copy(update={"integrator": "pss_guided", "guiding": guiding}), text)


def parse_variant(text: str, base: RenderSpec) -> Method:
    """``NAME:JSON`` -> a guided method whose GuidingSpec fields are overridden by the JSON object.

    Example: ``guided_1b:{"guided_bounces": 1, "combine": "all"}``.
    """
    name, sep, payload = text.partition(":")
    name = name.strip()
    if not sep or not name.isidentifier():
        raise BenchError(f"--variant {text!r}: use NAME:JSON with NAME a word, e.g. "
                         "--variant 'guided_1b:{\"guided_bounces\": 1}'")
    if name in STANDARD_METHODS:
        raise BenchError(f"--variant {name!r} clashes with a standard method; pick another name")
    try:
        overrides = json.loads(payload)
    except json.JSONDecodeError as exc:
        raise BenchError(f"--variant {name}: {payload!r} is not JSON ({exc.msg}); "
                         "quote it for the shell, e.g. '{\"guide_prob\": 0.8}'") from None
    if not isinstance(overrides, dict):
        raise BenchError(f"--variant {name}: the JSON must be an object of GuidingSpec fields")
    try:
        # Variants change the paper's method (the benchmark's "guided"), unless they name
        # another preset: {"preset": "farm"} is the farm's default.
        guiding = GuidingSpec(**{"preset": "paper", "enabled": True, **overrides})
    except ValueError as exc:  # pydantic's ValidationError is a ValueError
        fields = ", ".join(GuidingSpec.model_fields)
        raise BenchError(f"--variant {name}: {exc}\nGuidingSpec fields: {fields}") from None
    spec = base.model_copy(update={"integrator": "pss_guided", "guiding": guiding})
    return Method(name, spec, f"pss_guided with {json.dumps(overrides, sort_keys=True)}")


def method_over_relay(text: str, base: RenderSpec) -> Method:
    """A standard method by name, or ``NAME:JSON`` GuidingSpec fields over the default (relay)
    preset unless the JSON names another (the benchmark scripts' argument form; ``--variant``
    of ``bench quality`` starts from the paper's method instead)."""
    if ":" not in text:
        return standard_method(text, base)
    name, _, payload = text.partition(":")
    try:
        overrides = json.loads(payload)
    except json.JSONDecodeError as exc:
        raise BenchError(f"{text!r}: {payload!r} is not JSON ({exc.msg})") from None
    if not isinstance(overrides, dict):
        return parse_variant(text, base)  # (its error says what the JSON must be)
    return parse_variant(name + ":" + json.dumps({"preset": "relay", **overrides}), base)


def select_methods(names: list[str], variants: list[str], base: RenderSpec) -> list[Method]:
    methods = [standard_method(n, base) for n in names] + [parse_variant(v, base) for v in variants]
    seen = set()
    for m in methods:
        if m.name in seen:
            raise BenchError(f"method {m.name!r} is given twice")
        seen.add(m.name)
    if not methods:
        raise BenchError("no method to run: give --methods and/or --variant")
    return methods


# ---------------------------------------------------------------------------
# Whole frames
# ---------------------------------------------------------------------------
def open_renderer(scene: str | Path, spec: RenderSpec, params: dict[str, str], variant: str, threads: int):
    """A FrameRenderer, with scene problems turned into :class:`BenchError`."""
    from worker.engine.tile_runner import FrameRenderer, SceneError

    try:
        return FrameRenderer(scene, spec, params, variant=variant, threads=threads)
    except SceneError as exc:
        raise BenchError(str(exc)) from None


@dataclass
class FrameRender:
    """One complete frame: pixels, per-tile results and where its time went."""

    rgb: np.ndarray
    spp: np.ndarray
    variance: np.ndarray
    results: list = field(repr=False)
    wall_s: float       # the whole frame, tiles + assembly
    timings: dict       # tile timings summed over the tiles (compile_s, render_s, tree_s, ...)


def render_frame(renderer, spp: int, seed_key: tuple, progress=None, description: str = "") -> FrameRender:
    """Render every tile of the renderer's frame at ``spp`` (collection + rendering), seeded by ``seed_key``.

    The renderer keeps its scene and kernels; each call passes its own spp to ``render_tile``.
    ``progress`` is a rich Progress (or None): one task advancing per tile.
    """
    from compositor.assembly import assemble_frame

    tiles = split_tiles(renderer.width, renderer.height, renderer.spec.tile_size)
    task = progress.add_task(description or f"{spp} spp", total=len(tiles)) if progress is not None else None
    start = time.perf_counter()
    results = []
    frame_guide = None
    if renderer.frame_scoped_world:
        # Learnt here, inside the frame's time, for every render (never a kept one from an
        # earlier render of the same seeds: a warm timing would leave the learning out).
        from worker.engine.frame_guide import learn_frame_guide
        frame_guide = learn_frame_guide(renderer, seed_key, spp)
    learn_s = time.perf_counter() - start
    for tile in tiles:
        results.append(renderer.render_tile(tile, seed_key, spp=spp, frame_guide=frame_guide))
        if task is not None:
            progress.advance(task)
    rgb, spp_img, variance, _rows = assemble_frame(renderer.width, renderer.height, results)
    wall = time.perf_counter() - start
    if task is not None:
        progress.remove_task(task)
    timings: dict = {"frame_guide_s": learn_s} if frame_guide is not None else {}
    for r in results:
        for key, value in r.timings.items():
            if key in FRAME_DECISION_KEYS:
                timings[key] = value
            else:
                timings[key] = timings.get(key, 0) + value
    # (Tiles that see only the background render fewer samples: RenderSpec.background_spp.)
    expected = sum(r.tile.width * r.tile.height * (min(int(spp), renderer.spec.background_spp)
                                                    if r.timings.get("background_only") else int(spp))
                   for r in results)
    if renderer.spec.noise_threshold is None and timings.get("samples", expected) != expected:
        raise RuntimeError(f"the tile runner traced {timings['samples']} samples, expected {expected} "
                           f"({spp} spp): render_tile did not honour its spp argument")
    return FrameRender(rgb, spp_img, variance, results, wall, timings)


def machine_info(variant: str, threads: int) -> dict:
    """What the numbers were measured on."""
    import os
    import platform
    from importlib.metadata import PackageNotFoundError, version

    def pkg(name: str) -> str | None:
        try:
            return version(name)
        except PackageNotFoundError:
            return None

    return {"host": platform.node(), "cpus": os.cpu_count(), "threads": threads or os.cpu_count(),
            "variant": variant, "mitsuba": pkg("mitsuba"), "drjit": pkg("drjit"), "python": platform.python_version()}


def write_json(path: Path, document: dict) -> None:
    """Strict JSON (no NaN/Infinity: they become null), written atomically."""
    def clean(value):
        if isinstance(value, float) and not math.isfinite(value):
            return None
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [clean(v) for v in value]
        if isinstance(value, np.generic):
            return clean(value.item())
        return value

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(clean(document), indent=1, allow_nan=False))
    tmp.replace(path)
