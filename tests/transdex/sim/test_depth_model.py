"""D435 depth noise, transparent-surface corruption and glass tint."""

import numpy as np
import pytest

from formats.errors import ConfigError
from transdex.sim.depth_model import (
    D435NoiseConfig,
    TransparentCorruptionConfig,
    axial_noise_std_m,
    corrupt_depth,
    tint_glass,
)

FOCAL_PX = (
    444.0  # D435 depth at 848 px over 87 degrees: the focal length behind the numbers in docs/sources.md
)
HEIGHT, WIDTH = 480, 640


def _scene():
    """A table at 0.8 m and an elliptical glass at 0.6 m in front of it: (glass depth, mask, background)."""
    background = np.full((HEIGHT, WIDTH), 0.8, dtype=np.float32)
    rows, cols = np.mgrid[:HEIGHT, :WIDTH]
    mask = ((cols - 320) / 60.0) ** 2 + ((rows - 240) / 110.0) ** 2 < 1
    depth = background.copy()
    depth[mask] = 0.6
    return depth, mask, background


def test_model_matches_the_reference_numbers():
    config = D435NoiseConfig()
    assert axial_noise_std_m(0.5, FOCAL_PX, config) == pytest.approx(0.9e-3, rel=0.01)
    assert axial_noise_std_m(1.0, FOCAL_PX, config) == pytest.approx(3.6e-3, rel=0.01)


@pytest.mark.parametrize("z", [0.5, 1.0])
def test_noise_std_follows_the_model(z):
    depth = np.full((HEIGHT, WIDTH), z, dtype=np.float32)
    out = corrupt_depth(depth, np.zeros_like(depth, dtype=bool), FOCAL_PX, np.random.default_rng(0))
    expected = axial_noise_std_m(z, FOCAL_PX, D435NoiseConfig())
    assert out.std() == pytest.approx(expected, rel=0.2)
    assert out.mean() == pytest.approx(z, abs=expected / 10)


def test_out_of_range_reads_zero():
    depth = np.array([[0.05, 0.5, 3.5, 0.0]], dtype=np.float32)
    out = corrupt_depth(depth, np.zeros_like(depth, dtype=bool), FOCAL_PX, np.random.default_rng(0))
    assert out[0, 0] == 0 and out[0, 2] == 0 and out[0, 3] == 0 and out[0, 1] > 0


@pytest.mark.parametrize("with_background", [True, False])
def test_severity_zero_keeps_glass_and_one_corrupts_it(with_background):
    depth, mask, background = _scene()
    kwargs = {"background_depth_m": background if with_background else None}
    clean = corrupt_depth(depth, mask, FOCAL_PX, np.random.default_rng(1), severity=0.0, **kwargs)
    intact = np.abs(clean[mask] - depth[mask]) < 0.005
    assert intact.mean() > 0.99
    worst = corrupt_depth(depth, mask, FOCAL_PX, np.random.default_rng(1), severity=1.0, **kwargs)
    corrupted = np.abs(worst[mask] - depth[mask]) > 0.005
    assert corrupted.mean() >= 0.9
    holes = worst[mask] == 0
    assert 0.2 < holes.mean() < 0.8  # both holes and wrong depth, not one of them only


def test_holes_are_blobs_not_salt_noise():
    from scipy import ndimage

    depth, mask, background = _scene()
    out = corrupt_depth(
        depth, mask, FOCAL_PX, np.random.default_rng(2), severity=0.5, background_depth_m=background
    )
    holes = mask & (out == 0)
    _, count = ndimage.label(holes)
    assert holes.sum() / count > 20  # mean blob area in pixels


def test_non_glass_pixels_never_get_transparent_corruption():
    depth, mask, background = _scene()
    out = corrupt_depth(
        depth, mask, FOCAL_PX, np.random.default_rng(3), severity=1.0, background_depth_m=background
    )
    sigma = axial_noise_std_m(0.8, FOCAL_PX, D435NoiseConfig())
    assert np.all(out[~mask] > 0)
    assert np.max(np.abs(out[~mask] - depth[~mask])) < 6 * sigma


def test_wrong_pixels_show_the_background():
    depth, mask, background = _scene()
    corruption = TransparentCorruptionConfig(hole_share=0.0, edge_width_px=0.0)
    out = corrupt_depth(
        depth,
        mask,
        FOCAL_PX,
        np.random.default_rng(4),
        corruption=corruption,
        severity=1.0,
        background_depth_m=background,
    )
    assert np.abs(out[mask] - 0.8).max() < 0.02


def test_same_rng_state_gives_same_bytes():
    depth, mask, background = _scene()
    first = corrupt_depth(depth, mask, FOCAL_PX, np.random.default_rng(5), background_depth_m=background)
    second = corrupt_depth(depth, mask, FOCAL_PX, np.random.default_rng(5), background_depth_m=background)
    assert first.tobytes() == second.tobytes()
    third = corrupt_depth(depth, mask, FOCAL_PX, np.random.default_rng(6), background_depth_m=background)
    assert first.tobytes() != third.tobytes()


def test_bad_arguments_are_rejected():
    depth, mask, _ = _scene()
    with pytest.raises(ConfigError, match="config: severity: 1.5, expected in"):
        corrupt_depth(depth, mask, FOCAL_PX, np.random.default_rng(0), severity=1.5)
    with pytest.raises(ConfigError, match="config: transparent_mask: shape"):
        corrupt_depth(depth, mask[:10], FOCAL_PX, np.random.default_rng(0))
    with pytest.raises(ConfigError, match="config: hole_share"):
        TransparentCorruptionConfig(hole_share=2.0)


def test_tint_changes_only_glass_pixels():
    rgb = np.zeros((4, 4, 3), dtype=np.uint8)
    rgb[..., 1] = 100
    mask = np.zeros((4, 4), dtype=bool)
    mask[1:3, 1:3] = True
    out = tint_glass(rgb, mask, tint=(200, 200, 200), alpha=0.5)
    np.testing.assert_array_equal(out[~mask], rgb[~mask])
    np.testing.assert_array_equal(out[mask], np.tile([100, 150, 100], (4, 1)))
    assert rgb[1, 1, 0] == 0  # input untouched
