"""Jobs: their statuses, the stored record, and the job store in Redis.

A job is one scene rendered over a list of frames with one RenderSpec. Its
record (``JobRecord``) is written once, as JSON, when the job is accepted; what
changes afterwards (status, counters, per-frame progress) lives in fields of the
same Redis hash and is only changed by the Lua scripts of services.queue and by
:meth:`JobStore.cancel`, so every transition is atomic::

    queued -> running -> done | failed | cancelled

``running`` starts when the first tile is claimed; ``done`` when the compositor
has written the last frame; ``failed`` when a tile failed ``max_attempts``
times (or its scene does not load); ``cancelled`` on request.
"""

from __future__ import annotations

import json
import re
import time
import uuid
from collections import Counter
from enum import Enum
from string import Template

import redis
from pydantic import BaseModel, Field

from services import keys
from services.render_spec import RenderSpec, Tile, reuse_key_frames, split_tiles, tile_count

MAX_FRAMES = 10_000
#: The largest frame number: frames go into the EXR header as a 32-bit signed int.
MAX_FRAME_NUMBER = 2**31 - 1
#: Only the newest tile errors are kept per job (the first failure's text is kept in ``error``).
MAX_ERRORS_KEPT = 50
#: How long a submission's Idempotency-Key remembers the job it created (a client's retries
#: come within minutes; a day covers a pipeline that retries after an outage).
SUBMISSION_TTL_S = 24 * 3600


class JobStatus(str, Enum):
    queued = "queued"
    running = "running"
    done = "done"
    failed = "failed"
    cancelled = "cancelled"

    @property
    def active(self) -> bool:
        return self in (JobStatus.queued, JobStatus.running)


#: The statuses of a job that ended without being done: a job ``after`` it can never render.
UNDONE_ENDS = (JobStatus.failed.value, JobStatus.cancelled.value)


class FrameStatus(str, Enum):
    queued = "queued"
    rendering = "rendering"      # at least one tile claimed
    compositing = "compositing"  # all tiles in, waiting for (or in) the compositor
    done = "done"                # EXR, preview and stats written
    failed = "failed"


class TileStatus(str, Enum):
    """Where one tile of a frame stands, as the monitor colours it (:meth:`JobStore.tile_states`)."""

    queued = "queued"        # waiting in its task stream, never failed
    rendering = "rendering"  # a worker owns it now
    retried = "retried"      # failed at least once and waits for another attempt
    done = "done"            # its result was accepted
    failed = "failed"        # failed, and the job failed (with it or with another tile)
    dropped = "dropped"      # the job ended (cancelled, or failed elsewhere) before the frame was composited


class Priority(str, Enum):
    """Each priority is its own task stream ("lane"); workers take from the highest lane first."""

    high = "high"
    normal = "normal"
    low = "low"


#: Lanes in the order workers look at them.
LANES = [Priority.high.value, Priority.normal.value, Priority.low.value]


class JobNotFound(LookupError):
    def __init__(self, job_id: str):
        super().__init__(f"Job {job_id!r} not found")


class JobNotActive(RuntimeError):
    """The job already ended, so it cannot be cancelled (or changed) any more."""


def lua(source: str) -> str:
    """Fill ``$queued``, ``$running``, ... in a Lua script, so statuses are spelled once (here)."""
    names = {f"job_{s.name}": s.value for s in JobStatus} | {f"frame_{s.name}": s.value for s in FrameStatus}
    return Template(source).substitute(names, max_errors=MAX_ERRORS_KEPT)


# --------------------------------------------------------------- frames ---
_RANGE = re.compile(r"^(\d+)(?:\s*-\s*(\d+)(?:\s*:\s*(\d+))?)?$")


