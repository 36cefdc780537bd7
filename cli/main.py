"""The ``pssfarm`` command line (typer).

Each group of commands lives in its own module and registers itself here:
``cli.render`` (local rendering), ``cli.bench``
(benchmarks), ``cli.farm`` (API, worker, compositor, the local
stack, job submission), ``cli.jobs`` (jobs, status, cancel, fetch, workers, watch) and ``cli.users``. Heavy imports (Mitsuba) happen
inside the commands, so ``pssfarm --help`` is instant and reads no configuration.
"""

from __future__ import annotations

import typer

app = typer.Typer(
    name="pssfarm",
    help="A render farm for Mitsuba 3 scenes with primary sample space path guiding.\n\n"
         "Exit codes: 0 ok, 1 the job failed or was cancelled, 2 usage (bad option or spec, unknown "
         "job, refused token), 3 the farm is unreachable.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def main() -> None:
    """A render farm for Mitsuba 3 scenes with primary sample space path guiding."""


def _register() -> None:
    from cli import render
    render.register(app)
    from cli import bench
    bench.register(app)
    from cli import farm
    farm.register(app)
    from cli import jobs
    jobs.register(app)
    from cli import users
    users.register(app)


_register()

if __name__ == "__main__":
    app()
