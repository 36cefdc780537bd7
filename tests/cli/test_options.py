"""One option vocabulary for ``pssfarm render`` and ``pssfarm submit`` (cli/options.py)."""

from __future__ import annotations

import inspect

import pytest
import typer
from typer.main import get_command

from cli.main import app
from cli.options import SHARED, parse_guide


def _options(name: str) -> dict[str, tuple[str, ...]]:
    """The named command's options: parameter name -> its flags."""
    command = get_command(app).commands[name]
    return {p.name: tuple(sorted(p.opts + p.secondary_opts)) for p in command.params
            if p.param_type_name == "option"}


def test_render_and_submit_take_every_shared_option_under_the_same_flags():
    render, submit = _options("render"), _options("submit")
    for name in SHARED:
        assert name in render and name in submit, name
        assert render[name] == submit[name], (name, render[name], submit[name])
    # The names a first submit is tried with work on both.
    assert "--res" in render["res"] and "--res" in submit["res"] and "--resolution" in submit["res"]
    assert "--preset" in submit["preset"]


def test_every_shared_option_is_declared_once():
    """Both commands annotate a shared parameter with the same type from cli/options.py."""
    from cli.farm import submit
    from cli.render import render

    for name in SHARED:
        assert (inspect.signature(render).parameters[name].annotation
                == inspect.signature(submit).parameters[name].annotation), name


def test_guide_sets_any_guiding_knob_by_its_place_in_the_tree_or_its_field_name():
    assert parse_guide(["trees.guide_prob=0.3", "expert.trees.adaptive=true", "combine=last",
                        "trees.collect_iterations=null", "world.scope=frame"]) == {
        "guide_prob": 0.3, "adaptive": True, "combine": "last", "collect_iterations": None, "world_scope": "frame"}
    for bad in ("trees.guide_prob", "not_a_field=1", "=3", "world.guide_prob=0.3"):
        with pytest.raises(typer.BadParameter, match="KEY=VALUE with KEY a guiding knob"):
            parse_guide([bad])
