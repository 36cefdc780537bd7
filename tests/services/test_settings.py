"""Settings come from PSSFARM_* variables, are typed, and refuse bad values with a message."""

import pytest
from pydantic import ValidationError

from services.settings import get_settings


def test_defaults(monkeypatch):
    for name in ("PSSFARM_REDIS_URL", "PSSFARM_API_HOST", "PSSFARM_API_PORT", "PSSFARM_VARIANT"):
        monkeypatch.delenv(name, raising=False)
    settings = get_settings()
    assert settings.redis_url is None
    assert (settings.api_host, settings.api_port) == ("127.0.0.1", 8000)
    assert settings.variant == "llvm_ad_rgb"


def test_environment_is_read_when_asked(monkeypatch):
    monkeypatch.setenv("PSSFARM_REDIS_URL", "redis://127.0.0.1:7777/1")
    monkeypatch.setenv("PSSFARM_API_PORT", "9001")
    monkeypatch.setenv("PSSFARM_VARIANT", "cuda_ad_rgb")
    settings = get_settings()
    assert settings.redis_url == "redis://127.0.0.1:7777/1"
    assert settings.api_port == 9001 and settings.variant == "cuda_ad_rgb"


@pytest.mark.parametrize("name, value, message", [
    ("PSSFARM_REDIS_URL", "localhost:6379", "not a Redis URL"),
    ("PSSFARM_API_PORT", "70000", "less than or equal to 65535"),
    ("PSSFARM_VARIANT", "scalar_spectral_polarized", "llvm_ad_rgb"),
])
def test_bad_values_are_refused(monkeypatch, name, value, message):
    monkeypatch.setenv(name, value)
    with pytest.raises(ValidationError, match=message):
        get_settings()
