"""A frame's preview while it renders: the tiles done so far, the rest a grey checkerboard.

Each done tile's own estimate (``TileResult.rgb``, before the film filter's blending across
tiles, so seams may show where the final frame has none) is placed where the tile lies; the
exposure comes from the done tiles alone (their 99th luminance percentile maps to white, as the
final preview's does), so the picture does not darken or brighten much as tiles come in.
"""

from __future__ import annotations

import io

import numpy as np
import redis
from PIL import Image

from services import keys
from services.imageio import tonemap
from services.jobs import JobRecord
from services.tile_result import TileResult

#: The checkerboard's squares, in pixels, and their two greys.
CHECKER_PX = 8
CHECKER_GREYS = (40, 64)
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def live_preview(client: redis.Redis, record: JobRecord, frame: int) -> tuple[bytes, int]:
    """(PNG bytes, tiles shown) of ``frame`` as it stands. ``client``: a binary Redis client."""
    width, height = record.sizes[frame]
    tiles = record.tiles(frame)
    done = sorted(int(i) for i in client.smembers(keys.frame_done(record.id, frame)))
    with client.pipeline(transaction=False) as pipe:
        for index in done:
            pipe.hget(keys.tile_result(record.id, frame, index), "data")
        results = pipe.execute()
    rgb = np.zeros((height, width, 3), np.float32)
    shown = np.zeros((height, width), bool)
    for index, data in zip(done, results):
        if data is None:  # composited and dropped meanwhile
            continue
        tile = tiles[index]
        rows, cols = slice(tile.y0, tile.y0 + tile.height), slice(tile.x0, tile.x0 + tile.width)
        rgb[rows, cols] = TileResult.from_bytes(data).rgb
        shown[rows, cols] = True
    lum = np.nan_to_num(rgb[shown].astype(np.float64)) @ LUMINANCE
    white = np.percentile(lum, 99) if lum.size else 0.0
    image = tonemap(rgb, 1.0 / white if white > 0 else 1.0)
    y, x = np.mgrid[0:height, 0:width]
    checker = np.where((y // CHECKER_PX + x // CHECKER_PX) % 2 == 0, *CHECKER_GREYS).astype(np.uint8)
    image[~shown] = checker[~shown, None]
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    return buffer.getvalue(), int(sum(1 for d in results if d is not None))
