"""Metrics against values computed by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shiftstack.core import metrics


def test_psnr_by_hand():
    ref = np.zeros((2, 2, 3))
    test = ref.copy()
    test[0, 0, 0] = 0.5  # one value off by 0.5 of 12: MSE = 0.25 / 12
    assert metrics.mse(test, ref) == pytest.approx(0.25 / 12)
    assert metrics.psnr(test, ref) == pytest.approx(10 * math.log10(12 / 0.25))
    assert metrics.psnr(ref, ref) == math.inf


def test_relmse_by_hand():
    ref = np.array([[[1.0, 0.0, 2.0]]])
    test = np.array([[[2.0, 0.1, 2.0]]])
    # (1^2 / (1 + 0.01) + 0.1^2 / (0 + 0.01) + 0) / 3
    assert metrics.relmse(test, ref) == pytest.approx((1 / 1.01 + 1.0 + 0.0) / 3)


def test_relmse_trimmed_drops_the_worst_pixels():
    ref = np.ones((10, 100, 3))
    test = ref.copy()
    test[0, 0] = 11.0  # one firefly among 1000 pixels: error 100 / 1.01 per channel
    assert metrics.relmse(test, ref) == pytest.approx(100 / 1.01 / 1000)
    assert metrics.relmse_trimmed(test, ref) == 0.0
    test[0, 1] = 2.0  # a second bad pixel stays (only 0.1% = 1 pixel is dropped)
    assert metrics.relmse_trimmed(test, ref) == pytest.approx(1 / 1.01 / 999)


def test_smape_by_hand():
    ref = np.array([[[1.0, 0.0, 1.0]]])
    test = np.array([[[3.0, 0.0, 1.0]]])
    assert metrics.smape(test, ref) == pytest.approx((2 / 4.01 + 0 + 0) / 3)


def test_ssim_and_flip_are_perfect_on_identical_images():
    rng = np.random.default_rng(0)
    img = rng.random((32, 32, 3))
    assert metrics.ssim(img, img) == pytest.approx(1.0)
    mean, error_map = metrics.flip(img, img)
    assert mean == pytest.approx(0.0, abs=1e-6) and error_map.shape == (32, 32, 3)
    noisy = np.clip(img + 0.2 * rng.standard_normal(img.shape), 0, 1)
    assert metrics.ssim(noisy, img) < 0.9 and metrics.flip(noisy, img)[0] > 0.05


def test_shape_mismatch():
    with pytest.raises(ValueError, match="shapes differ"):
        metrics.psnr(np.zeros((2, 2, 3)), np.zeros((2, 3, 3)))
