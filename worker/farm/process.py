"""The farm worker: takes tile tasks from the queue, renders them, publishes the results.

One worker process renders one tile at a time with all its Dr.Jit threads::

    loop:  task  = queue.next_task()        (a stale task taken over first, then the highest lane)
           token = queue.claim(task)        (fencing token; skips tiles of ended jobs)
           result = FrameRenderer(...).render_tile(tile, seed_key=(seed, frame))
           queue.submit(task, token, result) (rejected if another worker took the tile over)

A heartbeat thread renews the claim on the tile being rendered (Dr.Jit releases
the GIL while it renders, so the thread runs) and publishes the worker's state
for ``GET /workers``. Loaded scenes are kept per (scene, params, spec) in a
small LRU cache: the tiles of one frame share one FrameRenderer.

Stopping (SIGTERM or SIGINT): the worker takes no new tile and finishes the one
it renders if that takes less than ``grace_s``; otherwise, or on a second
signal, it hands the tile back to the queue (another worker takes it at once)
and exits.
"""

from __future__ import annotations

import bisect
import json
import logging
import os
import signal
import socket
import threading
import time
import traceback
import uuid
from collections import OrderedDict

import redis

from services import keys
from services.farm import Farm
from services.jobs import FrameStatus, JobRecord
from services.logs import tile_fields
from services.outages import REDIS_OUTAGES, redis_outage, unless_redis_full
from services.queue import ClaimOutcome, HeartbeatOutcome, SubmitOutcome, Task
from services.render_spec import reuse_key_frame
from services.tile_result import TileResult

log = logging.getLogger("pssfarm.worker")


#: The tile's job status is read from Redis at most this often while it renders.
STATUS_CHECK_S = 0.05
#: How long a worker waits after giving back a tile of a job it blocklisted.
BLOCKLISTED_PAUSE_S = 0.5
#: How long a rendered tile's submit is retried while Redis is unreachable.
SUBMIT_RETRY_S = 120.0


class PermanentTaskError(RuntimeError):
    """A failure that retrying cannot fix (the scene does not load): it fails the job at once."""


