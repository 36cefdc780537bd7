"""The compositor process: turns "all tiles of frame F are in" into the frame's files.

It reads the frame stream through the ``compositors`` consumer group (so several
compositors may run; each frame is taken by one), assembles the frame with
compositor.assembly.assemble_frame, writes EXR, preview and stats into the job's
folder, then marks the frame done (and the job, after its last frame) and drops
the tile results from Redis. An entry whose compositor died is taken over after
the idle timeout; writing a frame twice gives the same files, and the frame is
counted once because the done-script only moves a frame out of ``compositing``.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import uuid

import redis

from services import keys
from compositor.assembly import assemble_frame, write_frame
from services.farm import Farm, job_dir
from services.jobs import JobRecord, JobStatus, lua
from services.notify import Notifier
from services.outages import REDIS_OUTAGES, disk_full, redis_outage, unless_redis_full
from services.queue import ensure_group
from services.tile_result import TileResult

log = logging.getLogger("pssfarm.compositor")


class FrameDeferred(RuntimeError):
    """A frame that cannot be written now (its disk is full): its entry stays pending, its tiles in
    Redis, and the job says why (``warning``) until it is written."""

# KEYS: job, counters, frame stream; ARGV: frame, now, group, message id, frames in job
_FRAME_DONE = lua("""
local status = redis.call('HGET', KEYS[1], 'status')
local fstatus = 'frame:' .. ARGV[1] .. ':status'
local outcome = 'skipped'
if status == '$job_running' and redis.call('HGET', KEYS[1], fstatus) == '$frame_compositing' then
  redis.call('HSET', KEYS[1], fstatus, '$frame_done')
  redis.call('HDEL', KEYS[1], 'warning')  -- what held a frame up (a full disk) has passed
  redis.call('HINCRBY', KEYS[2], 'frames_done', 1)
  outcome = 'frame_done'
  if redis.call('HINCRBY', KEYS[1], 'frames_done', 1) >= tonumber(ARGV[5]) then
    redis.call('HSET', KEYS[1], 'status', '$job_done', 'finished_at', ARGV[2])
    redis.call('HINCRBY', KEYS[2], 'jobs_done', 1)
    outcome = 'job_done'
  end
