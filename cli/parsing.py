"""Parsing of the command-line values shared by several ``pssfarm`` commands.

Each raises ``typer.BadParameter`` (exit code 2) with a line saying how to write the value.
"""

from __future__ import annotations

import typer


def parse_resolution(value: str | None, option: str = "--res") -> tuple[int, int] | None:
    """``"320x180"`` -> (320, 180); None stays None (the scene's film size)."""
    if value is None:
        return None
    try:
        width, height = (int(v) for v in value.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"{value!r} is not WIDTHxHEIGHT; use e.g. {option} 320x180",
                                 param_hint=option) from None
    if width < 1 or height < 1:
        raise typer.BadParameter(f"{value!r}: both sides must be at least 1 pixel", param_hint=option)
    return width, height


def parse_params(values: list[str] | None) -> dict[str, str]:
    """``["frame=3", "light=2"]`` -> {"frame": "3", "light": "2"}: scene ``<default>`` values."""
    params = {}
    for item in values or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise typer.BadParameter(f"{item!r} is not KEY=VALUE (a scene <default>); use e.g. --param frame=3",
                                     param_hint="--param")
        params[key] = value
    return params