class FarmWorker:
    """Parameters: ``threads`` Dr.Jit threads (0 = all cores); ``cache_size`` loaded scenes kept;
    ``grace_s`` how long a stop request waits for the current tile before handing it back."""

    def __init__(self, farm: Farm, name: str | None = None, threads: int = 0, cache_size: int = 4,
                 grace_s: float = 30.0):
        self.farm = farm
        self.queue = farm.queue
        self.name = name or f"{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:4]}"
        self.threads = threads
        self.cache_size = cache_size
        self.grace_s = grace_s
        self.stop = threading.Event()
        self._beat_stop = threading.Event()
        # Heartbeats come several times per idle timeout, and at least every 5 s for /workers.
        self.heartbeat_s = min(farm.settings.task_idle_timeout_s / 4, 5.0)
        self._renderers: OrderedDict[tuple, object] = OrderedDict()
        self._records: OrderedDict[str, JobRecord] = OrderedDict()
        self._lock = threading.Lock()
        self._current: tuple[Task, str] | None = None  # (task, token) being rendered
        # Set when the tile being rendered is no longer ours to finish (its job ended, or another
        # worker took it over): its next wavefront does not start (FrameRenderer.interruptible).
        self._called_off = threading.Event()
        self._status_checked_at = 0.0
        self._current_since = 0.0
        self._tiles_done = 0
        self._samples_done = 0      # samples of its accepted tiles (their timings say)
        self._render_seconds = 0.0  # ... and the seconds they took: the heartbeat's samples per second
        self._started_at = time.time()
        self._stop_signals = 0
        # Jobs whose tiles failed here again and again (worker_blocklist_after in a row): this
        # worker leaves their tiles to the others (a broken GPU, a driver the scene trips).
        self._failures_in_a_row: dict[str, int] = {}
        self._blocklisted: set[str] = set()
        from worker.farm.shared_frame_guide import SharedFrameGuides
        # The learning lock outlives a few missed heartbeats, as a tile's claim does.
        self.frame_guides = SharedFrameGuides(farm.redis_bin, self.name, lock_ttl_s=farm.settings.task_idle_timeout_s)

    # ---------------------------------------------------------------- run ---
    def run(self) -> None:
        from worker.engine.mitsuba_env import init_mitsuba

        settings = self.farm.settings
        init_mitsuba(settings.variant, self.threads)  # fails here, with what to install, not mid-job
        unless_redis_full(self.queue.ensure_groups, log)
        beat = threading.Thread(target=self._heartbeat_loop, name="heartbeat", daemon=True)
        beat.start()
        log.info("worker %s ready (%s, %s threads)", self.name, settings.variant, self.threads or "all")
        try:
            while not self.stop.is_set():
                try:
                    task = self.queue.next_task(self.name, block_ms=1000)
                    if task is not None:
                        self._work(task)
                except REDIS_OUTAGES as exc:
                    # Redis restarting, cut off or full: the tile (if any) goes stale and is taken
                    # over; try again shortly.
                    log.warning("%s; retrying in 2 s", redis_outage(exc))
                    self.stop.wait(2.0)
                except redis.ResponseError as exc:
                    if "NOGROUP" not in str(exc):
                        raise
                    # The streams were deleted (Redis flushed or restarted without its data): recreate them.
                    log.warning("task streams missing (%s); creating them again", exc)
                    unless_redis_full(self.queue.ensure_groups, log)
                    self.stop.wait(0.5)
        finally:
            self._beat_stop.set()
            beat.join(timeout=10)
            try:
                self.queue.forget_consumer(self.name)
                self.farm.redis.delete(keys.worker(self.name))
            except redis.RedisError as exc:  # the liveness key expires by itself anyway
                log.warning("could not unregister from Redis: %s", exc)
            log.info("worker %s stopped after %d tiles", self.name, self._tiles_done)

    def _work(self, task: Task) -> None:
        from worker.engine.tile_runner import SceneError
        from worker.engine.wavefront import WavefrontInterrupted

        if task.job_id in self._blocklisted:
            self.queue.give_back(task)
            self.stop.wait(BLOCKLISTED_PAUSE_S)  # (else it would read the entry it gave back at once)
            return
        outcome, value = self.queue.claim(task, self.name)
        if outcome != ClaimOutcome.ok:
            log.info("job %s frame %d tile %d: %s (%s)", task.job_id, task.frame, task.tile.index,
                     outcome.value, value, extra=tile_fields(task))
            return
        token = value
        with self._lock:
            self._current, self._current_since = (task, token), time.time()
            self._called_off.clear()
        try:
            started = time.perf_counter()
            try:
                result = self._render(task)
            except WavefrontInterrupted:
                outcome = self.queue.abandon(task)
                log.info("job %s frame %d tile %d: stopped mid-render (%s)", task.job_id, task.frame,
                         task.tile.index, "the job ended" if outcome == "inactive" else "taken over",
                         extra=tile_fields(task))
                return
            except (PermanentTaskError, SceneError) as exc:
                log.error("job %s frame %d: %s", task.job_id, task.frame, exc, extra=tile_fields(task))
                self.queue.fail(task, token, self.name, str(exc), permanent=True)
                return
            except redis.RedisError:
                raise
            except Exception as exc:  # noqa: BLE001 - a render failure is a failed attempt, with its text
                log.exception("job %s frame %d tile %d failed", task.job_id, task.frame, task.tile.index,
                              extra=tile_fields(task))
                outcome = self.queue.fail(task, token, self.name, _describe(exc))
                log.info("tile %d: %s", task.tile.index, outcome.value, extra=tile_fields(task))
                self._count_failure(task.job_id)
                return
            seconds = float(result.timings.get("total_s", time.perf_counter() - started))
            outcome = self._submit(task, token, result.to_bytes(), seconds)
            if outcome == SubmitOutcome.accepted:
                self._failures_in_a_row.pop(task.job_id, None)
                self._tiles_done += 1
                self._samples_done += int(result.timings.get("samples", 0))
                self._render_seconds += seconds
            log.info("job %s frame %d tile %d: %s in %.2f s%s", task.job_id, task.frame, task.tile.index,
                     outcome.value, seconds, " (taken over)" if task.reclaimed else "", extra=tile_fields(task))
        finally:
            with self._lock:
                self._current = None

    def _count_failure(self, job_id: str) -> None:
        """One more failed tile of ``job_id`` in a row here; at worker_blocklist_after, stop taking its tiles."""
        limit = self.farm.settings.worker_blocklist_after
        self._failures_in_a_row[job_id] = count = self._failures_in_a_row.get(job_id, 0) + 1
        if limit and count >= limit and job_id not in self._blocklisted:
            self._blocklisted.add(job_id)
            self.farm.redis.sadd(keys.job_blocklist(job_id), self.name)
            log.warning("job %s: %d of its tiles failed here in a row; this worker takes no more of them",
                        job_id, count)

    def _submit(self, task: Task, token: str, data: bytes, seconds: float):
        """Submit a rendered tile, retrying while Redis is unreachable (restarting) or full: the result
        is not lost with the connection. The fencing token keeps a late submit safe: if the
        tile was taken over meanwhile, it is refused as stale. Gives up after SUBMIT_RETRY_S."""
        deadline = time.monotonic() + SUBMIT_RETRY_S
        delay = 0.5
        while True:
            try:
                return self.queue.submit(task, token, self.name, data, seconds)
            except REDIS_OUTAGES as exc:
                if time.monotonic() + delay > deadline:
                    raise
                log.warning("submitting tile %d of job %s: %s; retrying in %.1f s",
                            task.tile.index, task.job_id, redis_outage(exc), delay)
                time.sleep(delay)
                delay = min(delay * 2, 5.0)

    # ------------------------------------------------------------- render ---
    def _record(self, job_id: str) -> JobRecord:
        record = self._records.get(job_id)
        if record is None:
            record = self._records[job_id] = self.farm.jobs.record(job_id)
            while len(self._records) > 64:
                self._records.popitem(last=False)
        return record

    def _render(self, task: Task) -> TileResult:
        record = self._record(task.job_id)
        spec = record.frame_spec(task.frame)
        params = record.frame_params(task.frame)
        renderer = self._renderer(record, spec, params)
        if (renderer.width, renderer.height) != (task.frame_width, task.frame_height):
            raise PermanentTaskError(
                f"the scene renders {renderer.width}x{renderer.height} pixels but the job was tiled for "
                f"{task.frame_width}x{task.frame_height}; set spec.resolution explicitly")
        seed_key = (record.seed, task.frame)
        with renderer.interruptible(lambda: self._tile_called_off(task)):
            plan = None
            if spec.time_limit_s is not None:  # the frame's spp, decided once (worker/engine/frame_budget.py)
                plan = self._frame_plan(record, task, renderer, seed_key)
            spp, learn_budget = (None, None) if plan is None else (plan.spp, plan.learn_budget)
            frame_guide = None
            if renderer.frame_scoped_world:  # every tile of the frame starts from the frame's guide
                frame_guide = self._frame_guide(record, task, renderer, seed_key, learn_budget)
            result = renderer.render_tile(task.tile, seed_key=seed_key, spp=spp, frame_guide=frame_guide)
        if plan is not None:
            result.timings.update(plan.timings())
        return result

    def _frame_plan(self, record: JobRecord, task: Task, renderer, seed_key: tuple):
        """The frame's time-budget plan: made by the first worker to get here (the pilot and the
        frame's learning pass render on this worker, the others wait), read by every other tile."""
        from services.farm import live_workers
        from worker.engine.frame_budget import farm_parallelism, plan_frame

        def make_plan():
            # The frame's clock starts when this worker claimed the tile (time.time() then).
            started = time.perf_counter() - (time.time() - self._current_since)
            own = self._state("rendering")
            workers = live_workers(self.farm.redis)
            if not any(w.get("name") == self.name for w in workers):  # (before its first heartbeat)
                workers.append(own)
            plan = plan_frame(renderer, seed_key, renderer.spec.time_limit_s, farm_parallelism(workers, own), started,
                              learn=lambda budget: self._frame_guide(record, task, renderer, seed_key, budget))
            log.info("job %s frame %d: %d spp fit in %.1f s (guide budget %s, parallelism %.2f, predicted %.1f s; "
                     "pilot rungs %s)", task.job_id, task.frame, plan.spp, plan.limit_s, plan.learn_budget,
                     plan.parallelism, plan.predicted_s,
                     ", ".join(f"{r.spp} spp {r.serial_s:.2f} + {r.parallel_s:.2f} s" for r in plan.rungs),
                     extra=tile_fields(task))
            return plan

        return self.frame_guides.plan(task.job_id, task.frame, make_plan)

    def _frame_guide(self, record: JobRecord, task: Task, renderer, seed_key: tuple, spp: int | None = None):
        """The frame's world guide: learnt by one worker and shared (worker.farm.shared_frame_guide);
        with ``reuse``, its group's key frame's, refreshed over this frame (worker/engine/frame_guide.py).
        ``spp``: the guide's budget where a time limit decided it (never with reuse: RenderSpec)."""
        guiding = renderer.spec.guiding
        if guiding.reuse == "none":
            meanwhile = None
            if spp is None and self.farm.settings.worker_learn_ahead:
                meanwhile = lambda: self._learn_ahead_safely(record, task)  # noqa: E731
            return self.frame_guides.get(task.job_id, task.frame, renderer, seed_key, spp=spp, meanwhile=meanwhile)
        key = reuse_key_frame(record.frames, task.frame, guiding.reuse_frames, guiding.reuse_key)
        key_seed = (record.seed, key)

        def learn_key_guide():
            # The key frame's own scene (its parameters may move things) learns it.
            key_renderer = renderer if key == task.frame else self._renderer(
                record, record.frame_spec(key), record.frame_params(key))
            return key_renderer.frame_guide(key_seed, key_frame=True)

        def key_guide():
            return self.frame_guides.get(task.job_id, key, renderer, key_seed, learn=learn_key_guide)

        if key == task.frame:
            return key_guide()
        return self.frame_guides.get(task.job_id, task.frame, renderer, seed_key,
                                     learn=lambda: renderer.reused_frame_guide(seed_key, key_guide()))

    def _learn_ahead_safely(self, record: JobRecord, task: Task) -> None:
        """:meth:`_learn_ahead`, whose failure is never this tile's: a next frame whose scene does
        not load, say, fails its own tiles when they come. (A cancelled job, or Redis gone, ends
        this tile too, as they would have while it waited.)"""
        from worker.engine.wavefront import WavefrontInterrupted

        try:
            self._learn_ahead(record, task)
        except (WavefrontInterrupted, redis.RedisError):
            raise
        except Exception:  # noqa: BLE001 - an optimisation that failed: the tile goes on
            log.exception("job %s frame %d: learning the next frame's guide ahead failed; that frame's "
                          "own tiles will learn it", record.id, task.frame, extra=tile_fields(task))

    def _learn_ahead(self, record: JobRecord, task: Task) -> None:
        """While another worker learns this frame's guide: learn the guide of the job's next
        frame, if no tile of it has been claimed and no worker learns it (a plain frame guide:
        no time limit, no reuse). The tile in hand stays claimed (the heartbeat keeps it) and
        the learning stops within a pass if its job ends."""
        following = bisect.bisect_right(record.frames, task.frame)  # (the job's frames are sorted)
        if following == len(record.frames):
            return
        frame = record.frames[following]
        spec = record.frame_spec(frame)
        if spec.time_limit_s is not None or spec.guiding.reuse != "none":
            return
        if self.farm.redis.hget(keys.job(record.id), f"frame:{frame}:status") != FrameStatus.queued.value:
            return  # its tiles are being rendered (their guide exists or is being learnt), or it ended
        renderer = self._renderer(record, spec, record.frame_params(frame))
        if not renderer.frame_scoped_world:
            return
        started = time.perf_counter()
        # (Where the scene parameters of both frames agree, this is the tile's own renderer: the
        # block nests in the tile's, which it leaves as it was.)
        with renderer.interruptible(lambda: self._tile_called_off(task)):
            learnt = self.frame_guides.learn_ahead(record.id, frame, renderer, (record.seed, frame))
        if learnt:
            log.info("job %s frame %d: learnt frame %d's guide ahead, in %.2f s, while another worker "
                     "learnt this frame's", record.id, task.frame, frame, time.perf_counter() - started,
                     extra=tile_fields(task))

    def _tile_called_off(self, task: Task) -> bool:
        """Asked before each wavefront of the tile: has its job ended (cancelled, failed) or has
        the heartbeat found the tile taken over? The job's status is read at most every
        ``STATUS_CHECK_S`` (a pass is longer than that); an unreachable Redis says no (the
        heartbeat and the takeover deal with it)."""
        if self._called_off.is_set():
            return True
        now = time.monotonic()
        if now - self._status_checked_at < STATUS_CHECK_S:
            return False
        self._status_checked_at = now
        try:
            if not self.farm.jobs.status(task.job_id).active:
                self._called_off.set()
        except LookupError:  # the job is gone altogether
            self._called_off.set()
        except redis.RedisError:
            return False
        return self._called_off.is_set()

    def _renderer(self, record: JobRecord, spec, params: dict[str, str]):
        """The FrameRenderer of (scene, params, spec), loaded once and kept in a small LRU cache."""
        key = (record.scene.sha256, tuple(sorted(params.items())), spec.model_dump_json())
        renderer = self._renderers.get(key)
        if renderer is not None:
            self._renderers.move_to_end(key)
            return renderer
        from worker.engine.tile_runner import FrameRenderer, SceneError

        try:
            path = self.farm.scenes.local_path(record.scene)
            # confine_to: the worker loads only the upload's own files (services.scene_paths).
            renderer = FrameRenderer(str(path), spec, params, variant=self.farm.settings.variant,
                                     threads=self.threads, confine_to=self.farm.scenes.upload_folder(record.scene))
        except redis.RedisError:
            raise
        except SceneError:
            raise  # the renderer's own message says what is wrong with the scene
        except Exception as exc:  # noqa: BLE001 - a scene that does not load fails its job, with the reason
            raise PermanentTaskError(f"the scene {record.scene.name} does not load: {exc}") from exc
        self._renderers[key] = renderer
        while len(self._renderers) > self.cache_size:
            self._renderers.popitem(last=False)
        return renderer

    # ---------------------------------------------------------- heartbeat ---
    def _heartbeat_loop(self) -> None:
        while True:
            try:
                with self._lock:
                    current = self._current
                self.frame_guides.renew()
                if current is not None:
                    task, token = current
                    outcome = self.queue.heartbeat(task, token, self.name)
                    if outcome == HeartbeatOutcome.lost:
                        log.warning("tile %d of job %s was taken over by another worker: stopping it",
                                    task.tile.index, task.job_id)
                    if outcome != HeartbeatOutcome.ok:
                        with self._lock:
                            if self._current is current:
                                self._called_off.set()
                self._publish("stopping" if self.stop.is_set() else ("rendering" if current else "idle"))
            except redis.RedisError as exc:
                log.warning("heartbeat failed: %s", exc)
            if self._beat_stop.wait(self.heartbeat_s):
                return

    def _state(self, status: str) -> dict:
        """What ``GET /workers`` shows of this worker (and time budgets count: host, cores, threads)."""
        with self._lock:
            current, since = self._current, self._current_since
        state = {"name": self.name, "host": socket.gethostname(), "pid": os.getpid(), "status": status,
                 "variant": self.farm.settings.variant, "threads": self.threads, "cores": os.cpu_count() or 1,
                 "tags": sorted(self.queue.tags),
                 "tiles_done": self._tiles_done, "samples_done": self._samples_done,
                 "render_seconds": self._render_seconds, "started_at": self._started_at, "last_seen": time.time()}
        if current is not None:
            task, _ = current
            state.update(job=task.job_id, frame=task.frame, tile=task.tile.index, tile_started_at=since)
        return state

    def _publish(self, status: str) -> None:
        state = self._state(status)
        ttl = max(int(self.heartbeat_s * 4), 5)
        with self.farm.redis.pipeline(transaction=False) as pipe:
            pipe.set(keys.worker(self.name), json.dumps(state), ex=ttl)
            pipe.sadd(keys.WORKER_INDEX, self.name)
            pipe.execute()

    # --------------------------------------------------------------- stop ---
    def request_stop(self) -> None:
        """First call: finish the current tile (at most grace_s), then exit. Second call: hand back now."""
        self._stop_signals += 1
        self.stop.set()
        with self._lock:
            current = self._current
        if current is None:
            return
        if self._stop_signals > 1:
            self._hand_back_and_exit(current)
            return
        log.info("stopping: finishing tile %d (handing it back if it takes over %.1f s)",
                 current[0].tile.index, self.grace_s)

        def deadline():
            time.sleep(self.grace_s)
            with self._lock:
                still = self._current
            if still is current:
                self._hand_back_and_exit(current)

        threading.Thread(target=deadline, daemon=True).start()

    def _hand_back_and_exit(self, current: tuple[Task, str]) -> None:
        task, token = current
        try:
            handed = self.queue.hand_back(task, token, self.name)
            log.info("handed tile %d of job %s back to the queue (%s)", task.tile.index, task.job_id,
                     "requeued" if handed else "already finished")
            self.farm.redis.delete(keys.worker(self.name))
        finally:
            # The render cannot be interrupted from Python; the process ends here.
            os._exit(0)


