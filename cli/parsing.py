"""Parsing of the command-line values shared by several ``pssfarm`` commands.

Each raises ``typer.BadParameter`` (exit code 2) with services/typed_values.py's line saying how
to write the value.
"""

from __future__ import annotations

import typer

from services import typed_values


def parse_resolution(value: str | None, option: str = "--res") -> tuple[int, int] | None:
    """``"320x180"`` -> (320, 180); None stays None (the scene's film size)."""
    if value is None:
        return None
    try:
        return typed_values.parse_resolution(value, example=f"{option} 320x180")
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint=option) from None


def parse_params(values: list[str] | None) -> dict[str, str]:
    """``["frame=3", "light=2"]`` -> {"frame": "3", "light": "2"}: scene ``<default>`` values."""
    try:
        return typed_values.parse_params(values, example="--param frame=3")
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--param") from None
