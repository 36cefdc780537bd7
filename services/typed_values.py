"""The values people type for a render, parsed once for every front end: ``WIDTHxHEIGHT`` and
scene parameters ``KEY=VALUE``.

Each raises ValueError with a line saying how to write the value; the command line turns it into
typer's usage error (cli/parsing.py), the benchmark scripts into an exit (bench/args.py).
"""

from __future__ import annotations


def parse_resolution(value: str, example: str = "320x180") -> tuple[int, int]:
    """``"320x180"`` -> (320, 180); ``example`` is how the error says to write it."""
    try:
        width, height = (int(v) for v in value.lower().split("x"))
    except ValueError:
        raise ValueError(f"{value!r} is not WIDTHxHEIGHT; use e.g. {example}") from None
    if width < 1 or height < 1:
        raise ValueError(f"{value!r}: both sides must be at least 1 pixel")
    return width, height


def parse_params(values: list[str] | None, example: str = "frame=3") -> dict[str, str]:
    """``["frame=3", "light=2"]`` -> {"frame": "3", "light": "2"}: scene ``<default>`` values."""
    params = {}
    for item in values or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"{item!r} is not KEY=VALUE (a scene <default>); use e.g. {example}")
        params[key] = value
    return params
