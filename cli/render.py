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

from cli import options as o
from cli.parsing import parse_params, parse_resolution


def render(
    scene: o.SceneArgument,
    out: Annotated[Path, typer.Option("--out", "-o", help="output folder")] = Path("out"),
    spp: o.Spp = 64, res: o.Res = None, frames: o.Frames = None, integrator: o.Integrator = "pss_guided",
    guiding: o.Guiding = None, preset: o.Preset = None, guide: o.Guide = None, reuse: o.Reuse = None,
    max_depth: o.MaxDepth = None, tile_size: o.TileSize = 64, noise_threshold: o.NoiseThreshold = None,
    min_spp: o.MinSpp = None, time_limit: o.TimeLimit = None, param: o.Param = None, seed: o.Seed = None,
    half: o.Half = False, compression: o.Compression = None, aov: o.Aov = None, aov_spp: o.AovSpp = None,
    denoise: o.Denoise = False,
    variant: Annotated[Optional[str], typer.Option(help="Mitsuba variant; default: $PSSFARM_VARIANT")] = None,
) -> None:
    """Render frames of SCENE locally and write frame_NNNN.exr and stats.json into --out.

    Example: pssfarm render scenes/door-gap/scene.xml --frames 1-3 --spp 64 --res 320x180 --out out/
    """
    from services.imageio import COMPRESSIONS
    from services.jobs import parse_frames
    from services.settings import get_settings

    if integrator not in ("pss_guided", "path"):
        raise typer.BadParameter(f"--integrator {integrator!r}: use pss_guided or path")
    if not scene.is_file():
        raise typer.BadParameter(f"scene {scene} does not exist")
    compression = compression or "zip"
    if compression not in COMPRESSIONS:
        raise typer.BadParameter(f"--compression {compression!r}: choose from {', '.join(COMPRESSIONS)}")
    spec = _spec(spp=spp, resolution=parse_resolution(res), integrator=integrator, max_depth=max_depth,
                 tile_size=tile_size, aovs=aov or [], aov_spp=aov_spp, denoise=denoise,
                 noise_threshold=noise_threshold, min_spp=min_spp, time_limit_s=time_limit,
                 guiding=o.guiding_fields(guiding, preset, reuse, guide))
    try:
        frame_list = parse_frames(frames) if frames else [None]
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    settings = get_settings()
    local = _LocalRun(scene, spec, parse_params(param), seed or "local", variant or settings.variant,
                      settings.worker_threads, frame_list)
    run = {"scene": str(scene), "spec": spec.model_dump(mode="json"), "params": local.params, "frames": []}
    started = time.perf_counter()
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()) as bar:
        for frame in frame_list:
            run["frames"].append(local.render_frame(frame, bar, out, half, compression))
    run["seconds"] = time.perf_counter() - started
    out.mkdir(parents=True, exist_ok=True)
    (out / "stats.json").write_text(json.dumps(run, indent=1))
    typer.echo(f"wrote {len(frame_list)} frame(s) to {out} in {run['seconds']:.1f} s")


def _spec(**fields):
    """The RenderSpec of the options, or exit 2 with the spec's own message."""
    from pydantic import ValidationError

    from services.render_spec import RenderSpec

    try:
        return RenderSpec(**fields)
    except (ValidationError, ValueError) as exc:
        raise typer.BadParameter(str(exc)) from None


