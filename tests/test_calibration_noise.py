"""The residual rule that follows the noise: each crossing's expected error from the noise of its image
(``refine.crossing_noise_var``, against the Monte-Carlo spread of the E-M refinement), the limit (against
scipy's normal and chi-square quantiles), and the rule on a set of pairs whose noise differs from pair
to pair (the synthetic numbers are the oracle: which pair was corrupted is known)."""

import numpy as np
import pytest

from stimuli.calibration.extract import wire_weights_median
from stimuli.calibration.pipeline import residual_noise_limit, residual_noise_rule
from stimuli.calibration.refine import RefineOptions, crossing_noise_var, refine_grid


def _grid_image():
    """A 3 x 3 grid of bright Gaussian wires (40 grey levels, 0.8 px sigma), 30 px apart and slightly
    tilted, ending 0.6 spacings past the outer crossings, on a shaded background; and the true crossings."""
    yy, xx = np.mgrid[0:160, 0:160].astype(float)
    hs = [(50, 0.05), (80, 0.03), (110, 0.06)]  # y = y0 + a (x - 80)
    vs = [(50, -0.04), (80, -0.02), (110, -0.05)]  # x = x0 + b (y - 80)
    span = (np.abs(xx - 80) <= 48) & (np.abs(yy - 80) <= 48)
    clean = 60 + 0.1 * xx
    for y0, a in hs:
        clean += span * 40 * np.exp(-0.5 * ((yy - y0 - a * (xx - 80)) / np.sqrt(1 + a * a) / 0.8) ** 2)
    for x0, b in vs:
        clean += span * 40 * np.exp(-0.5 * ((xx - x0 - b * (yy - 80)) / np.sqrt(1 + b * b) / 0.8) ** 2)
    true = np.array([[np.linalg.solve([[1, -b], [-a, 1]], [x0 - 80 * b, y0 - 80 * a]) for x0, b in vs]
                     for y0, a in hs])
    return clean, true


def test_the_crossing_noise_predicted_from_the_image_is_the_monte_carlo_spread_of_the_refined_crossings():
    """60 draws of Gaussian pixel noise (4 grey levels) on one grid: the spread of the thesis' E-M
    crossings (``refine_grid``) is what ``crossing_noise_var`` predicts from a single noisy image.
    Measured: the noise's sigma 3.96 (true 4.0); the crossings' RMS spread 0.0288 px against 0.0242 px
    predicted (the delta method is the floor: the E-M's band edges move with the noise and add a fifth);
    a prediction with sigma^2 for sigma, or without the square root, would be off by 4 or more."""
    clean, true = _grid_image()
    rng = np.random.default_rng(1)
    opts = RefineOptions(band_px=1.5)
    errors, predicted, sigmas = [], [], []
    for k in range(60):
        weights = wire_weights_median(clean + rng.normal(0, 4.0, clean.shape), "bright", size_px=9)
        errors.append(refine_grid(weights, true, opts=opts).points - true)
        if k < 5:
            var, sigma = crossing_noise_var(weights, true, band_px=1.5, window_frac=opts.window_frac,
                                            window_px=opts.window_px)
            predicted.append(var)
            sigmas.append(sigma)
    assert np.mean(sigmas) == pytest.approx(4.0, rel=0.05)
    mc = np.sqrt(np.mean(np.sum(np.var(errors, axis=0), axis=2)))
    pred = np.sqrt(np.mean(predicted))
    assert 1.0 < mc / pred < 1.4, (mc, pred)


def test_the_limit_is_the_normal_quantile_of_the_noise_and_the_noise_models_spread():
    """exp(z sqrt(model_sd^2 + 1 / (2 dof))) with z scipy's normal quantile at 1 - alpha / (2 pairs); without
    the model's spread it approaches the chi-square limit of the RMS, sqrt(chi2(1 - alpha / (2 pairs), dof) /
    dof) (scipy's chi-square is the oracle), from the safe side: 5.9 % above it with 20 crossings, 2.3 % with
    48, 0.1 % with 1000 (the normal approximation of log chi-square)."""
    from scipy.stats import chi2, norm  # imported here, not at collection: scipy.stats takes about 1 s to import

    z = norm.ppf(1 - 0.01 / 32)
    assert residual_noise_limit(48, 16, alpha=0.01, model_sd=0.2) == pytest.approx(
        np.exp(z * np.sqrt(0.04 + 1 / (2 * 90))), rel=1e-9)
    for n, within in ((20, 0.06), (48, 0.025), (1000, 0.002)):
        dof = 2 * n - 6
        exact = np.sqrt(chi2.ppf(1 - 0.01 / 32, dof) / dof)
        assert 1.0 <= residual_noise_limit(n, 16, alpha=0.01, model_sd=0.0) / exact < 1.0 + within
    # more pairs, a stricter false alarm rate per pair: a higher limit
    assert residual_noise_limit(48, 40, alpha=0.01, model_sd=0.2) > residual_noise_limit(48, 16, alpha=0.01,
                                                                                            model_sd=0.2)


def test_the_noise_rule_keeps_a_far_noisy_good_pair_and_flags_only_the_corrupted_one():
    """16 pairs of 48 crossings: ten near pairs whose images predict 0.03 px, four at 0.05 px, one far faint
    pair at 0.16 px, and one pair at 0.04 px whose crossings were bent to 0.16 px RMS. The noise rule
    flags the bent pair alone (4 times its noise; the limit is 2.1 times); the rule it replaces, max(median
    + 6 robust SD, 3 x median, 0.1 px) over the pairs' RMS, would first have left out the far good pair
    (0.17 px against a median of 0.031 px)."""
    s = np.array([0.03] * 10 + [0.05] * 4 + [0.16, 0.04])  # each pair's predicted RMS from its images
    rms = s * np.array([1.05, 0.95, 1.1, 0.9, 1.0, 1.02, 0.97, 1.08, 0.93, 1.0, 1.1, 0.9, 1.0, 1.05, 1.06, 4.0])
    n = np.full(16, 48)
    predicted, limits = residual_noise_rule(rms, n, n * s ** 2, alpha=0.01, model_sd=0.2)
    score = rms / (limits * predicted)
    assert list(np.flatnonzero(score > 1)) == [15]
    assert score[14] < 0.6  # the far pair: its RMS is what its noise predicts
    assert limits[0] == pytest.approx(2.08, abs=0.01)
    med = np.median(rms)
    old_limit = max(med + 6 * 1.4826 * np.median(np.abs(rms - med)), 3 * med, 0.1)
    assert int(np.argmax(rms)) == 14 and rms[14] > old_limit  # the old rule's first victim: the good far pair


def test_the_yardstick_of_a_pair_is_the_other_pairs_chi_square_so_a_bad_pair_does_not_raise_it():
    """Fifteen pairs exactly at their predicted noise scaled by 1.3 (the fit's chi-square says the images'
    noise is 1.3 times the prediction) and one at 5 times: the others' predicted RMS is 1.3 times their
    noise (up to the bad pair's share, which enters every pair's yardstick but its own), the bad pair's
    exactly 1.3."""
    s = np.full(16, 0.04)
    rms = 1.3 * s
    rms[3] = 5 * 0.04
    predicted, _ = residual_noise_rule(rms, np.full(16, 63), 63 * s ** 2, alpha=0.01, model_sd=0.2)
    assert predicted[3] == pytest.approx(1.3 * 0.04, rel=1e-12)
    expected_others = 0.04 * np.sqrt((14 * 1.3 ** 2 + 25) / 15)
    np.testing.assert_allclose(np.delete(predicted, 3), expected_others, rtol=1e-12)
