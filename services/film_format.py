"""The film's pixel and component formats: which channels, of which type, the frame's EXR holds.

Mitsuba's ``hdrfilm`` writes ``pixel_format`` (``rgb``, ``rgba``, ``luminance`` = ``y``,
``luminance_alpha`` = ``ya``, ``xyz``, ``xyza``) as the EXR channels R, G, B (A), Y (A) or
X, Y, Z (A), in ``component_format`` (``float16`` by default, ``float32``, ``uint32``). Its Python
binding does not expose either, but prints both (``pixel_format = rgba,``), so they are read from
the film's description; a film that prints neither is taken as ``rgb`` in ``float16``, hdrfilm's
defaults.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

# The channel names of each pixel format, as hdrfilm names them.
CHANNELS = {"rgb": ("R", "G", "B"), "rgba": ("R", "G", "B", "A"), "y": ("Y",), "ya": ("Y", "A"),
            "xyz": ("X", "Y", "Z"), "xyza": ("X", "Y", "Z", "A")}
# Linear sRGB (Rec. 709 primaries, D65) to CIE XYZ, as Mitsuba's srgb_to_xyz; its middle row is
# the luminance the Y channels hold.
SRGB_TO_XYZ = np.array([[0.412453, 0.357580, 0.180423],
                        [0.212671, 0.715160, 0.072169],
                        [0.019334, 0.119193, 0.950227]])


@dataclass(frozen=True)
class FilmFormat:
    pixel_format: str = "rgb"
    component_format: str = "float16"

    @classmethod
    def of_film(cls, film) -> "FilmFormat":
        text = str(film)
        pixel = re.search(r"pixel_format\s*=\s*(\w+)", text)
        component = re.search(r"component_format\s*=\s*(\w+)", text)
        pixel_format = pixel.group(1).lower() if pixel else "rgb"
        return cls(pixel_format if pixel_format in CHANNELS else "rgb",
                   component.group(1).lower() if component else "float16")

    @property
    def channels(self) -> tuple[str, ...]:
        return CHANNELS.get(self.pixel_format, CHANNELS["rgb"])

    @property
    def half(self) -> bool:
        """Whether the colour channels are half floats (float16; uint32 is written as float32:
        a radiance frame is not an integer image)."""
        return self.component_format == "float16"


def film_channels(rgb: np.ndarray, alpha: np.ndarray | None, pixel_format: str) -> dict[str, np.ndarray]:
    """The colour channels of ``pixel_format`` from a frame's linear sRGB (H, W, 3) and alpha
    (H, W; None: opaque), by name."""
    names = CHANNELS.get(pixel_format, CHANNELS["rgb"])
    if names[0] == "R":
        colour = rgb
    elif names[0] == "Y":
        colour = (rgb @ SRGB_TO_XYZ[1])[..., None]
    else:
        colour = rgb @ SRGB_TO_XYZ.T
    channels = {name: colour[..., index] for index, name in enumerate(names) if name != "A"}
    if "A" in names:
        channels["A"] = np.ones(rgb.shape[:2]) if alpha is None else alpha
    return channels
