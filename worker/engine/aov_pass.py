"""A tile's first-hit channels (AOVs): albedo, normals, depth, position, uv.

Mitsuba's own ``aov`` integrator renders them, through a tracer of its own (its kernel is a camera
ray and one intersection, no path), at ``RenderSpec.aov_samples`` samples per pixel, seeded from
(job, frame, tile, "aov") like every other pass, so a tile's AOVs are the same bits on any worker.
Its samples are weighed by the film's filter as the beauty's are (``film_filter.ChannelSums``):
the tile returns the weighted sums over itself and the filter's margin, and the compositor adds
the tiles' blocks and divides by the summed weights, as ``hdrfilm`` develops an ``aov`` render.
A pixel's AOV is the filter-weighted mean over its samples, with 0 for samples that hit nothing
(Mitsuba's convention). Nothing of this runs when a job asks for no AOV.
"""

from __future__ import annotations

import numpy as np

from services.render_spec import AOVS, Tile, aov_channel_names
from worker.engine.sample_layout import derive_seed

# Samples per wavefront: a tile's AOV pass goes in bands of rows of at most this many.
MAX_AOV_WAVEFRONT = 1 << 21


class AovPass:
    """Renders the AOVs ``names`` of tiles of one loaded scene (``FrameRenderer.aov_pass``)."""

    def __init__(self, mi, scene, sensor, sampler, frame_size: tuple[int, int], names: list[str],
                 film_filter, freeze: bool = True):
        from worker.engine.wavefront import WavefrontTracer

        self.names = list(names)
        self.channels = aov_channel_names(self.names)
        self.film_filter = film_filter
        self.integrator = mi.load_dict({"type": "aov",
                                        "aovs": ",".join(f"{n}:{AOVS[n].mitsuba_type}" for n in self.names)})
        if len(self.integrator.aov_names()) != len(self.channels):  # (a Mitsuba that names them otherwise)
            raise RuntimeError(f"Mitsuba's aov integrator gives {self.integrator.aov_names()} for {self.names}")
        self.tracer = WavefrontTracer(scene, sensor, self.integrator, sampler, frame_size, freeze=freeze)

    def render(self, tile: Tile, spp: int, seed_key: tuple):
        """The tile's AOV samples splatted: a ``film_filter.ChannelSums`` over the tile and margin."""
        from worker.engine.film_filter import ChannelSums

        sums = ChannelSums(self.film_filter, tile.width, tile.height, len(self.channels))
        rows = max(1, MAX_AOV_WAVEFRONT // (tile.width * spp))
        for y in range(0, tile.height, rows):
            height = min(rows, tile.height - y)
            seed = derive_seed(*seed_key, tile.index, "aov", y)
            out = self.tracer.trace(tile.x0, tile.y0 + y, tile.width, height, spp, seed & 0xFFFFFFFF)
            values = np.where(np.isfinite(out.aovs), out.aovs, 0.0).astype(np.float32)
            sums.add_rows(y, values, spp, out.film_offset)
        return sums
