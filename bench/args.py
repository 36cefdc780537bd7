"""Arguments of the benchmark scripts (benchmarks/experiments/): scene parameters and resolutions.

The scripts take plain ``sys.argv`` words; a bad one exits with a line saying how to write it
(the ``pssfarm`` commands parse the same values in cli/parsing.py, with typer's errors).
"""

from __future__ import annotations


def parse_params(values: list[str] | None) -> dict[str, str]:
    """``["frame=3", "light=2"]`` -> {"frame": "3", "light": "2"}: scene ``<default>`` values."""
    params = {}
    for item in values or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"{item!r} is not KEY=VALUE (a scene <default>), e.g. frame=3")
        params[key] = value
    return params


def parse_resolution(value: str) -> tuple[int, int]:
    """``"320x180"`` -> (320, 180)."""
    try:
        width, height = (int(v) for v in value.lower().split("x"))
    except ValueError:
        raise SystemExit(f"{value!r} is not WIDTHxHEIGHT, e.g. 320x180") from None
    if width < 1 or height < 1:
        raise SystemExit(f"{value!r}: both sides must be at least 1 pixel")
    return width, height
