"""EXR frames written and read back: channels, types, header attributes; the PNG preview."""

import numpy as np
from PIL import Image

from services.imageio import read_exr, tonemap, write_exr, write_preview_png


def test_exr_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    rgb = rng.random((5, 7, 3)).astype(np.float32) * 10
    variance = rng.random((5, 7)).astype(np.float32)
    spp = np.full((5, 7), 48, np.uint32)
    path = tmp_path / "frame_0001.exr"
    write_exr(path, rgb, variance, spp, {"pssfarm_job": "j1", "pssfarm_frame": 1, "pssfarm_guiding": {"a": 0.5}})
    channels, header = read_exr(path)
    np.testing.assert_array_equal(channels["RGB"], rgb)
    np.testing.assert_array_equal(channels["G"], rgb[..., 1])
    np.testing.assert_array_equal(channels["variance"], variance)
    np.testing.assert_array_equal(channels["spp"], spp.astype(np.float32))
    assert header["pssfarm_job"] == "j1" and header["pssfarm_frame"] == 1
    assert header["pssfarm_guiding"] == '{"a": 0.5}'


def test_half_exr_is_half(tmp_path):
    rgb = np.full((2, 3, 3), 1.5, np.float32)
    write_exr(tmp_path / "h.exr", rgb, np.zeros((2, 3)), np.ones((2, 3)), half=True)
    channels, _ = read_exr(tmp_path / "h.exr")
    assert channels["RGB"].dtype == np.float16
    np.testing.assert_array_equal(channels["RGB"], rgb)


def test_preview_tonemap(tmp_path):
    rgb = np.zeros((4, 4, 3))
    rgb[0, 0] = 1.0
    rgb[1, 1] = np.nan  # never crashes the preview
    out = tonemap(rgb, exposure=1.0)
    assert out[0, 0].tolist() == [255, 255, 255] and out[1, 1].tolist() == [0, 0, 0]
    write_preview_png(tmp_path / "p.png", rgb)
    assert Image.open(tmp_path / "p.png").size == (4, 4)


def test_exr_compression_is_chosen_and_provenance_is_written(tmp_path):
    """Every compression OpenEXR names writes a file that reads back (the lossless ones exactly);
    write_frame's header names the software that rendered it."""
    import OpenEXR

    from compositor.assembly import write_frame
    from services.imageio import COMPRESSIONS

    rng = np.random.default_rng(1)
    rgb = rng.random((16, 16, 3)).astype(np.float32)
    for name, method in COMPRESSIONS.items():
        path = tmp_path / f"{name}.exr"
        write_exr(path, rgb, np.zeros((16, 16)), np.ones((16, 16)), compression=name)
        channels, header = read_exr(path)
        assert header["compression"] == method, name
        if name in ("none", "rle", "zips", "zip", "piz"):
            np.testing.assert_array_equal(channels["RGB"], rgb)
    try:
        write_exr(tmp_path / "x.exr", rgb, np.zeros((16, 16)), np.ones((16, 16)), compression="lzw")
    except ValueError as exc:
        assert "choose from none, rle" in str(exc)
    else:
        raise AssertionError("an unknown compression was written")
    rows = [{"tile": 0, "region": None, "tile_film_filter": "TentFilter"}]
    paths = write_frame(tmp_path / "job", 3, rgb, np.ones((16, 16)), np.zeros((16, 16)), rows,
                        {"pssfarm_spp": 4}, compression="piz")
    _, header = read_exr(paths.exr)
    assert header["compression"] == OpenEXR.PIZ_COMPRESSION
    assert header["pssfarm_software"].startswith("pssfarm ") and "Mitsuba 3." in header["pssfarm_software"]
    assert header["pssfarm_film_filter"] == "TentFilter" and header["pssfarm_spp"] == 4
