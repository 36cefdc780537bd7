"""What a farm user runs against the API: ``pssfarm jobs | status | cancel | fetch | workers | watch``.

All of them speak HTTP through ``services.client.FarmClient`` (``--api``, ``--token``, else the
``PSSFARM_*`` settings) and keep the exit codes of ``cli.connection``: 0 ok, 1 the job failed or
was cancelled, 2 usage, 3 farm unreachable. Tables and bars are rich's; ``--json`` prints what the
API returned, for scripts.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from cli.connection import ApiOption, TokenOption, fail, farm_client
from services.jobs import JobStatus

JobArgument = Annotated[str, typer.Argument(help="the job's id (`pssfarm jobs` lists them)")]
JsonOption = Annotated[bool, typer.Option("--json", help="print the API's JSON instead of a table")]
STATUS_FRAMES = 20  # frames `status` lists without --frames

JOB_STATUSES = tuple(status.value for status in JobStatus)
STATUS_COLOURS = {"queued": "cyan", "running": "yellow", "rendering": "yellow", "compositing": "magenta",
                  "done": "green", "failed": "red", "cancelled": "bright_black"}


def _console():
    from rich.console import Console

    return Console()


def _coloured(status: str) -> str:
    return f"[{STATUS_COLOURS.get(status, 'white')}]{status}[/]"


def _listed_status(job: dict) -> str:
    """A job's status in `pssfarm jobs`, with why a queued job's tiles are not queued yet."""
    why = "held" if job.get("held") else "after" if job.get("waiting_on") else ""
    return _coloured(job["status"]) + (f" ({why})" if why else "")


def age(seconds: float) -> str:
    """A duration as people read it: 42s, 7m03s, 5h12m, 3d04h."""
    seconds = max(0, int(seconds))
    if seconds < 60:
        return f"{seconds}s"
    if seconds < 3600:
        return f"{seconds // 60}m{seconds % 60:02d}s"
    if seconds < 86400:
        return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"
    return f"{seconds // 86400}d{seconds % 86400 // 3600:02d}h"


def exit_if_failed(job: dict) -> None:
    """Exit 1 with the job's error when it failed or was cancelled (the client's JobFailed)."""
    from services.client import JobFailed

    if job["status"] in ("failed", "cancelled"):
        fail(str(JobFailed(job)), JobFailed.exit_code)


# ------------------------------------------------------------------ commands ---
def jobs(status: Annotated[Optional[str], typer.Option(help="only jobs in this status: queued, running, done, "
                                                           "failed, cancelled")] = None,
         limit: Annotated[int, typer.Option(min=1, max=1000, help="newest jobs shown")] = 20,
         as_json: JsonOption = False, api: ApiOption = None, token: TokenOption = None) -> None:
    """List the farm's jobs, newest first.

    Example: pssfarm jobs --status running
    """
    from rich.table import Table

    if status is not None and status not in JOB_STATUSES:
        fail(f"--status {status!r} is not a job status; use {', '.join(JOB_STATUSES[:-1])} or {JOB_STATUSES[-1]}")
    with farm_client(api, token) as client:
        listed = client.jobs(limit=limit, status=status)
    if as_json:
        typer.echo(json.dumps(listed, indent=2))
        return
    if not listed:
        typer.echo("no jobs" + (f" {status}" if status else "") + " (submit one with `pssfarm submit SCENE`)")
        return
    table = Table(box=None, pad_edge=False)
    for column in ("JOB", "NAME", "STATUS", "FRAMES", "TILES", "AGE"):
        table.add_column(column, justify="right" if column in ("FRAMES", "TILES", "AGE") else "left")
    now = time.time()
    for job in listed:
        table.add_row(job["id"], job.get("name") or job["scene"]["name"], _listed_status(job),
                      f"{job['frames_done']}/{job['frames_total']}",
                      f"{job['tiles_done']}/{job['tiles_total']} ({100 * job['progress']:.0f}%)",
                      age(now - job["created_at"]))
    _console().print(table)


def status(job_id: JobArgument, all_frames: Annotated[bool, typer.Option("--frames", help="list every frame "
                                                                         f"(default: the first {STATUS_FRAMES})")] = False,
           as_json: JsonOption = False, api: ApiOption = None, token: TokenOption = None) -> None:
    """One job: its spec, progress, frames and the newest tile errors. Exits 1 if it failed or was cancelled.

    Example: pssfarm status 3f2a9c1e --frames
    """
    from rich.table import Table

    with farm_client(api, token) as client:
        job = client.job(job_id, frames_limit=STATUS_FRAMES)
        frames = list(client.frames(job_id)) if all_frames else job["frames"]
    if as_json:
        typer.echo(json.dumps({**job, "frames": frames}, indent=2))
        exit_if_failed(job)
        return
    console = _console()
    spec = job["spec"]
    resolution = "x".join(str(v) for v in spec["resolution"]) if spec.get("resolution") else "the film's"
    now = time.time()
    ran = (job["finished_at"] or now) - job["started_at"] if job.get("started_at") else None
    console.print(f"job [bold]{job['id']}[/] {_coloured(job['status'])}  {job.get('name') or ''}")
    console.print(f"  scene      {job['scene']['name']} ({job['scene']['entry']}, sha256 {job['scene']['sha256'][:12]})")
    console.print(f"  spec       {spec['spp']} spp, {resolution}, tiles {spec['tile_size']}px, "
                  f"{spec['integrator']}, guiding {spec['guiding']['preset'] if spec['guiding']['enabled'] else 'off'}; "
                  f"seed {job['seed']}, priority {job['priority']}")
    by_status = ", ".join(f"{n} {s}" for s, n in job["frames_by_status"].items() if n)
    console.print(f"  progress   {job['tiles_done']}/{job['tiles_total']} tiles ({100 * job['progress']:.0f}%), "
                  f"{job['frames_done']}/{job['frames_total']} frames done ({by_status})")
    console.print(f"  age        {age(now - job['created_at'])}" + (f", rendering for {age(ran)}" if ran is not None else ""))
    if job.get("after"):
        waiting = f": waiting for {', '.join(job['waiting_on'])}" if job.get("waiting_on") else ""
        console.print(f"  after      {', '.join(job['after'])}{waiting}")
    if job.get("held"):
        console.print(f"  held       [yellow]{job['held']}[/]")
    if job.get("requires"):
        console.print(f"  requires   workers tagged {', '.join(job['requires'])}"
                      + (f" [yellow]({job['waiting_for_worker']})[/]" if job.get("waiting_for_worker") else ""))
    if job.get("blocklist"):
        console.print(f"  blocklist  {', '.join(job['blocklist'])} (their tiles of it kept failing)")
    if job.get("warning"):
        console.print(f"  warning    [yellow]{job['warning']}[/]")
    if job.get("error"):
        console.print(f"  error      [red]{job['error']}[/]")
    table = Table(box=None, pad_edge=False)
    for column in ("FRAME", "STATUS", "TILES", "SIZE"):
        table.add_column(column)
    for frame in frames:
        table.add_row(str(frame["frame"]), _coloured(frame["status"]), f"{frame['tiles_done']}/{frame['tiles_total']}",
                      f"{frame['width']}x{frame['height']}")
    console.print(table)
    if not all_frames and job["frames_total"] > len(frames):
        console.print(f"  ... {job['frames_total'] - len(frames)} more frames (--frames lists them all)")
    for error in job.get("errors", [])[:5]:
        console.print(f"  [red]tile error[/] frame {error['frame']} tile {error['tile']} "
                      f"(attempt {error['attempt']}, {error['worker']}): {error['error']}")
    exit_if_failed(job)


def cancel(job_id: JobArgument, api: ApiOption = None, token: TokenOption = None) -> None:
    """Stop a queued or running job: its tiles not yet rendered are dropped, finished frames stay.

    Example: pssfarm cancel 3f2a9c1e
    """
    with farm_client(api, token) as client:
        job = client.cancel(job_id)
    typer.echo(f"job {job['id']} {job['status']}: {job['frames_done']} of {job['frames_total']} frames done "
               f"stay ({job['tiles_done']}/{job['tiles_total']} tiles were rendered)")


def resubmit(job_id: JobArgument, api: ApiOption = None, token: TokenOption = None) -> None:
    """Render a job again as a new job: the same stored scene, spec, frames and seed (so the same
    pixels). For a job that failed or was cancelled; the scene must still be on the farm.

    Example: pssfarm resubmit 3f2a9c1e
    """
    with farm_client(api, token) as client:
        job = client.resubmit(job_id)
    typer.echo(f"job {job['id']}: {job['status']}, {job['frames_total']} frames, {job['tiles_total']} tiles "
               f"(a resubmission of {job_id})")


def fetch(job_id: JobArgument,
          out: Annotated[Path, typer.Option(help="folder for the frames' EXR, preview and stats files")] = Path("."),
          wait: Annotated[bool, typer.Option(help="follow the job to its end first")] = False,
          api: ApiOption = None, token: TokenOption = None) -> None:
    """Download every finished frame of a job (EXR, preview PNG, stats JSON, denoised preview) into --out.

    Frames still rendering are left for a later fetch (or pass --wait). Exits 1 if the job failed
    or was cancelled, after fetching the frames it finished.

    Example: pssfarm fetch 3f2a9c1e --out frames/
    """
    with farm_client(api, token) as client:
        job = client.job(job_id)
        if wait and job["status"] in ("queued", "running"):
            job = watch_job(client, job)
        written = client.download(job, out)
    for path in written:
        typer.echo(f"  {path}")
    frames = sum(1 for path in written if path.suffix == ".exr")
    typer.echo(f"job {job['id']} {job['status']}: {frames} of {job['frames_total']} frames in {out}")
    if job["status"] in ("queued", "running"):
        typer.echo(f"  the other {job['frames_total'] - job['frames_done']} frames are not done yet: "
                   "fetch again later, or add --wait")
    exit_if_failed(job)


def workers(as_json: JsonOption = False, api: ApiOption = None, token: TokenOption = None) -> None:
    """The farm's live workers: what each renders now, and when it was last heard from.

    Example: pssfarm workers
    """
    from rich.table import Table

    with farm_client(api, token) as client:
        listed = client.workers()
    if as_json:
        typer.echo(json.dumps(listed, indent=2))
        return
    if not listed:
        typer.echo("no live workers (start some with `pssfarm worker`, or `pssfarm up --workers N`)")
        return
    now = time.time()
    table = Table(box=None, pad_edge=False)
    for column in ("WORKER", "HOST", "STATUS", "THREADS", "TILES DONE", "NOW", "LAST SEEN"):
        table.add_column(column)
    for worker in listed:
        current = "-"
        if worker.get("job"):
            since = f" for {age(now - worker['tile_started_at'])}" if worker.get("tile_started_at") else ""
            current = f"job {worker['job']} frame {worker['frame']} tile {worker['tile']}{since}"
        table.add_row(worker["name"], worker["host"], worker["status"], str(worker["threads"] or "all"),
                      str(worker["tiles_done"]), current, f"{age(now - worker['last_seen'])} ago")
    _console().print(table)


def watch(job_id: JobArgument,
          bars: Annotated[int, typer.Option(min=1, help="frames shown with a bar of their own at once")] = 8,
          api: ApiOption = None, token: TokenOption = None) -> None:
    """Follow a job live until it ends. Exits 1 if it failed or was cancelled.

    A bar for the job and one per frame in progress: tiles done/total, samples per second, time left.

    Example: pssfarm watch 3f2a9c1e
    """
    with farm_client(api, token) as client:
        job = watch_job(client, client.job(job_id), bars)
    typer.echo(f"job {job['id']} {job['status']}: {job['frames_done']} of {job['frames_total']} frames done")
    exit_if_failed(job)


def watch_job(client, job: dict, bars: int = 8) -> dict:
    """Rich bars over a job's server-sent events until it ends; returns the final job.

    The job's bar counts tiles; a frame's bar appears when its first tile is claimed and goes when
    the frame is done (at most ``bars`` at once, the lowest frame numbers first). Samples per second
    are tiles per second times the frame's samples per tile (width x height x spp / tiles)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    # Samples per tile of each frame (of those in the job's first page; the others as their mean).
    spp = job["spec"]["spp"]
    per_tile = {str(f["frame"]): f["width"] * f["height"] * spp / max(f["tiles_total"], 1) for f in job["frames"]}
    typical_per_tile = sum(per_tile.values()) / max(len(per_tile), 1)
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("tiles"),
               TextColumn("{task.fields[rate]}"), TimeRemainingColumn())
    with Progress(*columns, transient=False) as progress:
        total = progress.add_task(f"job {job['id']}", total=job["tiles_total"], rate="")
        shown: dict[str, int] = {}     # frame -> its bar's task id
        tiles: dict[str, list] = {}    # frame -> [done, total], from the events
        statuses: dict[str, str] = {}

        def rate(task_id: int, samples_per_tile: float) -> str:
            task = next((t for t in progress.tasks if t.id == task_id), None)
            speed = task.speed if task is not None else None  # tiles per second, rich's estimate
            return f"{speed * samples_per_tile / 1e6:.2f} M samples/s" if speed else ""

        def update(event: dict) -> None:
            statuses.update(event.get("frames", {}))
            tiles.update(event.get("tiles", {}))
            progress.update(total, completed=event["tiles_done"],
                            description=f"job {event['id']} {event['status']} "
                                        f"({event['frames_done']}/{event['frames_total']} frames)")
            progress.update(total, rate=rate(total, typical_per_tile))
            for frame, task_id in list(shown.items()):
                if statuses.get(frame) in ("done", "failed"):
                    progress.remove_task(task_id)
                    del shown[frame]
            waiting = sorted((f for f, s in statuses.items() if s in ("rendering", "compositing") and f not in shown),
                             key=int)
            for frame in waiting[:max(0, bars - len(shown))]:
                done, count = tiles.get(frame, [0, 1])
                shown[frame] = progress.add_task(f"  frame {frame}", total=count, completed=done, rate="")
            for frame, task_id in shown.items():
                done, count = tiles.get(frame, [0, 1])
                progress.update(task_id, completed=done, total=count,
                                description=f"  frame {frame} {statuses.get(frame, '')}")
                progress.update(task_id, rate=rate(task_id, per_tile.get(frame, typical_per_tile)))

        return client.wait(job["id"], update)


def register(app: typer.Typer) -> None:
    for command in (jobs, status, cancel, resubmit, fetch, workers, watch):
        app.command()(command)
