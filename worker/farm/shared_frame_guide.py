"""A frame's world guide, learnt by one worker and shared with the others through Redis.

With ``world_scope`` frame every tile of a frame starts from the same world guide
(worker/engine/frame_guide.py). The guide is a pure function of (scene, spec, job seed, frame), so
any worker could learn it and would get the same bits; this module only keeps the farm from
learning it once per worker:

1. a guide this worker already holds (its FrameRenderer keeps the last two) is used;
2. else the one in Redis (``keys.frame_guide``) is read;
3. else the worker that wins ``SET NX`` on ``keys.frame_guide_lock`` learns it and stores it,
   renewing the lock while it learns (``renew``, from the heartbeat thread); the others wait
   for the guide, and take the learning over if the lock expires (its worker died).

Nothing here decides a pixel: a missing or evicted guide is learnt again, identically.

A worker that waits for another's guide does not idle: it learns the guide of the job's next
frame meanwhile, if no worker has started that one (``meanwhile``, :meth:`learn_ahead`; the
farm worker decides which frame). Learning a frame's guide takes one worker a quarter of a
frame, during which the others could render nothing of it; in an animation, the frame after
is then ready when its tiles come (BENCHMARKS.md, "Learning ahead").

A frame's time-budget plan (``RenderSpec.time_limit_s``, worker/engine/frame_budget.py) is shared the
same way (``keys.frame_plan``): one worker pilots the frame and decides its spp; the others read
it. Unlike a guide it does depend on the machine, so it is made once and then only read.
"""

from __future__ import annotations

import logging
import time

import redis

from services import keys

log = logging.getLogger("pssfarm.worker")

#: How long a stored frame guide is kept (the compositor deletes it with the frame's tiles).
GUIDE_TTL_S = 24 * 3600


class SharedFrameGuides:
    """One worker's view of the farm's frame guides. ``client`` is a binary Redis client (the
    guides are bytes); ``lock_ttl_s`` how long a learning worker may go silent before another
    takes over."""

    def __init__(self, client: redis.Redis, worker_name: str, lock_ttl_s: float, poll_s: float = 0.2):
        self.r, self.name = client, worker_name
        self.lock_ttl_ms = max(int(lock_ttl_s * 1000), 1000)
        self.poll_s = poll_s
        self._held_locks: set[str] = set()  # the locks this worker renews while it learns
        self.learnt = self.loaded = 0       # counts, for tests and logs

    def get(self, job_id: str, frame: int, renderer, seed_key: tuple, learn=None, spp: int | None = None,
            meanwhile=None):
        """The frame's LearntFrame for ``renderer`` (a FrameRenderer of the job's spec) at a
        frame budget of ``spp`` (default: the spec's); ``learn()`` makes it where no worker has
        (default: the frame's learning pass; a frame that reuses a key frame's guide passes its
        refresh, GuidingSpec.reuse). ``meanwhile()`` is called once if another worker is making
        it, before this one waits (other useful work: :meth:`learn_ahead`)."""
        guide = renderer.frame_guide(seed_key, spp, learn=False)
        if guide is not None:
            return guide
        made = []
        make = self._maker(job_id, frame, renderer, seed_key, learn, spp, made)
        blob = self._once(keys.frame_guide(job_id, frame), keys.frame_guide_lock(job_id, frame), make, meanwhile)
        if made:
            return made[0]
        self.loaded += 1
        return renderer.keep_frame_guide(seed_key, renderer.load_frame_guide(blob), spp)

    def learn_ahead(self, job_id: str, frame: int, renderer, seed_key: tuple) -> bool:
        """Learn the frame's guide (the frame's own learning pass, the spec's budget) and store it
        for the farm, unless a worker has it or is making it: never waits. True if it learnt."""
        if renderer.frame_guide(seed_key, learn=False) is not None:
            return False
        made = []
        make = self._maker(job_id, frame, renderer, seed_key, None, None, made)
        self._once(keys.frame_guide(job_id, frame), keys.frame_guide_lock(job_id, frame), make, wait=False)
        return bool(made)

    def _maker(self, job_id: str, frame: int, renderer, seed_key: tuple, learn, spp, made: list):
        """The function that learns the frame's guide, keeps it in ``renderer`` and in ``made``,
        logs it and returns its bytes."""

        def make() -> bytes:
            started = time.perf_counter()
            # (renderer.frame_guide keeps what it learns; another learner's guide is kept here)
            if learn is None:
                guide = renderer.frame_guide(seed_key, spp)
            else:
                guide = renderer.keep_frame_guide(seed_key, learn(), spp)
            blob = guide.to_bytes()
            made.append(guide)
            self.learnt += 1
            log.info("job %s frame %d: learnt the frame's world guide in %.2f s (%d cells, %d kB; "
                     "zero-radiance ratio %s: %s)", job_id, frame, time.perf_counter() - started,
                     guide.world.learnt_cells, len(blob) // 1024,
                     "?" if guide.zero_ratio is None else f"{guide.zero_ratio:.2f}",
                     "used" if guide.pays else "not needed")
            return blob

        return make

    def plan(self, job_id: str, frame: int, make_plan):
        """The frame's time-budget plan (worker.engine.frame_budget.FramePlan): the one in Redis, else
        ``make_plan()``'s, made by the one worker that wins the lock (the others wait for it)."""
        from worker.engine.frame_budget import FramePlan

        blob = self._once(keys.frame_plan(job_id, frame), keys.frame_plan_lock(job_id, frame),
                          lambda: make_plan().to_json())
        return FramePlan.from_json(blob)

    def _once(self, value_key: str, lock_key: str, make, meanwhile=None, wait: bool = True) -> bytes | None:
        """The bytes at ``value_key``: read, or made by ``make()`` under ``lock_key`` and stored, by
        exactly one worker at a time; a worker that loses the lock calls ``meanwhile()`` once,
        then waits for the value, and takes the making over if the lock expires (its maker died).
        With ``wait`` False, None instead of waiting."""
        while True:
            blob = self.r.get(value_key)
            if blob is not None:
                return blob
            if self.r.set(lock_key, self.name, nx=True, px=self.lock_ttl_ms):
                # (A refresh holds its frame's lock while it gets the key frame's guide: a set.)
                self._held_locks.add(lock_key)
                try:
                    # The maker before us may have stored the value and freed the lock between
                    # our GET above and our SET NX: read again before making it a second time.
                    blob = self.r.get(value_key)
                    if blob is None:
                        blob = make()
                        self.r.set(value_key, blob, ex=GUIDE_TTL_S)
                    return blob
                finally:
                    self._held_locks.discard(lock_key)
                    if self.r.get(lock_key) == self.name.encode():
                        self.r.delete(lock_key)
            if not wait:
                return None
            if meanwhile is not None:
                meanwhile, work = None, meanwhile
                work()
                continue
            # Another worker makes it: wait for it. (A stop request meanwhile hands the tile back
            # after the worker's grace period, as during a render.)
            time.sleep(self.poll_s)

    def renew(self) -> None:
        """Keep this worker's learning lock alive (called from the heartbeat thread)."""
        for lock_key in list(self._held_locks):
            self.r.pexpire(lock_key, self.lock_ttl_ms)
