"""``python -m cli ...`` is ``pssfarm ...`` (the local stack starts its processes so)."""

from cli.main import app

app()
