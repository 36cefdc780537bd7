"""The generated pages are current: docs/settings.md from services/settings.py, docs/knobs.md from GuidingSpec."""

from __future__ import annotations

from pathlib import Path

from services.guiding_tree import PLACE, knobs_page
from services.render_spec import GuidingSpec
from services.settings import Settings, settings_page

REPO = Path(__file__).resolve().parents[2]


def test_the_settings_page_is_generated_from_the_settings():
    page = (REPO / "docs" / "settings.md").read_text()
    assert page == settings_page(), "docs/settings.md is stale: run python -m services.settings > docs/settings.md"


def test_every_setting_is_described():
    assert all(field.description for field in Settings.model_fields.values())
    page = settings_page()
    assert all(f"`PSSFARM_{name.upper()}`" in page for name in Settings.model_fields)


def test_the_knobs_page_is_generated_from_the_guiding_spec():
    page = (REPO / "docs" / "knobs.md").read_text()
    assert page == knobs_page(GuidingSpec), "docs/knobs.md is stale: run python -m services.render_spec > docs/knobs.md"
    assert all(f"`{place}`" in page or f"`expert.{place}`" in page for place in PLACE.values())

