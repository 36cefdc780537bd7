"""The ``pssfarm`` command line (typer).

Each group of commands lives in its own module and registers itself here:
``cli.render`` (local rendering), ``cli.bench``
(benchmarks) and ``cli.farm`` (API, worker, compositor, the local
stack, job submission). Heavy imports (Mitsuba) happen
inside the commands, so ``pssfarm --help`` is instant and reads no configuration.
"""

from __future__ import annotations

import typer

app = typer.Typer(
    name="pssfarm",
    help="A render farm for Mitsuba 3 scenes with primary sample space path guiding.",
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


_register()

if __name__ == "__main__":
    app()
