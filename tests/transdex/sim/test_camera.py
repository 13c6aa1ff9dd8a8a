"""TinyRenderer cameras in the OpenCV convention: principal point, metric depth, segmentation."""

import numpy as np
import pybullet
import pytest

from formats.camera import CameraIntrinsics
from formats.errors import ConfigError
from transdex.sim.camera import look_at, projection_matrix, render_camera

# Off-centre principal point and unequal focal lengths, so a convention error cannot cancel out.
INTRINSICS = CameraIntrinsics(fx=600.0, fy=610.0, cx=300.3, cy=250.7, width=640, height=480)


@pytest.fixture
def client():
    client = pybullet.connect(pybullet.DIRECT)
    yield client
    pybullet.disconnect(client)


def _add_box(client, half_extents, position):
    visual = pybullet.createVisualShape(pybullet.GEOM_BOX, halfExtents=half_extents, physicsClientId=client)
    return pybullet.createMultiBody(0, -1, visual, basePosition=position, physicsClientId=client)


def _backproject(render, mask, intrinsics):
    v, u = np.nonzero(mask)
    z = render.depth_m[mask].astype(np.float64)
    return np.stack(
        [(u - intrinsics.cx) / intrinsics.fx * z, (v - intrinsics.cy) / intrinsics.fy * z, z], axis=1
    )


def test_object_on_optical_axis_appears_at_principal_point(client):
    base_from_camera = look_at([0.6, 0.1, 0.5], [0.0, 0.0, 0.05])
    centre = base_from_camera[:3, :3] @ [0.0, 0.0, 0.7] + base_from_camera[:3, 3]
    visual = pybullet.createVisualShape(pybullet.GEOM_SPHERE, radius=0.03, physicsClientId=client)
    sphere = pybullet.createMultiBody(0, -1, visual, basePosition=centre.tolist(), physicsClientId=client)
    render = render_camera(client, INTRINSICS, base_from_camera)
    v, u = np.nonzero(render.segmentation == sphere)
    assert u.mean() == pytest.approx(INTRINSICS.cx, abs=0.15)
    assert v.mean() == pytest.approx(INTRINSICS.cy, abs=0.15)
    assert render.depth_m.dtype == np.float32 and render.rgb.shape == (480, 640, 3)
    assert render.segmentation.dtype == np.int32
    assert np.all(render.depth_m[render.segmentation == -1] == 0)


def test_backprojected_box_face_lies_on_the_true_surface(client):
    # Camera 0.8 m above the table looking straight down, tilted a little so that x, y and z matter.
    base_from_camera = look_at([0.05, -0.1, 0.8], [0.0, 0.0, 0.0], up=(1.0, 0.0, 0.0))
    half = [0.06, 0.04, 0.03]
    box = _add_box(client, half, [0.0, 0.0, 0.03])
    render = render_camera(client, INTRINSICS, base_from_camera)
    mask = render.segmentation == box
    assert mask.sum() > 2000
    points = _backproject(render, mask, INTRINSICS) @ base_from_camera[:3, :3].T + base_from_camera[:3, 3]
    # Every point lies on one of the box faces the camera can see: top (z = 0.06) or a side.
    distance_to_box_surface = np.min(
        np.stack(
            [
                np.abs(points[:, 2] - 0.06),
                np.abs(np.abs(points[:, 0]) - half[0]) + 10 * (points[:, 2] > 0.06 + 1e-3),
                np.abs(np.abs(points[:, 1]) - half[1]) + 10 * (points[:, 2] > 0.06 + 1e-3),
            ]
        ),
        axis=0,
    )
    inside_footprint = (np.abs(points[:, 0]) <= half[0] + 2e-3) & (np.abs(points[:, 1]) <= half[1] + 2e-3)
    assert np.all(inside_footprint)
    assert np.max(distance_to_box_surface) < 2e-3


def test_hidden_bodies_are_left_out_and_restored(client):
    base_from_camera = look_at([0.5, 0.0, 0.3], [0.0, 0.0, 0.0])
    back = _add_box(client, [0.02, 0.3, 0.3], [-0.2, 0.0, 0.0])
    front = _add_box(client, [0.03, 0.03, 0.03], [0.0, 0.0, 0.0])
    with_front = render_camera(client, INTRINSICS, base_from_camera)
    without = render_camera(client, INTRINSICS, base_from_camera, hidden_bodies=[front])
    shown = with_front.segmentation == front
    assert shown.sum() > 500
    assert not np.any(without.segmentation == front)
    assert np.all(without.segmentation[shown] == back)
    assert np.all(without.depth_m[shown] > with_front.depth_m[shown])
    again = render_camera(client, INTRINSICS, base_from_camera)
    np.testing.assert_array_equal(again.segmentation, with_front.segmentation)


def test_intrinsics_reject_bad_values():
    with pytest.raises(ConfigError, match="config: fx"):
        CameraIntrinsics(fx=0.0, fy=1.0, cx=0.0, cy=0.0, width=4, height=4)
    with pytest.raises(ConfigError, match="config: near_m"):
        projection_matrix(
            CameraIntrinsics(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=4, height=4), near_m=2.0, far_m=1.0
        )
