"""Time to reach an error with adaptive sampling (RenderSpec.noise_threshold) against a fixed spp.

    .venv/bin/python benchmarks/experiments/adaptive_gain.py ../shared/scenes/mitsuba-matpreview/scene.xml 171x128 \\
        REF.exr 'fixed:32,64,128,256' 'adaptive:0.08,0.04,0.02,0.01' [MAX_SPP] [SEEDS]

Renders the default preset at each fixed spp and, with ``spp`` = MAX_SPP (1024) as the cap, at
each noise threshold, SEEDS (2) seeds each after a warm frame, and measures relMSE against REF
(a reference of the scene's own film at that resolution, e.g. ``pssfarm bench reference``; its
own noise, from its variance channel, is taken out) and wall time. Both ladders are straight lines in log(relMSE)-log(time); the gain at an error E is
t_fixed(E) / t_adaptive(E), read where the ladders overlap: at the fixed ladder's rungs,
interpolating the adaptive one (median over seeds of each rung's relMSE and time). Prints the
rungs and the gains.
"""

from __future__ import annotations

import statistics
import sys

import numpy as np


from bench.frames import base_spec, open_renderer, render_frame  # noqa: E402
from bench.metrics import reference_noise_relmse, relmse  # noqa: E402
from services.imageio import read_exr  # noqa: E402
from services.render_spec import GuidingSpec  # noqa: E402


def rung(scene, spec, spp, seeds, ref, noise) -> tuple[float, float, float]:
    """(median relMSE, median wall s, mean spp per pixel) of ``seeds`` frames of ``spec``."""
    renderer = open_renderer(scene, spec, {}, "llvm_ad_rgb", 0)
    render_frame(renderer, spp, ("warm", 0))
    errors, times, spps = [], [], []
    for seed in range(seeds):
        frame = render_frame(renderer, spp, ("adaptive-gain", seed))
        errors.append(relmse(frame.rgb, ref) - noise)
        times.append(frame.wall_s)
        spps.append(float(frame.spp.mean()))
    return statistics.median(errors), statistics.median(times), statistics.fmean(spps)


def main() -> None:
    if len(sys.argv) < 6:
        sys.exit(__doc__)
    scene, res, reference = sys.argv[1], tuple(int(v) for v in sys.argv[2].split("x")), sys.argv[3]
    fixed = [int(v) for v in sys.argv[4].split(":", 1)[1].split(",")]
    thresholds = [float(v) for v in sys.argv[5].split(":", 1)[1].split(",")]
    max_spp = int(sys.argv[6]) if len(sys.argv) > 6 else 1024
    seeds = int(sys.argv[7]) if len(sys.argv) > 7 else 2
    channels, _ = read_exr(reference)
    ref = np.stack([channels["R"], channels["G"], channels["B"]], axis=-1)
    # The reference's own noise is in every relMSE alike; it is taken out (it would pull every
    # gain toward 1).
    noise = reference_noise_relmse(ref, channels["variance"]) if "variance" in channels else 0.0
    base = base_spec(res, None).model_copy(update={"guiding": GuidingSpec()})
    print(f"{scene} {res[0]}x{res[1]}, {seeds} seeds, adaptive capped at {max_spp} spp; the reference's "
          f"noise ({noise:.5f}) is taken out of every relMSE", flush=True)
    fixed_rungs, adaptive_rungs = [], []
    for spp in fixed:
        e, t, s = rung(scene, base, spp, seeds, ref, noise)
        fixed_rungs.append((e, t))
        print(f"fixed {spp:5d} spp: relMSE {e:.5f}  {t:6.2f} s  (spp {s:.0f})", flush=True)
    for threshold in thresholds:
        spec = base.model_copy(update={"noise_threshold": threshold})
        e, t, s = rung(scene, spec, max_spp, seeds, ref, noise)
        adaptive_rungs.append((e, t))
        print(f"threshold {threshold:.3f}: relMSE {e:.5f}  {t:6.2f} s  (mean spp {s:.0f})", flush=True)
    # log-log interpolation of the adaptive ladder's time at each fixed rung's error
    a_err = np.log([e for e, _ in adaptive_rungs])
    a_time = np.log([t for _, t in adaptive_rungs])
    order = np.argsort(a_err)
    for (e, t), spp in zip(fixed_rungs, fixed):
        if not a_err.min() <= np.log(e) <= a_err.max():
            print(f"at fixed {spp} spp's relMSE {e:.5f}: outside the adaptive ladder")
            continue
        t_adaptive = float(np.exp(np.interp(np.log(e), a_err[order], a_time[order])))
        print(f"at fixed {spp} spp's relMSE {e:.5f}: fixed {t:.2f} s, adaptive {t_adaptive:.2f} s, "
              f"gain {t / t_adaptive:.2f}x")


if __name__ == "__main__":
    main()
