"""``pssfarm render``: render frames of a scene in this process, through the same tile runner as the farm.

Tiles are rendered one after another and put together by the compositor's own
``assemble_frame``, so a local frame is bit-identical to the farm's frame of the
same job key. Output: ``frame_NNNN.exr`` (+ preview PNG and per-frame stats)
and one ``stats.json`` for the whole run.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from cli.parsing import parse_params, parse_resolution
from services.render_spec import GuidingSpec


def render(
    scene: Annotated[Path, typer.Argument(help="Mitsuba 3 scene XML")],
    out: Annotated[Path, typer.Option("--out", "-o", help="output folder")] = Path("out"),
    spp: Annotated[int, typer.Option(help="samples per pixel (collection + rendering)")] = 64,
    res: Annotated[Optional[str], typer.Option(help="WIDTHxHEIGHT (the film's width and height set to it); default: the film's")] = None,
    frames: Annotated[Optional[str], typer.Option(help="frames, e.g. 1-24 or 1,3,5 (sets the scene's `frame`)")] = None,
    integrator: Annotated[str, typer.Option(help="pss_guided or path (Mitsuba's native)")] = "pss_guided",
    no_guiding: Annotated[bool, typer.Option("--no-guiding", help="pss_guided without trees")] = False,
    max_depth: Annotated[Optional[int], typer.Option(help="longest path; default: the scene's")] = None,
    tile_size: Annotated[int, typer.Option(help="queued tile edge, pixels")] = 64,
    preset: Annotated[str, typer.Option(help="guiding defaults: relay (farm + a world-space guide after the "
                                              "first bounce where the frame needs one), farm (first bounce, "
                                              "all samples, adaptive) or paper (Guo et al. as published)")] = "relay",
    guide_prob: Annotated[Optional[float], typer.Option(help="probability of drawing from the tree")] = None,
    guided_bounces: Annotated[Optional[int], typer.Option(help="n: guided bounces")] = None,
    combine: Annotated[Optional[str], typer.Option(help="iterations in the image: last (paper), all, inverse_variance")] = None,
    adaptive: Annotated[Optional[bool], typer.Option("--adaptive/--no-adaptive",
                                                     help="guide a region only where a guided iteration measured a gain "
                                                          "(else uniform, or Mitsuba's path for a whole tile)")] = None,
    adaptive_cost: Annotated[Optional[float], typer.Option(help="cost of a guided sample relative to path's")] = None,
    split_threshold: Annotated[Optional[int], typer.Option(help="records in a tree leaf before it splits")] = None,
    split_on: Annotated[Optional[str], typer.Option(help="records (paper) or light: what counts toward a split")] = None,
    collect_fraction: Annotated[Optional[float], typer.Option(help="share of the spp spent on collection")] = None,
    region_size: Annotated[Optional[int], typer.Option(help="guiding region (one tree) edge, pixels")] = None,
    world_guide: Annotated[Optional[bool], typer.Option("--world-guide/--no-world-guide",
                                                        help="the relay's world-space guide after the PSS bounces")] = None,
    world_scope: Annotated[Optional[str], typer.Option(help="world guide learnt per tile, or per frame (one "
                                                            "learning pass over the frame, shared by its tiles)")] = None,
    noise_threshold: Annotated[Optional[float], typer.Option(help="adaptive sampling: a 16x16 region stops once "
                                                                  "its relative standard error is below this "
                                                                  "(e.g. 0.02); --spp is then the most a pixel gets")] = None,
    min_spp: Annotated[Optional[int], typer.Option(help="adaptive sampling: samples per pixel before the first "
                                                        "stop (default: spp/16, at least 16)")] = None,
    time_limit: Annotated[Optional[float], typer.Option(help="seconds per frame: each frame renders at the spp "
                                                             "that fits in it here (--spp is then the most)")] = None,
    reuse: Annotated[Optional[str], typer.Option(help="previous_frame: each frame reuses the world guide of "
                                                      "its group's key frame (the middle of each "
                                                      "group of GuidingSpec.reuse_frames), "
                                                      "refreshed over the frame")] = None,
    no_nee_first_bounce: Annotated[bool, typer.Option("--no-nee-first-bounce",
                                                      help="the paper's protocol: no NEE at the first vertex")] = False,
    param: Annotated[list[str], typer.Option("--param", "-p", help="scene <default> KEY=VALUE")] = [],  # noqa: B006
    job: Annotated[str, typer.Option(help="job key the seeds derive from")] = "local",
    half: Annotated[bool, typer.Option(help="write half-float colour channels (default: the film's "
                                            "component_format)")] = False,
    compression: Annotated[str, typer.Option(help="EXR compression: none, rle, zips, zip, piz, pxr24, b44, b44a, "
                                                  "dwaa or dwab")] = "zip",
    aov: Annotated[list[str], typer.Option("--aov", help="first-hit channel written as an EXR layer (repeatable): "
                                                        "albedo, normal, geo_normal, depth, position, uv")] = [],  # noqa: B006
    aov_spp: Annotated[Optional[int], typer.Option(help="samples per pixel of the AOVs (default: min(spp, 32))")] = None,
    denoise: Annotated[bool, typer.Option(help="also write a layer denoised by Open Image Denoise")] = False,
    variant: Annotated[Optional[str], typer.Option(help="Mitsuba variant; default: $PSSFARM_VARIANT")] = None,
) -> None:
    """Render frames of SCENE locally and write frame_NNNN.exr and stats.json into --out.

    Example: pssfarm render scenes/door-gap/scene.xml --frames 1-3 --spp 64 --res 320x180 --out out/
    """
    from pydantic import ValidationError
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from services.compositor import assemble_frame, summarize, write_frame
    from services.jobs import parse_frames
    from services.render_spec import reuse_key_frame
    from services.render_spec import RenderSpec, split_tiles
    from services.settings import get_settings

    if integrator not in ("pss_guided", "path"):
        raise typer.BadParameter(f"--integrator {integrator!r}: use pss_guided or path")
    if not scene.is_file():
        raise typer.BadParameter(f"scene {scene} does not exist")
    from services.imageio import COMPRESSIONS
    if compression not in COMPRESSIONS:
        raise typer.BadParameter(f"--compression {compression!r}: choose from {', '.join(COMPRESSIONS)}")
    # Only the options given override the preset's values, as a partial spec does in the API.
    given = {"guide_prob": guide_prob, "guided_bounces": guided_bounces, "combine": combine, "adaptive": adaptive,
             "adaptive_cost": adaptive_cost, "split_threshold": split_threshold, "split_on": split_on,
             "collect_fraction": collect_fraction, "region_size": region_size, "world_guide": world_guide,
             "world_scope": world_scope, "reuse": reuse}
    guiding_fields = {k: v for k, v in given.items() if v is not None}
    try:
        frame_list = parse_frames(frames) if frames else [None]
        spec = RenderSpec(
            spp=spp, resolution=parse_resolution(res), integrator=integrator, max_depth=max_depth,
            tile_size=tile_size, aovs=aov, aov_spp=aov_spp, denoise=denoise, noise_threshold=noise_threshold,
            min_spp=min_spp, time_limit_s=time_limit,
            guiding=GuidingSpec(preset=preset, enabled=not no_guiding, nee_first_bounce=not no_nee_first_bounce,
                                **guiding_fields))
    except (ValidationError, ValueError) as exc:
        raise typer.BadParameter(str(exc)) from None
    params = parse_params(param)
    settings = get_settings()

    from worker.mitsuba_env import VariantError
    from worker.tile_runner import FrameRenderer, SceneError

    run = {"scene": str(scene), "spec": spec.model_dump(mode="json"), "params": params, "frames": []}
    started = time.perf_counter()
    key_guides: dict = {}  # reuse: the current group's key frame -> its world guide
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()) as bar:
        for frame in frame_list:
            frame_params = dict(params) if frame is None else {**params, "frame": str(frame)}
            try:
                renderer = FrameRenderer(scene, spec, frame_params, variant=variant or settings.variant,
                                         threads=settings.worker_threads)
            except (SceneError, VariantError) as exc:
                bar.stop()
                typer.echo(f"error: {exc}", err=True)
                raise typer.Exit(1) from None
            tiles = split_tiles(renderer.width, renderer.height, spec.tile_size)
            number = 0 if frame is None else frame
            task = bar.add_task(f"frame {number:04d}", total=len(tiles))
            t0 = time.perf_counter()
            plan = frame_spp = learn_budget = None
            if spec.time_limit_s is not None:  # one process: the pilot's speed is the frame's
                from worker.frame_budget import plan_frame
                bar.update(task, description=f"frame {number:04d} (pilot)")
                plan = plan_frame(renderer, (job, number), spec.time_limit_s, 1.0, t0)
                frame_spp, learn_budget = plan.spp, plan.learn_budget
                bar.update(task, description=f"frame {number:04d} ({plan.spp} spp)")
            frame_guide = None
            if renderer.frame_scoped_world and spec.guiding.reuse != "none" and frame is not None:
                guiding = spec.guiding
                key = reuse_key_frame(frame_list, frame, guiding.reuse_frames, guiding.reuse_key)
                if key not in key_guides:  # learnt by the key frame's own scene, as a worker would
                    key_renderer = renderer if key == frame else FrameRenderer(
                        scene, spec, {**params, "frame": str(key)}, variant=variant or settings.variant,
                        threads=settings.worker_threads)
                    key_guides = {key: key_renderer.frame_guide((job, key), key_frame=True)}  # one group at a time
                frame_guide = key_guides[key] if key == frame else renderer.reused_frame_guide((job, number),
                                                                                             key_guides[key])
            if plan is not None and renderer.frame_scoped_world:  # learnt by the plan, at its budget
                frame_guide = renderer.frame_guide((job, number), learn_budget)
            results = []
            for tile in tiles:
                result = renderer.render_tile(tile, (job, number), spp=frame_spp, frame_guide=frame_guide)
                if plan is not None:
                    result.timings.update(plan.timings())
                results.append(result)
                bar.advance(task)
            assembled = assemble_frame(renderer.width, renderer.height, results)
            rgb, spp_img, variance, rows = assembled
            seconds = time.perf_counter() - t0
            attributes = {"pssfarm_job": job, "pssfarm_frame": number,
                          "pssfarm_spp": spec.spp if plan is None else plan.spp,
                          "pssfarm_integrator": spec.integrator, "pssfarm_render_time_s": seconds,
                          "pssfarm_guiding": spec.guiding.model_dump(mode="json"),
                          "pssfarm_preset": spec.guiding.preset if spec.guided else "none"}
            if plan is not None:
                attributes["pssfarm_time_limit_s"] = plan.limit_s
            paths = write_frame(out, number, rgb, spp_img, variance, rows, attributes, half=True if half else None,
                                compression=compression, alpha=assembled.alpha, aovs=assembled.aovs,
                                denoise=spec.denoise, adaptive=spec.noise_threshold is not None)
            run["frames"].append({"frame": number, "exr": paths.exr.name, "seconds": seconds,
                                  "width": renderer.width, "height": renderer.height, **summarize(rows)})
    run["seconds"] = time.perf_counter() - started
    out.mkdir(parents=True, exist_ok=True)
    (out / "stats.json").write_text(json.dumps(run, indent=1))
    typer.echo(f"wrote {len(frame_list)} frame(s) to {out} in {run['seconds']:.1f} s")


def register(app: typer.Typer) -> None:
    app.command("render")(render)