def parse_frames(value: str | int | list[int]) -> list[int]:
    """``"1-24"``, ``"1-24:2"`` (every 2nd), ``"1,3,10-12"``, ``7`` or ``[1, 2, 5]`` -> sorted frame numbers."""
    if isinstance(value, int):
        value = [value]
    if isinstance(value, list):
        frames = list(value)
    else:
        frames = []
        for part in str(value).split(","):
            match = _RANGE.match(part.strip())
            if not match:
                raise ValueError(
                    f"frames {value!r}: {part.strip()!r} is not a frame range; "
                    "use e.g. \"1-24\", \"1-24:2\" (every 2nd frame), \"1,3,5\" or a JSON list [1, 2, 3]")
            first = int(match.group(1))
            last = int(match.group(2)) if match.group(2) is not None else first
            step = int(match.group(3)) if match.group(3) is not None else 1
            if last < first or step < 1:
                raise ValueError(f"frames {value!r}: in {part.strip()!r} the range must go up with a step >= 1")
            if (last - first) // step + 1 > MAX_FRAMES:
                raise ValueError(f"frames {value!r}: at most {MAX_FRAMES} frames per job")
            frames.extend(range(first, last + 1, step))
    if not frames:
        raise ValueError("frames is empty: give at least one frame, e.g. \"1\"")
    if any(f < 0 for f in frames):
        raise ValueError(f"frames {value!r}: frame numbers must be >= 0")
    if any(f > MAX_FRAME_NUMBER for f in frames):
        raise ValueError(f"frames {value!r}: frame numbers must be <= {MAX_FRAME_NUMBER} (the EXR header "
                         "stores the frame number as a 32-bit integer)")
    if len(set(frames)) != len(frames):
        raise ValueError(f"frames {value!r}: a frame appears twice")
    if len(frames) > MAX_FRAMES:
        raise ValueError(f"frames {value!r}: at most {MAX_FRAMES} frames per job")
    return sorted(frames)


# --------------------------------------------------------------- record ---
class SceneRef(BaseModel):
    """Where a job's scene is: content-addressed in the scene store (services.scene_store)."""

    sha256: str
    kind: str              # "zip" or "xml"
    entry: str             # the scene XML's path inside the upload
    name: str              # the uploaded file name, for people
    param_names: list[str] = Field(default_factory=list)  # <default> names and $references in the XML


class JobRecord(BaseModel):
    """Everything needed to render a job, fixed when the job is accepted."""

    id: str
    name: str | None = None
    created_at: float
    frames: list[int]
    spec: RenderSpec                                   # as submitted (resolution may be None)
    sizes: dict[int, tuple[int, int]]                  # frame -> (width, height) its tiles cover
    params: dict[str, str] = Field(default_factory=dict)
    per_frame: dict[int, dict[str, str]] = Field(default_factory=dict)
    half: bool | None = None                           # None: the film's component_format
    compression: str = "zip"                           # the EXR's (services.imageio.COMPRESSIONS)
    priority: Priority = Priority.normal
    seed: str                                          # seed_key = (seed, frame); the job id unless given
    scene: SceneRef
    scene_report: dict | None = None                   # what loading the scene at submit told (scene_probe)
    after: list[str] = Field(default_factory=list)     # ids of the jobs it runs after (JobStore.release_waiting)
    notify: dict | None = None                         # {"url", "events"}: services.notify
    requires: list[str] = Field(default_factory=list)  # worker tags its tiles need (keys.pool_of)
    owner: str = "admin"                               # the user who submitted it (services.users)

    def frame_params(self, frame: int) -> dict[str, str]:
        """Scene ``<default>`` values for one frame: params, the frame's overrides, then ``frame``."""
        values = dict(self.params)
        values.update(self.per_frame.get(frame, {}))
        if "frame" in self.scene.param_names:
            values["frame"] = str(frame)
        return values

    def frame_spec(self, frame: int) -> RenderSpec:
        """The spec a worker renders this frame with: the resolution is pinned to the tiled size."""
        return self.spec.model_copy(update={"resolution": tuple(self.sizes[frame])})

    def tiles(self, frame: int) -> list[Tile]:
        width, height = self.sizes[frame]
        return split_tiles(width, height, self.spec.tile_size)

    def tile_count(self, frame: int) -> int:
        """len(self.tiles(frame)), without building them (job states read it for every frame)."""
        return tile_count(*self.sizes[frame], self.spec.tile_size)

    @property
    def tiles_total(self) -> int:
        return sum(self.tile_count(f) for f in self.frames)


def new_job_id() -> str:
    return uuid.uuid4().hex[:16]


# ---------------------------------------------------------------- state ---
class FrameProgress(BaseModel):
    frame: int
    status: FrameStatus
    tiles_done: int
    tiles_total: int


