"""Pixel accumulation and the combination of iterations, on known numbers."""

import numpy as np
import pytest

from worker.engine.accumulate import LUMINANCE, PixelSums, combine


def _sums(values_per_pixel):
    """PixelSums of grey samples: values_per_pixel[p] lists pixel p's luminances."""
    spp = len(values_per_pixel[0])
    sums = PixelSums(len(values_per_pixel))
    rgb = np.repeat(np.concatenate(values_per_pixel)[:, None], 3, axis=1)
    sums.add(rgb, spp)
    return sums


def test_mean_and_variance_known_answer():
    s = _sums([[1.0, 3.0], [2.0, 2.0]])
    np.testing.assert_allclose(s.mean(), [[2, 2, 2], [2, 2, 2]])
    # Per-sample variance of (1, 3) is 2 (unbiased); luminance of grey g is g * sum(LUMINANCE).
    k = LUMINANCE.sum() ** 2
    np.testing.assert_allclose(s.sample_variance(), [2.0 * k, 0.0])


def test_combine_modes():
    region = np.array([0, 0])
    early = _sums([[0.0, 4.0, 0.0, 4.0], [1.0, 1.0, 1.0, 1.0]])   # mean 2 (noisy), mean 1
    late = _sums([[2.0] * 12, [1.0] * 12])                         # mean 2 (exact), mean 1
    mean, var, n = combine([early, late], "last", region, 1)
    np.testing.assert_allclose(mean[:, 0], [2.0, 1.0])
    assert n == 12
    mean, var, n = combine([early, late], "all", region, 1)
    assert n == 16
    np.testing.assert_allclose(mean[:, 0], [(2 * 4 + 2 * 12) / 16, 1.0])
    # Variance of the mean with weights 4/16 and 12/16: (1/4)^2 * s^2/4 for pixel 0.
    s2 = early.sample_variance()[0]
    assert var[0] == pytest.approx((4 / 16) ** 2 * s2 / 4)
    # Inverse variance, per region: both pixels form region 0, whose mean per-sample variance
    # is s2/2 early and 0 late; a zero variance falls back to sample-count weights.
    mean, var, n = combine([early, late], "inverse_variance", region, 1)
    np.testing.assert_allclose(mean[:, 0], [(2 * 4 + 2 * 12) / 16, 1.0])
    # Two regions: region 1 (pixel 1) has no variance in either iteration; region 0 has
    # variance only early, so it falls back too. Make the late one noisy in region 0 instead.
    late_noisy = _sums([[1.0, 3.0] * 6, [1.0] * 12])
    mean, var, n = combine([early, late_noisy], "inverse_variance", np.array([0, 1]), 2)
    w_early, w_late = 4 / early.sample_variance()[0], 12 / late_noisy.sample_variance()[0]
    expected = (w_early * 2 + w_late * 2) / (w_early + w_late)
    assert mean[0, 0] == pytest.approx(expected)
    with pytest.raises(ValueError, match="combine mode"):
        combine([early, late], "median", region, 1)


def test_a_set_of_lighter_samples_weighs_its_sample_weight_each():
    """combine "all" with a set whose samples weigh 1/2 each (a directional frame's learning
    samples): weights n_k w_k, normalised; the variance of the mean sum_k W_k^2 s_k^2 / n_k."""
    region = np.array([0])
    learnt = _sums([[0.0, 6.0, 0.0, 6.0]])   # 4 samples, mean 3
    tile = _sums([[1.0, 2.0] * 4])           # 8 samples, mean 1.5
    learnt.sample_weight = 0.5
    mean, var, n = combine([learnt, tile], "all", region, 1)
    w_learnt, w_tile = 2 / 10, 8 / 10
    assert n == 12  # samples in the pixel, whatever they weigh
    assert mean[0, 0] == pytest.approx(w_learnt * 3 + w_tile * 1.5)
    assert var[0] == pytest.approx(w_learnt ** 2 * learnt.sample_variance()[0] / 4
                                   + w_tile ** 2 * tile.sample_variance()[0] / 8)


def test_a_band_of_pixels_and_a_selection_of_its_lanes():
    """add_band: the learning pass traces a frame in bands of rows; ``keep`` picks lanes."""
    sums = PixelSums(4)
    grey = lambda values: np.repeat(np.array(values, dtype=float)[:, None], 3, axis=1)  # noqa: E731
    sums.add_band(2, grey([1.0, 5.0, 2.0, 4.0]), spp=2)  # pixels 2 and 3, two samples each
    keep = np.array([[True, False], [False, True]])
    sums.add_band(0, grey([7.0, 100.0, 100.0, 3.0]), spp=2, keep=keep)  # pixel 0: 7, pixel 1: 3
    np.testing.assert_allclose(sums.rgb[:, 0], [7.0, 3.0, 6.0, 6.0])
    np.testing.assert_allclose(sums.lum_sq / LUMINANCE.sum() ** 2, [49.0, 9.0, 26.0, 20.0])
    assert sums.count == 0  # the caller counts


def test_a_learnt_image_keeps_mean_and_variance_through_float32():
    from worker.engine.accumulate import LearntImage

    rng = np.random.default_rng(3)
    first, second = PixelSums(5), PixelSums(5)
    first.add(rng.gamma(0.5, size=(5 * 3, 3)), 3)
    second.add(rng.gamma(0.5, size=(5 * 4, 3)), 4)
    image = LearntImage.pooled([first, PixelSums(5), second])  # (an empty iteration is skipped)
    assert image.count == 7 and image.mean.dtype == np.float32
    pool = PixelSums(5)
    pool.rgb, pool.lum_sq, pool.count = first.rgb + second.rgb, first.lum_sq + second.lum_sq, 7
    crop = image.pixel_sums(np.array([4, 1]))  # a tile's pixels, in its order
    assert crop.count == 7
    np.testing.assert_allclose(crop.mean(), pool.mean()[[4, 1]], rtol=1e-6)
    np.testing.assert_allclose(crop.sample_variance(), pool.sample_variance()[[4, 1]], rtol=1e-5)
    assert LearntImage.pooled([PixelSums(5)]) is None


def test_a_one_sample_set_borrows_the_others_variance():
    """combine "all" with a set of one sample per pixel: its variance is the others' pooled
    per-sample variance, not 0 (known answer: var = (1 * v + 4 * v) / 5^2 = v / 5)."""
    region = np.array([0])
    one = _sums([[5.0]])
    four = _sums([[1.0, 3.0, 1.0, 3.0]])  # per-sample variance 4/3 (times the grey factor)
    mean, var, n = combine([one, four], "all", region, 1)
    k = LUMINANCE.sum() ** 2
    np.testing.assert_allclose(mean[0], [(5.0 + 8.0) / 5] * 3)
    np.testing.assert_allclose(var, [(4.0 / 3.0) * k / 5])
    assert n == 5
