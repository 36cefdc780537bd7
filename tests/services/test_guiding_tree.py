"""The guiding knobs as a tree (services/guiding_tree.py): written, read back, refused, in the schema."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from services.guiding_tree import EXPERT, PLACE, TOP
from services.render_spec import GuidingSpec, RenderSpec


def test_every_field_has_one_place_in_the_tree():
    places = list(PLACE.values())
    assert set(PLACE) == set(GuidingSpec.model_fields) and len(places) == len(set(places))
    assert sum(len(names) for names in EXPERT.values()) + len(TOP) == len(GuidingSpec.model_fields)


def test_the_tree_and_the_flat_fields_give_the_same_spec_and_it_dumps_as_the_tree():
    tree = GuidingSpec(preset="farm", expert={"trees": {"guide_prob": 0.3}, "world": {"alpha": 0.4}})
    flat = GuidingSpec(preset="farm", guide_prob=0.3, world_alpha=0.4)
    assert tree == flat and tree.guide_prob == 0.3 and tree.world_alpha == 0.4
    assert tree.adaptive  # the preset filled what was not given
    dumped = tree.model_dump()
    assert set(dumped) == {*TOP, "expert"} and set(dumped["expert"]) == set(EXPERT)
    assert dumped["expert"]["world"]["alpha"] == 0.4 and "world_alpha" not in dumped
    spec = RenderSpec(guiding=tree)
    assert RenderSpec.model_validate_json(spec.model_dump_json()) == spec


@pytest.mark.parametrize("guiding, message", [
    ({"expert": {"wrold": {"alpha": 0.4}}}, "expert.wrold is not a group of guiding knobs; the groups: trees, world"),
    ({"expert": {"world": {"alfa": 0.4}}}, "expert.world.alfa is not a guiding knob; expert.world has: enabled"),
    ({"expert": {"world": 0.4}}, "expert.world must be an object of knobs"),
    ({"expert": {"trees": {"guide_prob": 1.5}}}, "Input should be less than 1"),
])
def test_a_wrong_knob_is_refused_naming_what_there_is(guiding, message):
    with pytest.raises(ValidationError, match=message):
        GuidingSpec(**guiding)


def test_the_schema_shows_the_tree():
    schema = RenderSpec.model_json_schema()
    guiding = schema["$defs"]["GuidingSpec"]["properties"]
    assert set(guiding) == {*TOP, "expert"}
    world = schema["$defs"]["GuidingWorld"]["properties"]["alpha"]
    assert world["exclusiveMaximum"] == 1.0 and "world guide" in world["description"]
