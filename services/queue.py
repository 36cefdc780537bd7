"""The tile queue: Redis Streams with a consumer group, fencing tokens and reclaiming.

One task (a stream entry) per tile, in the stream of the job's priority lane.
A task's life, each step one atomic Lua script unless noted::

    XADD (job creation, in the job's MULTI)
      -> XREADGROUP by a worker (script next: the lanes in priority order, one round trip), or
         XCLAIM of a task idle past the timeout (script reclaim, at most every reclaim_every_s)
      -> claim:     bump the tile's fencing token, make the worker its owner
      -> heartbeat: while rendering, XCLAIM the entry to itself (JUSTID) so it stays fresh
      -> submit:    store the result under the tile's key if the token is still current,
                    mark the tile done, XACK + XDEL; the frame's last tile queues the frame
                    for the compositor
      or fail:      count a failure; requeue (XADD a fresh entry, XACK + XDEL the old one)
                    or, after max_attempts, fail the frame and the job

The fencing token is the tile's claim counter. A worker that went silent and
comes back late still holds the old token, so its ``submit`` finds a newer one
and is rejected ("stale"); the tile's done-set makes a second acceptance
impossible even for the same token. A claimed tile whose previous owner never
submitted, failed or handed back counts as a failed attempt of that owner, unless
that owner's last heartbeat came before the Redis server started (a Redis restart
is not the worker's failure).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from enum import Enum

import redis

from services import keys
from services.jobs import LANES, JobRecord, lua
from services.render_spec import Tile

#: A worker looks for stale tasks at most this often (a fraction of the idle timeout): a tile is
#: stale only after the timeout anyway, so looking before every tile costs Redis a scan of every
#: lane per tile (a third of its time per tile at 10 workers; BENCHMARKS.md, the queue at scale)
#: and adds at most this much to a takeover.
RECLAIM_SHARE_OF_TIMEOUT = 0.25
#: A tagged worker reads the farm's list of pools (keys.POOLS) at most this often.
POOLS_REFRESH_S = 2.0


@dataclass(frozen=True)
class Task:
    """One tile of one frame of one job, as read from a task stream."""

    lane: str
    message_id: str
    job_id: str
    frame: int
    tile: Tile
    frame_width: int
    frame_height: int
    tiles_in_frame: int
    reclaimed: bool = False  # taken over from a worker that went silent
    pool: str = ""           # the tags its job requires (pool_of), "" for any worker

    @property
    def stream(self) -> str:
        return keys.task_stream(self.lane, self.pool)

    def fields(self) -> dict[str, str | int]:
        t = self.tile
        return {"job": self.job_id, "frame": self.frame, "tile": t.index, "x0": t.x0, "y0": t.y0,
                "w": t.width, "h": t.height, "fw": self.frame_width, "fh": self.frame_height,
                "n": self.tiles_in_frame}

    @classmethod
    def from_entry(cls, stream: str, message_id: str, fields: dict[str, str], reclaimed: bool = False) -> "Task":
        """The task of an entry of ``stream`` (``pssfarm:tasks:<lane>[:<pool>]``)."""
        lane, _, pool = stream[len(keys.TASK_STREAM.format(lane="")):].partition(":")
        tile = Tile(int(fields["tile"]), int(fields["x0"]), int(fields["y0"]), int(fields["w"]), int(fields["h"]))
        return cls(lane, message_id, fields["job"], int(fields["frame"]), tile,
                   int(fields["fw"]), int(fields["fh"]), int(fields["n"]), reclaimed, pool)


def pools_for(worker_tags, pools) -> list[str]:
    """The pools a worker with ``worker_tags`` serves, those that need the most of its tags first
    (a GPU worker takes GPU work before work any worker could do), then "" (any worker's)."""
    have = set(worker_tags)
    served = [p for p in pools if p and set(p.split("+")) <= have]
    return sorted(served, key=lambda p: (-len(p.split("+")), p)) + [""]


class ClaimOutcome(str, Enum):
    ok = "ok"            # the worker owns the tile now and holds the returned token
    skip = "skip"        # nothing to do (job ended, tile already done): the entry was acked
    failed = "failed"    # the tile ran out of attempts (its last worker went silent): job failed


class SubmitOutcome(str, Enum):
    accepted = "accepted"    # stored, acked; this tile is in its frame
    stale = "stale"          # the token is no longer current: another worker owns the tile
    duplicate = "duplicate"  # the tile was already accepted (a retried call): acked
    inactive = "inactive"    # the job ended meanwhile (cancelled, failed): acked, dropped


class FailOutcome(str, Enum):
    retry = "retry"        # requeued as a fresh task
    failed = "failed"      # out of attempts (or a permanent error): the frame and job failed
    stale = "stale"
    inactive = "inactive"


class HeartbeatOutcome(str, Enum):
    ok = "ok"
    lost = "lost"          # another worker took the tile over: stop, its result would be stale
    released = "released"  # this worker's own submit (or failure) released the tile a moment ago
    inactive = "inactive"  # the job ended: the result will be dropped


# Shared Lua: acknowledge and delete an entry (an acked entry is never needed again).
_ACK = """
local function ack(stream, group, id)
  redis.call('XACK', stream, group, id)
  redis.call('XDEL', stream, id)
end
local function active(status)
  return status == '$job_queued' or status == '$job_running'
end
local function fail_job(job, frame, message, now)
  redis.call('HSET', job, 'status', '$job_failed', 'error', message, 'finished_at', now,
             'frame:' .. frame .. ':status', '$frame_failed')
end
local function push_error(list, frame, tile, attempt, worker, message, now)
  redis.call('RPUSH', list, cjson.encode({frame = tonumber(frame), tile = tonumber(tile),
    attempt = tonumber(attempt), worker = worker, error = message, time = tonumber(now)}))
  redis.call('LTRIM', list, -$max_errors, -1)
end
"""

# KEYS: job, tile state, frame done set, errors, counters, stream
# ARGV: worker, frame, tile, max_attempts, now, group, message id, when this Redis server started
_CLAIM = lua(_ACK + """
local status = redis.call('HGET', KEYS[1], 'status')
if not active(status) then
  ack(KEYS[6], ARGV[6], ARGV[7])
  return {'skip', status or 'missing'}
end
if redis.call('SISMEMBER', KEYS[3], ARGV[3]) == 1 then
  ack(KEYS[6], ARGV[6], ARGV[7])
  return {'skip', 'done'}
end
local owner = redis.call('HGET', KEYS[2], 'owner')
local last_beat = tonumber(redis.call('HGET', KEYS[2], 'heartbeat_at') or '0')
if owner and owner ~= '' and last_beat < tonumber(ARGV[8]) then
  -- Its last heartbeat came before this Redis server started: the silence was Redis's restart,
  -- not the worker's failure. The attempt ends without counting (its result, should it still
  -- come, is stale: the token moves on below).
  redis.call('HSET', KEYS[2], 'owner', '')
  redis.call('HINCRBY', KEYS[5], 'tiles_reclaimed', 1)
elseif owner and owner ~= '' then
  -- The previous attempt never ended: its worker went silent. That attempt failed.
  local failures = redis.call('HINCRBY', KEYS[2], 'failures', 1)
  local message = 'worker ' .. owner .. ' went silent while rendering this tile'
  redis.call('HSET', KEYS[2], 'owner', '', 'last_error', message)
  redis.call('HINCRBY', KEYS[5], 'tiles_reclaimed', 1)
  push_error(KEYS[4], ARGV[2], ARGV[3], failures, owner, message, ARGV[5])
  if failures >= tonumber(ARGV[4]) then
    fail_job(KEYS[1], ARGV[2], 'frame ' .. ARGV[2] .. ' tile ' .. ARGV[3] .. ' failed ' .. failures ..
             ' times; last: ' .. message, ARGV[5])
    redis.call('HINCRBY', KEYS[5], 'tiles_failed', 1)
    ack(KEYS[6], ARGV[6], ARGV[7])
    return {'failed', message}
  end
end
local token = redis.call('HINCRBY', KEYS[2], 'token', 1)
redis.call('HSET', KEYS[2], 'owner', ARGV[1], 'claimed_at', ARGV[5], 'heartbeat_at', ARGV[5])
if status == '$job_queued' then
  redis.call('HSET', KEYS[1], 'status', '$job_running', 'started_at', ARGV[5])
end
local fstatus = 'frame:' .. ARGV[2] .. ':status'
if redis.call('HGET', KEYS[1], fstatus) == '$frame_queued' then
  redis.call('HSET', KEYS[1], fstatus, '$frame_rendering')
end
return {'ok', tostring(token)}
""")

# KEYS: tile state, stream, job
# ARGV: worker, token, group, message id, now
_HEARTBEAT = lua(_ACK + """
if redis.call('HGET', KEYS[1], 'token') ~= ARGV[2] then return 'lost' end
local owner = redis.call('HGET', KEYS[1], 'owner')
if owner == '' then return 'released' end  -- our own submit or failure released it just now
if owner ~= ARGV[1] then return 'lost' end
if not active(redis.call('HGET', KEYS[3], 'status')) then return 'inactive' end
-- Re-claiming the entry to ourselves resets its idle time, so reclaim leaves it alone.
redis.call('XCLAIM', KEYS[2], ARGV[3], ARGV[1], 0, ARGV[4], 'JUSTID')
redis.call('HSET', KEYS[1], 'heartbeat_at', ARGV[5])
return 'ok'
""")

#: Upper bounds (seconds) of the accepted tiles' render-time histogram (``pssfarm_tile_duration_seconds``
#: in /metrics): each accepted tile adds 1 to the counter of the first bound it does not exceed.
TILE_SECONDS_BUCKETS = (0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 25.0, 60.0, 120.0, 300.0, 600.0)
#: Their labels ("le" in Prometheus' terms; the counters' field names), the last one unbounded.
TILE_SECONDS_LABELS = tuple(f"{bound:g}" for bound in TILE_SECONDS_BUCKETS) + ("+Inf",)


def tile_seconds_bucket(seconds: float) -> str:
    """The histogram bucket a tile of ``seconds`` counts in: its upper bound's label, or "+Inf"."""
    return next((label for bound, label in zip(TILE_SECONDS_BUCKETS, TILE_SECONDS_LABELS) if seconds <= bound),
                TILE_SECONDS_LABELS[-1])


# KEYS: job, tile state, frame done set, tile result, counters, stream, frame stream
# ARGV: worker, frame, tile, token, now, group, message id, data, tiles in frame, render seconds, job id,
#       the render seconds' histogram bucket (TILE_SECONDS_BUCKETS)
_SUBMIT = lua(_ACK + """
if not active(redis.call('HGET', KEYS[1], 'status')) then
  ack(KEYS[6], ARGV[6], ARGV[7])
  return 'inactive'
end
if redis.call('HGET', KEYS[2], 'token') ~= ARGV[4] then
  return 'stale'  -- not acked: the entry belongs to the tile's current owner now
end
if redis.call('SISMEMBER', KEYS[3], ARGV[3]) == 1 then
  ack(KEYS[6], ARGV[6], ARGV[7])
  return 'duplicate'
end
redis.call('HSET', KEYS[4], 'data', ARGV[8], 'token', ARGV[4], 'worker', ARGV[1])
redis.call('SADD', KEYS[3], ARGV[3])
redis.call('HSET', KEYS[2], 'owner', '')
redis.call('HINCRBY', KEYS[1], 'tiles_done', 1)
redis.call('HINCRBY', KEYS[1], 'frame:' .. ARGV[2] .. ':tiles_done', 1)
redis.call('HINCRBY', KEYS[5], 'tiles_done', 1)
redis.call('HINCRBYFLOAT', KEYS[5], 'tile_seconds', ARGV[10])
redis.call('HINCRBY', KEYS[5], 'tile_seconds_le:' .. ARGV[12], 1)
ack(KEYS[6], ARGV[6], ARGV[7])
if redis.call('SCARD', KEYS[3]) == tonumber(ARGV[9]) then
  redis.call('HSET', KEYS[1], 'frame:' .. ARGV[2] .. ':status', '$frame_compositing')
  redis.call('XADD', KEYS[7], '*', 'job', ARGV[11], 'frame', ARGV[2])
end
return 'accepted'
""")

# KEYS: job, tile state, errors, counters, stream
# ARGV: worker, frame, tile, token, now, group, message id, error, max_attempts, permanent, then the
#       task's fields as name, value pairs (for the requeued entry)
_FAIL = lua(_ACK + """
if not active(redis.call('HGET', KEYS[1], 'status')) then
  ack(KEYS[5], ARGV[6], ARGV[7])
  return 'inactive'
end
if redis.call('HGET', KEYS[2], 'token') ~= ARGV[4] then return 'stale' end
local failures = redis.call('HINCRBY', KEYS[2], 'failures', 1)
redis.call('HSET', KEYS[2], 'owner', '', 'last_error', ARGV[8])
redis.call('HINCRBY', KEYS[4], 'tile_errors', 1)
push_error(KEYS[3], ARGV[2], ARGV[3], failures, ARGV[1], ARGV[8], ARGV[5])
ack(KEYS[5], ARGV[6], ARGV[7])
if ARGV[10] == '1' or failures >= tonumber(ARGV[9]) then
  local message
  if ARGV[10] == '1' then
    message = 'frame ' .. ARGV[2] .. ': ' .. ARGV[8]
  else
    message = 'frame ' .. ARGV[2] .. ' tile ' .. ARGV[3] .. ' failed ' .. failures .. ' times; last: ' .. ARGV[8]
  end
  fail_job(KEYS[1], ARGV[2], message, ARGV[5])
  redis.call('HINCRBY', KEYS[4], 'tiles_failed', 1)
  return 'failed'
end
redis.call('XADD', KEYS[5], '*', unpack(ARGV, 11))
return 'retry'
""")

# KEYS: tile state, stream
# ARGV: worker, token, group, message id, then the task's fields (name, value pairs)
_HAND_BACK = lua(_ACK + """
if redis.call('HGET', KEYS[1], 'token') ~= ARGV[2] or redis.call('HGET', KEYS[1], 'owner') ~= ARGV[1] then
  return 0
end
-- Bump the token too: should this worker's render still finish, its result is stale.
redis.call('HINCRBY', KEYS[1], 'token', 1)
redis.call('HSET', KEYS[1], 'owner', '')
ack(KEYS[2], ARGV[3], ARGV[4])
redis.call('XADD', KEYS[2], '*', unpack(ARGV, 5))
return 1
""")

# A tile whose render stopped midway (its job ended, or it was taken over): ack it if its job
# ended; a tile taken over belongs to its new owner and is left alone.
# KEYS: job, stream; ARGV: group, message id
_ABANDON = lua(_ACK + """
if not active(redis.call('HGET', KEYS[1], 'status')) then
  ack(KEYS[2], ARGV[1], ARGV[2])
  return 'inactive'
end
return 'active'
""")

# An entry delivered to us that we never claimed (see TaskQueue.next_task): give it back as is.
# KEYS: stream; ARGV: group, message id, then the task's fields
_RELEASE = lua(_ACK + """
ack(KEYS[1], ARGV[1], ARGV[2])
redis.call('XADD', KEYS[1], '*', unpack(ARGV, 3))
return 1
""")


# KEYS: the streams the worker reads (lanes highest first, its pools before the lane's own).  ARGV: group, consumer
# A new entry from the first stream that has one (XREADGROUP without BLOCK inside a script), or
# false: {stream number, id, flat field list}.
_NEXT = lua("""
for n, stream in ipairs(KEYS) do
  local reply = redis.call('XREADGROUP', 'GROUP', ARGV[1], ARGV[2], 'COUNT', 1, 'STREAMS', stream, '>')
  if reply then
    local entry = reply[1][2][1]
    return {n, entry[1], entry[2]}
  end
end
return false
""")

# KEYS: as next's.  ARGV: group, consumer, idle timeout (ms)
# The first entry idle past the timeout (its worker went silent), taken over with XCLAIM, whose
# min-idle check makes two workers racing for it safe; XPENDING's IDLE filter scans the whole
# pending list in Redis (no cursor to keep). Same reply as next.
_RECLAIM = lua("""
for n, stream in ipairs(KEYS) do
  local stale = redis.call('XPENDING', stream, ARGV[1], 'IDLE', ARGV[3], '-', '+', 10)
  for _, pending in ipairs(stale) do
    local claimed = redis.call('XCLAIM', stream, ARGV[1], ARGV[2], ARGV[3], pending[1])
    if claimed[1] and claimed[1][2] then return {n, claimed[1][1], claimed[1][2]} end
  end
end
return false
""")


def _pairs(fields: dict) -> list:
    return [x for item in fields.items() for x in item]


class TaskQueue:
    """The worker side of the tile queue (a text client: ``decode_responses=True``).

    ``idle_timeout_s``: a task whose worker sent no heartbeat for this long is taken over.
    Heartbeats should come at least every ``idle_timeout_s / 3``.
    """

    def __init__(self, client: redis.Redis, idle_timeout_s: float = 60.0, max_attempts: int = 3,
                 tags: frozenset[str] = frozenset()):
        self.r = client
        self.idle_timeout_ms = max(1, int(idle_timeout_s * 1000))
        self.max_attempts = max_attempts
        self.reclaim_every_s = RECLAIM_SHARE_OF_TIMEOUT * idle_timeout_s
        self._reclaim_due = 0.0  # monotonic time of the next look for stale tasks
        self.tags = frozenset(tags)  # this worker's (pools_for): it reads the streams of the pools it serves
        self._streams = [keys.task_stream(lane) for lane in LANES]
        self._pools_due = 0.0 if self.tags else float("inf")  # an untagged worker serves the lanes alone
        self._next = client.register_script(_NEXT)
        self._reclaim = client.register_script(_RECLAIM)
        self._claim = client.register_script(_CLAIM)
        self._heartbeat = client.register_script(_HEARTBEAT)
        self._submit = client.register_script(_SUBMIT)
        self._fail = client.register_script(_FAIL)
        self._hand_back = client.register_script(_HAND_BACK)
        self._release = client.register_script(_RELEASE)
        self._abandon = client.register_script(_ABANDON)

    # ------------------------------------------------------------ set-up ---
    def ensure_groups(self, pool: str = "") -> None:
        """Create the streams of ``pool`` (and register it) and the workers' consumer group once
        (idempotent)."""
        if pool and not self.r.sismember(keys.POOLS, pool):  # (a read first: Redis may be full)
            self.r.sadd(keys.POOLS, pool)
        for lane in LANES:
            ensure_group(self.r, keys.task_stream(lane, pool), keys.WORKER_GROUP)

    def _refresh_streams(self) -> None:
        """The streams this worker reads, lane by lane: its pools' (the farm's list, read at most
        every POOLS_REFRESH_S), then the lane's own."""
        now = time.monotonic()
        if now < self._pools_due:
            return
        self._pools_due = now + POOLS_REFRESH_S
        pools = pools_for(self.tags, self.r.smembers(keys.POOLS))
        self._streams = [keys.task_stream(lane, pool) for lane in LANES for pool in pools]

    @staticmethod
    def add_task(pipe, record: JobRecord, frame: int, tile: Tile, tiles_in_frame: int) -> None:
        """Queue one tile (on a pipeline: the job store adds all of a job's tasks in one transaction)."""
        width, height = record.sizes[frame]
        task = Task(record.priority.value, "", record.id, frame, tile, width, height, tiles_in_frame,
                    pool=keys.pool_of(record.requires))
        pipe.xadd(task.stream, task.fields())

    # ----------------------------------------------------------- taking ---
    def next_task(self, consumer: str, block_ms: int = 1000) -> Task | None:
        """A task for ``consumer``: a stale one taken over first (looked for at most every
        ``reclaim_every_s``), then a new one from the highest lane that has one.

        The returned task is delivered (pending on ``consumer``) but not yet claimed:
        call :meth:`claim` before rendering it.
        """
        self._refresh_streams()
        now = time.monotonic()
        if now >= self._reclaim_due:
            self._reclaim_due = now + self.reclaim_every_s
            stale = self._reclaim(keys=self._streams, args=[keys.WORKER_GROUP, consumer, self.idle_timeout_ms])
            if stale:
                return self._from_script(stale, reclaimed=True)
        fresh = self._next(keys=self._streams, args=[keys.WORKER_GROUP, consumer])
        if fresh:
            return self._from_script(fresh)
        # Nothing anywhere: wait on all lanes at once.
        reply = self.r.xreadgroup(keys.WORKER_GROUP, consumer, {stream: ">" for stream in self._streams},
                                  count=1, block=block_ms)
        return self._first(reply) if reply else None

    def _from_script(self, reply, reclaimed: bool = False) -> Task:
        """A task from the next / reclaim scripts' reply: stream number (from 1), id, flat fields."""
        stream, message_id, flat = reply
        return Task.from_entry(self._streams[int(stream) - 1], message_id, dict(zip(flat[::2], flat[1::2])), reclaimed)

    def _first(self, reply) -> Task:
        """The first delivered entry. A read over several streams can deliver one entry per stream:
        the extra ones are given straight back (requeued) instead of waiting for their idle timeout."""
        tasks = [Task.from_entry(stream, message_id, fields) for stream, entries in reply for message_id, fields in entries]
        tasks.sort(key=lambda t: self._streams.index(t.stream))
        for extra in tasks[1:]:
            self.give_back(extra)
        return tasks[0]

    def claim(self, task: Task, consumer: str) -> tuple[ClaimOutcome, str]:
        """Become the tile's owner. Returns (ok, token), (skip, why) or (failed, message)."""
        outcome, value = self._claim(
            keys=[keys.job(task.job_id), keys.tile_state(task.job_id, task.frame, task.tile.index),
                  keys.frame_done(task.job_id, task.frame), keys.job_errors(task.job_id), keys.COUNTERS,
                  task.stream],
            args=[consumer, task.frame, task.tile.index, self.max_attempts, time.time(),
                  keys.WORKER_GROUP, task.message_id, self._server_started_at() if task.reclaimed else 0])
        return ClaimOutcome(outcome), value

    def _server_started_at(self) -> float:
        """When the Redis server started (this machine's clock): a tile whose last heartbeat is
        older went silent because Redis restarted, which is not a failed attempt."""
        # (uptime is whole seconds: one more keeps a heartbeat of the server's first second
        # from passing for one sent before it started)
        return time.time() - float(self.r.info("server")["uptime_in_seconds"]) - 1.0

    # --------------------------------------------------------- rendering ---
    def heartbeat(self, task: Task, token: str, consumer: str) -> HeartbeatOutcome:
        outcome = self._heartbeat(
            keys=[keys.tile_state(task.job_id, task.frame, task.tile.index), task.stream, keys.job(task.job_id)],
            args=[consumer, token, keys.WORKER_GROUP, task.message_id, time.time()])
        return HeartbeatOutcome(outcome)

    def submit(self, task: Task, token: str, consumer: str, data: bytes, tile_seconds: float = 0.0) -> SubmitOutcome:
        """Store a tile's result (TileResult.to_bytes) if ``token`` is still the tile's current one."""
        outcome = self._submit(
            keys=[keys.job(task.job_id), keys.tile_state(task.job_id, task.frame, task.tile.index),
                  keys.frame_done(task.job_id, task.frame),
                  keys.tile_result(task.job_id, task.frame, task.tile.index),
                  keys.COUNTERS, task.stream, keys.FRAME_STREAM],
            args=[consumer, task.frame, task.tile.index, token, time.time(), keys.WORKER_GROUP,
                  task.message_id, data, task.tiles_in_frame, float(tile_seconds), task.job_id,
                  tile_seconds_bucket(tile_seconds)])
        return SubmitOutcome(outcome)

    def fail(self, task: Task, token: str, consumer: str, error: str, permanent: bool = False) -> FailOutcome:
        """Record a failed attempt: requeue the tile, or fail the job after max_attempts (at once if permanent)."""
        outcome = self._fail(
            keys=[keys.job(task.job_id), keys.tile_state(task.job_id, task.frame, task.tile.index),
                  keys.job_errors(task.job_id), keys.COUNTERS, task.stream],
            args=[consumer, task.frame, task.tile.index, token, time.time(), keys.WORKER_GROUP,
                  task.message_id, error, self.max_attempts, "1" if permanent else "0",
                  *_pairs(task.fields())])
        return FailOutcome(outcome)

    def give_back(self, task: Task) -> None:
        """Return a delivered, unclaimed task to its stream as it was (for the other workers)."""
        self._release(keys=[task.stream], args=[keys.WORKER_GROUP, task.message_id, *_pairs(task.fields())])

    def hand_back(self, task: Task, token: str, consumer: str) -> bool:
        """Give a claimed tile back to the queue at once (a worker stopping mid-tile). Not a failure."""
        return bool(self._hand_back(
            keys=[keys.tile_state(task.job_id, task.frame, task.tile.index), task.stream],
            args=[consumer, token, keys.WORKER_GROUP, task.message_id, *_pairs(task.fields())]))

    def abandon(self, task: Task) -> str:
        """A render stopped midway: 'inactive' (its job ended; the entry is acked and dropped) or
        'active' (left alone: the tile was taken over, its new owner acks it)."""
        return str(self._abandon(keys=[keys.job(task.job_id), task.stream],
                                 args=[keys.WORKER_GROUP, task.message_id]))

    def forget_consumer(self, consumer: str) -> None:
        """Remove a stopping worker's consumer from the group, unless it still has pending tasks."""
        for lane in LANES:
            stream = keys.task_stream(lane)
            pending = self.r.xpending_range(stream, keys.WORKER_GROUP, "-", "+", 1, consumername=consumer)
            if not pending:
                self.r.xgroup_delconsumer(stream, keys.WORKER_GROUP, consumer)


def ensure_group(client: redis.Redis, stream: str, group: str) -> None:
    """Make ``group`` on ``stream`` (and the stream) unless it is there. Looked up first with
    XINFO GROUPS, a read: a Redis at its maxmemory refuses XGROUP CREATE even for a group that
    exists, and every process of the farm calls this as it starts."""
    try:
        if any(g["name"] in (group, group.encode()) for g in client.xinfo_groups(stream)):
            return
    except redis.ResponseError as exc:  # no such stream yet
        if "no such key" not in str(exc).lower():
            raise
    try:
        client.xgroup_create(stream, group, id="0", mkstream=True)
    except redis.ResponseError as exc:
        if "BUSYGROUP" not in str(exc):
            raise
