"""A frame's time budget (``RenderSpec.time_limit_s``): the spp that fits in it, decided once.

"As good as possible in ten minutes a frame" must still give a frame that is a function of the
job: whichever worker renders a tile, and whenever, the frame's pixels must be the same. So the
time is spent on one decision per frame, made once by one worker and stored (``keys.frame_plan``,
like the frame's world guide: worker/farm/shared_frame_guide.py): the budget its world guide is learnt
at and the spp every tile renders at. Given those two numbers the frame is what any worker
renders (tested: a farm frame equals the same plan rendered in one process). The decision itself
depends on the machine (how fast it is, how many workers are up); the plan records what it
measured.

**The pilot.** The planning worker renders the whole frame with the job's own method, the way
the farm does (the frame's learning pass, which one worker runs while the others wait, then
every tile), at doubling budgets (rungs) from ``FIRST_RUNG_SPP``, seeded apart from the frame;
nothing of it reaches the image. The first rung is rendered twice (compiling and recording the
kernels) and counted once. Rungs stop before the next one (as the rungs so far predict it) would
take the pilot past ``PILOT_SHARE`` of the limit or be more than ``RUNG_SHARE_OF_FRAME`` of the
frame's spp, and at ``LAST_RUNG_SPP``. Below 16 spp a tile collects nothing and renders unguided
(worker/engine/schedule.py), and per-iteration work (tree builds, wavefront launches) weighs more the
fewer samples it serves: door-gap 160x90 read 0.045 s per spp between rungs of 4 and 16 spp
and 0.02-0.03 s at 250 spp (throw-away timings of whole frames through ``pilot_rung``, 2 threads,
not kept), so no rung is smaller than 16. A rung's time splits into

    serial(P)   = the learning pass at P spp (0 without a frame guide),
    parallel(P) = the tiles at P spp, summed (the farm spreads them over its workers),

each fitted by a line a + b P through the last rung and the one at a quarter of its spp (the
slope of two nearby rungs would carry their timing noise times the extrapolation), its slope at
least ``MIN_SLOPE_SHARE`` of the last rung's t / P; one rung: b = t / P, which overestimates b by
the fixed costs, so a short limit ends early, not late.

**The decision**, in the order the frame needs it. With ``W`` the farm's parallelism (how many
pilots' worth of cores its live workers bring: :func:`farm_parallelism`):

1. a frame with a frame guide (``world_scope`` frame) learns it first, at the budget N0 with
   a_s + b_s N0 + (a_p + b_p N0) / W = the time left (less one rung); the last rung's tiles are
   rendered again, drawn from that guide, and their time over the rung's scales a_p and b_p
   (``guide_factor``: a guide learnt from more samples knows more cells and keeps more paths
   alive; without it 60-s frames ended 3-18% late, BENCHMARKS.md);
2. the tiles' spp is the largest N with (a_p + b_p N) / W <= what is really left after that: the
   ``AIM`` of the limit (the farm's own overheads, measured) less the time since the frame's first
   tile was claimed (pilot and learning included) and ``FINISH_MARGIN_S`` for the last tile's trip
   to the compositor. 1 <= N <= the spec's spp.

What it does not know: other jobs' tiles on the same workers (the limit assumes the workers serve
this frame) and load imbalance between workers (at most one tile's time at the end).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass

#: Share of the limit the pilot may spend (the warm rung not counted).
PILOT_SHARE = 0.15
#: The first rung's spp (the first at which a tile collects: worker/engine/schedule.py); each next doubles
#: it, up to the last: by 128 spp door-gap 160x90's cost per spp was that of 256 and 600 (0.031 s;
#: the same throw-away timings as the module docstring's).
FIRST_RUNG_SPP = 16
LAST_RUNG_SPP = 128
#: A rung is at most this share of the frame's spp (the pilot of a long frame stays a few percent).
RUNG_SHARE_OF_FRAME = 1 / 16
#: Seconds kept for the last tile's submit and the compositor's assembly.
FINISH_MARGIN_S = 0.5
#: The share of the limit the plan aims at: on `pssfarm up` with two 1-thread workers on the 2-core
#: VM, 60-s frames ended 3-6% after the plan's own prediction (workers sharing a host's cores run
#: slower together than the pilot did alone; every tile's result goes through Redis).
AIM = 0.96
#: The lowest cost per spp a line may have, as a share of the last rung's average (a slope from
#: two rungs 2x apart is noisy; in those door-gap timings the slope at 128-256 spp was 0.78-0.86 of
#: the 32- and 64-spp rungs' averages).
MIN_SLOPE_SHARE = 0.75


@dataclass(frozen=True)
class Rung:
    """One pilot render of the whole frame: its spp and where its seconds went."""

    spp: int
    serial_s: float      # the frame's learning pass
    parallel_s: float    # every tile, summed


@dataclass(frozen=True)
class FramePlan:
    """What the frame renders at, and why: the JSON stored in Redis and carried in the tiles' stats."""

    spp: int                 # every tile of the frame renders at this
    learn_budget: int | None  # the frame guide's budget (FrameRenderer.frame_guide(spp=)); None: no guide
    limit_s: float           # RenderSpec.time_limit_s
    parallelism: float       # W in the module docstring
    guide_factor: float      # the last rung's tiles drawn from the frame's guide over from the pilot's
    planned_after_s: float   # seconds from the frame's first claim to the decision (pilot, learning)
    predicted_s: float       # when the frame should be done, counted from its first claim
    rungs: tuple[Rung, ...]  # the pilot's counted rungs

    def to_json(self) -> bytes:
        return json.dumps(asdict(self)).encode()

    @classmethod
    def from_json(cls, blob: bytes) -> "FramePlan":
        fields = json.loads(blob)
        fields["rungs"] = tuple(Rung(**rung) for rung in fields["rungs"])
        return cls(**fields)

    def timings(self) -> dict:
        """The plan as a tile's timing entries (stats.json, per tile)."""
        return {"time_limit_s": self.limit_s, "planned_spp": self.spp,
                "plan_learn_budget": self.learn_budget or 0, "plan_pilot_spp": sum(r.spp for r in self.rungs),
                "plan_guide_factor": self.guide_factor,
                "plan_parallelism": self.parallelism, "plan_after_s": self.planned_after_s,
                "plan_predicted_s": self.predicted_s}