class _LocalRun:
    """The frames of one ``pssfarm render``, rendered one after another in this process."""

    def __init__(self, scene: Path, spec, params: dict, job: str, variant: str, threads: int, frame_list: list):
        self.scene, self.spec, self.params, self.job = scene, spec, params, job
        self.variant, self.threads, self.frame_list = variant, threads, frame_list
        self.key_guides: dict = {}  # reuse: the current group's key frame -> its world guide

    def renderer(self, frame):
        from worker.engine.tile_runner import FrameRenderer

        frame_params = dict(self.params) if frame is None else {**self.params, "frame": str(frame)}
        return FrameRenderer(self.scene, self.spec, frame_params, variant=self.variant, threads=self.threads)

    def render_frame(self, frame, bar, out: Path, half: bool, compression: str) -> dict:
        """Render every tile of ``frame`` (None: the scene as it is), write its files; its stats."""
        from compositor.assembly import assemble_frame, summarize, write_frame
        from worker.engine.mitsuba_env import VariantError
        from worker.engine.tile_runner import SceneError

        spec = self.spec
        try:
            renderer = self.renderer(frame)
        except (SceneError, VariantError) as exc:
            bar.stop()
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(1) from None
        tiles = self._tiles(renderer)
        number = 0 if frame is None else frame
        task = bar.add_task(f"frame {number:04d}", total=len(tiles))
        t0 = time.perf_counter()
        plan = frame_spp = None
        frame_guide = self._reused_guide(renderer, frame, number)
        if spec.time_limit_s is not None:  # one process: the pilot's speed is the frame's
            from worker.engine.frame_budget import plan_frame
            bar.update(task, description=f"frame {number:04d} (pilot)")
            plan = plan_frame(renderer, (self.job, number), spec.time_limit_s, 1.0, t0)
            frame_spp = plan.spp
            bar.update(task, description=f"frame {number:04d} ({plan.spp} spp)")
            if renderer.frame_scoped_world:  # learnt by the plan, at its budget
                frame_guide = renderer.frame_guide((self.job, number), plan.learn_budget)
        results = []
        for tile in tiles:
            result = renderer.render_tile(tile, (self.job, number), spp=frame_spp, frame_guide=frame_guide)
            if plan is not None:
                result.timings.update(plan.timings())
            results.append(result)
            bar.advance(task)
        assembled = assemble_frame(renderer.width, renderer.height, results)
        rgb, spp_img, variance, rows = assembled
        seconds = time.perf_counter() - t0
        attributes = {"pssfarm_job": self.job, "pssfarm_frame": number,
                      "pssfarm_spp": spec.spp if plan is None else plan.spp,
                      "pssfarm_integrator": spec.integrator, "pssfarm_render_time_s": seconds,
                      "pssfarm_guiding": spec.guiding.model_dump(mode="json"),
                      "pssfarm_preset": spec.guiding.preset if spec.guided else "none"}
        if plan is not None:
            attributes["pssfarm_time_limit_s"] = plan.limit_s
        paths = write_frame(out, number, rgb, spp_img, variance, rows, attributes, half=True if half else None,
                            compression=compression, alpha=assembled.alpha, aovs=assembled.aovs,
                            denoise=spec.denoise, adaptive=spec.noise_threshold is not None)
        return {"frame": number, "exr": paths.exr.name, "seconds": seconds,
                "width": renderer.width, "height": renderer.height, **summarize(rows)}

    def _tiles(self, renderer):
        from services.render_spec import split_tiles

        return split_tiles(renderer.width, renderer.height, self.spec.tile_size)

    def _reused_guide(self, renderer, frame, number: int):
        """With ``reuse``: the frame's world guide, its group's key frame's (learnt by the key
        frame's own scene, as a worker would) refreshed over this frame; else None."""
        from services.render_spec import reuse_key_frame

        guiding = self.spec.guiding
        if not renderer.frame_scoped_world or guiding.reuse == "none" or frame is None:
            return None
        key = reuse_key_frame(self.frame_list, frame, guiding.reuse_frames, guiding.reuse_key)
        if key not in self.key_guides:
            key_renderer = renderer if key == frame else self.renderer(key)
            self.key_guides = {key: key_renderer.frame_guide((self.job, key), key_frame=True)}  # one group at a time
        if key == frame:
            return self.key_guides[key]
        return renderer.reused_frame_guide((self.job, number), self.key_guides[key])


def register(app: typer.Typer) -> None:
    app.command("render")(render)
