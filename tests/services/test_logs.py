"""services/logs.py: JSON lines with the tile's ids as fields, and the text format's prefix."""

import json
import logging

from services.logs import JsonFormatter, TextFormatter


def record(message, *args, **extra):
    rec = logging.LogRecord("pssfarm.worker", logging.WARNING, __file__, 1, message, args, None)
    rec.__dict__.update(extra)
    return rec


def test_json_lines_carry_the_tile_ids_as_fields():
    line = JsonFormatter().format(record("tile %d: %s", 3, "accepted", job="j1", frame=5, tile=3))
    document = json.loads(line)
    assert document["message"] == "tile 3: accepted" and document["level"] == "WARNING"
    assert (document["job"], document["frame"], document["tile"]) == ("j1", 5, 3)
    assert document["logger"] == "pssfarm.worker" and "T" in document["time"]
    assert "job" not in json.loads(JsonFormatter().format(record("no tile here")))


def test_text_lines_put_the_ids_before_the_message():
    line = TextFormatter().format(record("tile %d: %s", 3, "accepted", job="j1", frame=5, tile=3))
    assert line.endswith("pssfarm.worker WARNING [job=j1 frame=5 tile=3] tile 3: accepted")
    assert TextFormatter().format(record("plain")).endswith("pssfarm.worker WARNING plain")
