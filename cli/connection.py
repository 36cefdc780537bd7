"""How the HTTP commands reach the farm, and the exit codes every command keeps.

Exit codes (``pssfarm --help`` and the README list them):

- 0: done (the command did what it says; a job it waited for finished),
- 1: the job failed or was cancelled (``status``, ``watch``, ``fetch``, ``submit --wait``),
- 2: usage: a bad option or spec, an unknown job, a refused token,
- 3: the farm is unreachable (nothing answers at the API's address, or the API has lost Redis).

Every error is one line on stderr saying what is wrong and what to do about it.
"""

from __future__ import annotations

import contextlib
from typing import Annotated, Iterator, Optional

import typer

EXIT_OK = 0
EXIT_JOB_FAILED = 1
EXIT_USAGE = 2
EXIT_UNREACHABLE = 3

# The options every HTTP command takes.
ApiOption = Annotated[Optional[str], typer.Option("--api", help="API URL (default: http://PSSFARM_API_HOST:PSSFARM_API_PORT)")]
TokenOption = Annotated[Optional[str], typer.Option(help="API token [PSSFARM_API_TOKEN]")]


def fail(message: str, code: int = EXIT_USAGE) -> None:
    """One line on stderr, then exit with ``code``."""
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


def api_url(explicit: str | None) -> str:
    from services.settings import get_settings

    if explicit:
        return explicit
    settings = get_settings()
    return f"http://{settings.api_host}:{settings.api_port}"


@contextlib.contextmanager
def farm_client(explicit_url: str | None, token: str | None) -> Iterator:
    """A ``FarmClient`` of the farm at ``explicit_url`` (else the settings' address); the API's
    and the network's errors become :func:`fail` lines with their exit codes."""
    from services.client import FarmAPIError, FarmClient, FarmError
    from services.settings import get_settings

    token = token or get_settings().api_token
    if not token:
        fail("no API token: pass --token or set PSSFARM_API_TOKEN (pssfarm up prints it)")
    url = api_url(explicit_url)
    client = FarmClient(url, token)
    try:
        yield client
    except FarmAPIError as exc:
        fail(explain(exc, url), exc.exit_code)
    except FarmError as exc:  # the client's own kinds carry the exit code of their case
        hint = "; start one with `pssfarm up`, or pass --api URL" if exc.exit_code == EXIT_UNREACHABLE else ""
        fail(f"{exc}{hint}", exc.exit_code)
    finally:
        client.close()


def explain(exc, url: str) -> str:
    """The API's own message, with what to do where the status says it."""
    if exc.status_code == 401:
        return f"{exc} (pass the token `pssfarm up` printed with --token or PSSFARM_API_TOKEN)"
    if exc.status_code == 503:
        return f"{exc} (the API at {url} cannot reach its Redis; check PSSFARM_REDIS_URL and redis-server)"
    return str(exc)
