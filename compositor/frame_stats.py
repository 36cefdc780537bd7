"""A frame's statistics on disk: a small JSON document, and its regions' values as columns.

A 1920x1080 frame has 8160 guiding regions (16x16 pixels each, several iterations each); as one
JSON object per region, with its tile's fields repeated in every one, its stats were 17 MB
(BENCHMARKS.md). So they are written in two files:

- ``frame_NNNN.stats.json``: the frame (``frame``, ``width``, ``height``, ``attributes``,
  ``summary``), one object per **tile** (``tiles``: its index, rectangle and the tile's own
  numbers, timings and the frame's decisions, each once), and ``regions``: the name of the
  columns file, the number of regions and the columns' names;
- ``frame_NNNN.regions.npz``: one array per **region field**, one value per region, in tile
  then region order (NumPy's compressed ``.npz``, no pickles: ``np.load`` reads it).

A region's nested fields become flat columns: ``tree.depth``, ``iterations[1].samples``; a
list's length is a column of its own (``iterations#``), so rows are rebuilt exactly
(:func:`read_region_rows`). Numbers are float64 (exact for the integers here) with NaN for a
missing value or None, flags int8 with -1 for None, text as fixed-width strings; the kinds are
the ``__kinds__`` entry (JSON). ``zero_radiance_ratio_per_iteration`` is not stored: it is the
``iterations``' own ratios, put back by the reader.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

KINDS_ENTRY = "__kinds__"
#: Derived from ``iterations``: not stored, rebuilt by :func:`read_region_rows`.
DERIVED = ("zero_radiance_ratio_per_iteration",)


def regions_path(stats_path: str | Path) -> Path:
    """The columns file beside a ``frame_NNNN.stats.json``."""
    stats_path = Path(stats_path)
    return stats_path.with_name(stats_path.name.removesuffix(".stats.json") + ".regions.npz")


# ------------------------------------------------------------- tiles, regions ---
#: The fields of a stats row that are its tile's (compositor.assembly.assemble_frame): the rest
#: are the region's.
TILE_PREFIX = "tile_"


def split_rows(rows: list[dict]) -> tuple[list[dict], list[dict]]:
    """The compositor's rows (one per tile and region, the tile's fields in each) as one object
    per tile (``tile``, ``x0``, ``y0``, ``width``, ``height``, its numbers without the ``tile_``
    prefix, ``regions``: how many) and one per region (its own fields and ``tile``)."""
    tiles: dict[int, dict] = {}
    regions = []
    for row in rows:
        index = row["tile"]
        if index not in tiles:
            tiles[index] = {"tile": index, **{k.removeprefix(TILE_PREFIX): v for k, v in row.items()
                                              if k.startswith(TILE_PREFIX)}, "regions": 0}
        if row.get("region") is None:
            continue
        tiles[index]["regions"] += 1
        regions.append({"tile": index, **{k: v for k, v in row.items() if not k.startswith(TILE_PREFIX)}})
    return list(tiles.values()), regions


def read_stats(stats_path: str | Path) -> dict:
    """A frame's stats document (``frame_NNNN.stats.json``)."""
    return json.loads(Path(stats_path).read_text())


def is_legacy(document: dict) -> bool:
    """A frame written before the regions had a file of their own: its rows are in the JSON."""
    return "rows" in document and "tiles" not in document


def tiles_and_columns(stats_path: str | Path) -> tuple[dict, list[dict], dict[str, np.ndarray], dict[str, str]]:
    """(document, tiles, region columns, their kinds) of a frame, whichever way it was written."""
    document = read_stats(stats_path)
    if is_legacy(document):
        tiles, regions = split_rows(document["rows"])
        return document, tiles, *columns_of(regions)
    if not document["regions"]["count"]:
        return document, document["tiles"], {}, {}
    return document, document["tiles"], *read_columns(Path(stats_path).with_name(document["regions"]["file"]))


def frame_rows(stats_path: str | Path) -> list[dict]:
    """The compositor's rows again, one per (tile, region) with its tile's fields prefixed
    ``tile_`` (a tile without regions: one row, ``region`` None): for readers that want the
    regions with their tiles, such as the benchmarks."""
    document = read_stats(stats_path)
    if is_legacy(document):
        return document["rows"]
    tiles = {t["tile"]: {"tile": t["tile"], **{TILE_PREFIX + k: v for k, v in t.items() if k not in ("tile", "regions")}}
             for t in document["tiles"]}
    rows, seen = [], set()
    for region in read_region_rows(Path(stats_path).with_name(document["regions"]["file"])):
        seen.add(region["tile"])
        rows.append({**tiles[region["tile"]], **region})
    rows.extend({**tile, "region": None} for index, tile in tiles.items() if index not in seen)
    return sorted(rows, key=lambda r: (r["tile"], -1 if r["region"] is None else r["region"]))


# ----------------------------------------------------------------- flattening ---
def _flatten(value, prefix: str, out: dict) -> None:
    if isinstance(value, dict):
        for key, item in value.items():
            _flatten(item, f"{prefix}.{key}" if prefix else key, out)
    elif isinstance(value, (list, tuple)):
        out[f"{prefix}#"] = len(value)
        for index, item in enumerate(value):
            _flatten(item, f"{prefix}[{index}]", out)
    else:
        out[prefix] = value


