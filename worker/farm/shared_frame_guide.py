"""A frame's world guide, learnt by the workers that render the frame and shared through Redis.

With ``world_scope`` frame every tile of a frame starts from the same world guide
(worker/engine/frame_guide.py). The guide is a pure function of (scene, spec, job seed, frame), so
any worker could learn it and would get the same bits; this module makes the frame's workers
learn it **together**, once:

1. a guide this worker already holds (its FrameRenderer keeps the last two) is used;
2. else the one in Redis (``keys.frame_guide``) is read;
3. else the worker joins the frame's learning pass (worker/engine/learning_pass.py). Each
   iteration is a fixed set of parts (blocks of rows); a worker takes a part nobody traces
   (``SET NX`` on the part's lock, renewed by its heartbeat, so a dead worker's part is taken
   over when the lock expires), traces it and stores its result in the frame's learning hash
   (``keys.frame_learning``); when every part of the iteration is in, each worker merges them in
   part order (the same bits whoever traced what) and goes on to the next iteration. A worker that
   arrives late replays the iterations already in, from the hash. Once the last iteration is
   merged, every worker that merged it holds the frame's guide and renders its tiles from it at
   once. The pass's last step, the learning image from every part's samples (a tile needs it only
   when it combines its pixels), is one worker's, in a thread beside its tiles: the one that wins
   ``SET NX`` on ``keys.frame_guide_lock`` stores the frame's blob (guide and image), the others'
   threads read the image from it (``_finish_beside_tiles``). A pass whose finish traces (the
   directions' measuring pass, ``world_min_efficiency``) is finished by that one worker first,
   and the others wait for its guide and read it.

Nothing here decides a pixel: a missing or evicted guide is learnt again, identically, and a part
traced twice (a lock that expired under a slow worker) gives the same bytes.

A worker that finds the frame's learning begun by another (it is not the first to set the
learning hash's ``started`` field) does other work first, once
(``meanwhile``, :meth:`learn_ahead`: the guide of the job's next frame, alone, if no worker has
started it; the farm worker decides which frame), and joins the frame's parts only where there is
none (a one-frame job, an animation's last frame) or once that is done; so in an animation the
workers learn different frames, with no barrier between them, and the frame after is ready when
its tiles come (BENCHMARKS.md, "Learning ahead"). It also does it when it has no part left to take.

A refreshed guide (``GuidingSpec.reuse``: one iteration from the key frame's) and a frame's
time-budget plan (``RenderSpec.time_limit_s``, worker/engine/frame_budget.py) are made by one
worker under a lock and read by the others (``_once``). A plan, unlike a guide, depends on the
machine, so it is made once and then only read.
"""

from __future__ import annotations

import dataclasses
import logging
import time
import zlib

import redis

from services import keys

log = logging.getLogger("pssfarm.worker")