def line(points: list[tuple[int, float]]) -> tuple[float, float]:
    """(a, b) of t = a + b P through the last (P, t) point and the one at a quarter of its P (else
    the first), b at least ``MIN_SLOPE_SHARE`` of the last point's t / P; one point: (0, t / P).
    a >= 0, else the proportional line through the last point."""
    p2, t2 = points[-1]
    base = [point for point in points[:-1] if point[0] * 4 == p2] or points[:1]
    p1, t1 = base[0]
    if p1 < p2:
        b = max((t2 - t1) / (p2 - p1), MIN_SLOPE_SHARE * t2 / p2)
        a = t2 - b * p2
        if a >= 0:
            return a, b
    return 0.0, max(t2, 1e-9) / p2


def largest_spp(seconds: float, fixed: float, per_spp: float, cap: int) -> int:
    """The largest N in [1, cap] with fixed + per_spp N <= seconds."""
    n = math.floor((seconds - fixed) / per_spp) if per_spp > 0 else cap
    return max(1, min(cap, n))


def pilot_rung(renderer, spp: int, seed_key: tuple, rung: int, clock=time.perf_counter) -> Rung:
    """Render the whole frame at ``spp`` as the farm would (learning pass, then the tiles), seeded
    apart from the frame and from the other rungs (``rung``: its index); nothing of it is kept."""
    pilot_key = ("pilot", rung, *seed_key)
    serial, guide = 0.0, None
    if renderer.frame_scoped_world:
        t0 = clock()
        guide = renderer.frame_guide(pilot_key, spp)
        serial = clock() - t0
    t0 = clock()
    _render_tiles(renderer, spp, pilot_key, guide)
    return Rung(spp, serial, clock() - t0)


def _render_tiles(renderer, spp: int, seed_key: tuple, guide) -> None:
    from services.render_spec import split_tiles

    for tile in split_tiles(renderer.width, renderer.height, renderer.spec.tile_size):
        renderer.render_tile(tile, seed_key, spp=spp, frame_guide=guide)


