"""Measuring what a learnt strategy buys per sample, on alternate lanes of one learning iteration."""

from __future__ import annotations

import math

import numpy as np


#: The relative metrics' epsilon (tev's, as the benchmarks' relMSE): pixels darker than about
#: 0.1 weigh as if they were 0.1.
RELATIVE_EPSILON = 0.01
#: GainMeter caps each pixel's relative variance at this quantile of all pixels'.
OUTLIER_QUANTILE = 0.999


class GainMeter:
    """What a learnt strategy buys a frame per sample, measured on the learning pass's own
    samples (``frame_guide.learn_frame_guide`` decides from it whether the frame renders with
    the strategy): the light guide's emitter selection, or the world guide's directions.

    While it measures, the learning kernels use the strategy as built so far on the even lanes
    and the scene's own sampling on the odd ones (the "scene lanes": NEE selecting emitters as
    the scene does, ``WorldGuide.compare_lights``; directions drawn from the BSDF alone, a
    lane guide probability of 0); everything else about the two halves is the same. Each half's variance per sample,
    weighted per pixel as relMSE weighs it, is

        V = sum over its samples of w (L - m)^2 / its sample count,   w = 1 / (m_3x3^2 + eps)

    with m the pixel's mean luminance over the whole learning pass (both halves estimate the
    same pixel) and m_3x3 that mean averaged over the pixel's 3 x 3 neighbourhood (one
    pixel's few samples would make the weight follow the very samples it weighs). The
    gain is ``V_scene / V_guided``. It includes whatever the strategy changes: for the light
    guide the NEE samples, the MIS weights of the BSDF's emitter hits, the paths NEE's choice
    does not touch; for the directions every bounce the guide serves, and the paths it makes
    longer through the guide-driven roulette.
    Paths the learning pass never traced (the rare fireflies of a caustic) are in neither half:
    where they rule the error, the real gain is closer to 1 than the measured one; and the
    learning pass's guide is built from fewer records than the frame's final one.

    The standard error of the gain: each half holds S/2 of the pass's S samples, and a variance
    estimate from k samples has a relative standard error of about sqrt((kurtosis - 1) / k);
    for the thousands of samples per pixel-weighted half of a frame this is a few percent where
    the samples are near Gaussian and much more where a few carry most of the variance, which
    is why the rarest pixels are capped.
    """

    def __init__(self, width: int, height: int):
        self.width, self.height = width, height
        size = (2, width * height)  # [guided lanes, scene lanes] x pixels
        self.samples = np.zeros(size, dtype=np.int64)
        self.lum_sum = np.zeros(size)
        self.lum_sq = np.zeros(size)

    def add_samples(self, pixels: np.ndarray, lum: np.ndarray, scene_lane: np.ndarray) -> None:
        """One luminance per traced sample, with its pixel (frame index) and whether its lane
        selected emitters as the scene does."""
        lum = np.where(np.isfinite(lum), lum, 0.0)
        flat = np.asarray(scene_lane, dtype=np.int64) * (self.width * self.height) + pixels
        self.samples += np.bincount(flat, minlength=self.samples.size).reshape(self.samples.shape)
        self.lum_sum += np.bincount(flat, weights=lum, minlength=self.samples.size).reshape(self.samples.shape)
        self.lum_sq += np.bincount(flat, weights=lum * lum, minlength=self.samples.size).reshape(self.samples.shape)

    def merge_rows(self, other: "GainMeter", first_pixel: int) -> None:
        """Add the samples of ``other``, a meter of whole rows of this frame from ``first_pixel`` on."""
        rows = slice(first_pixel, first_pixel + other.samples.shape[1])
        self.samples[:, rows] += other.samples
        self.lum_sum[:, rows] += other.lum_sum
        self.lum_sq[:, rows] += other.lum_sq

    def gain(self, pixel_mean: np.ndarray) -> float:
        """V_scene / V_guided (class docstring) from each pixel's mean luminance over the whole
        learning pass; nan when either half saw no variance."""
        h, w = self.height, self.width
        padded = np.pad(pixel_mean.reshape(h, w), 1, mode="edge")
        smooth = sum(padded[dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3)).ravel() / 9.0
        weight = 1.0 / (smooth ** 2 + RELATIVE_EPSILON)
        n = self.samples.astype(np.float64)
        spread = np.maximum(self.lum_sq - 2.0 * pixel_mean * self.lum_sum + n * pixel_mean ** 2, 0.0)
        # Each pixel's relative variance per sample in each half, the rarest highs capped: one
        # firefly in one half (a caustic path that neither selection makes likelier) would
        # otherwise decide the ratio (veach-mis read 5.2 once, 1.1-1.3 otherwise).
        seen = n > 0
        if not seen.any():
            return math.nan
        per_pixel = np.where(seen, spread * weight / np.maximum(n, 1.0), 0.0)
        per_pixel = np.minimum(per_pixel, np.quantile(per_pixel[seen], OUTLIER_QUANTILE))
        guided, scene = (per_pixel * n).sum(axis=1) / np.maximum(n.sum(axis=1), 1.0)
        if not (guided > 0.0 and scene > 0.0):
            return math.nan
        return float(scene / guided)
