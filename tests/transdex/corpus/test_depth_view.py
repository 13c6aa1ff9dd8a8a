"""Depth-view object points: a real render of a grasped cup, corrupted like a D435 sees glass."""

import numpy as np
import pytest

from formats.errors import ConfigError
from formats.rig import load_default_rig
from transdex.corpus.depth_view import DepthViewConfig, DepthViewer
from transdex.corpus.grasps import (
    ClearanceSpheres,
    GraspConfig,
    GraspSimulator,
    HandModel,
    ProfileDistance,
    synthesize_grasp,
)
from transdex.geometry.transforms import invert_pose, transform_points
from transdex.sim.glassware import sample_glass


@pytest.fixture(scope="module")
def views():
    rig = load_default_rig()
    hand = HandModel.from_rig(rig)
    spec = sample_glass("water_cup", 2, 0)
    viewer = DepthViewer(DepthViewConfig(enabled=True))
    with GraspSimulator(hand, GraspConfig()) as sim:
        grasp = synthesize_grasp(sim, ClearanceSpheres.from_hand(hand, rig), spec, 0, 0)
        centre = transform_points(grasp.palm_from_object, np.array([[0.0, 0.0, 0.05]]))[0]

        def view(seed: int) -> np.ndarray:
            return viewer.object_points(
                sim.client, sim.object_body, centre, 512, (0.3, 0.8), 0.001, np.random.default_rng(seed)
            )

        yield spec, grasp, view(0), view(0), view(1)


def test_points_lie_on_the_glass_except_the_corrupted_ones(views):
    spec, grasp, points, _, _ = views
    assert points.shape == (512, 3) and np.isfinite(points).all()
    object_points = transform_points(invert_pose(grasp.palm_from_object), points)
    distance = np.abs(ProfileDistance.from_spec(spec)(object_points))
    # Most pixels read the glass surface (axial noise about 1 mm); those showing the hand behind the
    # glass read farther, which is the corruption.
    assert np.median(distance) < 0.003
    assert np.mean(distance < 0.005) > 0.5


def test_same_generator_gives_the_same_points(views):
    _, _, first, again, other = views
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)


def test_window_size_is_checked():
    with pytest.raises(ConfigError, match=r"^config: depth_view.window_px: 8, expected 16..480$"):
        DepthViewConfig(window_px=8)