class TileError(BaseModel):
    frame: int
    tile: int
    attempt: int
    worker: str
    error: str
    time: float


class TileProgress(BaseModel):
    index: int
    x0: int
    y0: int
    width: int
    height: int
    status: TileStatus
    failures: int = Field(0, description="failed attempts (a done tile with failures was retried)")
    worker: str | None = Field(None, description="the worker rendering it now")


class JobState(BaseModel):
    """A job as read back: its record plus where it stands."""

    record: JobRecord
    status: JobStatus
    error: str | None = None
    warning: str | None = None  # what holds the job up now (a frame its full disk cannot take)
    waiting_on: list[str] = Field(default_factory=list)  # the jobs of ``after`` not done yet, while it waits
    held: str | None = None  # why it waits for its owner's cap (max_running_jobs), while it does
    notifications: list[dict] = Field(default_factory=list)  # its notify deliveries and their outcomes
    blocklist: list[str] = Field(default_factory=list)  # workers that stopped taking its tiles (they kept failing)
    started_at: float | None = None
    finished_at: float | None = None
    tiles_done: int = 0
    tiles_total: int = 0
    frames_done: int = 0
    frames: list[FrameProgress] = Field(default_factory=list)
    errors: list[TileError] = Field(default_factory=list)

    def frames_by_status(self) -> dict[str, int]:
        """How many of the job's frames are in each status."""
        return dict(Counter(f.status.value for f in self.frames))


_CANCEL = lua("""
local status = redis.call('HGET', KEYS[1], 'status')
if not status then return {0, 'missing'} end
if status ~= '$job_queued' and status ~= '$job_running' then return {0, status} end
redis.call('HSET', KEYS[1], 'status', '$job_cancelled', 'finished_at', ARGV[1])
return {1, '$job_cancelled'}
""")

_FAIL = lua("""
local status = redis.call('HGET', KEYS[1], 'status')
if status ~= '$job_queued' and status ~= '$job_running' then return status end
redis.call('HSET', KEYS[1], 'status', '$job_failed', 'error', ARGV[1], 'finished_at', ARGV[2])
if ARGV[3] ~= '' then redis.call('HSET', KEYS[1], 'frame:' .. ARGV[3] .. ':status', '$frame_failed') end
return '$job_failed'
""")


def held_message(owner: str, cap: int) -> str:
    """What a job held for its owner's cap shows (``held``)."""
    return (f"held: user {owner} has {cap} job{'s' if cap != 1 else ''} rendering, its most at once "
            "(max_running_jobs); it starts when one of them ends")


def _executed(pipe, outcome: str | None) -> str | None:
    """Run the MULTI in ``pipe``: ``outcome`` if it went through, None if a watched key changed
    (another caller released the job, it was cancelled, or another of its owner's jobs took the place)."""
    try:
        pipe.execute()
    except redis.WatchError:
        return None
    return outcome


