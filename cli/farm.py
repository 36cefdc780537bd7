"""The farm's commands: ``pssfarm api | worker | compositor | up | submit`` (the user's other
HTTP commands, jobs, status, watch and the rest, are ``cli.jobs``).

Settings come from the environment (``PSSFARM_*``, see services.settings) and
are read when a command starts; options on the command line win over them.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Annotated, Optional

import typer
from pydantic import ValidationError

from cli import options as o
from cli.connection import ApiOption, TokenOption, fail
from cli.parsing import parse_params, parse_resolution
from services.settings import get_settings


def _logging(verbose: bool = False) -> None:
    from services.logs import configure

    configure(get_settings().log_format, verbose)
    _stacks_on_usr1()


def _stacks_on_usr1() -> None:
    """`kill -USR1 PID` writes every thread's stack to stderr: what a stuck process waits on."""
    import faulthandler
    import signal

    faulthandler.register(signal.SIGUSR1, all_threads=True)


def api(host: Annotated[Optional[str], typer.Option(help="bind address [PSSFARM_API_HOST]")] = None,
        port: Annotated[Optional[int], typer.Option(help="port [PSSFARM_API_PORT]")] = None) -> None:
    """Serve the HTTP API (docs at /docs).

    Example: PSSFARM_API_TOKEN=secret PSSFARM_REDIS_URL=redis://127.0.0.1:6379/0 pssfarm api --port 8000
    """
    import uvicorn

    from api.main import MissingToken, create_app
    from services.farm import NoRedisConfigured

    _stacks_on_usr1()
    overrides = {k: v for k, v in {"api_host": host, "api_port": port}.items() if v is not None}
    settings = get_settings(**overrides)
    try:
        app = create_app(settings)
    except (MissingToken, NoRedisConfigured) as exc:
        fail(str(exc))
    uvicorn.run(app, host=settings.api_host, port=settings.api_port, log_level="info")


def worker(threads: Annotated[Optional[int], typer.Option(help="Dr.Jit threads, 0 = all cores "
                                                                 "[PSSFARM_WORKER_THREADS]")] = None,
           name: Annotated[Optional[str], typer.Option(help="consumer name (default: host-pid-random)")] = None,
           tags: Annotated[Optional[str], typer.Option(help="its tags, comma-separated, e.g. gpu,highmem: it also "
                                                             "takes jobs that require them [PSSFARM_WORKER_TAGS]")] = None,
           cache_size: Annotated[int, typer.Option(help="loaded scenes kept")] = 4,
           grace: Annotated[float, typer.Option(help="seconds a stop waits for the current tile "
                                                     "before handing it back")] = 30.0) -> None:
    """Render tiles from the queue until stopped (SIGTERM/Ctrl-C: finish or hand back the tile).

    Example: PSSFARM_REDIS_URL=redis://127.0.0.1:6379/0 pssfarm worker --threads 4
    """
    try:
        settings = get_settings(**({"worker_threads": threads} if threads is not None else {}),
                                **({"worker_tags": tags} if tags is not None else {}))
    except ValidationError as exc:  # a bad tag, say: pydantic's message, without its preamble
        fail(exc.errors()[0]["msg"].removeprefix("Value error, "))
    # Before Mitsuba is imported: on Linux a thread's nice value is its own, and Dr.Jit's
    # rendering threads inherit it only from the thread that creates them.
    if settings.worker_nice:
        os.nice(settings.worker_nice)

    from services.farm import Farm, NoRedisConfigured
    from worker.farm.process import FarmWorker, handle_stop_signals
    from worker.engine.mitsuba_env import VariantError

    _logging()
    try:
        farm = Farm.from_settings(settings)
    except NoRedisConfigured as exc:
        fail(str(exc))
    farm_worker = FarmWorker(farm, name=name, threads=settings.worker_threads, cache_size=cache_size,
                             grace_s=grace)
    handle_stop_signals(farm_worker)
    try:
        farm_worker.run()
    except VariantError as exc:
        fail(str(exc))


def compositor() -> None:
    """Assemble finished frames into EXR, preview and stats files until stopped.

    Example: PSSFARM_REDIS_URL=redis://127.0.0.1:6379/0 pssfarm compositor
    """
    from compositor.service import Compositor
    from services.farm import Farm, NoRedisConfigured

    _logging()
    try:
        farm = Farm.from_settings(get_settings())
    except NoRedisConfigured as exc:
        fail(str(exc))
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    Compositor(farm).run(stop)


