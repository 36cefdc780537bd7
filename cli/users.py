"""``pssfarm users add | list | revoke``: the farm's users and their tokens, over the admin API."""

from __future__ import annotations

import json
from typing import Annotated, Optional

import typer

from cli.connection import ApiOption, TokenOption, farm_client

users_app = typer.Typer(help="The farm's users: per-user tokens with a role (admin, submit, view). Needs the "
                             "admin token (PSSFARM_API_TOKEN).", no_args_is_help=True)


@users_app.command("add")
def add(name: Annotated[str, typer.Argument(help="lower-case letters, digits, . _ -")],
        role: Annotated[str, typer.Option(help="admin, submit (its own jobs) or view (reads everything)")] = "submit",
        max_running_jobs: Annotated[Optional[int], typer.Option(help="at most this many of its jobs rendering at once; more are held until one ends")] = None,
        api: ApiOption = None, token: TokenOption = None) -> None:
    """Make a user; prints its token, once (the farm keeps only its hash).

    Example: pssfarm users add alice --role submit --max-running-jobs 4
    """
    with farm_client(api, token) as client:
        made = client.add_user(name, role, max_running_jobs)
    typer.echo(f"user {made['name']} ({made['role']}): token {made['token']}\n"
               "  (shown this once: give it to them; `pssfarm users revoke` takes it back)")


@users_app.command("list")
def list_users(as_json: Annotated[bool, typer.Option("--json", help="as JSON")] = False,
               api: ApiOption = None, token: TokenOption = None) -> None:
    """Every user and its role (never a token).

    Example: pssfarm users list
    """
    with farm_client(api, token) as client:
        listed = client.users()
    if as_json:
        typer.echo(json.dumps(listed, indent=2))
        return
    for user in listed or []:
        cap = f", at most {user['max_running_jobs']} jobs rendering at once" if user.get("max_running_jobs") else ""
        typer.echo(f"{user['name']:20s} {user['role']}{cap}")
    if not listed:
        typer.echo("no users (the admin token is the farm's own; add one with `pssfarm users add NAME`)")


@users_app.command("revoke")
def revoke(name: str, api: ApiOption = None, token: TokenOption = None) -> None:
    """Delete a user and its token: refused from the next request on. Its jobs stay.

    Example: pssfarm users revoke alice
    """
    with farm_client(api, token) as client:
        client.revoke_user(name)
    typer.echo(f"user {name} revoked")


def register(app: typer.Typer) -> None:
    app.add_typer(users_app, name="users")