#: How often a learner waiting for the other workers' parts (a part takes 0.05-1 s) looks again.
PART_POLL_S = 0.02
#: What taking a part gives when its result came in meanwhile: read the parts again.
STORED_MEANWHILE = -1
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
        self.parts_traced = 0

    def get(self, job_id: str, frame: int, renderer, seed_key: tuple, learn=None, spp: int | None = None,
            meanwhile=None):
        """The frame's LearntFrame for ``renderer`` (a FrameRenderer of the job's spec) at a
        frame budget of ``spp`` (default: the spec's): kept, read, or learnt with the frame's
        other workers (module docstring). ``learn()``, where given, makes it instead, by one worker
        under the lock (a frame that reuses a key frame's guide passes its refresh, GuidingSpec.reuse).
        ``meanwhile()`` is called once where this worker would wait (other useful work: :meth:`learn_ahead`)."""
        guide = renderer.frame_guide(seed_key, spp, learn=False)
        if guide is not None:
            return guide
        if learn is None:
            return self._learn_together(job_id, frame, renderer, seed_key, spp, meanwhile, wait=True)
        made = []
        make = self._maker(job_id, frame, renderer, seed_key, learn, spp, made)
        blob = self._once(keys.frame_guide(job_id, frame), keys.frame_guide_lock(job_id, frame), make, meanwhile)
        if made:
            return made[0]
        return self._load(renderer, seed_key, blob, spp)

    def learn_ahead(self, job_id: str, frame: int, renderer, seed_key: tuple) -> bool:
        """Trace the parts of the frame's learning pass (its own budget) that no worker traces,
        iteration after iteration, and store the guide if this worker gets to the end alone: never
        waits for another worker. True if it stored the guide."""
        if renderer.frame_guide(seed_key, learn=False) is not None:
            return False
        return self._learn_together(job_id, frame, renderer, seed_key, None, None, wait=False) is not None

    # ------------------------------------------------------- learning together ---
    def _learn_together(self, job_id: str, frame: int, renderer, seed_key: tuple, spp, meanwhile, wait: bool):
        """The frame's guide, learnt part by part with whichever workers join (module docstring);
        with ``wait`` False, None where this worker would have to wait for another."""
        from worker.engine.frame_guide import finish_traces
        from worker.engine.learning_pass import LearningPass

        guide_key = keys.frame_guide(job_id, frame)
        budget = renderer.spec.spp if spp is None else int(spp)
        learning = LearningPass(renderer, seed_key, budget)
        parts_by_iteration: dict[int, dict] = {}
        started, traced = time.perf_counter(), 0
        if not self._first_learner(job_id, frame) and meanwhile is not None:
            # Another worker learns this frame: learning the next frame meanwhile, alone, costs no
            # barrier and no merge twice (an animation on two workers: 38.5-40.1 s for 12 frames,
            # against 45.8-50.4 s sharing every frame's parts); where there is none, share this one.
            meanwhile, work = None, meanwhile
            work()
        while not learning.done:
            got = parts_by_iteration.setdefault(learning.iteration, {})
            while True:
                blob = self.r.get(guide_key)
                if blob is not None:  # another worker finished the pass meanwhile
                    return self._load(renderer, seed_key, blob, spp)
                if self._read_parts(job_id, frame, learning, got):
                    break
                index = self._take_part(job_id, frame, learning, got)
                if index == STORED_MEANWHILE:
                    continue
                if index is not None:
                    got[index] = self._trace_part(job_id, frame, learning, index)
                    traced += 1
                elif not wait:
                    return None
                elif meanwhile is not None:
                    meanwhile, work = None, meanwhile
                    work()
                else:
                    time.sleep(PART_POLL_S)
            learning.merge([got[index] for index in range(len(got))])

        if wait and not finish_traces(learning):
            return self._finish_beside_tiles(job_id, frame, renderer, seed_key, spp, learning, parts_by_iteration,
                                             started, traced)
        made, blob = self._finish_once(job_id, frame, learning, parts_by_iteration, started, traced, wait)
        if made is not None:
            return renderer.keep_frame_guide(seed_key, made, spp)
        if blob is None:
            return None
        return self._load(renderer, seed_key, blob, spp)

    def _finish_once(self, job_id: str, frame: int, learning, parts_by_iteration: dict, started: float, traced: int,
                     wait: bool = True):
        """(the LearntFrame this worker finished, or None; the frame's blob, or None where ``wait``
        is False and another worker finishes it): the merged pass finished by exactly one worker
        (``_once`` on the frame guide's lock), from every part's samples, and its blob stored."""
        from worker.engine.frame_guide import finish_learning

        made: list = []

        def finish() -> bytes:
            self._read_pixels(job_id, frame, learning, parts_by_iteration)
            learnt = finish_learning(learning)
            made.append(learnt)
            self.learnt += 1
            log.info("job %s frame %d: learnt the frame's world guide (%d of its parts traced here) in %.2f s "
                     "(%d cells; zero-radiance ratio %s: %s)", job_id, frame, traced, time.perf_counter() - started,
                     learnt.world.learnt_cells, "?" if learnt.zero_ratio is None else f"{learnt.zero_ratio:.2f}",
                     "used" if learnt.pays else "not needed")
            return learnt.to_bytes()

        blob = self._once(keys.frame_guide(job_id, frame), keys.frame_guide_lock(job_id, frame), finish, wait=wait,
                          poll_s=PART_POLL_S)
        if made:
            # The guide is in: its parts are not needed (a learner still replaying them reads the guide).
            self.r.delete(keys.frame_learning(job_id, frame))
        return (made[0] if made else None), blob

    def _finish_beside_tiles(self, job_id: str, frame: int, renderer, seed_key: tuple, spp, learning,
                             parts_by_iteration: dict, started: float, traced: int):
        """The frame's LearntFrame for a worker that merged every iteration of its pass: it holds the
        guide and the decisions as ``finish_learning`` leaves them (it traces nothing more here:
        ``finish_traces``), so its tiles render from them at once. What is left is the learning
        image, which a tile needs only when it combines its pixels: one worker makes it from every
        part's samples and stores the frame's blob (``_once``: the one that takes the lock; another
        takes over if it dies), in a thread beside its tiles, and the others' threads read the
        image from that blob (``PendingImage``). Off the frame's critical path: at 320x180 the blob
        takes 0.05-0.07 s and loading it 0.06-0.12 s more (benchmarks/experiments/part_cost.py)."""
        from worker.engine.learnt_frame import LearntFrame, PendingImage

        def fetch():
            made, blob = self._finish_once(job_id, frame, learning, parts_by_iteration, started, traced)
            return made.learning_image if made is not None else LearntFrame.image_in(blob)

        log.info("job %s frame %d: merged the frame's world guide in %.2f s (its learning image follows)",
                 job_id, frame, time.perf_counter() - started)
        # (A copy: the thread's finish sets the image on the pass's own LearntFrame; the guide,
        # built and no longer changed, is shared.)
        own = dataclasses.replace(learning.frame, learning_image=None, pending_image=PendingImage(fetch))
        return renderer.keep_frame_guide(seed_key, own, spp)

    def _load(self, renderer, seed_key: tuple, blob: bytes, spp):
        """Another worker's guide (its bytes), kept in ``renderer``."""
        self.loaded += 1
        return renderer.keep_frame_guide(seed_key, renderer.load_frame_guide(blob), spp)

    def _release(self, lock: str) -> None:
        """Stop renewing ``lock`` and delete it if it is still this worker's (an expired one may be another's)."""
        self._held_locks.discard(lock)
        if self.r.get(lock) == self.name.encode():
            self.r.delete(lock)

    def _first_learner(self, job_id: str, frame: int) -> bool:
        """Whether this worker is the first to begin the frame's learning pass (``HSETNX`` of the
        learning hash's ``started`` field: atomic, so of two workers arriving together one is)."""
        key = keys.frame_learning(job_id, frame)
        with self.r.pipeline(transaction=True) as pipe:
            pipe.hsetnx(key, "started", self.name)
            pipe.expire(key, GUIDE_TTL_S)
            first, _ = pipe.execute()
        return bool(first)

    def _read_parts(self, job_id: str, frame: int, learning, got: dict) -> bool:
        """Add to ``got`` the current iteration's parts that are in Redis; True when all are."""
        from worker.engine.learning_pass import LearningPart

        count, iteration = len(learning.parts()), learning.iteration
        missing = [index for index in range(count) if index not in got]
        if missing:
            stored = self.r.hmget(keys.frame_learning(job_id, frame), [f"{iteration}:{i}" for i in missing])
            for index, data in zip(missing, stored):
                if data is not None:
                    got[index] = LearningPart.from_bytes(learning, zlib.decompress(data))
        return len(got) == count

    def _take_part(self, job_id: str, frame: int, learning, got: dict) -> int | None:
        """A part of the current iteration that is not in and that no worker traces, now locked
        by this one; None if there is none, STORED_MEANWHILE if one came in since ``got`` was
        read. Workers start at different parts (by name)."""
        count, iteration = len(learning.parts()), learning.iteration
        start = zlib.crc32(self.name.encode()) % count
        for index in [(start + k) % count for k in range(count)]:
            if index in got:
                continue
            lock = keys.frame_learning_part_lock(job_id, frame, iteration, index)
            if self.r.set(lock, self.name, nx=True, px=self.lock_ttl_ms):
                # Its tracer may have stored it and freed the lock since we read the hash.
                if self.r.hexists(keys.frame_learning(job_id, frame), f"{iteration}:{index}"):
                    self.r.delete(lock)
                    return STORED_MEANWHILE
                self._held_locks.add(lock)
                return index
        return None

    def _trace_part(self, job_id: str, frame: int, learning, index: int):
        """Trace a part this worker locked, store it for the others (unless a faster worker did),
        free the lock."""
        lock = keys.frame_learning_part_lock(job_id, frame, learning.iteration, index)
        started = time.perf_counter()
        try:
            part = learning.trace_part(index)
            key, field = keys.frame_learning(job_id, frame), f"{learning.iteration}:{index}"
            with self.r.pipeline(transaction=True) as pipe:
                pipe.hsetnx(key, field, zlib.compress(part.guide_bytes(), 1))
                pipe.hsetnx(key, field + ":pixels", zlib.compress(part.pixel_bytes(), 1))
                pipe.expire(key, GUIDE_TTL_S)
                pipe.execute()
            self.parts_traced += 1
            log.info("job %s frame %d: traced part %d of learning iteration %d in %.3f s", job_id, frame, index,
                     learning.iteration, time.perf_counter() - started)
            return part
        finally:
            self._release(lock)

    def _read_pixels(self, job_id: str, frame: int, learning, parts_by_iteration: dict) -> None:
        """The samples of every part this worker did not trace, for the learning image."""
        for iteration in learning.needs_pixels():
            parts = parts_by_iteration[iteration]
            missing = [index for index, part in parts.items() if part.sums is None]
            stored = self.r.hmget(keys.frame_learning(job_id, frame), [f"{iteration}:{i}:pixels" for i in missing])
            for index, data in zip(missing, stored):
                if data is None:
                    raise RuntimeError(f"job {job_id} frame {frame}: part {index} of learning iteration "
                                       f"{iteration} has no samples in Redis (its frame was purged?)")
                parts[index].add_pixels(learning, zlib.decompress(data))
            learning.add_pixels(iteration, list(parts.values()))

    def _maker(self, job_id: str, frame: int, renderer, seed_key: tuple, learn, spp, made: list):
        """The function that makes the frame's guide with ``learn()`` (a reused frame's refresh),
        keeps it in ``renderer`` and in ``made``, logs it and returns its bytes."""

        def make() -> bytes:
            started = time.perf_counter()
            guide = renderer.keep_frame_guide(seed_key, learn(), spp)
            blob = guide.to_bytes()
            made.append(guide)
            self.learnt += 1
            log.info("job %s frame %d: learnt the frame's world guide in %.2f s (%d cells, %d kB; %s)", job_id, frame,
                     time.perf_counter() - started, guide.world.learnt_cells, len(blob) // 1024,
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

    def _once(self, value_key: str, lock_key: str, make, meanwhile=None, wait: bool = True,
              poll_s: float | None = None) -> bytes | None:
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
                    self._release(lock_key)
            if not wait:
                return None
            if meanwhile is not None:
                meanwhile, work = None, meanwhile
                work()
                continue
            # Another worker makes it: wait for it. (A stop request meanwhile hands the tile back
            # after the worker's grace period, as during a render.)
            time.sleep(self.poll_s if poll_s is None else poll_s)

    def renew(self) -> None:
        """Keep this worker's learning lock alive (called from the heartbeat thread)."""
        for lock_key in list(self._held_locks):
            self.r.pexpire(lock_key, self.lock_ttl_ms)
