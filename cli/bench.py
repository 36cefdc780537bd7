"""``pssfarm bench reference | quality | zero-radiance | throughput | queue``: the benchmarks (see BENCHMARKS.md).

The commands parse options, draw rich progress bars and print tables; the work
is in ``bench`` (one module per benchmark). Bad input exits with code 2
and a line that says how to fix it. Settings (variant, threads, data folder)
come from the environment like every other command (``PSSFARM_*``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from cli.parsing import parse_params, parse_resolution

bench_app = typer.Typer(name="bench", no_args_is_help=True,
                        help="Benchmarks: references, equal-time quality, zero-radiance ratios, throughput, the queue at scale.")

# Options shared by the commands.
SceneOpt = Annotated[Path, typer.Option("--scene", help="Mitsuba 3 scene XML")]
ResOpt = Annotated[Optional[str], typer.Option("--res", help="WIDTHxHEIGHT (the film's width and height set to it); "
                                                             "default: the film's")]
OutOpt = Annotated[Path, typer.Option("--out", "-o", help="output folder")]
ParamOpt = Annotated[Optional[list[str]], typer.Option("--param", "-p", help="scene <default> KEY=VALUE (repeatable)")]
MaxDepthOpt = Annotated[Optional[int], typer.Option("--max-depth", help="longest path; default: the scene's")]
TileOpt = Annotated[int, typer.Option("--tile-size", help="tile edge in pixels (as queued by the farm)")]


# ---------------------------------------------------------------------------
# Parsing and shared plumbing
# ---------------------------------------------------------------------------
def _int_list(value: str, option: str) -> list[int]:
    try:
        items = [int(v) for v in value.split(",") if v.strip()]
    except ValueError:
        raise typer.BadParameter(f"{value!r} is not a comma-separated list of integers, e.g. 64,128,256",
                                 param_hint=option) from None
    if not items or min(items) < 1:
        raise typer.BadParameter(f"{value!r}: give positive integers, e.g. 64,128,256", param_hint=option)
    return items


def _scene(scene: Path) -> Path:
    if not scene.is_file():
        raise typer.BadParameter(f"{scene} is not a file; give a Mitsuba scene XML, "
                                 "e.g. --scene scenes/direct/scene.xml", param_hint="--scene")
    return scene


def _progress():
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    console=Console(stderr=True))


def _run(work):
    """Run ``work()``; bad input (BenchError) becomes a usage error (exit 2), a Mitsuba failure exit 1."""
    from bench.frames import BenchError
    from worker.engine.mitsuba_env import VariantError

    try:
        return work()
    except BenchError as exc:
        raise typer.BadParameter(str(exc)) from None
    except VariantError as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        raise typer.Exit(1) from None


def _settings():
    from services.settings import get_settings
    return get_settings()


def _console():
    """Tables on stdout; wide enough for every column when stdout is not a terminal (logs, tests)."""
    import sys

    from rich.console import Console
    return Console() if sys.stdout.isatty() else Console(width=200)


def _fmt(value, spec: str = ".4g", none: str = "n/a") -> str:
    return none if value is None else format(value, spec)


# ---------------------------------------------------------------------------
# Commands
# ---------------------------------------------------------------------------
@bench_app.command("reference")
def reference(
    scene: SceneOpt,
    res: ResOpt = None,
    spp: Annotated[int, typer.Option(help="samples per pixel of the reference")] = 4096,
    param: ParamOpt = None,
    max_depth: MaxDepthOpt = None,
    tile_size: TileOpt = 64,
    force: Annotated[bool, typer.Option("--force", help="render again even when cached")] = False,
) -> None:
    """Render (or find in the cache) a high-spp reference with Mitsuba's native path integrator.

    Example: pssfarm bench reference --scene ../shared/scenes/veach-ajar/scene.xml --res 160x90 --spp 16384
    """
    from bench.reference import get_reference

    scene, resolution, params = _scene(scene), parse_resolution(res), parse_params(param)
    if spp < 1:
        raise typer.BadParameter(f"{spp}: use at least 1 sample per pixel", param_hint="--spp")
    settings = _settings()
    with _progress() as bar:
        ref = _run(lambda: get_reference(scene, spp=spp, resolution=resolution, params=params, max_depth=max_depth,
                                         data_dir=settings.data_dir, variant=settings.variant,
                                         threads=settings.worker_threads, tile_size=tile_size, progress=bar,
                                         force=force))
    w, h = ref.resolution
    state = "cache hit" if ref.cached else "rendered"
    typer.echo(f"reference {w}x{h} {ref.spp} spp max_depth {ref.max_depth}: {state}, "
               f"render time {ref.render_s:.1f} s\n  {ref.path}")


@bench_app.command("quality")
def quality(
    scene: SceneOpt,
    seconds: Annotated[float, typer.Option("--seconds", help="wall-clock budget T per method, seconds")],
    out: OutOpt,
    res: ResOpt = None,
    ref_spp: Annotated[int, typer.Option("--ref-spp", help="reference spp (rendered and cached if missing)")] = 4096,
    methods: Annotated[str, typer.Option("--methods", help="comma-separated standard methods")] =
        "path,unguided,guided,unguided_nonee1,guided_nonee1",
    variant: Annotated[Optional[list[str]], typer.Option(
        "--variant", help='extra guided method NAME:JSON of GuidingSpec fields (repeatable), e.g. '
                          '\'guided_1b:{"guided_bounces":1,"combine":"all"}\'')] = None,
    start_spp: Annotated[int, typer.Option("--start-spp", help="spp of the first rung (then x2)")] = 8,
    max_rungs: Annotated[int, typer.Option("--max-rungs", help="at most this many rungs per method")] = 12,
    param: ParamOpt = None,
    max_depth: MaxDepthOpt = None,
    tile_size: TileOpt = 64,
    seeds: Annotated[int, typer.Option("--seeds", help="independent ladders per method; reports the median "
                                                       "and range of each ratio to path")] = 1,
) -> None:
    """Equal-time error (relMSE, MSE, MAPE) of each method against a reference; writes result.json and figures.

    Example: pssfarm bench quality --scene ../shared/scenes/veach-ajar/scene.xml --res 160x90 --seconds 30 --methods path,relay --seeds 3
    """
    from rich.table import Table

    from bench.frames import base_spec, select_methods
    from bench.quality import run_quality
    from bench.reference import get_reference

    scene, resolution, params = _scene(scene), parse_resolution(res), parse_params(param)
    if seconds <= 0:
        raise typer.BadParameter(f"{seconds}: give a positive budget, e.g. --seconds 30", param_hint="--seconds")
    if ref_spp < 1 or start_spp < 1 or max_rungs < 1 or seeds < 1:
        raise typer.BadParameter("--ref-spp, --start-spp, --max-rungs and --seeds must be at least 1")
    names = [n.strip() for n in methods.split(",") if n.strip()]
    settings = _settings()
    base = _run(lambda: base_spec(resolution, max_depth, tile_size))
    chosen = _run(lambda: select_methods(names, variant or [], base))
    with _progress() as bar:
        ref = _run(lambda: get_reference(scene, spp=ref_spp, resolution=resolution, params=params,
                                         max_depth=max_depth, data_dir=settings.data_dir, variant=settings.variant,
                                         threads=settings.worker_threads, tile_size=tile_size, progress=bar))
        bar.console.print(f"reference: {'cache hit' if ref.cached else 'rendered'} ({ref.render_s:.1f} s) {ref.path}")
        result = _run(lambda: run_quality(scene, seconds=seconds, methods=chosen, reference=ref, params=params,
                                          out_dir=out, variant=settings.variant, threads=settings.worker_threads,
                                          start_spp=start_spp, max_rungs=max_rungs, progress=bar,
                                          seeds=seeds))
    w, h = result["resolution"]
    table = Table(title=f"equal time {seconds:g} s, {Path(scene).name} {w}x{h}, reference {ref.spp} spp")
    columns = ["method", "spp", "time s", "relMSE", "relMSE@T", "MSE", "MAPE", "zero-rad.", "efficiency", "vs path"]
    if seeds > 1:
        columns += [f"vs path median of {seeds}", "range", "median, ref. noise out", "median, 0.1% trimmed"]
    for column in columns:
        table.add_column(column, justify="left" if column == "method" else "right")
    for name, e in result["methods"].items():
        row = [name, str(e["spp"]), f"{e['time_s']:.2f}", _fmt(e["relmse"]), _fmt(e["relmse_at_budget"]),
               _fmt(e["mse"]), _fmt(e["mape"]), _fmt(e["zero_radiance_ratio"], ".2%"),
               _fmt(e["efficiency"], ".3g"), _fmt(e["vs_path"], ".3f")]
        if seeds > 1:
            row += [_fmt(e["vs_path_median"], ".3f"),
                    f"{_fmt(e['vs_path_min'], '.3f')}-{_fmt(e['vs_path_max'], '.3f')}",
                    _fmt(e["vs_path_noise_subtracted_median"], ".3f"),
                    f"{_fmt(e['vs_path_trimmed_median'], '.3f')} ({_fmt(e['vs_path_trimmed_min'], '.2f')}-"
                    f"{_fmt(e['vs_path_trimmed_max'], '.2f')})"]
        table.add_row(*row)
    noise = result["reference"]["noise_relmse"]
    if noise is not None:
        typer.echo(f"reference noise (relMSE of the reference itself): {noise:.4g}; relMSE above includes it")
    _console().print(table)
    typer.echo(f"wrote {out / 'result.json'}, convergence.png, compare.png in {result['total_s']:.1f} s")


@bench_app.command("zero-radiance")
def zero_radiance(
    scene: SceneOpt,
    out: OutOpt,
    res: ResOpt = None,
    spp_list: Annotated[str, typer.Option("--spp-list", help="comma-separated spp budgets")] =
        "64,128,256,512,1024,2048,4096",
    param: ParamOpt = None,
    max_depth: MaxDepthOpt = None,
    tile_size: TileOpt = 64,
) -> None:
    """The paper's Table 1: zero-radiance path ratio against spp, unguided vs guided (paper protocol).

    Example: pssfarm bench zero-radiance --scene ../shared/scenes/veach-ajar/scene.xml
    """
    from bench.frames import write_json
    from bench.zero_radiance import markdown_table, run_zero_radiance

    scene, resolution, params = _scene(scene), parse_resolution(res), parse_params(param)
    spp_values = _int_list(spp_list, "--spp-list")
    settings = _settings()
    with _progress() as bar:
        result = _run(lambda: run_zero_radiance(scene, spp_list=spp_values, resolution=resolution, params=params,
                                                max_depth=max_depth, variant=settings.variant,
                                                threads=settings.worker_threads, tile_size=tile_size, progress=bar))
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "zero_radiance.json", result)
    table = markdown_table(result)
    (out / "zero_radiance.md").write_text(table)
    typer.echo(table)
    typer.echo(f"wrote {out / 'zero_radiance.json'} and {out / 'zero_radiance.md'}")


@bench_app.command("throughput")
def throughput(
    scene: SceneOpt,
    out: OutOpt,
    res: ResOpt = None,
    spp: Annotated[int, typer.Option(help="samples per pixel of every frame")] = 64,
    repeats: Annotated[int, typer.Option(help="warm frames per method (the median is reported)")] = 2,
    param: ParamOpt = None,
    max_depth: MaxDepthOpt = None,
    tile_size: TileOpt = 64,
    farm_url: Annotated[Optional[str], typer.Option(
        "--farm-url", help="FARM HOOK (optional): API URL of a running farm (pssfarm up) to time the same "
                           "guided frame end to end; without it the farm overhead is 'not measured'")] = None,
    farm_token: Annotated[Optional[str], typer.Option("--farm-token", help="API token [PSSFARM_API_TOKEN]")] = None,
) -> None:
    """Samples per second of path, unguided, guided and relay; tree and guide shares; kernels compiled; farm overhead.

    Example: pssfarm bench throughput --scene ../shared/scenes/veach-ajar/scene.xml --res 320x180 --spp 64
    """
    from rich.table import Table

    from bench.frames import base_spec, standard_method, write_json
    from bench.throughput import farm_job_spec, measure_farm, not_measured, run_throughput

    scene, resolution, params = _scene(scene), parse_resolution(res), parse_params(param)
    if spp < 1 or repeats < 1:
        raise typer.BadParameter("--spp and --repeats must be at least 1")
    settings = _settings()
    token = farm_token or settings.api_token
    if farm_url and not token:
        raise typer.BadParameter("--farm-url needs a token: pass --farm-token or set PSSFARM_API_TOKEN "
                                 "(pssfarm up prints it)", param_hint="--farm-token")
    with _progress() as bar:
        result = _run(lambda: run_throughput(scene, spp=spp, resolution=resolution, params=params,
                                             max_depth=max_depth, repeats=repeats, variant=settings.variant,
                                             threads=settings.worker_threads, tile_size=tile_size, progress=bar))

    # ----------------- the farm hook -----------------
    try:
        from services.client import FarmAPIError, FarmClient
    except ImportError:
        result["farm"] = not_measured("services/client.py is missing")
    else:
        if not farm_url:
            result["farm"] = not_measured("no --farm-url given")
        else:
            spec = standard_method("guided", base_spec(resolution, max_depth, tile_size)).spec
            job = farm_job_spec(spec, spp, result["resolution"], params, "bench-throughput")
            try:
                with FarmClient(farm_url, token) as client:
                    result["farm"] = {"method": "guided", **measure_farm(client, scene, job,
                                                                         result["methods"]["guided"])}
            except (FarmAPIError, OSError) as exc:
                result["farm"] = {"status": "failed", "reason": str(exc)}
            except Exception as exc:  # noqa: BLE001 - httpx errors: record what went wrong, keep the local numbers
                result["farm"] = {"status": "failed", "reason": f"{type(exc).__name__}: {exc}"}

    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "throughput.json", result)
    w, h = result["resolution"]
    table = Table(title=f"throughput {Path(scene).name} {w}x{h}, {spp} spp, median of {repeats} warm frame(s)")
    for column in ("method", "Msamples/s", "vs path", "wall s", "tree share", "guide share", "kernel share",
                   "first frame s", "kernels 1st", "kernels warm"):
        table.add_column(column, justify="left" if column == "method" else "right")
    for name, e in result["methods"].items():
        table.add_row(name, f"{e['samples_per_s'] / 1e6:.3f}", _fmt(e["vs_path"], ".3f"), f"{e['wall_s']:.3f}",
                      f"{e['tree_share']:.1%}", f"{e['world_guide_share']:.1%}", f"{e['kernel_share']:.1%}",
                      f"{e['first_frame_s']:.3f}",
                      str(e["kernels_compiled_first"]), str(e["kernels_compiled_warm"]))
    console = _console()
    console.print(table)
    farm = result["farm"]
    if farm["status"] == "measured":
        for run in farm["runs"]:
            console.print(f"farm ({run['run']}): {run['farm_s']:.2f} s end to end vs {run['local_s']:.2f} s "
                          f"in one process: overhead {run['overhead_s']:+.2f} s (x{run['overhead_ratio']:.2f})")
    else:
        console.print(f"farm overhead: {farm['status']} ({farm['reason']})")
    typer.echo(f"wrote {out / 'throughput.json'}")


@bench_app.command("queue")
def queue(
    out: OutOpt,
    workers: Annotated[str, typer.Option(help="comma-separated numbers of simulated workers, one Redis each")] = "10,100,1000",
    seconds: Annotated[float, typer.Option(help="measured window per worker count (after a 2-s warm-up)")] = 15.0,
    processes: Annotated[Optional[int], typer.Option(
        help="processes the simulated workers are spread over; default: one per 125 workers, 2 to 16")] = None,
    result_bytes: Annotated[int, typer.Option(help="size of each submitted result")] = 256,
) -> None:
    """Tiles per second and claim latency of one Redis with N workers that render nothing.

    Example: pssfarm bench queue --workers 10,100,1000 --seconds 15 --out benchmarks/results/queue-scale
    """
    from rich.table import Table

    from bench.frames import write_json
    from bench.queue import run_queue

    counts = _int_list(workers, "--workers")
    if seconds <= 0:
        raise typer.BadParameter(f"{seconds}: give a positive number of seconds, e.g. 15", param_hint="--seconds")
    if processes is not None and processes < 1:
        raise typer.BadParameter(f"{processes}: give at least 1 process", param_hint="--processes")
    with _progress() as bar:
        result = run_queue(counts, seconds=seconds, processes=processes, result_bytes=result_bytes, progress=bar)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "queue.json", result)
    table = Table(title=f"the queue: one Redis, {seconds:g}-s windows")
    for column in ("workers", "processes", "tiles/s", "claim p50 ms", "claim p99 ms", "cycle p99 ms",
                   "Redis us/tile", "Redis ceiling tiles/s", "clients us/tile", "exactly once"):
        table.add_column(column, justify="right")
    for row in result["rows"]:
        table.add_row(str(row["workers"]), str(row["processes"]), f"{row['tiles_per_s']:.0f}",
                      _fmt(row["claim_p50_ms"], ".1f"), _fmt(row["claim_p99_ms"], ".1f"), _fmt(row["cycle_p99_ms"], ".1f"),
                      f"{row['redis_cpu_us']:.0f}", _fmt(row["redis_ceiling_tiles_per_s"], ".0f"),
                      f"{row['client_cpu_us']:.0f}", "yes" if row["exactly_once"]["ok"] else "NO")
    _console().print(table)
    typer.echo(f"wrote {out / 'queue.json'}")
    if not all(row["exactly_once"]["ok"] for row in result["rows"]):
        typer.secho("error: a tile was counted twice or lost (exactly_once in queue.json)", fg=typer.colors.RED, err=True)
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.add_typer(bench_app, name="bench")
