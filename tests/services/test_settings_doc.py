"""docs/settings.md is the settings table generated from services/settings.py, every setting in it."""

from __future__ import annotations

from pathlib import Path

from services.settings import Settings, settings_page

REPO = Path(__file__).resolve().parents[2]


def test_the_settings_page_is_generated_from_the_settings():
    page = (REPO / "docs" / "settings.md").read_text()
    assert page == settings_page(), "docs/settings.md is stale: run python -m services.settings > docs/settings.md"


def test_every_setting_is_described():
    assert all(field.description for field in Settings.model_fields.values())
    page = settings_page()
    assert all(f"`PSSFARM_{name.upper()}`" in page for name in Settings.model_fields)