def plan_frame(renderer, seed_key: tuple, limit_s: float, parallelism: float, started_at: float,
               learn=None, clock=time.perf_counter) -> FramePlan:
    """The frame's plan (module docstring). ``started_at``: the ``clock()`` reading when the
    frame's first tile was claimed; ``parallelism``: W. A frame with a frame guide has it learnt
    here, at the plan's ``learn_budget``, by ``learn(budget)`` (default: the renderer's own
    ``frame_guide``; the farm passes its shared one)."""
    cap = renderer.spec.spp

    def left() -> float:
        return AIM * limit_s - (clock() - started_at) - FINISH_MARGIN_S

    spp = min(FIRST_RUNG_SPP, cap)
    pilot_rung(renderer, spp, seed_key, 0, clock)  # compiles and records the kernels: not counted
    pilot_start = clock()
    rungs = [pilot_rung(renderer, spp, seed_key, 1, clock)]
    while 2 * spp <= min(cap, LAST_RUNG_SPP):
        fixed, per_spp = _whole_frame_line(rungs, 1.0)
        next_rung = fixed + per_spp * 2 * spp  # (twice the last one's time while there is only one)
        n = largest_spp(left(), *_whole_frame_line(rungs, parallelism), cap)
        # (The share of the frame binds from the third rung: one rung's line overestimates the cost
        # per spp, hence underestimates n, and two rungs are what the slope needs.)
        too_large = len(rungs) >= 2 and 2 * spp > n * RUNG_SHARE_OF_FRAME
        if clock() - pilot_start + 1.1 * next_rung > PILOT_SHARE * limit_s or too_large:
            break
        spp *= 2
        rungs.append(pilot_rung(renderer, spp, seed_key, len(rungs) + 1, clock))
    a_p, b_p = line([(r.spp, r.parallel_s) for r in rungs])

    learn_budget, guide_factor = None, 1.0
    if renderer.frame_scoped_world:
        # 1. The frame's guide, at the budget whose learning and tiles fill the time left (less the
        # rung rendered again below).
        learn_budget = largest_spp(left() - rungs[-1].parallel_s, *_whole_frame_line(rungs, parallelism), cap)
        guide = (learn or (lambda budget: renderer.frame_guide(seed_key, budget)))(learn_budget)
        # The last rung's tiles again, drawn from the frame's own guide: a guide learnt from more
        # samples knows more cells and keeps more paths alive, so its tiles cost more per sample.
        last = rungs[-1]
        t0 = clock()
        _render_tiles(renderer, last.spp, ("pilot", len(rungs) + 1, *seed_key), guide)
        guide_factor = (clock() - t0) / max(last.parallel_s, 1e-9)
        a_p, b_p = a_p * guide_factor, b_p * guide_factor
    # 2. The tiles: what is really left.
    frame_spp = largest_spp(left() * parallelism, a_p, b_p, cap)
    planned_after = clock() - started_at
    return FramePlan(spp=frame_spp, learn_budget=learn_budget, limit_s=limit_s, parallelism=parallelism,
                     guide_factor=guide_factor, planned_after_s=planned_after,
                     predicted_s=planned_after + (a_p + b_p * frame_spp) / parallelism, rungs=tuple(rungs))


def _whole_frame_line(rungs: list[Rung], parallelism: float) -> tuple[float, float]:
    """(fixed, per spp) of a whole frame on the farm: the learning pass serial, the tiles spread."""
    a_s, b_s = line([(r.spp, r.serial_s) for r in rungs]) if any(r.serial_s > 0 for r in rungs) else (0.0, 0.0)
    a_p, b_p = line([(r.spp, r.parallel_s) for r in rungs])
    return a_s + a_p / parallelism, b_s + b_p / parallelism


def farm_parallelism(workers: list[dict], planner: dict) -> float:
    """W: how many times the planner's share of cores the live workers bring together.

    ``workers``: the live workers' published states (``FarmWorker._state``: ``host``, ``cores``,
    ``threads``, 0 meaning all cores), the planner's among them. Workers on one host share its
    cores: a host brings min(its cores, the threads its workers run), and the planner ran the
    pilot on its own threads (two all-core workers on one 2-core machine: W = 1, not 2)."""
    hosts: dict[str, tuple[int, int]] = {}
    for state in workers:
        cores = int(state.get("cores") or 1)
        threads = int(state.get("threads") or 0) or cores
        have_cores, have_threads = hosts.get(state.get("host", "?"), (cores, 0))
        hosts[state.get("host", "?")] = (max(have_cores, cores), have_threads + threads)
    brought = sum(min(cores, threads) for cores, threads in hosts.values())
    planner_cores = int(planner.get("cores") or 1)
    own = min(planner_cores, int(planner.get("threads") or 0) or planner_cores)
    return max(1.0, brought / own)