class JobStore:
    """Jobs in Redis (a text client: ``decode_responses=True``)."""

    def __init__(self, client: redis.Redis):
        self.r = client
        self._cancel = client.register_script(_CANCEL)
        self._fail = client.register_script(_FAIL)

    def create(self, record: JobRecord, queue, submission_key: str | None = None,
               max_running_jobs: int | None = None) -> JobState:
        """Store the job and queue one task per tile, in one MULTI/EXEC: all of it or none of it.

        With ``submission_key`` (the client's ``Idempotency-Key``) the job is created at most once
        per key: the key is written in the same MULTI, and a create that finds it (or loses the
        race for it) returns the job the key made instead.

        With ``max_running_jobs`` (its owner's cap) a job that would be one too many is stored but
        *held*: queued, its tiles not, until one of the owner's rendering jobs ends
        (:meth:`release_waiting`). So one user's pile of jobs cannot fill a lane's stream ahead of
        another user's job: at most that many of theirs have tiles queued at any time."""
        fields = {"record": record.model_dump_json(), "status": JobStatus.queued.value,
                  "tiles_done": 0, "frames_done": 0}
        for frame in record.frames:
            fields[f"frame:{frame}:status"] = FrameStatus.queued.value
            fields[f"frame:{frame}:tiles_done"] = 0
        waiting_on = [j for j, status in self._statuses(record.after).items() if status != JobStatus.done.value]
        if waiting_on:  # its tiles are queued by release_waiting once those are done
            fields["waiting_on"] = json.dumps(waiting_on)
        with self.r.pipeline(transaction=True) as pipe:
            if submission_key is not None:
                pipe.watch(keys.submission(submission_key))
                if (earlier := self.submitted(submission_key)) is not None:
                    return earlier
            held = False
            if max_running_jobs is not None:
                if not waiting_on:
                    pipe.watch(keys.user_admissions(record.owner))
                    held = self.rendering_count(record.owner) >= max_running_jobs
                if waiting_on or held:  # release_waiting checks the cap it was submitted under
                    fields["held_cap"] = max_running_jobs
                if held:
                    fields["held"] = held_message(record.owner, max_running_jobs)
            pipe.multi()
            if submission_key is not None:
                pipe.set(keys.submission(submission_key), record.id, ex=SUBMISSION_TTL_S)
            pipe.hset(keys.job(record.id), mapping=fields)
            pipe.zadd(keys.JOB_INDEX, {record.id: record.created_at})
            pipe.sadd(keys.user_jobs(record.owner), record.id)
            if record.notify:
                pipe.sadd(keys.NOTIFY_JOBS, record.id)
            if waiting_on or held:
                pipe.sadd(keys.WAITING_JOBS, record.id)
            else:
                if max_running_jobs is not None:
                    pipe.incr(keys.user_admissions(record.owner))
                self._queue_tiles(pipe, record, queue)
            try:
                pipe.execute()
            except redis.WatchError:  # the same key's other request, or another admission of the owner's
                if submission_key is not None and (earlier := self.submitted(submission_key)) is not None:
                    return earlier
                return self.create(record, queue, submission_key, max_running_jobs)
        return self.get(record.id)

    @staticmethod
    def _queue_tiles(pipe, record: JobRecord, queue) -> None:
        """Add the job's tasks to ``pipe``; its pool's streams are made first, at once (idempotent:
        a plain call on the queue's client, not in the pipe's MULTI; the lanes' own streams too,
        which a farm started against a full Redis may not have made yet)."""
        queue.ensure_groups(keys.pool_of(record.requires))
        for frame in record.frames:
            tiles = record.tiles(frame)
            for tile in tiles:
                queue.add_task(pipe, record, frame, tile, len(tiles))

    def _statuses(self, job_ids: list[str]) -> dict[str, str | None]:
        """Each job's status (None: no such job), in one round trip."""
        if not job_ids:
            return {}
        with self.r.pipeline(transaction=False) as pipe:
            for job_id in job_ids:
                pipe.hget(keys.job(job_id), "status")
            return dict(zip(job_ids, pipe.execute()))

    def check_after(self, job_ids: list[str]) -> None:
        """Refuse (ValueError, naming it) a dependency that does not exist or ended without being done."""
        for job_id, status in self._statuses(job_ids).items():
            if status is None:
                raise ValueError(f"after: no job {job_id!r} on this farm")
            if status in UNDONE_ENDS:
                raise ValueError(f"after: job {job_id} is {status}: a job after it would never render; "
                                 f"resubmit it (POST /jobs/{job_id}/resubmit) and name the new job")

    def release_waiting(self, queue) -> dict[str, str]:
        """Go on with the jobs that wait: on others (``after``) or for their owner's cap (held).
        One whose jobs are all done and whose owner has a free place has its tiles queued; one
        whose job failed, was cancelled or is gone fails, naming it. The oldest go first, so a
        user's held jobs start in the order they were submitted. Any process may call it any time
        (the compositor does, every step): a job is released in a MULTI watched on its hash (and
        on its owner's admissions), so by one caller only and never past the cap.
        Returns {job id: "queued" | "failed"}."""
        outcomes: dict[str, str] = {}
        waiting = list(self.r.smembers(keys.WAITING_JOBS))
        created = self.r.zmscore(keys.JOB_INDEX, waiting) if waiting else []
        full: set[tuple[str, int]] = set()  # (owner, cap) found full in this pass: its later jobs wait too
        for _, job_id in sorted(zip((c or 0.0 for c in created), waiting)):
            if (outcome := self._release(job_id, queue, full)) is not None:
                outcomes[job_id] = outcome
        return outcomes

    def _release(self, job_id: str, queue, full: set) -> str | None:
        """release_waiting for one job: "queued", "failed" or None (it waits on, or was not waiting).
        ``full``: the (owner, cap) pairs this pass found full, added to here; a held job of one is
        not counted again (a user's thousand held jobs would cost a thousand counts of its jobs)."""
        with self.r.pipeline(transaction=True) as pipe:
            pipe.watch(keys.job(job_id))
            status, record_json, waiting, held_cap = pipe.hmget(keys.job(job_id), "status", "record", "waiting_on",
                                                                 "held_cap")
            cap = int(held_cap) if held_cap else None
            if status != JobStatus.queued.value or not (waiting or cap):
                pipe.multi()
                pipe.srem(keys.WAITING_JOBS, job_id)  # cancelled meanwhile, or already released
                return _executed(pipe, None)
            record = JobRecord.model_validate_json(record_json)
            if waiting:
                statuses = self._statuses(record.after)
                if ended := [j for j, st in statuses.items() if st is None or st in UNDONE_ENDS]:
                    pipe.multi()
                    pipe.srem(keys.WAITING_JOBS, job_id)
                    pipe.hdel(keys.job(job_id), "waiting_on", "held", "held_cap")
                    self._fail(keys=[keys.job(job_id)], client=pipe, args=[
                        f"job {ended[0]}, which it runs after, is {statuses[ended[0]] or 'gone'}: "
                        "this job will not render", time.time(), ""])
                    return _executed(pipe, "failed")
                not_done = [j for j, st in statuses.items() if st != JobStatus.done.value]
                if not_done:
                    if not_done != json.loads(waiting):
                        pipe.multi()
                        pipe.hset(keys.job(job_id), "waiting_on", json.dumps(not_done))
                        _executed(pipe, None)
                    return None
            if cap:
                pipe.watch(keys.user_admissions(record.owner))
                if (record.owner, cap) in full or self.rendering_count(record.owner) >= cap:
                    full.add((record.owner, cap))
                    if waiting:  # its jobs are done: now only the cap holds it
                        pipe.multi()
                        pipe.hdel(keys.job(job_id), "waiting_on")
                        pipe.hset(keys.job(job_id), "held", held_message(record.owner, cap))
                        _executed(pipe, None)
                    return None
            pipe.multi()
            pipe.srem(keys.WAITING_JOBS, job_id)
            pipe.hdel(keys.job(job_id), "waiting_on", "held", "held_cap")
            if cap:
                pipe.incr(keys.user_admissions(record.owner))
            self._queue_tiles(pipe, record, queue)
            return _executed(pipe, "queued")

    def rendering_count(self, owner: str) -> int:
        """How many of the user's jobs are active with their tiles queued: neither waiting on
        others nor held for its cap (those render nothing, so they take no place of the cap)."""
        with self.r.pipeline(transaction=False) as pipe:
            for job_id in self.r.smembers(keys.user_jobs(owner)):
                pipe.hmget(keys.job(job_id), "status", "waiting_on", "held_cap")
            jobs = pipe.execute()
        return sum(1 for status, waiting, cap in jobs
                   if status is not None and JobStatus(status).active and not waiting and not cap)

    def submitted(self, submission_key: str) -> JobState | None:
        """The job a submission with this key created, while it and the key are kept."""
        job_id = self.r.get(keys.submission(submission_key))
        try:
            return self.get(job_id) if job_id is not None else None
        except JobNotFound:
            return None

    def get(self, job_id: str) -> JobState:
        fields = self.r.hgetall(keys.job(job_id))
        if not fields:
            raise JobNotFound(job_id)
        errors = [TileError.model_validate_json(e) for e in self.r.lrange(keys.job_errors(job_id), 0, -1)]
        state = self._state(fields, errors)
        state.blocklist = sorted(self.r.smembers(keys.job_blocklist(job_id)))
        if state.record.notify:
            state.notifications = self.notifications(job_id)
        return state

    def notifications(self, job_id: str) -> list[dict]:
        """The job's notify deliveries as its status shows them, oldest first (services.notify)."""
        rows = [json.loads(raw) for raw in self.r.hgetall(keys.job_notifications(job_id)).values()]
        shown = ("event", "frame", "url", "status", "attempts", "last_error", "delivered_at", "id")
        return [{k: row.get(k) for k in shown} for row in sorted(rows, key=lambda r: (r["created_at"], r["event"]))]

    def record(self, job_id: str) -> JobRecord:
        data = self.r.hget(keys.job(job_id), "record")
        if data is None:
            raise JobNotFound(job_id)
        return JobRecord.model_validate_json(data)

    def status(self, job_id: str) -> JobStatus:
        value = self.r.hget(keys.job(job_id), "status")
        if value is None:
            raise JobNotFound(job_id)
        return JobStatus(value)

    def list(self, limit: int = 100, status: JobStatus | None = None, owner: str | None = None) -> list[JobState]:
        """Newest first. With ``status``, only jobs in that status (among the newest 10 x limit);
        with ``owner``, only the jobs that user submitted."""
        if owner is not None:  # the user's own jobs, newest first by the index's scores
            mine = sorted(self.r.smembers(keys.user_jobs(owner)))
            scores = self.r.zmscore(keys.JOB_INDEX, mine) if mine else []
            ids = [j for _, j in sorted(((s, j) for j, s in zip(mine, scores) if s is not None), reverse=True)]
            ids = ids[:limit if status is None else 10 * limit]
        else:
            ids = self.r.zrevrange(keys.JOB_INDEX, 0, (limit if status is None else 10 * limit) - 1)
        with self.r.pipeline(transaction=False) as pipe:
            for job_id in ids:
                pipe.hgetall(keys.job(job_id))
            rows = pipe.execute()
        states = [self._state(fields, []) for fields in rows if fields]
        if status is not None:
            states = [s for s in states if s.status == status]
        return states[:limit]

    def tile_states(self, state: JobState, frame: int) -> list[TileProgress]:
        """Every tile of one frame with its status, from the tiles' own keys (services.queue
        writes them). A frame the compositor took has no tile keys any more (purged): its tiles
        are all done; so are they when its status says so."""
        record = state.record
        tiles = record.tiles(frame)
        progress = next(f for f in state.frames if f.frame == frame)
        if progress.status in (FrameStatus.done, FrameStatus.compositing):
            return [TileProgress(**vars(t), status=TileStatus.done) for t in tiles]
        with self.r.pipeline(transaction=False) as pipe:
            pipe.smembers(keys.frame_done(record.id, frame))
            for tile in tiles:
                pipe.hmget(keys.tile_state(record.id, frame, tile.index), "owner", "failures")
            done, *owners_failures = pipe.execute()
        done = {int(i) for i in done}
        result = []
        for tile, (owner, failures) in zip(tiles, owners_failures):
            failures = int(failures or 0)
            if tile.index in done:
                status = TileStatus.done
            elif state.status == JobStatus.cancelled:
                status = TileStatus.dropped
            elif state.status == JobStatus.failed:
                status = TileStatus.failed if failures else TileStatus.dropped
            elif owner:
                status = TileStatus.rendering
            else:
                status = TileStatus.retried if failures else TileStatus.queued
            worker = owner if status == TileStatus.rendering else None
            result.append(TileProgress(**vars(tile), status=status, failures=failures, worker=worker))
        return result

    def cancel(self, job_id: str) -> JobState:
        """Cancel a queued or running job. Its queued tasks are dropped as workers reach them."""
        changed, status = self._cancel(keys=[keys.job(job_id)], args=[time.time()])
        if status == "missing":
            raise JobNotFound(job_id)
        if not changed:
            raise JobNotActive(f"job {job_id} is {status} already; only queued or running jobs can be cancelled")
        self.purge_tiles(self.record(job_id))
        return self.get(job_id)

    def warn(self, job_id: str, message: str) -> None:
        """Say what holds an active job up (the compositor's full disk): shown in its status as
        ``warning`` until the next frame is written."""
        self.r.hset(keys.job(job_id), "warning", message)

    def fail(self, job_id: str, message: str, frame: int | None = None) -> None:
        """Fail an active job (a no-op on a job that already ended)."""
        self._fail(keys=[keys.job(job_id)], args=[message, time.time(), "" if frame is None else frame])

    def purge_tiles(self, record: JobRecord, frames: list[int] | None = None) -> None:
        """Delete the per-tile keys (states, results) of frames that will not be composited, and
        their world guides; a frame whose guide other frames reuse (``GuidingSpec.reuse``) keeps
        it until the whole job is purged (``frames`` None) or its TTL ends."""
        keep_guides: set[int] = set()
        guiding = record.spec.guiding
        if frames is not None and guiding.reuse != "none":
            keep_guides = set(reuse_key_frames(record.frames, guiding.reuse_frames, guiding.reuse_key))
        with self.r.pipeline(transaction=False) as pipe:
            for frame in record.frames if frames is None else frames:
                pipe.delete(keys.frame_done(record.id, frame), keys.frame_plan(record.id, frame),
                            keys.frame_learning(record.id, frame))
                if frame not in keep_guides:
                    pipe.delete(keys.frame_guide(record.id, frame))
                for index in range(record.tile_count(frame)):
                    pipe.delete(keys.tile_state(record.id, frame, index), keys.tile_result(record.id, frame, index))
            pipe.execute()

    def collect_ended(self, retention_s: float, now: float | None = None) -> list[str]:
        """Forget the jobs that ended (done, failed, cancelled) more than ``retention_s`` ago: every
        Redis key of theirs, their place in the index and in their scene's job set. Their files
        stay in the data folder (``<data_dir>/jobs/<id>/``). Returns the ids forgotten.

        Only jobs created before the cut-off can have ended before it, so the index is read by
        creation time up to it; a job still queued or running there is left alone, however old."""
        cutoff = (time.time() if now is None else now) - retention_s
        forgotten = []
        for job_id in self.r.zrangebyscore(keys.JOB_INDEX, "-inf", cutoff):
            status, finished_at, record = self.r.hmget(keys.job(job_id), "status", "finished_at", "record")
            if status is not None and (JobStatus(status).active or float(finished_at or 0) > cutoff):
                continue
            with self.r.pipeline(transaction=False) as pipe:
                pipe.delete(keys.job(job_id))
                for key in self.r.scan_iter(match=f"{keys.job(job_id)}:*", count=1000):
                    pipe.delete(key)
                pipe.zrem(keys.JOB_INDEX, job_id)
                if record is not None:
                    parsed = JobRecord.model_validate_json(record)
                    pipe.srem(keys.scene_jobs(parsed.scene.sha256), job_id)
                    pipe.srem(keys.user_jobs(parsed.owner), job_id)
                pipe.execute()
            forgotten.append(job_id)
        return forgotten

    def purge_reused_guides(self, record: JobRecord) -> None:
        """Delete the world guides that frames reused (their key frames', kept by
        :meth:`purge_tiles`): called once the job's last frame is composited."""
        guiding = record.spec.guiding
        if guiding.reuse != "none":
            key_frames = reuse_key_frames(record.frames, guiding.reuse_frames, guiding.reuse_key)
            self.r.delete(*(keys.frame_guide(record.id, f) for f in key_frames))

    @staticmethod
    def _state(fields: dict[str, str], errors: list[TileError]) -> JobState:
        record = JobRecord.model_validate_json(fields["record"])
        frames = [
            FrameProgress(frame=f, status=FrameStatus(fields.get(f"frame:{f}:status", FrameStatus.queued.value)),
                          tiles_done=int(fields.get(f"frame:{f}:tiles_done", 0)),
                          tiles_total=record.tile_count(f))
            for f in record.frames
        ]
        return JobState(
            record=record,
            status=JobStatus(fields["status"]),
            error=fields.get("error") or None,
            warning=fields.get("warning") or None,
            waiting_on=json.loads(fields["waiting_on"]) if fields.get("waiting_on") else [],
            held=fields.get("held") or None,
            started_at=float(fields["started_at"]) if fields.get("started_at") else None,
            finished_at=float(fields["finished_at"]) if fields.get("finished_at") else None,
            tiles_done=int(fields.get("tiles_done", 0)),
            tiles_total=sum(f.tiles_total for f in frames),
            frames_done=int(fields.get("frames_done", 0)),
            frames=frames,
            errors=errors,
        )
