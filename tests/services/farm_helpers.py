"""Helpers for farm tests that need no renderer: job records and TileResults made from numpy arrays."""

from __future__ import annotations

import time

import numpy as np

from services.jobs import JobRecord, SceneRef, new_job_id
from services.render_spec import RenderSpec, Tile
from services.tile_result import TileResult


def make_record(frames=(1,), size=(32, 18), tile_size=16, priority="normal", **spec) -> JobRecord:
    job_id = new_job_id()
    return JobRecord(
        id=job_id, created_at=time.time(), frames=list(frames),
        spec=RenderSpec(spp=4, tile_size=tile_size, **spec), sizes={f: size for f in frames},
        priority=priority, seed=job_id,
        scene=SceneRef(sha256="0" * 64, kind="xml", entry="scene.xml", name="scene.xml", param_names=["frame"]))


def fake_result(tile: Tile, value: float = 1.0) -> TileResult:
    """A TileResult whose pixels say which tile they came from."""
    rgb = np.full((tile.height, tile.width, 3), value + tile.index, np.float32)
    return TileResult(tile=tile, rgb=rgb, spp=np.full((tile.height, tile.width), 4, np.uint32),
                      variance=np.full((tile.height, tile.width), 0.01 * tile.index, np.float32),
                      regions=[{"region": 0, "x0": tile.x0, "y0": tile.y0,
                                "zero_radiance_ratio_per_iteration": [0.9, 0.5]}],
                      timings={"total_s": 0.25})
