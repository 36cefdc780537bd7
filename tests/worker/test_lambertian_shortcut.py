"""A Lambertian vertex whose direction came from the world guide skips its second BSDF call
(worker.integrators.world_guide_kernel.LambertianTable, pss_guided's ``lambertian_shortcut``).

The shortcut must give the pixels of Mitsuba's own evaluation: the same frame, the same random
numbers, once with the shortcut and once with ``eval_pdf`` at every guided vertex, agree to float
rounding, while another seed differs (so the comparison can fail). The table must mark exactly
the BSDFs whose f and density follow from a BSDF sample's weight.
"""

import numpy as np
import pytest

BSDFS = """<scene version="3.0.0">
  <shape type="sphere" id="plain"><bsdf type="diffuse"/></shape>
  <shape type="sphere" id="both_sides"><bsdf type="twosided"><bsdf type="diffuse"/></bsdf></shape>
  <shape type="sphere" id="textured"><bsdf type="diffuse"><texture name="reflectance" type="checkerboard"/></bsdf></shape>
  <shape type="sphere" id="half_plastic"><bsdf type="twosided"><bsdf type="diffuse"/><bsdf type="roughplastic"/></bsdf></shape>
  <shape type="sphere" id="plastic"><bsdf type="roughplastic"/></shape>
  <shape type="sphere" id="blend"><bsdf type="blendbsdf"><float name="weight" value="0.3"/>
    <bsdf type="diffuse"/><bsdf type="diffuse"><rgb name="reflectance" value="0.9"/></bsdf></bsdf></shape>
  <shape type="sphere" id="bumpy"><bsdf type="bumpmap"><texture name="arg" type="checkerboard"/>
    <bsdf type="diffuse"/></bsdf></shape>
  <shape type="sphere" id="masked"><bsdf type="mask"><float name="opacity" value="0.5"/><bsdf type="diffuse"/></bsdf></shape>
</scene>"""

EXPECTED = {"plain": True, "both_sides": True, "textured": True, "half_plastic": False, "plastic": False,
            "blend": False, "bumpy": False, "masked": False}


def test_the_table_marks_only_plain_and_two_sided_diffuse(tmp_path):
    from worker.mitsuba_env import init_mitsuba

    mi = init_mitsuba("llvm_ad_rgb", 0)
    import drjit as dr

    from worker.integrators.world_guide_kernel import LambertianTable

    path = tmp_path / "scene.xml"
    path.write_text(BSDFS)
    scene = mi.load_file(str(path))
    table = LambertianTable.of(scene)
    for shape in scene.shapes():
        bsdf_id = int(dr.reinterpret_array(mi.UInt32, mi.BSDFPtr(shape.bsdf()))[0])
        assert bool(table.of_id[bsdf_id]) == EXPECTED[shape.id()], shape.id()
    assert table.of_id[0] == 0  # no BSDF


@pytest.mark.parametrize("scene_name, params", [
    ("door-gap", {"frame": "5"}),           # two-sided diffuse walls, one one-sided diffuse
    ("veach-ajar", None),                   # textured diffuse, rough conductors, glass
])
def test_the_shortcut_gives_mitsubas_pixels(scene_name, params):
    from services.render_spec import GuidingSpec, RenderSpec
    from tests.worker.render_helpers import SCENES, SHARED_SCENES, render_frame
    from worker.tile_runner import FrameRenderer

    path = (SCENES if (SCENES / scene_name).exists() else SHARED_SCENES) / scene_name / "scene.xml"
    if not path.exists():
        pytest.skip(f"{path} is not here")
    # The relay with the frame's guide everywhere (no fallback), on a coarse grid that learns at 32 spp.
    spec = RenderSpec(spp=32, resolution=(64, 36), tile_size=32, guiding=GuidingSpec(
        preset="relay", world_cells=8, world_min_records=4, world_auto=False, adaptive=False))
    renderer = FrameRenderer(path, spec, params, freeze=False)  # unfrozen: the switch is Python-level

    def frame(shortcut, seed):
        # The frame's guide is learnt once per seed and kept (FrameRenderer._frame_guides): a guide
        # learnt from records that differ in their last bits builds other alias tables (the same
        # distribution, other lanes' bins), which would move every path after it.
        renderer.integrator.lambertian_shortcut = shortcut
        rgb, _, results = render_frame(path, spec, params, ("shortcut", seed), renderer=renderer)
        return rgb, results

    with_shortcut, results = frame(True, 1)
    assert results[0].timings["world_learnt_cells"] > 0, "the guide learnt nothing: the test would compare nothing"
    without, _ = frame(False, 1)
    other_seed, _ = frame(True, 2)
    scale = np.abs(without).max()
    close = np.isclose(with_shortcut, without, rtol=1e-3, atol=1e-5 * scale).all(axis=2)
    print(f"{scene_name}: {close.mean():.4f} of the pixels agree; means {with_shortcut.mean():.6f} {without.mean():.6f}")
    # The same numbers in another order of operations round differently, and a path whose Russian
    # roulette sits on such a rounding takes another way from there; the BSDF values themselves
    # agree lane for lane (the test below). The frames must agree in the mean and in nearly every
    # pixel, while another seed moves nearly every pixel.
    assert close.mean() >= 0.99
    assert abs(with_shortcut.mean() - without.mean()) <= 1e-3 * without.mean()
    assert np.isclose(other_seed, without, rtol=1e-3, atol=1e-5 * scale).all(axis=2).mean() < 0.5


