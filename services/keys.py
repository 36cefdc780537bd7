"""Every Redis key, stream and group name pssfarm uses, in one place.

A job lives under ``pssfarm:job:<id>``; the keys below it are built here and
nowhere else, so a reader can see the whole layout at a glance (docs/farm.md
draws it). All keys of a job are plain keys (no cluster hash tags): pssfarm
runs against one Redis server, and its Lua scripts touch several of them.
"""

from __future__ import annotations

PREFIX = "pssfarm"

# ---------------------------------------------------------------- queues ---
#: Tile tasks, one stream per priority lane (see services.jobs.Priority).
TASK_STREAM = PREFIX + ":tasks:{lane}"
#: The consumer group all workers read tile tasks through.
WORKER_GROUP = "workers"
#: "All tiles of this frame are in": one entry per frame, read by the compositors.
FRAME_STREAM = PREFIX + ":frames"
#: The consumer group all compositors read finished frames through.
COMPOSITOR_GROUP = "compositors"

# ------------------------------------------------------------------ jobs ---
#: Sorted set of job ids, scored by creation time.
JOB_INDEX = PREFIX + ":jobs"
#: Set of the ids of queued jobs that wait on others (``after``) or for their owner's cap (``held``):
#: their tiles are not queued yet (JobStore.release_waiting).
WAITING_JOBS = PREFIX + ":jobs:waiting"
#: Set of the ids of jobs with ``notify`` whose events are not all settled (services.notify).
NOTIFY_JOBS = PREFIX + ":jobs:notify"


#: Set of the worker pools jobs have asked for: each a sorted, "+"-joined tag list ("gpu+highmem").
POOLS = PREFIX + ":pools"


def pool_of(tags) -> str:
    """The pool of workers that have all of ``tags``: the tags sorted and "+"-joined ("" for none)."""
    return "+".join(sorted(set(tags)))


def task_stream(lane: str, pool: str = "") -> str:
    """A lane's tasks for the workers of ``pool`` (the tags a job requires, pool_of);
    "": any worker's, the lane's own stream."""
    return TASK_STREAM.format(lane=lane) + (f":{pool}" if pool else "")


def job(job_id: str) -> str:
    """Hash of one job. Fields: ``record`` (JobRecord JSON, written once), ``status``, ``error``,
    ``started_at``, ``finished_at``, ``tiles_done``, ``frames_done``, and per frame N
    ``frame:N:status`` and ``frame:N:tiles_done``."""
    return f"{PREFIX}:job:{job_id}"


# ----------------------------------------------------------------- users ---
#: Hash: user name -> JSON (role, token_sha256, created_at, max_running_jobs): services.users.
USERS = PREFIX + ":users"


def user_token(token_sha256: str) -> str:
    """String: the name of the user whose token hashes to this (deleted when it is revoked)."""
    return f"{PREFIX}:token:{token_sha256}"


def user_jobs(name: str) -> str:
    """Set: the ids of the jobs the user submitted (its max_running_jobs counts the active ones)."""
    return f"{PREFIX}:user:{name}:jobs"


def user_admissions(name: str) -> str:
    """Counter: how many of the user's capped jobs have had their tiles queued. Only its change
    matters: a create or release that admits a job WATCHes it, so two of them cannot both take
    the user's last free place (JobStore.create, JobStore.release_waiting)."""
    return f"{PREFIX}:user:{name}:admissions"


def job_blocklist(job_id: str) -> str:
    """Set: names of the workers that stopped taking the job's tiles after failing them
    ``worker_blocklist_after`` times in a row."""
    return f"{PREFIX}:job:{job_id}:blocklist"


def job_notifications(job_id: str) -> str:
    """Hash: the job's notification deliveries, one field per event (``done``, ``frame_done:3``),
    each JSON: url, status (pending, delivered, failed), attempts, last_error, the lease (services.notify)."""
    return f"{PREFIX}:job:{job_id}:notify"


def submission(key: str) -> str:
    """String: the id of the job a submission with this ``Idempotency-Key`` created (a day's TTL),
    written in the job's own MULTI: a client that retries a submit it lost the answer to gets the
    job it made, never a second one."""
    return f"{PREFIX}:submission:{key}"


