"""``pssfarm bench queue`` end to end: its own redis-server, simulated workers in processes, the JSON it writes."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from cli.main import app


def test_queue_benchmark_counts_every_tile_once(tmp_path):
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["bench", "queue", "--workers", "3,12", "--seconds", "1", "--out", str(out)],
                                catch_exceptions=False)
    assert result.exit_code == 0, result.output
    document = json.loads((out / "queue.json").read_text())
    assert document["schema"] == "pssfarm.bench.queue/1"
    assert [row["workers"] for row in document["rows"]] == [3, 12]
    for row in document["rows"]:
        # The farm's own books (done sets, the tiles_done counter) agree with what the clients were told.
        books = row["exactly_once"]
        assert books["ok"] and books["accepted_by_clients"] >= row["tiles_in_window"] > 0, books
        assert row["tiles_per_s"] == row["tiles_in_window"] / row["seconds"]
        assert 0 < row["claim_p50_ms"] <= row["claim_p99_ms"] and row["claim_p99_ms"] <= row["cycle_p99_ms"] * 1.01
        assert row["redis_cpu_us"] > 0 and row["client_cpu_us"] > 0
        assert "evalsha" in row["redis_us_per_tile_by_command"]  # the Lua scripts: claim, heartbeat, submit
        assert row["stream_min_waiting"] > 0  # the feeder kept tasks waiting: the workers never ran dry
    assert "exactly once" in result.output

