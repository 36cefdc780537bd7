"""Arguments of the benchmark scripts (benchmarks/experiments/): scene parameters, resolutions, scene items.

The scripts take plain ``sys.argv`` words; a bad one exits with services/typed_values.py's line
saying how to write it (the ``pssfarm`` commands parse them there too, with typer's errors).
"""

from __future__ import annotations

from services import typed_values


def parse_params(values: list[str] | None) -> dict[str, str]:
    """``["frame=3", "light=2"]`` -> {"frame": "3", "light": "2"}: scene ``<default>`` values."""
    try:
        return typed_values.parse_params(values)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None


def parse_resolution(value: str) -> tuple[int, int]:
    """``"320x180"`` -> (320, 180)."""
    try:
        return typed_values.parse_resolution(value)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None


def parse_scene_item(item: str) -> tuple[str, tuple[int, int], dict[str, str]]:
    """``"SCENE.xml:320x180:frame=5,light=2"`` (the parameters optional) -> (scene, resolution, params)."""
    scene, res, *rest = item.split(":")
    return scene, parse_resolution(res), parse_params(rest[0].split(",") if rest else None)
