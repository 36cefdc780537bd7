"""The most any adaptive sampler could buy a frame in relMSE: the best allocation of its samples.

    .venv/bin/python benchmarks/experiments/allocation_bound.py ../shared/scenes/mitsuba-matpreview/scene.xml 171x128 128 [KEY=VALUE ...]

Renders one frame of the default preset at a fixed spp and estimates each pixel's relative
variance per sample, v_p = (variance of its mean) x n / (its luminance^2 + 0.01). With n_p
samples a pixel adds v_p / n_p to the relMSE; for a fixed total, sum v_p / n_p is smallest with
n_p proportional to sqrt(v_p) (Lagrange), and that allocation's relMSE against the uniform one's
is (mean sqrt v)^2 / mean v. Printed as the gain mean v / (mean sqrt v)^2, for allocations per
16 x 16 guiding region (what ``noise_threshold`` decides on) and per pixel. A noisy v spreads
more than the true one, so these are upper bounds. KEY=VALUE are scene parameters.
"""

from __future__ import annotations

import sys

import numpy as np


from bench.frames import base_spec, open_renderer, render_frame  # noqa: E402
from services.render_spec import GuidingSpec  # noqa: E402
from worker.engine.accumulate import LUMINANCE  # noqa: E402

REGION = 16


def main() -> None:
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    scene, res, spp = sys.argv[1], tuple(int(v) for v in sys.argv[2].split("x")), int(sys.argv[3])
    params = dict(kv.split("=", 1) for kv in sys.argv[4:])
    spec = base_spec(res, None).model_copy(update={"guiding": GuidingSpec()})
    frame = render_frame(open_renderer(scene, spec, params, "llvm_ad_rgb", 0), spp, ("bound", 0))
    v = frame.variance * frame.spp / ((frame.rgb @ LUMINANCE) ** 2 + 0.01)
    h, w = v.shape
    per_region = np.array([v[y:y + REGION, x:x + REGION].mean() for y in range(0, h, REGION)
                           for x in range(0, w, REGION)])
    print(f"{scene} {res[0]}x{res[1]} {spp} spp: relative variance per sample of the 16x16 regions "
          f"min {per_region.min():.3g}, median {np.median(per_region):.3g}, max {per_region.max():.3g}")
    print(f"  best allocation per region: {per_region.mean() / np.mean(np.sqrt(per_region)) ** 2:.3f}x less relMSE "
          f"than uniform; per pixel: {v.mean() / np.mean(np.sqrt(v)) ** 2:.3f}x")


if __name__ == "__main__":
    main()
