"""Known answers of the benchmark metrics and of the small helpers around them (no rendering)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench import metrics
from bench.frames import BenchError, base_spec, parse_variant, select_methods

REF = np.array([[[0.0, 1.0, 2.0], [0.5, 0.25, 4.0]]])  # (1, 2, 3)


def test_identical_images_have_zero_error():
    assert metrics.relmse(REF, REF) == 0.0
    assert metrics.mse(REF, REF) == 0.0
    assert metrics.mape(REF, REF) == 0.0


def test_twice_the_reference():
    # (2r - r)^2 / (r^2 + 0.01) = r^2 / (r^2 + 0.01), |2r - r| / (|r| + 0.01) = |r| / (|r| + 0.01)
    r = REF.ravel()
    assert metrics.relmse(2 * REF, REF) == pytest.approx(np.mean(r ** 2 / (r ** 2 + 0.01)))
    assert metrics.mse(2 * REF, REF) == pytest.approx(np.mean(r ** 2))
    assert metrics.mape(2 * REF, REF) == pytest.approx(np.mean(r / (r + 0.01)))


def test_relmse_matches_tev_on_a_single_value():
    img, ref = np.full((1, 1, 3), 1.1), np.full((1, 1, 3), 1.0)
    assert metrics.relmse(img, ref) == pytest.approx(0.01 / 1.01)
    assert metrics.mape(img, ref) == pytest.approx(0.1 / 1.01)
    # The epsilon keeps a black reference finite: (0.1)^2 / 0.01 = 1.
    assert metrics.relmse(np.full((1, 1, 3), 0.1), np.zeros((1, 1, 3))) == pytest.approx(1.0)


def test_shape_mismatch_says_what_to_do():
    with pytest.raises(ValueError, match="same --res"):
        metrics.relmse(np.zeros((2, 2, 3)), np.zeros((2, 3, 3)))


def test_efficiency():
    assert metrics.efficiency(0.01, 2.0) == pytest.approx(50.0)
    assert metrics.efficiency(0.0, 2.0) == math.inf


def test_loglog_interpolation():
    # Exactly 1/time: any time on the line.
    value, slope = metrics.loglog_at([[1.0, 0.1], [2.0, 0.05]], 8.0)
    assert slope == pytest.approx(-1.0)
    assert value == pytest.approx(0.0125)
    # Interpolation between the two points.
    value, _ = metrics.loglog_at([[1.0, 0.1], [4.0, 0.025]], 2.0)
    assert value == pytest.approx(0.05)
    # One point: the unbiased slope -1.
    value, slope = metrics.loglog_at([[2.0, 0.1]], 4.0)
    assert (value, slope) == (pytest.approx(0.05), -1.0)
    # An error that rises with time is noise: slope clipped to 0.
    value, slope = metrics.loglog_at([[1.0, 0.1], [2.0, 0.2]], 4.0)
    assert (value, slope) == (pytest.approx(0.2), 0.0)


class _Result:
    def __init__(self, regions):
        self.regions = regions


def _region(ratios, samples):
    its = [{"zero_radiance_ratio": r, "samples": s, "final": i == len(ratios) - 1, "zero_path_ratio": r}
           for i, (r, s) in enumerate(zip(ratios, samples))]
    return {"iterations": its}


def test_region_ratio_is_sample_weighted_over_final_iterations():
    results = [_Result([_region([0.9, 0.5], [10, 100]), _region([0.9, 0.8], [10, 300])])]
    assert metrics.region_ratio(results) == pytest.approx((0.5 * 100 + 0.8 * 300) / 400)
    assert metrics.region_ratio(results, which="first") == pytest.approx(0.9)
    native = [_Result([_region([None], [100])])]
    assert metrics.region_ratio(native) is None


def test_variants_map_to_guiding_fields():
    base = base_spec((32, 32), None)
    method = parse_variant('g1:{"guided_bounces": 1, "combine": "all"}', base)
    assert method.name == "g1" and method.spec.guiding.guided_bounces == 1
    assert method.spec.guiding.combine == "all" and method.spec.guiding.enabled
    for bad in ("nocolon", 'guided:{"guide_prob": 0.8}', "x:{not json}", 'x:{"no_such_field": 1}', "x:[1]"):
        with pytest.raises(BenchError):
            parse_variant(bad, base)
    with pytest.raises(BenchError, match="choose from"):
        select_methods(["pathh"], [], base)
    names = [m.name for m in select_methods(["path", "guided"], ['v:{"guide_prob": 0.8}'], base)]
    assert names == ["path", "guided", "v"]


def test_an_unbiased_error_moves_to_the_budget_above_the_references_noise():
    # Own error 0.04 at 10 s, the reference's 0.01: at 20 s own 0.02, measured 0.03.
    assert metrics.unbiased_at(0.05, 10.0, 20.0, 0.01) == pytest.approx(0.03)
    assert metrics.unbiased_at(0.05, 10.0, 20.0, None) == pytest.approx(0.025)  # no floor: 1/time
    assert metrics.unbiased_at(0.008, 10.0, 20.0, 0.01) == pytest.approx(0.004)  # within the floor


def test_the_trimmed_relmse_drops_the_worst_tenth_of_a_percent_of_pixels():
    ref = np.ones((50, 40, 3))  # 2000 pixels: 2 are dropped
    img = ref * 1.1  # every pixel 0.01 / 1.01 off
    assert metrics.relmse_trimmed(img, ref) == pytest.approx(0.01 / 1.01)
    fireflies = img.copy()
    fireflies[3, 7] = fireflies[20, 1] = 1000.0  # two fireflies: relMSE ruled by them ...
    assert metrics.relmse(fireflies, ref) > 1000 * metrics.relmse(img, ref)
    assert metrics.relmse_trimmed(fireflies, ref) == pytest.approx(0.01 / 1.01)  # ... not the trimmed one
    fireflies[0, 0] = 1000.0  # a third one stays
    assert metrics.relmse_trimmed(fireflies, ref) == pytest.approx((1997 * 0.01 / 1.01 + 999 ** 2 / 1.01) / 1998)
    # Always at least one pixel dropped, never all of them.
    assert metrics.relmse_trimmed(np.full((1, 2, 3), 2.0), np.ones((1, 2, 3))) == pytest.approx(1 / 1.01)
    with pytest.raises(ValueError, match="leaves none"):
        metrics.relmse_trimmed(np.ones((1, 1, 3)), np.ones((1, 1, 3)))
