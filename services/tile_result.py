"""What a rendered tile hands back: pixels, per-pixel sample counts and variances, and statistics.

The same object travels from a worker to the compositor through Redis, so it can
turn itself into bytes (an ``.npz`` archive plus JSON stats) and back, losslessly.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field

import numpy as np

from services.render_spec import Tile

#: Tile timings that describe the frame, not the tile (every tile of a frame has the same: the film's filter and
#: relay preset's decision, worker/engine/frame_guide.py): whoever sums tile timings over a frame, or
#: summarises its stats, takes these from one tile.
FRAME_DECISION_KEYS = ("renders_as", "world_zero_ratio", "light_gain", "direction_gain", "direction_cost",
                       "learning_spp_in_image", "world_guide_reused", "scene_skips", "film_filter",
                       "film_pixel_format", "film_component_format")


@dataclass
class TileResult:
    tile: Tile
    rgb: np.ndarray        # (height, width, 3) float32: the tile's own estimate of its pixels
    spp: np.ndarray        # (height, width) uint32: samples that went into each pixel
    variance: np.ndarray   # (height, width) float32: variance of each pixel's mean (luminance, box)
    regions: list[dict] = field(default_factory=list)  # one stats record per guiding region
    timings: dict = field(default_factory=dict)        # seconds: compile, render, tree, total
    # What the compositor adds up (worker/engine/film_filter.py): the film filter's weighted sums of the
    # tile's samples over the tile and a margin of ``margin`` pixels on every side, (height + 2
    # margin, width + 2 margin, 3) and (height + 2 margin, width + 2 margin), float32. None: the
    # box filter's, ``rgb`` with weight 1.
    rgb_sum: np.ndarray | None = None
    weight_sum: np.ndarray | None = None
    margin: int = 0
    # The film's alpha (1 where the camera ray hit the scene): the tile's own estimate (height,
    # width) and its weighted sums over the block, as rgb and rgb_sum. None: opaque.
    alpha: np.ndarray | None = None
    alpha_sum: np.ndarray | None = None
    # The AOVs (worker/engine/aov_pass.py): their EXR channel names, their filter-weighted sums over the
    # block (height + 2 margin, width + 2 margin, channels) and the sums of their weights (their
    # own samples, not the beauty's). None: the job asked for none.
    aov_channels: list[str] | None = None
    aov_sum: np.ndarray | None = None
    aov_weight_sum: np.ndarray | None = None

    def sums(self) -> tuple[np.ndarray, np.ndarray]:
        """(rgb_sum, weight_sum) as the compositor adds them."""
        if self.rgb_sum is None:
            return self.rgb, np.ones(self.rgb.shape[:2], np.float32)
        return self.rgb_sum, self.weight_sum

    def alpha_sums(self) -> np.ndarray:
        """alpha's weighted sums over the block, as the compositor adds them (opaque: the weights)."""
        if self.alpha_sum is not None:
            return self.alpha_sum
        if self.alpha is not None and self.rgb_sum is None:
            return self.alpha
        return self.sums()[1]

    def to_bytes(self) -> bytes:
        buffer = io.BytesIO()
        meta = {"tile": self.tile.__dict__, "regions": self.regions, "timings": self.timings,
                "margin": self.margin, "aov_channels": self.aov_channels}
        sums = {} if self.rgb_sum is None else {"rgb_sum": self.rgb_sum, "weight_sum": self.weight_sum}
        sums.update({name: value for name, value in (("alpha", self.alpha), ("alpha_sum", self.alpha_sum),
                                                     ("aov_sum", self.aov_sum), ("aov_weight_sum", self.aov_weight_sum))
                     if value is not None})
        np.savez(buffer, rgb=self.rgb, spp=self.spp, variance=self.variance, **sums,
                 meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))
        return buffer.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> "TileResult":
        with np.load(io.BytesIO(data)) as archive:
            meta = json.loads(archive["meta"].tobytes().decode())
            sums = {name: archive[name] for name in ("rgb_sum", "weight_sum", "alpha", "alpha_sum", "aov_sum",
                                                     "aov_weight_sum") if name in archive}
            return cls(tile=Tile(**meta["tile"]), rgb=archive["rgb"], spp=archive["spp"],
                       variance=archive["variance"], regions=meta["regions"], timings=meta["timings"],
                       margin=int(meta.get("margin", 0)), aov_channels=meta.get("aov_channels"), **sums)


def develop(value_sum: np.ndarray, weight_sum: np.ndarray) -> np.ndarray:
    """Pixel values from weighted sums, as Mitsuba develops a film: sum / weight, 0 where the
    weight is 0; ``value_sum`` is (H, W, channels) or (H, W) like ``weight_sum``."""
    has = weight_sum != 0.0
    safe = np.where(has, weight_sum, 1.0)
    if value_sum.ndim > weight_sum.ndim:
        has, safe = has[..., None], safe[..., None]
    return np.where(has, value_sum / safe, 0.0)
