"""How much could choosing NEE's emitter per point cut the direct light's variance? An oracle.

    .venv/bin/python benchmarks/experiments/light_selection_oracle.py ../shared/scenes/staircase2/scene.xml 160x90

At the camera ray's first hit of every pixel (pixel centres), each emitter is sampled K = 16
times on its own (its ``sample_direction``, visibility, the BSDF); c_e is the luminance of one
such estimate of emitter e's direct light. With selection probabilities P(e) the one-sample
NEE estimator X = c_e / P(e) has E[X^2] = sum_e m_e / P(e) (m_e = E[c_e^2]), so per pixel:

    uniform (Mitsuba's default):          E * sum_e m_e - mu^2
    in proportion to the means, mixed 1:1 with uniform (what a learnt guide approximates)
    optimal (P(e) ~ sqrt(m_e)):           (sum_e sqrt(m_e))^2 - mu^2

The script prints the sums over lit pixels of these variances, as ratios to the uniform one,
and the mean share of a pixel's direct light that its brightest emitter gives. An oracle: the
per-pixel statistics are known exactly here, a guide has to learn them per cell.
"""

from __future__ import annotations

import sys

import numpy as np


SAMPLES_PER_EMITTER = 16
LUMINANCE = (0.2126, 0.7152, 0.0722)


def main() -> None:
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    from worker.engine.mitsuba_env import init_mitsuba

    mi = init_mitsuba("llvm_ad_rgb", 0)
    import drjit as dr

    from services.render_spec import RenderSpec
    from worker.engine.tile_runner import FrameRenderer

    width, height = (int(v) for v in sys.argv[2].split("x"))
    renderer = FrameRenderer(sys.argv[1], RenderSpec(spp=1, resolution=(width, height), integrator="path"))
    scene, sensor = renderer.scene, renderer.sensor
    n = width * height
    index = dr.arange(mi.UInt32, n)
    film = mi.Point2f((mi.Float(index % width) + 0.5) / width, (mi.Float(index // width) + 0.5) / height)
    ray, _ = sensor.sample_ray(0.0, 0.5, film, mi.Point2f(0.5))
    si = scene.ray_intersect(ray)
    bsdf = si.bsdf(ray)
    ctx = mi.BSDFContext()
    smooth = mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth) & si.is_valid()
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(7, n)

    emitters = scene.emitters()
    mean = np.zeros((len(emitters), n))
    second = np.zeros((len(emitters), n))
    for e, emitter in enumerate(emitters):
        for _ in range(SAMPLES_PER_EMITTER):
            ds, weight = emitter.sample_direction(si, sampler.next_2d(), smooth)
            visible = ~scene.ray_test(si.spawn_ray_to(ds.p), smooth)
            value = bsdf.eval(ctx, si, si.to_local(ds.d), smooth) * weight
            lum = LUMINANCE[0] * value[0] + LUMINANCE[1] * value[1] + LUMINANCE[2] * value[2]
            c = np.array(dr.select(smooth & visible & (ds.pdf > 0), lum, 0.0), dtype=np.float64)
            c[~np.isfinite(c)] = 0.0
            mean[e] += c / SAMPLES_PER_EMITTER
            second[e] += c * c / SAMPLES_PER_EMITTER

    count = len(emitters)
    total = mean.sum(axis=0)
    lit = total > 0
    uniform = count * second.sum(axis=0) - total ** 2
    optimal = np.sqrt(second).sum(axis=0) ** 2 - total ** 2
    share = mean / np.maximum(total, 1e-30)
    mixed = (second / (0.5 * share + 0.5 / count)).sum(axis=0) - total ** 2
    print(f"{count} emitters; {lit.mean():.2f} of the pixels get direct light at their first hit")
    print(f"variance of first-hit NEE over uniform selection: proportional to the means, mixed 1:1 "
          f"with uniform {mixed[lit].sum() / uniform[lit].sum():.3f}; optimal {optimal[lit].sum() / uniform[lit].sum():.3f}")
    print(f"mean share of a pixel's direct light from its brightest emitter: {share.max(axis=0)[lit].mean():.2f}")


if __name__ == "__main__":
    main()
