"""The farm processes' logs: text for people, or one JSON object per line for a log pipeline.

``PSSFARM_LOG_FORMAT=json`` makes every line of ``pssfarm worker``, ``compositor`` and ``up``'s
children a JSON object: ``time`` (ISO 8601, UTC), ``level``, ``logger``, ``message`` and, where the
line is about a tile, its ``job``, ``frame`` and ``tile`` as fields of their own (the worker logs
them with ``extra=tile_fields(task)``), so that a tile's history can be selected without parsing
the message. The text format puts the same ids in front of the message.
"""

from __future__ import annotations

import json
import logging
import sys
from datetime import datetime, timezone

#: The fields a record may carry about the tile it concerns.
TILE_FIELDS = ("job", "frame", "tile")


def tile_fields(task) -> dict:
    """``extra=`` for a log call about ``task`` (a queue Task)."""
    return {"job": task.job_id, "frame": task.frame, "tile": task.tile.index}


class JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        document = {"time": datetime.fromtimestamp(record.created, timezone.utc).isoformat(timespec="milliseconds"),
                    "level": record.levelname, "logger": record.name, "message": record.getMessage()}
        document.update({key: getattr(record, key) for key in TILE_FIELDS if hasattr(record, key)})
        if record.exc_info:
            document["exception"] = self.formatException(record.exc_info)
        return json.dumps(document)


class TextFormatter(logging.Formatter):
    def __init__(self):
        super().__init__("%(asctime)s %(name)s %(levelname)s %(message)s")

    def formatMessage(self, record: logging.LogRecord) -> str:
        ids = " ".join(f"{key}={getattr(record, key)}" for key in TILE_FIELDS if hasattr(record, key))
        if ids:  # (on a copy: other handlers see the record as it was)
            record = logging.makeLogRecord({**record.__dict__, "message": f"[{ids}] {record.message}"})
        return super().formatMessage(record)


def configure(log_format: str = "text", verbose: bool = False) -> None:
    """The root logger's one stderr handler in ``log_format`` (text or json)."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter() if log_format == "json" else TextFormatter())
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
