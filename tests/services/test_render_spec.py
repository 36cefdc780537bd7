"""The render spec: guiding presets, validation messages, JSON round trips."""

import pytest
from pydantic import ValidationError

from services.render_spec import GUIDING_PRESETS, GuidingSpec, RenderSpec


def test_presets_fill_what_the_caller_leaves_out():
    farm, paper = GuidingSpec(preset="farm"), GuidingSpec.paper()
    assert farm.preset == "farm" and paper.preset == "paper"
    relay = GuidingSpec()  # the default
    assert relay.preset == "relay" and relay.world_guide and relay.world_auto and not relay.adaptive
    assert (farm.guided_bounces, farm.combine, farm.adaptive) == (1, "all", True)
    # The paper's method: n = m = 2, guide probability 0.5, 1/8 collecting, last iteration only.
    assert (paper.guided_bounces, paper.dims_per_bounce, paper.guide_prob, paper.collect_fraction,
            paper.combine, paper.adaptive) == (2, 2, 0.5, 0.125, "last", False)
    # A field given always wins over the preset.
    assert GuidingSpec(guided_bounces=2).guided_bounces == 2 and GuidingSpec(guided_bounces=2).world_auto
    assert GuidingSpec.paper(combine="all").combine == "all"
    assert set(GUIDING_PRESETS["farm"]) <= set(GuidingSpec.model_fields)


def test_job_specs_default_to_the_relay_preset_and_round_trip():
    # A partial guiding object (as the API receives it) is filled from its preset too.
    spec = RenderSpec(guiding={"guide_prob": 0.6})
    assert spec.guiding.world_auto and spec.guiding.guide_prob == 0.6
    assert RenderSpec().guiding == GuidingSpec()
    assert RenderSpec(guiding={"preset": "paper"}).guiding == GuidingSpec.paper()
    again = RenderSpec.model_validate_json(spec.model_dump_json())
    assert again == spec


def test_bad_guiding_input_says_what_is_wrong():
    with pytest.raises(ValidationError, match="'farm', 'paper' or 'relay'"):
        GuidingSpec(preset="fast")
    with pytest.raises(ValidationError, match="collect_iterations >= 2"):
        GuidingSpec(preset="farm", collect_iterations=1)  # the farm preset is adaptive
    assert GuidingSpec(preset="farm", collect_iterations=1, adaptive=False).collect_iterations == 1


def test_a_time_limit_excludes_the_other_ways_of_deciding_samples():
    assert RenderSpec(time_limit_s=60).time_limit_s == 60
    with pytest.raises(ValidationError, match="greater than 0"):
        RenderSpec(time_limit_s=0)
    with pytest.raises(ValidationError, match="give one of them"):
        RenderSpec(time_limit_s=60, noise_threshold=0.1)
    with pytest.raises(ValidationError, match="time_limit_s with guiding.reuse"):
        RenderSpec(time_limit_s=60, guiding=GuidingSpec(reuse="previous_frame"))


def test_the_relay_preset_and_its_world_guide_rules():
    relay = GuidingSpec(preset="relay")
    assert relay.world_guide and relay.pss_trees and relay.guided_bounces == 1
    assert relay.world_first_bounce == 1          # the bounce after the PSS trees'
    assert GuidingSpec(preset="relay", pss_trees=False).world_first_bounce == 0
    assert GuidingSpec(preset="relay", world_from_bounce=3).world_first_bounce == 3
    assert not GuidingSpec.paper().world_guide
    # A bounce takes one guide; and something must guide.
    with pytest.raises(ValidationError, match="a bounce takes one guide"):
        GuidingSpec(preset="relay", world_from_bounce=0)
    with pytest.raises(ValidationError, match="nothing guides"):
        GuidingSpec(preset="farm", pss_trees=False)
    with pytest.raises(ValidationError, match="world_resolution"):
        GuidingSpec(preset="relay", world_resolution=12)


def test_the_tile_count_is_what_split_tiles_makes():
    from services.render_spec import split_tiles, tile_count

    for width, height, size in ((64, 36, 16), (65, 36, 16), (1, 1, 8), (320, 180, 64), (100, 7, 8)):
        assert tile_count(width, height, size) == len(split_tiles(width, height, size))