def up(workers: Annotated[int, typer.Option(help="worker processes")] = 1,
       worker_threads: Annotated[int, typer.Option(help="Dr.Jit threads per worker (0 = all cores)")] = 0,
       port: Annotated[Optional[int], typer.Option(help="API port [PSSFARM_API_PORT]")] = None) -> None:
    """Run a whole farm on this machine (loopback only) until Ctrl-C.

    Example: pssfarm up --workers 2
    """
    from services.settings import redact_url
    from services.stack import Stack, StackError

    settings = get_settings(**({"api_port": port} if port is not None else {}))
    if settings.api_host not in ("127.0.0.1", "localhost", "::1"):
        fail(f"pssfarm up serves on loopback only, not PSSFARM_API_HOST={settings.api_host}; "
              "run `pssfarm api` behind your own proxy to serve a network")
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    stack = Stack(settings, workers=workers, worker_threads=worker_threads)
    try:
        stack.start()
        typer.echo(f"pssfarm is up\n  API:   {stack.url}  (docs: {stack.url}/docs)\n"
                   f"  monitor: {stack.url}/  (asks for the token once)\n  token: {stack.token}\n"
                   f"  notify secret: {stack.notify_secret}  (verifies the jobs' notifications)\n"
                   f"  redis: {stack.redis.url if stack.redis else redact_url(settings.redis_url)}\n"
                   f"  export PSSFARM_API_TOKEN={stack.token}\nCtrl-C stops everything.", err=False)
        sys.stdout.flush()
        stack.supervise(stop)  # a process that dies is started again, with backoff, until Ctrl-C
    except StackError as exc:
        stack.stop()
        fail(str(exc))
    stack.stop()
    typer.echo("pssfarm stopped")


def submit(scene: Annotated[Path, typer.Argument(help="scene .xml, .zip, or a folder (zipped for upload)",
                                                exists=True)],
           frames: o.Frames = "1", spp: o.Spp = None, res: o.Res = None, integrator: o.Integrator = None,
           guiding: o.Guiding = None, preset: o.Preset = None, guide: o.Guide = None, reuse: o.Reuse = None,
           max_depth: o.MaxDepth = None, tile_size: o.TileSize = None, noise_threshold: o.NoiseThreshold = None,
           min_spp: o.MinSpp = None, time_limit: o.TimeLimit = None, param: o.Param = None, seed: o.Seed = None,
           half: o.Half = False, compression: o.Compression = None, aov: o.Aov = None, aov_spp: o.AovSpp = None,
           denoise: o.Denoise = False,
           priority: Annotated[Optional[str], typer.Option(help="high, normal or low")] = None,
           after: Annotated[Optional[list[str]], typer.Option(
               help="a job this one runs after (repeat for several): it waits until they are done")] = None,
           requires: Annotated[Optional[str], typer.Option(
               help="worker tags its tiles need, comma-separated (e.g. gpu): only such workers take them")] = None,
           notify: Annotated[Optional[str], typer.Option(
               help="POST a signed JSON body to this http(s) URL when the job ends")] = None,
           notify_events: Annotated[Optional[str], typer.Option(
               help="which events to notify, comma-separated: done, failed, cancelled, frame_done")] = None,
           spec_json: Annotated[Optional[str], typer.Option("--spec", help="more spec fields as JSON")] = None,
           wait: Annotated[bool, typer.Option(help="follow the job with a progress bar")] = False,
           out: Annotated[Optional[Path], typer.Option(help="download the frames here (implies --wait)")] = None,
           api_url: ApiOption = None, token: TokenOption = None) -> None:
    """Submit a job over HTTP; with --wait or --out, follow it and fetch its frames.

    Exits 0 when submitted (with --wait: when done), 1 if the job failed or was cancelled, 2 for a
    bad spec (the API's message), 3 when the farm is unreachable.

    Example: pssfarm submit scenes/door-gap/scene.xml --frames 1-24 --spp 256 --out frames/
    """
    from cli.connection import farm_client
    from cli.jobs import exit_if_failed

    spec: dict = json.loads(spec_json) if spec_json else {}
    spec["frames"] = frames
    options = {"spp": spp, "resolution": parse_resolution(res), "max_depth": max_depth,
               "tile_size": tile_size, "integrator": integrator, "priority": priority, "seed": seed,
               "noise_threshold": noise_threshold, "min_spp": min_spp, "time_limit_s": time_limit,
               "compression": compression, "aovs": aov or None, "aov_spp": aov_spp,
               "half": half or None, "denoise": denoise or None, "after": after or None,
               "requires": requires.split(",") if requires else None}
    spec.update({k: v for k, v in options.items() if v is not None})
    guiding_fields = o.guiding_fields(guiding, preset, reuse, guide)
    if guiding_fields:
        spec["guiding"] = {**spec.get("guiding", {}), **guiding_fields}
    if param:
        spec.setdefault("params", {}).update(parse_params(param))
    if notify or notify_events:
        if not notify:
            fail("--notify-events needs --notify URL")
        spec["notify"] = {"url": notify, **({"events": notify_events.split(",")} if notify_events else {})}
    with farm_client(api_url, token) as client:
        job = client.submit(scene, spec)
        waits = f"; waits for {', '.join(job['waiting_on'])}" if job.get("waiting_on") else ""
        waits += f"; {job['held']}" if job.get("held") else ""
        typer.echo(f"job {job['id']}: {job['tiles_total']} tiles in {job['frames_total']} frames{waits}")
        if wait or out:
            job = follow(client, job)
            if out:
                for path in client.download(job, out):
                    typer.echo(f"  {path}")
    if wait or out:
        exit_if_failed(job)


def follow(client, job: dict) -> dict:
    """Rich bars over a job (``cli.jobs.watch_job``) until it ends; returns the final job with
    ``elapsed_s``, the seconds it was followed."""
    from cli.jobs import watch_job

    started = time.monotonic()
    final = watch_job(client, job)
    final["elapsed_s"] = time.monotonic() - started
    return final


def register(app: typer.Typer) -> None:
    for command in (api, worker, compositor, up, submit):
        app.command()(command)
