"""`pssfarm render`: a local render writes EXR frames and stats; bad input exits 2 with a message."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from services.imageio import read_exr
from tests.worker.render_helpers import SCENES

DOOR = str(SCENES / "door-gap" / "scene.xml")
runner = CliRunner()


def test_render_two_frames(tmp_path):
    out = tmp_path / "out"
    import OpenEXR

    result = runner.invoke(app, ["render", DOOR, "--res", "32x18", "--spp", "16", "--frames", "3-4",
                                 "--tile-size", "16", "--compression", "piz", "--out", str(out)])
    assert result.exit_code == 0, result.output
    for frame in (3, 4):
        channels, header = read_exr(out / f"frame_{frame:04d}.exr")
        assert channels["RGB"].shape == (18, 32, 3) and np.isfinite(channels["RGB"]).all()
        assert header["pssfarm_frame"] == frame
        assert header["compression"] == OpenEXR.PIZ_COMPRESSION
        assert header["pssfarm_preset"] == "relay" and header["pssfarm_film_filter"] == "BoxFilter"
        assert (out / f"frame_{frame:04d}.preview.png").exists()
    stats = json.loads((out / "stats.json").read_text())
    assert [f["frame"] for f in stats["frames"]] == [3, 4]
    assert stats["frames"][0]["tiles"] == 2 * 2
    # The door angle is the frame: the two frames differ.
    a, _ = read_exr(out / "frame_0003.exr")
    b, _ = read_exr(out / "frame_0004.exr")
    assert not np.array_equal(a["RGB"], b["RGB"])


def test_native_integrator_through_the_same_tiles(tmp_path):
    result = runner.invoke(app, ["render", DOOR, "--res", "32x18", "--spp", "8", "--integrator", "path",
                                 "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    channels, header = read_exr(tmp_path / "frame_0000.exr")
    assert header["pssfarm_integrator"] == "path" and (channels["spp"] == 8).all()


def test_guiding_presets_reach_the_frame(tmp_path):
    # The EXR header records the guiding the frame was rendered with: by default the relay
    # preset, --preset farm the farm's (adaptive, every sample in the image), --preset paper
    # the paper's method; the stats say what drew each region's render iteration. The spp
    # channel counts the samples in each pixel: the paper's last iteration (28 of 32), the
    # farm's 32, the relay's 32 and its directional learning pass's after the first
    # iteration (1/4 of 32 in [1, 1, 2, 4]: 7, at half weight each).
    for name, flags, combine, adaptive, spp in (("paper", ["--preset", "paper"], "last", False, 28),
                                                ("farm", ["--preset", "farm"], "all", True, 32),
                                                ("relay", [], "all", False, 32 + 7)):
        out = tmp_path / name
        result = runner.invoke(app, ["render", DOOR, "--res", "32x18", "--spp", "32", "--tile-size", "32",
                                     "--out", str(out), *flags])
        assert result.exit_code == 0, result.output
        channels, header = read_exr(out / "frame_0000.exr")
        guiding = json.loads(header["pssfarm_guiding"])  # non-scalar attributes are stored as JSON
        trees = guiding["expert"]["trees"]
        assert (guiding["preset"], trees["combine"], trees["adaptive"]) == (name, combine, adaptive)
        assert (channels["spp"] == spp).all()
        samplers = json.loads((out / "stats.json").read_text())["frames"][0]["render_iteration_samplers"]
        assert sum(samplers.values()) == 2 * 2  # 16 px regions over 32x18
        assert set(samplers) <= ({"guided", "uniform", "path"} if adaptive else {"guided"})
    # An option given wins over the preset.
    out = tmp_path / "override"
    result = runner.invoke(app, ["render", DOOR, "--res", "32x18", "--spp", "32", "--out", str(out),
                                 "--preset", "paper", "--guide", "trees.combine=all"])
    assert result.exit_code == 0, result.output
    assert json.loads(read_exr(out / "frame_0000.exr")[1]["pssfarm_guiding"])["expert"]["trees"]["combine"] == "all"


def test_bad_input_exits_2_with_a_message(tmp_path):
    cases = [
        (["render", str(tmp_path / "missing.xml")], "does not exist"),
        (["render", DOOR, "--res", "wide"], "WIDTHxHEIGHT"),
        (["render", DOOR, "--integrator", "bdpt"], "pss_guided or path"),
        (["render", DOOR, "--frames", "5-1"], "frames"),
        (["render", DOOR, "--guide", "trees.guide_prob=1.5"], "guide_prob"),
        (["render", DOOR, "--guide", "guide_probability=0.3"], "is not KEY=VALUE"),
        (["render", DOOR, "--guide", "combine=median"], "combine"),
        (["render", DOOR, "--guide", "adaptive_cost=0.5"], "adaptive_cost"),
        (["render", DOOR, "--preset", "fast"], "'farm', 'paper' or 'relay'"),
        (["render", DOOR, "--compression", "lzw"], "choose from none, rle"),
        (["render", DOOR, "--reuse", "always"], "'none' or 'previous_frame'"),
        (["render", DOOR, "--reuse", "previous_frame", "--preset", "farm"], "reuses a frame's world guide"),
        (["render", DOOR, "--time-limit", "0"], "time_limit_s"),
        (["render", DOOR, "--time-limit", "10", "--noise-threshold", "0.1"], "give one of them"),
        (["render", DOOR, "--time-limit", "10", "--frames", "1-2", "--reuse", "previous_frame"],
         "time_limit_s with guiding.reuse"),
    ]
    for args, message in cases:
        result = runner.invoke(app, args + ["--out", str(tmp_path)])
        assert result.exit_code == 2, (args, result.output)
        assert message in result.output, (args, result.output)


def test_render_failure_exits_1(tmp_path):
    """A scene the renderer refuses (a cropped film resized by --res): exit 1 and why."""
    cropped = tmp_path / "cropped.xml"
    cropped.write_text(open(DOOR).read().replace('<rfilter type="box"/>', '<rfilter type="box"/>'
                                                 '<integer name="crop_width" value="16"/>'
                                                 '<integer name="crop_height" value="8"/>'))
    result = runner.invoke(app, ["render", str(cropped), "--res", "64x64", "--out", str(tmp_path)])
    assert result.exit_code == 1
    assert "cannot resize a film that renders a crop window" in result.output


def test_an_animation_reuses_its_key_frames_guide_with_the_pixels_of_the_farms_renderer(tmp_path):
    from compositor.assembly import assemble_frame
    from services.render_spec import GuidingSpec, RenderSpec, split_tiles
    from worker.engine.tile_runner import FrameRenderer

    out = tmp_path / "out"
    result = runner.invoke(app, ["render", DOOR, "--res", "32x18", "--spp", "16", "--frames", "3-5",
                                 "--tile-size", "16", "--reuse", "previous_frame", "--out", str(out), "--job", "anim"])
    assert result.exit_code == 0, result.output
    stats = json.loads((out / "stats.json").read_text())
    # One group of three frames, its key frame the middle one (learnt before frame 3 renders).
    assert [f["world_guide_reused"] for f in stats["frames"]] == [True, False, True]
    # Frame 5 as a worker renders it: frame 4's key guide, refreshed over frame 5.
    spec = RenderSpec(spp=16, resolution=(32, 18), tile_size=16, guiding=GuidingSpec(reuse="previous_frame"))
    key = FrameRenderer(DOOR, spec, {"frame": "4"}).frame_guide(("anim", 4), key_frame=True)
    renderer = FrameRenderer(DOOR, spec, {"frame": "5"})
    guide = renderer.reused_frame_guide(("anim", 5), key)
    tiles = [renderer.render_tile(t, ("anim", 5), frame_guide=guide) for t in split_tiles(32, 18, 16)]
    rgb = assemble_frame(32, 18, tiles)[0]
    channels, _ = read_exr(out / "frame_0005.exr")
    np.testing.assert_array_equal(channels["RGB"], rgb.astype(channels["RGB"].dtype))


@pytest.mark.serial  # asserts on wall-clock time: run alone (Makefile)
def test_a_time_limited_frame_says_what_it_decided(tmp_path):
    """--time-limit: the frame renders at the spp its plan chose (the EXR header and the spp
    channel say it; the learning pass's samples come on top), and does not run past the limit."""
    from services.imageio import read_exr

    result = runner.invoke(app, ["render", DOOR, "--res", "32x18", "--spp", "100000", "--tile-size", "16",
                                 "--time-limit", "8", "--param", "frame=5", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    channels, header = read_exr(tmp_path / "frame_0000.exr")
    spp = header["pssfarm_spp"]
    assert 16 <= spp < 100000 and header["pssfarm_time_limit_s"] == 8
    assert (channels["spp"] >= spp).all()
    stats = json.loads((tmp_path / "frame_0000.stats.json").read_text())
    assert {tile["planned_spp"] for tile in stats["tiles"]} == {spp}
    seconds = json.loads((tmp_path / "stats.json").read_text())["frames"][0]["seconds"]
    # Not past the limit. (A 32x18 frame's time is mostly per-tile and per-iteration work, which
    # the pilot's rungs cannot tell from the cost per spp: it may end well before; the 10% target
    # is held on a 160x90 frame in tests/services/test_stack.py.)
    assert seconds <= 1.2 * 8, seconds
