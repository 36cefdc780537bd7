"""NEE casts its shadow ray only where the BSDF can use the emitter sample (pss_guided.shadow_test).

A floor with one area light above it (partly hidden by a panel) and one below it (facing up,
so the floor's top sees its back and the ray to it passes the thin floor unoccluded): from the
floor's top, every sample of the lower light has BSDF value 0. Tested against the test of every sample (what
Mitsuba's ``sample_emitter_direction(test_visibility=True)`` does): the NEE contribution
f L_e V / p is the same bit for bit, and only the samples of BSDF value 0 (and no others) lose
their visibility.
"""

import numpy as np

FLOOR_AND_TWO_LIGHTS = """<scene version="3.0.0">
  <shape type="rectangle"><transform name="to_world"><scale value="4"/><rotate x="1" angle="-90"/></transform>
    <bsdf type="diffuse"/></shape>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="90"/><translate y="2"/></transform>
    <emitter type="area"><rgb name="radiance" value="5"/></emitter></shape>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/><translate y="-1"/></transform>
    <emitter type="area"><rgb name="radiance" value="3"/></emitter></shape>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="90"/><translate y="1"/></transform>
    <bsdf type="diffuse"/></shape>
</scene>"""


def test_only_samples_the_bsdf_can_use_are_tested_and_the_contribution_is_unchanged(tmp_path):
    from worker.engine.mitsuba_env import init_mitsuba

    mi = init_mitsuba("llvm_ad_rgb", 0)
    import drjit as dr

    from worker.engine.integrators.pss_guided import shadow_test

    path = tmp_path / "scene.xml"
    path.write_text(FLOOR_AND_TWO_LIGHTS)
    scene = mi.load_file(str(path))
    rng = np.random.default_rng(3)
    n = 20_000
    xz = (rng.random((n, 2)) * 4 - 2).astype(np.float32)
    # Rays cast down onto the floor's top (its normal faces up: the upper light is in front).
    si = scene.ray_intersect(mi.Ray3f(mi.Point3f(mi.Float(xz[:, 0]), 0.5, mi.Float(xz[:, 1])), mi.Vector3f(0, -1, 0)))
    assert np.array(si.is_valid()).all()
    u = mi.Point2f(mi.Float(rng.random(n).astype(np.float32)), mi.Float(rng.random(n).astype(np.float32)))
    active = mi.Bool(True)
    bsdf = si.bsdf()

    def nee(every_sample):
        ds, weight = scene.sample_emitter_direction(si, u, False, active)
        value = bsdf.eval(mi.BSDFContext(), si, si.to_local(ds.d), active)
        ds, weight, visible = shadow_test(scene, si, ds, weight, value, active & (ds.pdf != 0.0), every_sample)
        return np.array(value * weight), np.array(visible), np.array(ds.pdf), np.array(dr.any(value != 0.0))

    tested_all, visible_all, pdf_all, usable = nee(True)
    tested_some, visible_some, pdf_some, _ = nee(False)
    assert (visible_all & ~usable).sum() > n // 4   # lower-light samples: visible, but of BSDF value 0
    assert (visible_all & usable).sum() > n // 10   # upper-light samples that reach it
    assert (~visible_all & usable).sum() > n // 10  # ... and that the panel hides
    np.testing.assert_array_equal(tested_some, tested_all)
    np.testing.assert_array_equal(visible_some, visible_all & usable)
    np.testing.assert_array_equal(pdf_some, np.where(visible_some, pdf_all, 0.0))


def test_the_kernel_gives_the_pixels_of_the_test_of_every_sample():
    """The whole kernel, through ``mi.render``: the same image (to float rounding: the skipped
    samples' terms are exact zeros, the others are computed in another order) as with every
    shadow ray cast, on a scene with a light inside a closed box."""
    from tests.worker.render_helpers import SCENES
    from worker.engine.mitsuba_env import init_mitsuba

    mi = init_mitsuba("llvm_ad_rgb", 0)
    import worker.engine.integrators.pss_guided  # noqa: F401 - registers pss_guided

    scene = mi.load_file(str(SCENES / "direct" / "scene.xml"), resx=32, resy=32)
    images = [np.array(mi.render(scene, spp=8, seed=seed, integrator=mi.load_dict(
        {"type": "pss_guided", "every_shadow_ray": every}))) for every, seed in ((True, 1), (False, 1), (False, 2))]
    np.testing.assert_allclose(images[1], images[0], rtol=1e-4, atol=1e-6)
    assert np.abs(images[2] - images[0]).max() > 1e-2  # another seed: another image (the test can fail)
