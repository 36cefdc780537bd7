"""The time budget's decision (worker/engine/frame_budget.py), against a frame of known costs.

``CostedRenderer`` is a frame whose learning pass and tiles take known times on a clock the test
owns (a fixed cost per iteration plus a cost per spp, the shape measured on door-gap), so the plan
has one right answer to be checked against; the real renderer's plans are tested end to end in
tests/worker/test_farm_worker.py and tests/services/test_stack.py.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import pytest

from services.render_spec import RenderSpec
from worker.engine.frame_budget import (AIM, FINISH_MARGIN_S, FIRST_RUNG_SPP, FramePlan, farm_parallelism, largest_spp,
                                 line, plan_frame)


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@dataclass
class CostedRenderer:
    """A 64x64 frame of four 32x32 tiles: a tile of P spp costs tile_fixed + tile_per_spp * P
    seconds, the learning pass of budget P learn_fixed + learn_per_spp * P / 4."""

    clock: Clock
    scoped: bool = True
    tile_fixed: float = 0.05
    tile_per_spp: float = 0.01
    learn_fixed: float = 0.1
    learn_per_spp: float = 0.02
    spec: RenderSpec = field(default_factory=lambda: RenderSpec(spp=1 << 16, tile_size=32))
    width: int = 64
    height: int = 64
    learnt: list = field(default_factory=list)

    @property
    def frame_scoped_world(self) -> bool:
        return self.scoped

    def frame_guide(self, seed_key, spp):
        self.clock.now += self.learn_fixed + self.learn_per_spp * spp / 4
        self.learnt.append((seed_key, spp))
        return object()

    def render_tile(self, tile, seed_key, spp, frame_guide=None):
        assert (frame_guide is not None) == self.scoped
        self.clock.now += self.tile_fixed + self.tile_per_spp * spp


def test_line_through_the_last_rung_and_the_one_at_a_quarter_of_its_spp():
    # t = 1 + 0.5 P, with the middle point off the line (noise): it is not used.
    assert line([(16, 9.0), (32, 30.0), (64, 33.0)]) == pytest.approx((1.0, 0.5))
    # A slope far below the last rung's average cost per spp is taken as noise: floored.
    assert line([(16, 10.0), (32, 11.0)]) == pytest.approx((11.0 - 0.75 * 11.0, 0.75 * 11.0 / 32))
    assert line([(16, 9.0)]) == pytest.approx((0.0, 9.0 / 16))  # one rung: proportional
    assert line([(16, 9.0), (32, 8.0)]) == pytest.approx((2.0, 0.75 * 8.0 / 32))  # a falling slope: the floor
    assert largest_spp(10.0, 1.0, 0.5, 1000) == 18 and largest_spp(10.0, 1.0, 0.5, 7) == 7
    assert largest_spp(0.5, 1.0, 0.5, 1000) == 1  # never below 1


@pytest.mark.parametrize("scoped", [True, False], ids=["frame-guide", "no-guide"])
@pytest.mark.parametrize("workers", [1.0, 3.0])
def test_the_plan_fills_the_limit_of_a_frame_of_known_cost(scoped, workers):
    clock = Clock()
    renderer = CostedRenderer(clock, scoped=scoped)
    started = clock.now - 2.0  # the scene took 2 s to load after the first claim
    plan = plan_frame(renderer, ("job", 1), 60.0, workers, started, clock=clock)
    # The frame: (learning) then its four tiles, spread over the workers.
    frame_s = 4 * (renderer.tile_fixed + renderer.tile_per_spp * plan.spp) / workers
    done_at = clock.now - started + frame_s
    aim = AIM * 60.0 - FINISH_MARGIN_S
    assert aim - 4 * renderer.tile_per_spp / workers - 1e-9 <= done_at <= aim + 1e-9
    assert plan.predicted_s == pytest.approx(done_at)
    assert plan.rungs[0].spp == FIRST_RUNG_SPP and [r.spp for r in plan.rungs] == sorted({r.spp for r in plan.rungs})
    assert len(plan.rungs) >= 2 and plan.parallelism == workers
    if scoped:
        # The frame's own guide was learnt last, at the plan's budget, from the frame's seeds.
        assert renderer.learnt[-1] == (("job", 1), plan.learn_budget)
        assert all(key[0] == "pilot" for key, _ in renderer.learnt[:-1])
        # The costs are exactly linear: the budget chosen before learning is the spp after it.
        assert abs(plan.learn_budget - plan.spp) <= 1
    else:
        assert plan.learn_budget is None and not renderer.learnt


def test_a_frame_that_cannot_reach_the_limit_renders_at_its_spp_and_one_past_it_at_one():
    clock = Clock()
    renderer = CostedRenderer(clock, scoped=False, spec=RenderSpec(spp=64, tile_size=32))
    assert plan_frame(renderer, ("job", 1), 600.0, 1.0, clock.now, clock=clock).spp == 64
    clock = Clock()
    renderer = CostedRenderer(clock, scoped=False, tile_fixed=5.0)
    assert plan_frame(renderer, ("job", 1), 10.0, 1.0, clock.now, clock=clock).spp == 1


def test_the_plan_goes_through_redis_as_json_and_into_the_tiles_stats():
    clock = Clock()
    plan = plan_frame(CostedRenderer(clock), ("job", 1), 30.0, 2.0, clock.now, clock=clock)
    again = FramePlan.from_json(plan.to_json())
    assert again == plan
    timings = plan.timings()
    assert timings["planned_spp"] == plan.spp and timings["plan_learn_budget"] == plan.learn_budget
    json.dumps(timings)


def test_parallelism_counts_the_cores_workers_bring_not_the_workers():
    def worker(host, threads, cores=2):
        return {"host": host, "threads": threads, "cores": cores}

    one_thread = worker("a", 1)
    assert farm_parallelism([one_thread, worker("a", 1)], one_thread) == 2.0       # `up --worker-threads 1`, 2 cores
    all_cores = worker("a", 0)
    assert farm_parallelism([all_cores, worker("a", 0)], all_cores) == 1.0         # two all-core workers share 2 cores
    assert farm_parallelism([all_cores, worker("b", 0), worker("c", 0, 4)], all_cores) == 4.0  # 2 + 2 + 4 cores over 2
    assert farm_parallelism([one_thread], one_thread) == 1.0
