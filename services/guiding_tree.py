"""The guiding knobs as people write and read them: three choices on top, the research knobs under
``expert``, one group per part of the method.

    {"preset": "relay", "enabled": true, "reuse": "none",
     "expert": {"trees": {"guide_prob": 0.5, ...}, "world": {"alpha": 0.5, ...}, "lights": {...},
                "learning": {...}, "reuse": {...}, "paths": {...}}}

``GuidingSpec`` (services/render_spec.py) is one flat, validated model: the engine reads
``guiding.world_alpha``. This module is the map between the two: a spec arrives as the tree
(:func:`flatten`), is validated flat, and is written back as the tree (:func:`to_tree`: job
records, the API's answers, the EXR header). The flat form a spec had before the tree is still
accepted, so stored jobs and old clients keep working. :func:`tree_model` builds the nested
models of the API's schema from the flat fields (their types, limits and descriptions), so the
two cannot drift.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, create_model

#: The choices a user makes; everything else is under ``expert``.
TOP = ("preset", "enabled", "reuse")

#: expert group -> {name in the group: the flat GuidingSpec field}.
EXPERT: dict[str, dict[str, str]] = {
    # The paper's primary-sample-space k-d trees, one per guiding region.
    "trees": {"enabled": "pss_trees", "guided_bounces": "guided_bounces", "dims_per_bounce": "dims_per_bounce",
              "guide_prob": "guide_prob", "collect_fraction": "collect_fraction",
              "collect_iterations": "collect_iterations", "max_depth": "max_tree_depth",
              "split_threshold": "split_threshold", "split_on": "split_on", "region_size": "region_size",
              "combine": "combine", "adaptive": "adaptive", "adaptive_cost": "adaptive_cost"},
    # The relay's world-space directional guide.
    "world": {"enabled": "world_guide", "scope": "world_scope", "auto": "world_auto",
              "from_bounce": "world_from_bounce", "bounces": "world_bounces", "rr": "world_rr",
              "cells": "world_cells", "extent": "world_extent", "resolution": "world_resolution",
              "alpha": "world_alpha",
              "weight_bound": "world_weight_bound", "min_records": "world_min_records"},
    # The light guide: NEE's emitter chosen per cell.
    "lights": {"enabled": "light_guide", "mix": "light_mix", "learn_fraction": "light_learn_fraction",
               "learn_min_spp": "light_learn_min_spp", "learn_max_spp": "light_learn_max_spp",
               "min_gain": "light_min_gain"},
    # The frame's learning pass and what it decides.
    "learning": {"fraction": "world_learn_fraction", "zero_ratio": "world_zero_ratio",
                 "trees_zero_ratio": "trees_zero_ratio", "min_efficiency": "world_min_efficiency",
                 "measure_fraction": "world_measure_fraction", "vertex_cost": "guided_vertex_cost",
                 "in_image": "learning_in_image", "directional_weight": "directional_learning_weight"},
    # Animations that reuse a key frame's guide (``reuse`` on top switches it on).
    "reuse": {"frames": "reuse_frames", "key": "reuse_key", "key_learn_fraction": "reuse_key_learn_fraction",
              "refresh": "reuse_refresh"},
    # The path tracer's protocol (the paper's experiments, the BSDF-only baseline).
    "paths": {"nee_first_bounce": "nee_first_bounce", "emitter_sampling": "emitter_sampling"},
}

#: flat field -> its place in the tree ("world.alpha"; a top-level field: its own name).
PLACE: dict[str, str] = {**{name: name for name in TOP},
                         **{flat: f"{group}.{name}" for group, names in EXPERT.items() for name, flat in names.items()}}


def flatten(data: Any) -> Any:
    """A spec as the tree (or flat, or mixed) -> flat fields; an unknown group or knob under
    ``expert`` raises ValueError naming the known ones."""
    if not isinstance(data, dict) or "expert" not in data:
        return data
    flat = {k: v for k, v in data.items() if k != "expert"}
    expert = data["expert"]
    if not isinstance(expert, dict):
        raise ValueError("expert must be an object of groups: " + ", ".join(EXPERT))
    for group, knobs in expert.items():
        if group not in EXPERT:
            raise ValueError(f"expert.{group} is not a group of guiding knobs; the groups: {', '.join(EXPERT)}")
        if not isinstance(knobs, dict):
            raise ValueError(f"expert.{group} must be an object of knobs: {', '.join(EXPERT[group])}")
        for name, value in knobs.items():
            if name not in EXPERT[group]:
                raise ValueError(f"expert.{group}.{name} is not a guiding knob; expert.{group} has: "
                                 f"{', '.join(EXPERT[group])}")
            flat[EXPERT[group][name]] = value
    return flat


def to_tree(flat: dict) -> dict:
    """Flat fields (a ``GuidingSpec`` dump) -> the tree."""
    tree: dict[str, Any] = {name: flat[name] for name in TOP if name in flat}
    expert: dict[str, dict] = {}
    for group, names in EXPERT.items():
        values = {name: flat[field] for name, field in names.items() if field in flat}
        if values:
            expert[group] = values
    if expert:
        tree["expert"] = expert
    return tree


def tree_model(flat_model: type[BaseModel]) -> type[BaseModel]:
    """The nested models of the tree, each knob with its flat field's type, limits and description."""
    fields = flat_model.model_fields

    def field_of(flat: str):
        info = fields[flat]
        return (info.annotation, info)

    groups = {group: create_model(f"Guiding{group.capitalize()}", __config__=ConfigDict(extra="forbid"),
                                  **{name: field_of(flat) for name, flat in names.items()})
              for group, names in EXPERT.items()}
    expert = create_model("GuidingExpert", __config__=ConfigDict(extra="forbid"),
                          **{group: (model | None, None) for group, model in groups.items()})
    return create_model("GuidingSpec", __config__=ConfigDict(extra="forbid"),
                        __doc__=flat_model.__doc__,
                        **{name: field_of(name) for name in TOP}, expert=(expert | None, None))


def knobs_page(flat_model: type[BaseModel]) -> str:
    """docs/knobs.md: every guiding knob by its place in the tree, with the default preset's value
    (``python -m services.render_spec > docs/knobs.md``; the tests check it is current)."""
    relay = flat_model().model_dump()  # the tree of the default preset
    lines = ["# Guiding knobs", "",
             "Every field of a job's `guiding` (services/render_spec.py `GuidingSpec`), by its place in the tree: the "
             "three choices on top, the research knobs under `expert`. In a spec: `{\"guiding\": {\"preset\": \"farm\", "
             "\"expert\": {\"trees\": {\"guide_prob\": 0.3}}}}`; on the command line: `--preset farm --guide "
             "trees.guide_prob=0.3`. The value shown is the default preset's (`relay`); a preset fills the knobs a "
             "spec leaves out ([guiding.md](guiding.md)). Generated by `python -m services.render_spec > "
             "docs/knobs.md`; the descriptions name other knobs by their field, the engine's name.", "",
             "| knob | field | relay | what it does |", "|---|---|---|---|"]
    fields = flat_model.model_fields

    def row(place: str, flat: str, value) -> str:
        text = (fields[flat].description or "").replace("|", "\\|")
        return f"| `{place}` | `{flat}` | `{value}` | {text} |"

    lines += [row(name, name, relay.get(name)) for name in TOP]
    for group, names in EXPERT.items():
        values = relay.get("expert", {}).get(group, {})
        lines += [row(f"expert.{group}.{name}", flat, values.get(name)) for name, flat in names.items()]
    return "\n".join(lines) + "\n"