end
redis.call('XACK', KEYS[3], ARGV[3], ARGV[4])
redis.call('XDEL', KEYS[3], ARGV[4])
return outcome
""")


class Compositor:
    def __init__(self, farm: Farm, name: str | None = None):
        self.farm = farm
        # (The random part: containers on the host's network share its name and run as PID 1.)
        self.name = name or f"compositor-{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:4]}"
        self._done = farm.redis.register_script(_FRAME_DONE)
        self._cursor = "0-0"
        self.idle_timeout_ms = int(farm.settings.task_idle_timeout_s * 1000)
        self._make_frame_stream()

    def _make_frame_stream(self) -> None:
        """The finished frames' stream and the compositors' group on it (not while Redis is full)."""
        unless_redis_full(lambda: ensure_group(self.farm.redis, keys.FRAME_STREAM, keys.COMPOSITOR_GROUP), log)

    def run(self, stop: threading.Event, block_ms: int = 1000) -> None:
        log.info("compositor %s waiting for frames", self.name)
        settings = self.farm.settings
        if settings.notify_secret:  # the jobs' notifications, sent from a thread of their own
            notifier = Notifier(self.farm.jobs, settings.notify_secret, settings.notify_retry_s, self.name)
            threading.Thread(target=notifier.run, args=(stop,), name="notifier", daemon=True).start()
        next_sweep = time.monotonic()
        while not stop.is_set():
            try:
                if time.monotonic() >= next_sweep:
                    self.sweep_jobs()
                    self.sweep_scenes()
                    next_sweep = time.monotonic() + self.farm.settings.scene_gc_interval_s
                self.step(block_ms)
            except REDIS_OUTAGES as exc:
                log.warning("%s; retrying in 2 s", redis_outage(exc))
                stop.wait(2.0)
            except FrameDeferred as exc:
                log.warning("%s; trying again in %.0f s", exc, self.idle_timeout_ms / 1000)
                stop.wait(2.0)
            except redis.ResponseError as exc:
                if "NOGROUP" not in str(exc):
                    raise
                log.warning("frame stream missing (%s); creating it again", exc)
                self._make_frame_stream()
                stop.wait(0.5)

    def sweep_jobs(self) -> list[str]:
        """Forget the jobs that ended more than ``job_retention_s`` ago (JobStore.collect_ended)."""
        retention_s = self.farm.settings.job_retention_s
        forgotten = self.farm.jobs.collect_ended(retention_s) if retention_s > 0 else []
        if forgotten:
            log.info("forgot %d job(s) that ended over %.0f s ago (their files stay)", len(forgotten), retention_s)
        return forgotten

    def sweep_scenes(self) -> list[str]:
        """Delete the stored scenes no live job uses (SceneStore.collect_garbage)."""
        def live(job_id: str) -> bool:
            try:
                return self.farm.jobs.status(job_id).active
            except LookupError:
                return False  # a job that was never created (its submit failed after the upload)

        deleted = self.farm.scenes.collect_garbage(live)
        if deleted:
            log.info("deleted %d stored scene(s) no live job uses", len(deleted))
        return deleted

    def step(self, block_ms: int = 1000) -> bool:
        """Composite at most one frame; False when none was waiting. (First, go on with the jobs
        that wait on others, if any: JobStore.release_waiting.)"""
        r = self.farm.redis
        if r.scard(keys.WAITING_JOBS):
            for job_id, outcome in self.farm.jobs.release_waiting(self.farm.queue).items():
                log.info("job %s: the jobs it runs after %s", job_id,
                         "are done: its tiles are queued" if outcome == "queued" else "did not all finish: failed")
        self._cursor, entries, *_ = r.xautoclaim(keys.FRAME_STREAM, keys.COMPOSITOR_GROUP, self.name,
                                                 self.idle_timeout_ms, start_id=self._cursor, count=1)
        entries = [e for e in entries if e and e[1]]
        if not entries:
            reply = r.xreadgroup(keys.COMPOSITOR_GROUP, self.name, {keys.FRAME_STREAM: ">"}, count=1,
                                 block=block_ms)
            entries = reply[0][1] if reply else []
        if not entries:
            return False
        message_id, fields = entries[0]
        self.composite(message_id, fields["job"], int(fields["frame"]))
        return True

    def composite(self, message_id: str, job_id: str, frame: int) -> None:
        jobs = self.farm.jobs
        try:
            record = jobs.record(job_id)
        except LookupError:
            record = None  # the job is gone: just drop the entry
        if record is not None and jobs.status(job_id) == JobStatus.running:
            try:
                self._write(record, frame)
            except REDIS_OUTAGES:
                # Redis unreachable or full mid-frame (a partition, a restart): the frame is not at
                # fault. Its entry stays pending on this compositor and is taken again once idle
                # (step's XAUTOCLAIM); writing it again gives the same files.
                raise
            except Exception as exc:  # noqa: BLE001 - any other failure fails the frame, with its text
                if disk_full(exc):  # the same: the tiles stay in Redis until there is space
                    folder = job_dir(self.farm.settings.data_dir, job_id)
                    message = (f"frame {frame} cannot be written to {folder}: its disk is full ({exc}); its tiles "
                               "are kept and it is written once there is space")
                    jobs.warn(job_id, message)
                    raise FrameDeferred(f"job {job_id}: {message}") from exc
                log.exception("compositing job %s frame %d failed", job_id, frame)
                jobs.fail(job_id, f"frame {frame}: compositing failed: {exc}", frame)
        frames = len(record.frames) if record is not None else 1
        outcome = self._done(keys=[keys.job(job_id), keys.COUNTERS, keys.FRAME_STREAM],
                             args=[frame, time.time(), keys.COMPOSITOR_GROUP, message_id, frames])
        if record is not None:
            jobs.purge_tiles(record, [frame])
            if outcome == "job_done":
                jobs.purge_reused_guides(record)
        log.info("job %s frame %d: %s", job_id, frame, outcome)

    def _write(self, record: JobRecord, frame: int) -> None:
        tiles = record.tiles(frame)
        with self.farm.redis_bin.pipeline(transaction=False) as pipe:
            for tile in tiles:
                pipe.hget(keys.tile_result(record.id, frame, tile.index), "data")
            blobs = pipe.execute()
        missing = [t.index for t, b in zip(tiles, blobs) if b is None]
        if missing:
            raise RuntimeError(f"the results of tiles {missing[:10]} are missing from Redis (was it flushed?)")
        results = [TileResult.from_bytes(b) for b in blobs]
        width, height = record.sizes[frame]
        assembled = assemble_frame(width, height, results)
        rgb, spp, variance, rows = assembled
        state = self.farm.jobs.get(record.id)
        spec = record.spec
        attributes = {
            "pssfarm_job": record.id,
            "pssfarm_frame": frame,
            "pssfarm_spp": spec.spp,
            "pssfarm_integrator": spec.integrator,
            "pssfarm_guiding": spec.guiding.model_dump() if spec.guided else {"enabled": False},
            "pssfarm_preset": spec.guiding.preset if spec.guided else "none",
            "pssfarm_params": record.frame_params(frame),
            "pssfarm_seed": record.seed,
            "pssfarm_scene_sha256": record.scene.sha256,
            # Summed over tiles (worker seconds), and wall-clock since the job's first tile was claimed.
            "pssfarm_render_time_s": float(sum(r.timings.get("total_s", 0.0) for r in results)),
            "pssfarm_wall_time_s": float(time.time() - (state.started_at or record.created_at)),
        }
        planned = {r.timings["planned_spp"] for r in results if "planned_spp" in r.timings}
        if spec.time_limit_s is not None and planned:
            # The frame's spp came from its time budget (worker/engine/frame_budget.py): what it decided.
            attributes.update(pssfarm_spp=max(planned), pssfarm_time_limit_s=spec.time_limit_s)
        write_frame(job_dir(self.farm.settings.data_dir, record.id), frame, rgb, spp, variance, rows,
                    attributes=attributes, half=record.half, compression=record.compression, alpha=assembled.alpha,
                    aovs=assembled.aovs, denoise=spec.denoise, adaptive=spec.noise_threshold is not None)
