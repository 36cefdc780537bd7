"""The options ``pssfarm render`` and ``pssfarm submit`` share: one vocabulary for a frame's spec.

Both commands build a ``RenderSpec`` (services/render_spec.py): ``render`` in this process,
``submit`` as the JSON the API validates. Each option here is declared once, so the two cannot
drift (``tests/cli/test_options.py`` checks that both commands take every one of them). A
command's own default (``render --spp 64``, ``submit`` leaving it to the API) is its parameter's.

``--guide KEY=VALUE`` sets any guiding knob by its place in the tree (services/guiding_tree.py,
docs/knobs.md: ``trees.guide_prob``, ``world.alpha``...; a flat field name works too), checked by
the spec itself, so a new knob needs no new option.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from services.render_spec import GuidingSpec

SceneArgument = Annotated[Path, typer.Argument(help="Mitsuba 3 scene XML (submit: also a .zip or a folder)")]
Spp = Annotated[Optional[int], typer.Option(help="samples per pixel (collection + rendering)")]
Res = Annotated[Optional[str], typer.Option("--res", "--resolution",
                                            help="WIDTHxHEIGHT (the film's width and height set to it); "
                                                 "default: the film's")]
Frames = Annotated[Optional[str], typer.Option(help="frames, e.g. 1-24 or 1,3,5 (sets the scene's `frame`)")]
Integrator = Annotated[Optional[str], typer.Option(help="pss_guided or path (Mitsuba's native)")]
Guiding = Annotated[Optional[bool], typer.Option("--guiding/--no-guiding",
                                                 help="pss_guided with its guides (--no-guiding: without)")]
Preset = Annotated[Optional[str], typer.Option(help="guiding defaults: relay (the default: farm + a world-space "
                                                    "guide after the first bounce where the frame needs one), "
                                                    "farm (first bounce, all samples, adaptive) or paper "
                                                    "(Guo et al. as published)")]
Guide = Annotated[Optional[list[str]], typer.Option("--guide", help="any guiding knob KEY=VALUE by its place in "
                                                                    "the tree (repeatable, docs/knobs.md), e.g. "
                                                                    "--guide trees.guide_prob=0.3 --guide "
                                                                    "world.alpha=0.4")]
Reuse = Annotated[Optional[str], typer.Option(help="previous_frame: each frame reuses the world guide of its "
                                                   "group's key frame (the middle of each group of "
                                                   "GuidingSpec.reuse_frames), refreshed over the frame")]
MaxDepth = Annotated[Optional[int], typer.Option(help="longest path; default: the scene's")]
TileSize = Annotated[Optional[int], typer.Option(help="queued tile edge, pixels (default 64)")]
NoiseThreshold = Annotated[Optional[float], typer.Option(help="adaptive sampling: a 16x16 region stops once its "
                                                              "relative standard error is below this (e.g. "
                                                              "0.02); --spp is then the most a pixel gets")]
MinSpp = Annotated[Optional[int], typer.Option(help="adaptive sampling: samples per pixel before the first stop "
                                                    "(default: spp/16, at least 16)")]
TimeLimit = Annotated[Optional[float], typer.Option(help="seconds per frame: each frame renders at the spp that "
                                                         "fits in it (--spp is then the most)")]
Param = Annotated[Optional[list[str]], typer.Option("--param", "-p", help="scene <default> KEY=VALUE (repeatable)")]
Seed = Annotated[Optional[str], typer.Option("--seed", "--job", help="the key the noise seeds derive from "
                                                                     "(render: local; submit: the job's id)")]
Half = Annotated[bool, typer.Option(help="half-float colour channels in the EXR (default: the film's "
                                         "component_format)")]
Compression = Annotated[Optional[str], typer.Option(help="EXR compression (zip by default; none, rle, zips, piz, "
                                                         "pxr24, b44, b44a, dwaa, dwab)")]
Aov = Annotated[Optional[list[str]], typer.Option("--aov", help="first-hit channel written as an EXR layer "
                                                                "(repeatable): albedo, normal, geo_normal, "
                                                                "depth, position, uv")]
AovSpp = Annotated[Optional[int], typer.Option(help="samples per pixel of the AOVs (default: min(spp, 32))")]
Denoise = Annotated[bool, typer.Option(help="also write a layer denoised by Open Image Denoise")]

#: The shared options' parameter names (the test checks both commands take each).
SHARED = ("spp", "res", "frames", "integrator", "guiding", "preset", "guide", "reuse", "max_depth", "tile_size",
          "noise_threshold", "min_spp", "time_limit", "param", "seed", "half", "compression", "aov", "aov_spp",
          "denoise")


def parse_guide(values: list[str] | None) -> dict:
    """``["world.alpha=0.4", "trees.adaptive=true"]`` -> {"world_alpha": 0.4, "adaptive": True}:
    each KEY a knob's place in the guiding tree (docs/knobs.md; ``expert.`` may be left out) or its
    flat field name, each VALUE JSON where it parses as JSON (numbers, true/false, null), else the
    string; GuidingSpec validates the values."""
    from services.guiding_tree import EXPERT, PLACE

    by_place = {place: flat for flat, place in PLACE.items()}
    fields = {}
    for item in values or []:
        key, sep, value = item.partition("=")
        key = key.removeprefix("expert.")
        flat = key if key in PLACE else by_place.get(key)
        if not sep or flat is None:
            known = "; ".join(f"{group}.{{{','.join(names)}}}" for group, names in EXPERT.items())
            raise typer.BadParameter(f"{item!r} is not KEY=VALUE with KEY a guiding knob (docs/knobs.md): {known}",
                                     param_hint="--guide")
        try:
            fields[flat] = json.loads(value)
        except ValueError:
            fields[flat] = value
    return fields


def guiding_fields(guiding: bool | None, preset: str | None, reuse: str | None, guide: list[str] | None) -> dict:
    """The ``guiding`` part of a spec from the shared options: only what was given (the preset
    fills the rest, as a partial spec does in the API)."""
    fields = parse_guide(guide)
    for key, value in (("enabled", guiding), ("preset", preset), ("reuse", reuse)):
        if value is not None:
            fields[key] = value
    return fields
