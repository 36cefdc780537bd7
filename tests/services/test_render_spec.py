"""The render spec: guiding presets, validation messages, JSON round trips."""

import pytest
from pydantic import ValidationError

from services.render_spec import GUIDING_PRESETS, GuidingSpec, RenderSpec


def test_presets_fill_what_the_caller_leaves_out():
    farm, paper = GuidingSpec(), GuidingSpec.paper()
    assert farm.preset == "farm" and paper.preset == "paper"
    assert (farm.guided_bounces, farm.combine, farm.adaptive) == (1, "all", True)
    # The paper's method: n = m = 2, guide probability 0.5, 1/8 collecting, last iteration only.
    assert (paper.guided_bounces, paper.dims_per_bounce, paper.guide_prob, paper.collect_fraction,
            paper.combine, paper.adaptive) == (2, 2, 0.5, 0.125, "last", False)
    # A field given always wins over the preset.
    assert GuidingSpec(guided_bounces=2).guided_bounces == 2 and GuidingSpec(guided_bounces=2).adaptive
    assert GuidingSpec.paper(combine="all").combine == "all"
    assert set(GUIDING_PRESETS["farm"]) <= set(GuidingSpec.model_fields)


def test_job_specs_default_to_the_farm_preset_and_round_trip():
    # A partial guiding object (as the API receives it) is filled from its preset too.
    spec = RenderSpec(guiding={"guide_prob": 0.6})
    assert spec.guiding.adaptive and spec.guiding.guide_prob == 0.6
    assert RenderSpec().guiding == GuidingSpec()
    assert RenderSpec(guiding={"preset": "paper"}).guiding == GuidingSpec.paper()
    again = RenderSpec.model_validate_json(spec.model_dump_json())
    assert again == spec


def test_bad_guiding_input_says_what_is_wrong():
    with pytest.raises(ValidationError, match="'farm' or 'paper'"):
        GuidingSpec(preset="fast")
    with pytest.raises(ValidationError, match="collect_iterations >= 2"):
        GuidingSpec(collect_iterations=1)  # the farm preset is adaptive
    assert GuidingSpec(collect_iterations=1, adaptive=False).collect_iterations == 1