def _kind(values: list) -> str:
    present = [v for v in values if v is not None]
    if all(isinstance(v, (bool, np.bool_)) for v in present):
        return "bool"
    if all(isinstance(v, str) for v in present):
        return "str"
    if all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in present):
        return "int"
    if all(isinstance(v, (int, float, np.integer, np.floating)) for v in present):
        return "float"
    raise TypeError(f"a statistics column mixes kinds: {sorted({type(v).__name__ for v in present})}")


def _column(values: list, kind: str) -> np.ndarray:
    if kind == "bool":
        return np.array([-1 if v is None else int(v) for v in values], np.int8)
    if kind == "str":
        return np.array(["" if v is None else v for v in values], dtype=np.str_)
    return np.array([math.nan if v is None else float(v) for v in values], np.float64)


def columns_of(region_rows: list[dict]) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """The regions' rows as columns and their kinds (module docstring), in memory."""
    flat = []
    for row in region_rows:
        out: dict = {}
        _flatten({k: v for k, v in row.items() if k not in DERIVED}, "", out)
        flat.append(out)
    names = sorted({name for row in flat for name in row})
    kinds = {name: _kind([row.get(name) for row in flat]) for name in names}
    # "None" vs absent: a field a row lacks (a tile without a tree) reads back as None.
    return {name: _column([row.get(name) for row in flat], kinds[name]) for name in names}, kinds


def write_regions(path: str | Path, region_rows: list[dict]) -> list[str]:
    """Write the regions' rows as columns (module docstring); returns the columns' names."""
    columns, kinds = columns_of(region_rows)
    names = list(columns)
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, **columns, **{KINDS_ENTRY: np.array(json.dumps(kinds))})
    tmp.replace(path)
    return names


def read_columns(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """The regions' columns and their kinds (``float``, ``int``, ``bool``, ``str``)."""
    with np.load(path, allow_pickle=False) as data:
        kinds = json.loads(str(data[KINDS_ENTRY]))
        return {name: data[name] for name in kinds}, kinds


# --------------------------------------------------------------- unflattening ---
def _value(array: np.ndarray, index: int, kind: str):
    item = array[index]
    if kind == "bool":
        return None if item < 0 else bool(item)
    if kind == "str":
        return str(item)
    if math.isnan(item):
        return None
    return int(item) if kind == "int" else float(item)


def _parse(name: str) -> list:
    """``iterations[1].samples`` -> ["iterations", 1, "samples"]; ``iterations#`` -> [..., "#"]."""
    parts: list = []
    for piece in name.split("."):
        while "[" in piece:
            head, _, rest = piece.partition("[")
            if head:
                parts.append(head)
            number, _, piece = rest.partition("]")
            parts.append(int(number))
        if piece.endswith("#"):
            parts.extend([piece[:-1], "#"] if piece[:-1] else ["#"])
        elif piece:
            parts.append(piece)
    return parts


def _assign(row: dict, parts: list, value) -> None:
    """Put ``value`` at ``parts`` in ``row``, making the dicts and lists on the way."""
    node = row
    for here, following in zip(parts, parts[1:]):
        if following == "#":
            return  # (a list's length: read_region_rows uses it once the list is built)
        if isinstance(node, list):
            while len(node) <= here:
                node.append(None)
        elif here not in node:
            node[here] = None
        if node[here] is None:  # (a field None in this row and nested in others: nested here)
            node[here] = [] if isinstance(following, int) else {}
        node = node[here]
    last = parts[-1]
    if isinstance(node, list):
        while len(node) <= last:
            node.append(None)
    elif last not in node:
        node[last] = None
    if value is not None or not isinstance(node[last], (dict, list)):  # never None over a container
        node[last] = value


def _none_if_empty(value):
    """A nested dict all of whose fields are None was None (or absent) when written."""
    if isinstance(value, dict):
        cleaned = {k: _none_if_empty(v) for k, v in value.items()}
        return None if all(v is None for v in cleaned.values()) else cleaned
    if isinstance(value, list):
        return [_none_if_empty(v) for v in value]
    return value


def read_region_rows(path: str | Path) -> list[dict]:
    """The regions' rows as the tile runner made them (compositor.assembly's region rows)."""
    columns, kinds = read_columns(path)
    count = len(next(iter(columns.values()))) if columns else 0
    parsed = {name: _parse(name) for name in columns}
    rows = []
    for index in range(count):
        row: dict = {}
        lengths = {}
        for name, array in columns.items():
            value = _value(array, index, kinds[name])
            if parsed[name][-1] == "#":
                lengths[tuple(parsed[name][:-1])] = value
            else:  # (None too: a nested dict of Nones only is made None below)
                _assign(row, parsed[name], value)
        for key, length in lengths.items():  # lists: exactly as long as written (None: was None)
            node = row
            for part in key[:-1]:
                node = node.setdefault(part, {}) if isinstance(node, dict) else node[part]
            if length is None:
                node[key[-1]] = None
            else:
                items = list(node.get(key[-1], [])) if isinstance(node, dict) else []
                node[key[-1]] = (items + [None] * length)[:length]
        for name in {p[0] for p in parsed.values()}:
            row.setdefault(name, None)
            row[name] = _none_if_empty(row[name])
        if "iterations" in row and row["iterations"] is not None:
            row["zero_radiance_ratio_per_iteration"] = [it.get("zero_radiance_ratio") if it else None
                                                         for it in row["iterations"]]
        rows.append(row)
    return rows