def job_errors(job_id: str) -> str:
    """List of JSON error records (tile failures, lost workers), newest last, capped."""
    return f"{PREFIX}:job:{job_id}:errors"


def frame_done(job_id: str, frame: int) -> str:
    """Set of the tile indices of a frame whose result was accepted (the exactly-once guard)."""
    return f"{PREFIX}:job:{job_id}:frame:{frame}:done"


def tile_state(job_id: str, frame: int, tile: int) -> str:
    """Hash: fencing token, current owner, failure count and last error of one tile."""
    return f"{PREFIX}:job:{job_id}:frame:{frame}:tile:{tile}"


def tile_result(job_id: str, frame: int, tile: int) -> str:
    """Hash: the accepted TileResult bytes (``data``), its ``token`` and ``worker``."""
    return f"{PREFIX}:job:{job_id}:frame:{frame}:tile:{tile}:result"


def frame_guide(job_id: str, frame: int) -> str:
    """String: a frame's learnt guide (``LearntFrame.to_bytes``: the world guide and the frame's
    decisions), learnt once by one worker and read by the others (``world_scope`` frame; worker/farm/shared_frame_guide.py)."""
    return f"{PREFIX}:job:{job_id}:frame:{frame}:world-guide"


def frame_guide_lock(job_id: str, frame: int) -> str:
    """String: the name of the worker learning the frame's world guide; expires unless renewed."""
    return f"{PREFIX}:job:{job_id}:frame:{frame}:world-guide:lock"


def frame_learning(job_id: str, frame: int) -> str:
    """Hash: the parts of a frame's learning pass as its workers trace them (worker/engine/learning_pass.py):
    field ``<iteration>:<part>`` a part's records and luminance sums (every learner of the frame reads
    them to go on), ``<iteration>:<part>:pixels`` its samples (read once, by the worker that finishes
    the pass and stores the frame's guide, which then deletes the hash); ``started`` the first
    learner (a later one learns the next frame ahead first)."""
    return f"{PREFIX}:job:{job_id}:frame:{frame}:learning"


def frame_learning_part_lock(job_id: str, frame: int, iteration: int, part: int) -> str:
    """String: the worker tracing one part of a frame's learning iteration; expires unless renewed."""
    return f"{PREFIX}:job:{job_id}:frame:{frame}:learning:{iteration}:{part}:lock"


def frame_plan(job_id: str, frame: int) -> str:
    """String: a frame's time-budget plan (``worker.engine.frame_budget.FramePlan`` JSON: the spp every
    tile of the frame renders at), made once by one worker (``RenderSpec.time_limit_s``)."""
    return f"{PREFIX}:job:{job_id}:frame:{frame}:plan"


def frame_plan_lock(job_id: str, frame: int) -> str:
    """String: the name of the worker making the frame's plan; expires unless renewed."""
    return f"{PREFIX}:job:{job_id}:frame:{frame}:plan:lock"


# ---------------------------------------------------------------- scenes ---
def scene(sha256: str) -> str:
    """Hash: an uploaded scene, content-addressed: ``data`` (bytes), ``kind`` (zip|xml), ``entry``,
    ``name``, ``used_at`` (the last submission that used it)."""
    return f"{PREFIX}:scene:{sha256}"


def scene_jobs(sha256: str) -> str:
    """Set: ids of the jobs submitted with the scene (the scene store's garbage collection)."""
    return f"{PREFIX}:scene-jobs:{sha256}"


SCENE_PATTERN = f"{PREFIX}:scene:*"


# --------------------------------------------------------------- workers ---
#: Set of worker names ever seen; entries whose liveness key expired are pruned on read.
WORKER_INDEX = PREFIX + ":workers"


def worker(name: str) -> str:
    """String (JSON) with a worker's state; it expires unless the worker's heartbeat renews it."""
    return f"{PREFIX}:worker:{name}"


# ---------------------------------------------------------------- counters ---
#: Hash of farm-wide counters (tiles_done, tiles_failed, tiles_reclaimed, ...) for /metrics.
COUNTERS = PREFIX + ":counters"
