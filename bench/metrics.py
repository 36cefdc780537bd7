"""Image error metrics and the small statistics the benchmarks report.

The error metrics follow tev (the HDR viewer used to compare renders), with its
epsilon of 0.01 keeping dark pixels from dominating:

==========  ==================================================  ===============================
metric      per pixel and channel, then the mean                 note
==========  ==================================================  ===============================
relMSE      (img - ref)^2 / (ref^2 + 0.01)                      the headline number
MSE         (img - ref)^2                                       the paper's Figure 8 metric
MAPE        abs(img - ref) / (abs(ref) + 0.01)                  robust to rare fireflies
==========  ==================================================  ===============================
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

import numpy as np

from worker.engine.accumulate import LUMINANCE  # noqa: F401 - Rec. 709, as the tile runner's variance

EPSILON = 0.01  # tev's epsilon for the relative metrics


def _pair(img: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    img, ref = np.asarray(img, dtype=np.float64), np.asarray(ref, dtype=np.float64)
    if img.shape != ref.shape:
        raise ValueError(f"image {img.shape} and reference {ref.shape} differ in shape: "
                         "render both at the same --res")
    return img, ref


def relmse(img: np.ndarray, ref: np.ndarray, eps: float = EPSILON) -> float:
    """Relative MSE as tev computes it: mean over pixels and channels of (img-ref)^2 / (ref^2 + eps)."""
    img, ref = _pair(img, ref)
    return float(np.mean((img - ref) ** 2 / (ref ** 2 + eps)))


def mse(img: np.ndarray, ref: np.ndarray) -> float:
    """Mean over pixels and channels of (img - ref)^2."""
    img, ref = _pair(img, ref)
    return float(np.mean((img - ref) ** 2))


def mape(img: np.ndarray, ref: np.ndarray, eps: float = EPSILON) -> float:
    """Mean absolute percentage error (as a fraction): mean of |img - ref| / (|ref| + eps)."""
    img, ref = _pair(img, ref)
    return float(np.mean(np.abs(img - ref) / (np.abs(ref) + eps)))


#: relmse_trimmed drops this share of the pixels, those of the largest error.
TRIM_FRACTION = 0.001


def relmse_trimmed(img: np.ndarray, ref: np.ndarray, fraction: float = TRIM_FRACTION,
                   eps: float = EPSILON) -> float:
    """relMSE over the pixels left once the ``fraction`` of largest per-pixel error is dropped
    (at least one pixel): a firefly-robust error. On veach-bidir a handful of fireflies make a
    seed's relMSE move 2-8x (BENCHMARKS.md), which no number of seeds at 30 s averages out; the
    same image without its worst 0.1% of pixels tells two methods apart by their noise, not by
    where their fireflies happened to land. Both methods lose the same number of pixels."""
    per_pixel = relative_error_map(img, ref, eps).ravel()
    drop = max(1, int(round(fraction * per_pixel.size)))
    if drop >= per_pixel.size:
        raise ValueError(f"trimming {drop} of {per_pixel.size} pixels leaves none")
    kept = np.partition(per_pixel, per_pixel.size - drop)[: per_pixel.size - drop]
    return float(np.mean(kept))


def errors(img: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    """Every metric of one image against its reference."""
    return {"relmse": relmse(img, ref), "mse": mse(img, ref), "mape": mape(img, ref),
            "relmse_trimmed": relmse_trimmed(img, ref)}


def relative_error_map(img: np.ndarray, ref: np.ndarray, eps: float = EPSILON) -> np.ndarray:
    """Per-pixel relative squared error (mean over channels), (H, W): the heatmaps of compare.png."""
    img, ref = _pair(img, ref)
    return np.mean((img - ref) ** 2 / (ref ** 2 + eps), axis=-1)


def reference_noise_relmse(ref: np.ndarray, variance: np.ndarray, eps: float = EPSILON) -> float:
    """About how much relMSE the reference's own noise adds to every method's relMSE.

    ``variance`` is the variance of each reference pixel's mean luminance (the EXR's
    ``variance`` channel); it is used for all three channels, so this is an estimate.
    A method whose relMSE comes near it needs a reference with more samples.
    """
    ref = np.asarray(ref, dtype=np.float64)
    variance = np.asarray(variance, dtype=np.float64)
    return float(np.mean(variance[..., None] / (ref ** 2 + eps)))


def efficiency(relmse_value: float, time_s: float) -> float:
    """Inverse cost: 1 / (relMSE x seconds). Higher is better; equal-time ratios follow directly."""
    product = relmse_value * time_s
    return math.inf if product <= 0 else 1.0 / product


# ---------------------------------------------------------------------------
# Reading the equal-time error off a convergence curve
# ---------------------------------------------------------------------------
SLOPE_RANGE = (-2.0, 0.0)  # log-log slopes outside this are noise, not convergence
UNBIASED_SLOPE = -1.0      # relMSE ∝ 1 / time for an unbiased estimator against an exact reference


def loglog_at(points: Sequence[Sequence[float]], t: float) -> tuple[float, float]:
    """The error at time ``t`` from the last two (time, error) points, in log-log space.

    For an unbiased estimator the relMSE falls as 1/time (slope -1). The slope measured
    between the last two points is used, clipped to [-2, 0] (a rising error between two
    independent renders is noise; the noise floor of the reference flattens it to 0).
    With one point the slope is -1. Returns (error at t, slope used).
    """
    pts = [(float(x), float(y)) for x, y in points if x > 0 and y > 0]
    if not pts:
        raise ValueError("no point with a positive time and error to read the curve from")
    if len(pts) == 1:
        slope = UNBIASED_SLOPE
    else:
        (t1, e1), (t2, e2) = pts[-2], pts[-1]
        slope = UNBIASED_SLOPE if t1 == t2 else math.log(e2 / e1) / math.log(t2 / t1)
        slope = min(max(slope, SLOPE_RANGE[0]), SLOPE_RANGE[1])
    t_last, e_last = pts[-1]
    return e_last * (t / t_last) ** slope, slope


def unbiased_at(error: float, seconds: float, t: float, floor: float | None) -> float:
    """The relMSE at time ``t`` of an unbiased method whose last frame took ``seconds`` and
    measured ``error`` against a reference whose own relMSE is ``floor``.

    Against a reference of independent noise the measured relMSE is the frame's own plus the
    reference's (``floor``), and an unbiased frame's own falls as 1/time:

        error(t) = floor + (error - floor) * seconds / t

    No slope is measured: the one between two rungs of a ladder is noise (on staircase2 at 30 s,
    -1.11 to -1.46 between rungs 2x apart, which moved one seed's extrapolated ratio 1.4-2.4).
    With no floor known, or an error within it, the plain 1/time rule on the whole error.
    """
    if floor is None or not error > floor:
        return error * seconds / t
    return floor + (error - floor) * seconds / t


# ---------------------------------------------------------------------------
# Guiding-region statistics of a rendered frame
# ---------------------------------------------------------------------------
def region_ratio(tile_results: Iterable, key: str = "zero_radiance_ratio", which: str = "final") -> float | None:
    """Sample-weighted mean over guiding regions of one iteration's ratio (``key``).

    ``which`` = "final" (the iteration that reaches the image; an unguided render has only
    that one) or "first" (the first collection iteration of a guided render). None when no
    region measured it (Mitsuba's native ``path`` reports no ratios).
    """
    if which not in ("final", "first"):
        raise ValueError(f"which={which!r}: use 'final' or 'first'")
    total = weight = 0.0
    for result in tile_results:
        for region in result.regions:
            iterations = region.get("iterations") or []
            if not iterations:
                continue
            it = iterations[0] if which == "first" else next(
                (i for i in reversed(iterations) if i.get("final")), iterations[-1])
            value, samples = it.get(key), it.get("samples", 0)
            if value is None or not samples:
                continue
            total += value * samples
            weight += samples
    return total / weight if weight else None
