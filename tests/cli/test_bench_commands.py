"""The ``pssfarm bench`` commands, end to end at tiny resolutions (scenes/direct at 32x32).

They run in-process through typer's CliRunner (one Mitsuba for all, kernels
compiled once); each keeps its reference cache in the test's own data folder.
The numbers are not checked for quality here, only that the commands work and
that what they write follows the schema in BENCHMARKS.md.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app

REPO = Path(__file__).resolve().parents[2]
SCENE = REPO / "scenes" / "direct" / "scene.xml"
METHODS = ("path", "unguided", "guided", "unguided_nonee1", "guided_nonee1")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def data_dir(tmp_path, monkeypatch) -> Path:
    folder = tmp_path / "data"
    monkeypatch.setenv("PSSFARM_DATA_DIR", str(folder))
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
    return folder


def invoke(*args: str):
    result = CliRunner().invoke(app, ["bench", *args], catch_exceptions=False)
    return result


def finite(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


@pytest.fixture(scope="module")
def quality_run(tmp_path_factory):
    """One small `bench quality` run shared by the schema checks (about 10 s)."""
    base = tmp_path_factory.mktemp("quality")
    mp = pytest.MonkeyPatch()
    mp.setenv("PSSFARM_DATA_DIR", str(base / "data"))
    try:
        out = base / "out"
        result = invoke("quality", "--scene", str(SCENE), "--res", "32x32", "--seconds", "1", "--ref-spp", "256",
                        "--max-rungs", "3", "--out", str(out),
                        "--variant", 'guided_1b:{"guided_bounces": 1, "combine": "all"}')
    finally:
        mp.undo()
    assert result.exit_code == 0, result.output
    return out, result


def test_quality_result_json_follows_the_schema(quality_run):
    out, _ = quality_run
    doc = json.loads((out / "result.json").read_text())
    assert doc["scene"] == str(SCENE)
    assert doc["seconds"] == 1.0 and doc["resolution"] == [32, 32]
    assert set(doc["methods"]) == {*METHODS, "guided_1b"}
    for name, entry in doc["methods"].items():
        for key in ("relmse", "mse", "mape", "time_s", "relmse_at_budget", "efficiency", "warmup_s"):
            assert finite(entry[key]) and entry[key] >= 0, (name, key, entry[key])
        assert isinstance(entry["spp"], int) and entry["spp"] >= 8
        assert entry["relmse"] > 0
        if name == "path":
            assert entry["zero_radiance_ratio"] is None  # Mitsuba's path does not measure it
            assert entry["vs_path"] == pytest.approx(1.0)
        else:
            assert 0.0 <= entry["zero_radiance_ratio"] <= 1.0
        curve = entry["curve"]
        assert 1 <= len(curve) <= 3 and len(curve) == len(entry["rungs"])
        assert all(len(p) == 2 and finite(p[0]) and finite(p[1]) for p in curve)
        times = [t for t, _ in curve]
        assert times == sorted(times), f"{name}: curve not monotone in time"
        assert entry["spp"] == entry["rungs"][-1]["spp"] and entry["time_s"] == entry["rungs"][-1]["time_s"]
        assert (out / entry["image"]).is_file()
    assert doc["methods"]["guided_1b"]["spec"]["guiding"]["expert"]["trees"]["guided_bounces"] == 1
    assert not doc["methods"]["guided_nonee1"]["spec"]["guiding"]["expert"]["paths"]["nee_first_bounce"]
    assert doc["reference"]["spp"] == 256 and Path(doc["reference"]["path"]).is_file()


def test_quality_with_seeds_reports_median_and_range(data_dir, tmp_path):
    out = tmp_path / "q"
    result = invoke("quality", "--scene", str(SCENE), "--res", "32x32", "--seconds", "0.5", "--ref-spp", "64",
                    "--max-rungs", "2", "--methods", "path,relay", "--seeds", "2", "--out", str(out))
    assert result.exit_code == 0, result.output
    doc = json.loads((out / "result.json").read_text())
    assert doc["seeds"] == 2
    relay = doc["methods"]["relay"]
    assert [s["seed"] for s in relay["seeds"]] == [0, 1]
    ratios = [s["vs_path"] for s in relay["seeds"]]
    assert relay["vs_path_median"] == pytest.approx(sorted(ratios)[0] / 2 + sorted(ratios)[1] / 2)
    assert relay["vs_path_min"] == min(ratios) and relay["vs_path_max"] == max(ratios)
    # The firefly-robust ratios beside them: path's trimmed relMSE at T over the method's, per seed.
    path = doc["methods"]["path"]
    trimmed = [p["relmse_trimmed"] * p["time_s"] / (r["relmse_trimmed"] * r["time_s"])
               for p, r in zip(path["seeds"], relay["seeds"])]
    assert [s["vs_path_trimmed"] for s in relay["seeds"]] == pytest.approx(trimmed)
    assert relay["vs_path_trimmed_median"] == pytest.approx(sum(trimmed) / 2)
    assert 0 < relay["relmse_trimmed"] <= relay["relmse"]
    # Two seeds really are two ladders: different images, so different errors at the same spp: at
    # their first rung (how far each climbs within T depends on the machine's load; under load
    # one seed's ladder stopped a rung earlier than the other's).
    first, second = relay["seeds"]
    assert first["rungs"][0][0] == second["rungs"][0][0] and first["rungs"][0][1] != second["rungs"][0][1]
    assert finite(doc["reference"]["noise_relmse"]) and "relmse_minus_reference_noise" in relay
    assert "median of 2" in result.output
    # Seed 0 climbs path's rung first, seed 1 the relay's (a machine that slows within a rung
    # then favours neither).
    for seed, first_up in ((0, "path"), (1, "relay")):
        starts = {name: doc["methods"][name]["seeds"][seed]["started_at"] for name in ("path", "relay")}
        assert min(starts, key=starts.get) == first_up, starts


def test_path_again_is_path_with_its_own_seeds():
    from bench.frames import base_spec, standard_method
    from bench.quality import seed_key

    base = base_spec((32, 32), None)
    path, again = standard_method("path", base), standard_method("path_again", base)
    assert again.spec == path.spec and again.spec.integrator == "path"
    assert seed_key("path", 64, 1) != seed_key("path_again", 64, 1)


def test_quality_writes_valid_pngs(quality_run):
    out, result = quality_run
    for name in ("convergence.png", "compare.png"):
        data = (out / name).read_bytes()
        assert data[:8] == PNG_MAGIC, name
        from PIL import Image
        with Image.open(out / name) as img:
            img.verify()
    assert "relMSE" in result.output


def test_reference_is_cached(data_dir):
    args = ("reference", "--scene", str(SCENE), "--res", "32x32", "--spp", "64")
    first = invoke(*args)
    assert first.exit_code == 0, first.output
    assert "rendered" in first.output
    files = list((data_dir / "references").glob("*.exr"))
    assert len(files) == 1
    before = files[0].read_bytes()
    mtime = files[0].stat().st_mtime_ns
    second = invoke(*args)
    assert second.exit_code == 0, second.output
    assert "cache hit" in second.output
    assert files[0].read_bytes() == before and files[0].stat().st_mtime_ns == mtime
    # Another spp is another reference.
    assert invoke("reference", "--scene", str(SCENE), "--res", "32x32", "--spp", "32").exit_code == 0
    assert len(list((data_dir / "references").glob("*.exr"))) == 2


def test_reference_cache_hit_returns_the_same_pixels(data_dir):
    from bench.reference import get_reference

    kwargs = dict(spp=16, resolution=(32, 32), params={}, max_depth=None, data_dir=data_dir)
    fresh = get_reference(SCENE, **kwargs)
    hit = get_reference(SCENE, **kwargs)
    assert not fresh.cached and hit.cached and fresh.key == hit.key
    assert (fresh.rgb == hit.rgb).all() and fresh.max_depth == 8


def test_zero_radiance_table(data_dir, tmp_path):
    out = tmp_path / "zero"
    result = invoke("zero-radiance", "--scene", str(SCENE), "--res", "32x32", "--spp-list", "64,128",
                    "--out", str(out))
    assert result.exit_code == 0, result.output
    doc = json.loads((out / "zero_radiance.json").read_text())
    assert [row["spp"] for row in doc["rows"]] == [64, 128]
    for row in doc["rows"]:
        for key in ("unguided", "guided", "guided_first_iteration"):
            assert 0.0 <= row[key] <= 1.0
    assert doc["rows"][0]["paper_ajar_ours"] == 94.70
    table = (out / "zero_radiance.md").read_text()
    assert "| 64 |" in table and "94.70%" in table and "96.58%" in table


def test_throughput(data_dir, tmp_path):
    out = tmp_path / "tp"
    result = invoke("throughput", "--scene", str(SCENE), "--res", "32x32", "--spp", "16", "--repeats", "1",
                    "--out", str(out))
    assert result.exit_code == 0, result.output
    doc = json.loads((out / "throughput.json").read_text())
    assert set(doc["methods"]) == {"path", "unguided", "guided", "relay"}
    for name, entry in doc["methods"].items():
        assert entry["samples"] == 32 * 32 * 16
        assert finite(entry["samples_per_s"]) and entry["samples_per_s"] > 0
        assert 0.0 <= entry["tree_share"] <= 1.0 and 0.0 <= entry["world_guide_share"] <= 1.0
        assert (entry["world_guide_s"] > 0) == (name == "relay")
        assert entry["kernels_compiled_warm"] == 0, f"{name} compiled kernels in a warm frame"
    assert doc["methods"]["path"]["tree_share"] == 0.0 and doc["methods"]["path"]["vs_path"] == 1.0
    assert doc["farm"]["status"] == "not measured"
    assert "not measured" in result.output


@pytest.mark.parametrize("args, message", [
    (("quality", "--scene", "no/such/scene.xml", "--seconds", "1", "--out", "x"), "is not a file"),
    (("quality", "--scene", str(SCENE), "--seconds", "0", "--out", "x"), "positive budget"),
    (("quality", "--scene", str(SCENE), "--seconds", "1", "--out", "x", "--methods", "pth"), "choose from"),
    (("quality", "--scene", str(SCENE), "--seconds", "1", "--out", "x", "--variant", "v:{bad"), "not JSON"),
    (("reference", "--scene", str(SCENE), "--res", "32by32"), "WIDTHxHEIGHT"),
    (("zero-radiance", "--scene", str(SCENE), "--spp-list", "64,x", "--out", "x"), "comma-separated"),
    (("queue", "--workers", "10,x", "--out", "x"), "comma-separated"),
    (("queue", "--seconds", "0", "--out", "x"), "positive number"),
])
def test_bad_input_exits_2_with_a_fix(data_dir, args, message):
    result = invoke(*args)
    assert result.exit_code == 2
    assert message in result.output
