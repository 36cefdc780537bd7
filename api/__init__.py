"""pssfarm's HTTP API (FastAPI)."""