def handle_stop_signals(worker: FarmWorker) -> None:
    """Route SIGTERM and SIGINT to ``worker.request_stop``, also while a tile renders.

    Python runs signal handlers only between bytecodes of the main thread, which
    sits in a long render call. But its C-level handler writes each signal's
    number to the "wakeup fd" at once, whichever thread the signal lands on; a
    watcher thread reads them from there. (Call from the main thread.)
    """
    wanted = {signal.SIGTERM, signal.SIGINT}
    reader, writer = socket.socketpair()
    writer.setblocking(False)
    signal.set_wakeup_fd(writer.fileno(), warn_on_full_buffer=False)
    for signum in wanted:
        signal.signal(signum, lambda *_: None)  # the watcher acts; the main thread just carries on

    def watch():
        while True:
            for signum in reader.recv(64):
                if signum in wanted:
                    log.info("received %s", signal.Signals(signum).name)
                    worker.request_stop()

    threading.Thread(target=watch, name="signals", daemon=True).start()
    worker._signal_sockets = (reader, writer)  # keep them open for the life of the process


def _describe(exc: BaseException) -> str:
    """An error's type and message, plus where it happened (the innermost frame), for the API."""
    frames = traceback.extract_tb(exc.__traceback__)
    where = f" (at {os.path.basename(frames[-1].filename)}:{frames[-1].lineno})" if frames else ""
    return f"{type(exc).__name__}: {exc}{where}"
