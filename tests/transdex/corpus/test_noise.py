"""Noise models on the object points stay within their documented ranges."""

import numpy as np
import pytest

from formats.errors import ConfigError
from transdex.corpus.noise import (
    NoiseConfig,
    apply_noise,
    draw_noise,
    missing_regions,
    scatter_outliers,
    view_ray_offsets,
)


def _cloud(count=2000, seed=0):
    rng = np.random.default_rng(seed)
    points = rng.standard_normal((count, 3))
    return 0.04 * points / np.linalg.norm(points, axis=1, keepdims=True)  # a 4 cm sphere


def test_missing_regions_keep_count_and_leave_holes():
    points = _cloud()
    out, dropped = missing_regions(points, 0.3, 2, 0.001, np.random.default_rng(1))
    assert out.shape == points.shape
    assert dropped.sum() == 600
    # Every output point is a kept point or a copy within 5 sigma of one: the holes stay empty.
    kept = points[~dropped]
    nearest = np.min(np.linalg.norm(out[:, None] - kept[None], axis=2), axis=1)
    assert nearest.max() < 0.005


def test_view_ray_offsets_move_along_rays_within_scale():
    points = _cloud()
    viewpoint = np.array([0.5, 0.0, 0.0])
    out = view_ray_offsets(points, viewpoint, 0.5, 0.02, 0.8, np.random.default_rng(2))
    shift = out - points
    rays = (points - viewpoint) / np.linalg.norm(points - viewpoint, axis=1, keepdims=True)
    along = np.sum(shift * rays, axis=1)
    np.testing.assert_allclose(shift, along[:, None] * rays, atol=1e-12)  # only along the ray
    assert np.abs(along).max() < 0.02 + 0.005  # scale plus a few sigma of sensor noise at 0.5 m
    moved = np.abs(along) > 0.004
    assert 0.3 < moved.mean() < 0.5  # about half moved (some draws land near zero)
    assert (along[moved] > 0).mean() > 0.7  # mostly behind


def test_outliers_replace_the_fraction_inside_the_padded_box():
    points = _cloud()
    out = scatter_outliers(points, 0.05, 0.02, np.random.default_rng(3))
    changed = np.any(out != points, axis=1)
    assert changed.sum() == 100
    assert (out >= points.min(axis=0) - 0.02).all() and (out <= points.max(axis=0) + 0.02).all()


def test_draws_stay_in_config_ranges_and_apply_is_seeded():
    config = NoiseConfig()
    centre = np.zeros(3)
    for seed in range(50):
        draw = draw_noise(config, centre, np.random.default_rng(seed))
        assert config.missing_fraction[0] <= draw.missing_fraction <= config.missing_fraction[1]
        assert config.missing_blobs[0] <= draw.missing_blobs <= config.missing_blobs[1]
        assert config.view_distance_m[0] <= np.linalg.norm(draw.viewpoint) <= config.view_distance_m[1]
        assert config.offset_scale_m[0] <= draw.offset_scale_m <= config.offset_scale_m[1]
        assert config.outlier_fraction[0] <= draw.outlier_fraction <= config.outlier_fraction[1]
    draw = draw_noise(config, centre, np.random.default_rng(9))
    a = apply_noise(_cloud(), draw, config, np.random.default_rng(4))
    b = apply_noise(_cloud(), draw, config, np.random.default_rng(4))
    np.testing.assert_array_equal(a, b)
    assert a.shape == (2000, 3) and np.isfinite(a).all()


def test_bad_range_is_a_config_error():
    with pytest.raises(ConfigError, match=r"^config: noise.missing_fraction: \[0.5, 0.1\], expected"):
        NoiseConfig(missing_fraction=(0.5, 0.1))
