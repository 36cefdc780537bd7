"""Reading and writing frames: OpenEXR (the product) and a tonemapped PNG preview.

A frame EXR holds the film's colour channels (R, G, B by default; with its ``pixel_format``
R, G, B, A or Y (A) or X, Y, Z (A): services.film_format) in float32, or half when asked, ``variance``
(the variance of each pixel's mean, from its own samples) and ``spp`` (samples
that reached the pixel), plus pssfarm header attributes (job id, frame, spp,
guiding settings as JSON, render time, the software that rendered it), ZIP-compressed unless
asked otherwise (:data:`COMPRESSIONS`, OpenEXR's own names).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import OpenEXR
from PIL import Image


# OpenEXR's compression methods by their names in the OpenEXR documentation (lossless: none,
# rle, zips, zip, piz; lossy for float data: pxr24, b44, b44a, dwaa, dwab).
COMPRESSIONS = {"none": OpenEXR.NO_COMPRESSION, "rle": OpenEXR.RLE_COMPRESSION, "zips": OpenEXR.ZIPS_COMPRESSION,
                "zip": OpenEXR.ZIP_COMPRESSION, "piz": OpenEXR.PIZ_COMPRESSION, "pxr24": OpenEXR.PXR24_COMPRESSION,
                "b44": OpenEXR.B44_COMPRESSION, "b44a": OpenEXR.B44A_COMPRESSION,
                "dwaa": OpenEXR.DWAA_COMPRESSION, "dwab": OpenEXR.DWAB_COMPRESSION}


def software() -> str:
    """What rendered a frame, for its header: pssfarm, Mitsuba and Dr.Jit with their versions."""
    from importlib.metadata import PackageNotFoundError, version

    def of(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "unknown"

    return f"pssfarm {of('pssfarm')} (Mitsuba {of('mitsuba')}, Dr.Jit {of('drjit')})"


def write_exr(path: str | Path, rgb: np.ndarray, variance: np.ndarray, spp: np.ndarray,
              attributes: dict | None = None, half: bool = False, compression: str = "zip",
              alpha: np.ndarray | None = None, pixel_format: str = "rgb",
              layers: dict[str, np.ndarray] | None = None) -> None:
    """Write a frame. ``rgb`` (linear sRGB) is (H, W, 3); ``variance``, ``spp`` and ``alpha``
    (None: opaque) are (H, W); ``pixel_format`` one of services.film_format.CHANNELS' names
    decides the colour channels; ``compression`` one of :data:`COMPRESSIONS`. ``layers`` maps
    more channels, named ``layer.channel`` as OpenEXR's layers are (``albedo.R``, ``depth.Z``,
    ``denoised.G``), to (H, W) arrays: in the colour channels' type, except the AOVs that keep
    float32 (``services.render_spec.AOVS``: depth, position)."""
    from services.render_spec import AOVS
    from services.film_format import CHANNELS, film_channels

    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be (height, width, 3), got {rgb.shape}")
    if compression not in COMPRESSIONS:
        raise ValueError(f"EXR compression {compression!r}: choose from {', '.join(COMPRESSIONS)}")
    if pixel_format not in CHANNELS:
        raise ValueError(f"pixel format {pixel_format!r}: choose from {', '.join(CHANNELS)}")
    dtype = np.float16 if half else np.float32
    header = {"compression": COMPRESSIONS[compression], "type": OpenEXR.scanlineimage}
    for key, value in (attributes or {}).items():
        # EXR attributes are typed; nested values travel as JSON strings.
        header[key] = value if isinstance(value, (str, int, float)) else json.dumps(value, sort_keys=True)
    channels = {name: np.ascontiguousarray(values, dtype=dtype)
                for name, values in film_channels(rgb, alpha, pixel_format).items()}
    channels.update({
        "variance": np.ascontiguousarray(variance, dtype=np.float32),
        "spp": np.ascontiguousarray(spp, dtype=np.float32),
    })
    for name, values in (layers or {}).items():
        layer = name.split(".", 1)[0]
        if "." not in name or name in channels:
            raise ValueError(f"layer channel {name!r} must be 'layer.channel' and not one of {sorted(channels)}")
        if np.shape(values) != np.shape(rgb)[:2]:
            raise ValueError(f"layer channel {name!r} is {np.shape(values)}, the frame {np.shape(rgb)[:2]}")
        keeps_float32 = layer in AOVS and AOVS[layer].float32
        channels[name] = np.ascontiguousarray(values, dtype=np.float32 if keeps_float32 else dtype)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.exr")
    try:
        OpenEXR.File(header, channels).write(str(tmp))
    except BaseException:
        tmp.unlink(missing_ok=True)  # (a full disk: what was written of it only takes space)
        raise
    tmp.replace(path)  # readers never see a half-written file


def read_exr(path: str | Path) -> tuple[dict[str, np.ndarray], dict]:
    """Channels by name (``R``, ``G``, ``B`` are also returned stacked as ``RGB``, a layer's
    ``albedo.R``, ``albedo.G``, ``albedo.B`` also as ``albedo``) and the header."""
    with OpenEXR.File(str(path)) as exr:
        channels = {name: np.array(ch.pixels) for name, ch in exr.channels().items()}
        header = dict(exr.header())
    # The OpenEXR 3 binding groups R, G, B (and A) into one "RGB" ("RGBA") channel on reading, and
    # a layer's (albedo.R, albedo.G, albedo.B) into one "albedo"; give both views.
    for grouped in [name for name, values in channels.items() if values.ndim == 3]:
        values = channels[grouped]
        if len(grouped) > 1 and grouped.isupper() and values.shape[-1] == len(grouped):
            names = list(grouped)
        elif values.shape[-1] in (3, 4):
            names = [f"{grouped}.{c}" for c in "RGBA"[:values.shape[-1]]]
        else:
            continue
        for index, name in enumerate(names):
            channels.setdefault(name, values[..., index])
    if {"R", "G", "B"} <= channels.keys():
        channels.setdefault("RGB", np.stack([channels["R"], channels["G"], channels["B"]], axis=-1))
    return channels, header


def tonemap(rgb: np.ndarray, exposure: float | None = None) -> np.ndarray:
    """Linear RGB to 8-bit sRGB. Without an exposure, the 99th luminance percentile maps to white."""
    rgb = np.nan_to_num(np.asarray(rgb, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0).clip(0, None)
    if exposure is None:
        lum = rgb @ np.array([0.2126, 0.7152, 0.0722])
        white = np.percentile(lum, 99) if lum.size else 1.0
        exposure = 1.0 / white if white > 0 else 1.0
    x = (rgb * exposure).clip(0, 1)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return (srgb * 255 + 0.5).astype(np.uint8)


#: A perceptual ramp (dark blue -> purple -> orange -> pale yellow, after matplotlib's "magma").
HEATMAP_RAMP = np.array([[0, 0, 4], [81, 18, 124], [183, 55, 121], [252, 137, 97], [252, 253, 191]], dtype=np.float64)


def heatmap(values: np.ndarray) -> np.ndarray:
    """(H, W) values -> (H, W, 3) uint8 colours of :data:`HEATMAP_RAMP`, its ends at the values'
    minimum and maximum (one colour if they are all equal)."""
    values = np.asarray(values, dtype=np.float64)
    low, high = float(values.min()), float(values.max())
    t = (values - low) / (high - low) if high > low else np.zeros_like(values)
    position = t * (len(HEATMAP_RAMP) - 1)
    index = np.minimum(position.astype(int), len(HEATMAP_RAMP) - 2)
    frac = (position - index)[..., None]
    colour = HEATMAP_RAMP[index] * (1 - frac) + HEATMAP_RAMP[index + 1] * frac
    return (colour + 0.5).astype(np.uint8)


def write_heatmap_png(path: str | Path, values: np.ndarray) -> None:
    """A heat map of (H, W) values as a PNG (the spp of adaptive sampling)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(heatmap(values)).save(path)


def write_preview_png(path: str | Path, rgb: np.ndarray, exposure: float | None = None) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(tonemap(rgb, exposure)).save(path)