@pytest.mark.parametrize("scene_name", ["door-gap", "veach-ajar", "staircase2"])
def test_f_and_pdf_equal_mitsubas_lane_for_lane(scene_name):
    """At random surface points of a real scene (both sides of two-sided walls, textured albedo),
    for random directions: the shortcut's f cos and density equal ``bsdf.eval_pdf``'s wherever the
    table says Lambertian."""
    from tests.worker.render_helpers import SCENES, SHARED_SCENES
    from worker.mitsuba_env import init_mitsuba

    mi = init_mitsuba("llvm_ad_rgb", 0)
    from worker.integrators import world_guide_kernel as wg

    path = (SCENES if (SCENES / scene_name).exists() else SHARED_SCENES) / scene_name / "scene.xml"
    if not path.exists():
        pytest.skip(f"{path} is not here")
    scene = mi.load_file(str(path))
    table = wg.LambertianTable.of(scene)
    world = {"lambertian_of_id": mi.UInt32(table.of_id), "lambertian_ids_max": len(table.of_id) - 1}
    rng = np.random.default_rng(1)
    n = 100_000

    def floats(a):
        return mi.Float(np.ascontiguousarray(a, dtype=np.float32))

    def directions():
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return mi.Vector3f(*(floats(d[:, k]) for k in range(3)))

    box = scene.bbox()
    o = np.array(box.min) + rng.random((n, 3)) * (np.array(box.max) - np.array(box.min))
    si = scene.ray_intersect(mi.Ray3f(mi.Point3f(*(floats(o[:, k]) for k in range(3))), directions()))
    bsdf, ctx, valid = si.bsdf(), mi.BSDFContext(), si.is_valid()
    wo_local = si.to_local(directions())
    sample2 = mi.Point2f(floats(rng.random(n)), floats(rng.random(n)))
    _, _, _, weight = bsdf.eval_pdf_sample(ctx, si, si.to_local(directions()), floats(rng.random(n)), sample2, valid)
    f_mitsuba, pdf_mitsuba = bsdf.eval_pdf(ctx, si, wo_local, valid)
    f_short, pdf_short = wg.lambertian_eval_pdf(si, wo_local, weight, mi.has_flag(bsdf.flags(), mi.BSDFFlags.BackSide))
    lambertian = np.array(wg.lambertian(world, bsdf, valid)) & np.array(valid)
    assert lambertian.sum() > n // 4, "few Lambertian hits: the test would compare little"

    def rgb(spectrum):
        return np.stack([np.array(spectrum[c]) for c in range(3)], axis=1)[lambertian]

    np.testing.assert_allclose(rgb(f_short), rgb(f_mitsuba), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(np.array(pdf_short)[lambertian], np.array(pdf_mitsuba)[lambertian], rtol=1e-5, atol=1e-7)
    assert (np.array(pdf_mitsuba)[lambertian] == 0).mean() > 0.3  # directions below the surface are in it
