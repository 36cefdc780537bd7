"""Frame assembly (pure) and the compositor service, with TileResults made from numpy arrays."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services import keys
from compositor.assembly import AssemblyError, assemble_frame, frame_paths, write_frame
from compositor.service import Compositor
from services.farm import job_dir
from services.imageio import read_exr
from services.jobs import FrameStatus, JobStatus
from services.render_spec import Tile, split_tiles
from tests.services.farm_helpers import fake_result, make_record


def test_assemble_frame_places_every_tile_and_keeps_one_row_per_region():
    tiles = split_tiles(40, 20, 16)  # 3 x 2 tiles, the last column and row partial
    results = [fake_result(t) for t in reversed(tiles)]  # any order
    rgb, spp, variance, rows = assemble_frame(40, 20, results)
    assert rgb.shape == (20, 40, 3) and rgb.dtype == np.float32
    assert spp.dtype == np.uint32 and variance.dtype == np.float32
    for t in tiles:
        assert (rgb[t.y0:t.y0 + t.height, t.x0:t.x0 + t.width] == 1.0 + t.index).all()
    assert [r["tile"] for r in rows] == [t.index for t in tiles]
    assert rows[0]["tile_total_s"] == 0.25 and rows[0]["zero_radiance_ratio_per_iteration"] == [0.9, 0.5]


def test_assemble_frame_rejects_gaps_overlaps_and_strays():
    tiles = split_tiles(32, 16, 16)
    with pytest.raises(AssemblyError, match="uncovered"):
        assemble_frame(32, 16, [fake_result(tiles[0])])
    with pytest.raises(AssemblyError, match="overlaps"):
        assemble_frame(32, 16, [fake_result(tiles[0]), fake_result(Tile(1, 8, 0, 16, 16))])
    with pytest.raises(AssemblyError, match="outside"):
        assemble_frame(32, 16, [fake_result(Tile(0, 24, 0, 16, 16))])


def test_write_frame_writes_exr_preview_and_stats(tmp_path):
    tiles = split_tiles(32, 18, 16)
    rgb, spp, variance, rows = assemble_frame(32, 18, [fake_result(t) for t in tiles])
    paths = write_frame(tmp_path, 7, rgb, spp, variance, rows, {"pssfarm_job": "j1", "pssfarm_guiding": {"a": 1}},
                        half=True)
    assert paths == frame_paths(tmp_path, 7) and paths.exr.name == "frame_0007.exr"
    channels, header = read_exr(paths.exr)
    # (OpenEXR's Python binding reads the R, G, B channels back as one "RGB" array.)
    assert {"RGB", "variance", "spp"} <= channels.keys()
    assert channels["RGB"].dtype == np.float16 and channels["RGB"].shape == (18, 32, 3)
    assert header["pssfarm_job"] == "j1" and json.loads(header["pssfarm_guiding"]) == {"a": 1}
    stats = json.loads(paths.stats.read_text())
    assert len(stats["tiles"]) == 4 and stats["summary"]["zero_radiance_ratio_last_iteration"] == 0.5
    assert stats["regions"]["count"] == 4 and paths.regions.is_file()
    assert paths.preview.stat().st_size > 0


def test_compositor_writes_the_frame_and_finishes_the_job(farm):
    import OpenEXR

    record = make_record(frames=(1, 2)).model_copy(update={"compression": "piz"})
    farm.jobs.create(record, farm.queue)
    compositor = Compositor(farm, "c1")
    while (task := farm.queue.next_task("w1", block_ms=10)) is not None:
        _, token = farm.queue.claim(task, "w1")
        farm.queue.submit(task, token, "w1", fake_result(task.tile, value=task.frame).to_bytes())
    assert compositor.step(block_ms=10) and compositor.step(block_ms=10)
    assert not compositor.step(block_ms=10)
    state = farm.jobs.get(record.id)
    assert state.status == JobStatus.done and state.frames_done == 2
    assert all(f.status == FrameStatus.done for f in state.frames)
    for frame in (1, 2):
        channels, header = read_exr(frame_paths(job_dir(farm.settings.data_dir, record.id), frame).exr)
        assert channels["RGB"].shape == (18, 32, 3) and channels["RGB"][0, 0, 0] == frame
        assert header["pssfarm_frame"] == frame and header["pssfarm_job"] == record.id
        # The job's EXR compression, and the render's provenance.
        assert header["compression"] == OpenEXR.PIZ_COMPRESSION
        assert header["pssfarm_preset"] == "relay" and header["pssfarm_software"].startswith("pssfarm ")
        # The tile results are dropped from Redis once the frame is written.
        assert not farm.redis.exists(keys.tile_result(record.id, frame, 0))


def test_the_compositor_sweeps_the_scenes_of_ended_jobs_and_keeps_those_of_live_ones(farm):
    """Real Redis: a job's scene stays while it runs and goes once the job is done (grace 0)."""
    from tests.services.test_scene_store import _stored

    farm.scenes.grace_s = 0.0
    record = make_record(frames=(1,))
    farm.jobs.create(record, farm.queue)
    running = _stored(farm, "running", record.id)
    ended = _stored(farm, "ended", "a-job-that-was-never-created")
    compositor = Compositor(farm, "c1")
    assert compositor.sweep_scenes() == [ended.sha256]   # the queued job's scene stays
    while (task := farm.queue.next_task("w1", block_ms=10)) is not None:
        _, token = farm.queue.claim(task, "w1")
        farm.queue.submit(task, token, "w1", fake_result(task.tile, value=1).to_bytes())
    assert compositor.step(block_ms=10) and farm.jobs.status(record.id) == JobStatus.done
    assert compositor.sweep_scenes() == [running.sha256]


def test_a_compositor_that_loses_redis_mid_frame_leaves_the_frame_pending_and_writes_it_later(farm):
    """Redis unreachable while the tiles are read (a partition, a restart) is not the frame's
    fault: the job must not fail; the frame's entry stays pending and is composited once Redis
    answers again. The tiles' client is pointed at a port where nothing listens (connection refused)."""
    import redis

    from tests.conftest import free_port

    record = make_record(frames=(1,))
    farm.jobs.create(record, farm.queue)
    while (task := farm.queue.next_task("w1", block_ms=10)) is not None:
        _, token = farm.queue.claim(task, "w1")
        farm.queue.submit(task, token, "w1", fake_result(task.tile, value=3.0).to_bytes())
    compositor = Compositor(farm, "c1")
    compositor.idle_timeout_ms = 0  # take the pending entry again at once
    [(_, [(message_id, fields)])] = farm.redis.xreadgroup(keys.COMPOSITOR_GROUP, "c1", {keys.FRAME_STREAM: ">"})
    reachable, farm.redis_bin = farm.redis_bin, redis.Redis(port=free_port())
    with pytest.raises(redis.ConnectionError):
        compositor.composite(message_id, fields["job"], int(fields["frame"]))
    assert farm.jobs.status(record.id) == JobStatus.running and farm.jobs.get(record.id).errors == []
    farm.redis_bin = reachable
    assert compositor.step(block_ms=10)  # the pending entry, taken again
    assert farm.jobs.get(record.id).status == JobStatus.done
    channels, _ = read_exr(frame_paths(job_dir(farm.settings.data_dir, record.id), 1).exr)
    assert channels["RGB"][0, 0, 0] == 3.0
