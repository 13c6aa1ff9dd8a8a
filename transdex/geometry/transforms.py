"""Rotations and rigid poses: xyzw quaternions, rotation vectors, 4x4 matrices and the 6-D EE pose.

Every function is vectorised over leading axes (``...``) and works in float64, except ``transform_points``,
which keeps a float32 cloud float32.

The 6-D end-effector pose (the paper's arm action a_a in R^6, and the first six numbers of the state s)
is ``[x, y, z, rx, ry, rz]``: the palm position in the arm base frame (m), then the rotation vector
(axis * angle, rad) of ``R_ref^T R``, the palm rotation relative to the rig's ``ee_reference``.
Six numbers, no constraint to re-impose after a network predicts them, and continuous everywhere
except where the relative angle reaches pi: the reference is chosen near the tasks' grasp pose so that
they stay far from it. Near the reference the rotation vector is almost Euclidean, so an MSE on it is
close to the squared geodesic angle (rad^2) plus the squared position error (m^2). See docs/rig.md.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

# Below this angle (rad) the series expansions of sin(t)/t and friends are used instead of the ratios.
_SMALL_ANGLE = 1e-8


def quat_normalize(quat_xyzw: npt.ArrayLike) -> FloatArray:
    """Unit quaternions (..., 4) xyzw, with w >= 0 so that each rotation has one representation."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0.0, -q, q)


def quat_multiply(a_xyzw: npt.ArrayLike, b_xyzw: npt.ArrayLike) -> FloatArray:
    """Hamilton product a * b (..., 4) xyzw: the rotation b followed by a."""
    a = np.asarray(a_xyzw, dtype=np.float64)
    b = np.asarray(b_xyzw, dtype=np.float64)
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_conjugate(quat_xyzw: npt.ArrayLike) -> FloatArray:
    """The inverse rotation of unit quaternions (..., 4) xyzw."""
    q = np.array(quat_xyzw, dtype=np.float64)
    q[..., :3] *= -1.0
    return q


def matrix_from_quat(quat_xyzw: npt.ArrayLike) -> FloatArray:
    """Rotation matrices (..., 3, 3) from quaternions (..., 4) xyzw (normalised first)."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def quat_from_matrix(matrix: npt.ArrayLike) -> FloatArray:
    """Quaternions (..., 4) xyzw with w >= 0 from rotation matrices (..., 3, 3).

    Uses the largest of the four squared components as pivot, so it is accurate for every rotation.
    """
    m = np.asarray(matrix, dtype=np.float64)[..., :3, :3]
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    # 4 * squared component for w, x, y, z.
    squares = np.stack(
        [1 + trace, 1 + 2 * m[..., 0, 0] - trace, 1 + 2 * m[..., 1, 1] - trace, 1 + 2 * m[..., 2, 2] - trace],
        axis=-1,
    )
    pivot = np.argmax(squares, axis=-1)
    pivot_square = np.take_along_axis(squares, pivot[..., None], axis=-1)[..., 0]
    zyx = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    xy, xz, yz = m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1]
    # Each row is the quaternion scaled by 4 * its pivot component; normalising removes the scale.
    candidates = np.stack(
        [
            np.stack([zyx[0], zyx[1], zyx[2], pivot_square], axis=-1),
            np.stack([pivot_square, xy, xz, zyx[0]], axis=-1),
            np.stack([xy, pivot_square, yz, zyx[1]], axis=-1),
            np.stack([xz, yz, pivot_square, zyx[2]], axis=-1),
        ],
        axis=-2,
    )
    q = np.take_along_axis(candidates, pivot[..., None, None], axis=-2)[..., 0, :]
    return quat_normalize(q)


def rotvec_from_matrix(matrix: npt.ArrayLike) -> FloatArray:
    """Rotation vectors (..., 3), axis * angle with angle in [0, pi], from rotation matrices (..., 3, 3)."""
    return rotvec_from_quat(quat_from_matrix(matrix))


def rotvec_from_quat(quat_xyzw: npt.ArrayLike) -> FloatArray:
    """Rotation vectors (..., 3), angle in [0, pi], from quaternions (..., 4) xyzw."""
    q = quat_normalize(quat_xyzw)
    vector_norm = np.linalg.norm(q[..., :3], axis=-1)
    angle = 2.0 * np.arctan2(vector_norm, q[..., 3])
    small = vector_norm < _SMALL_ANGLE
    # angle / sin(angle/2), with its limit 2 (+ angle^2/12) at zero.
    ratio = np.where(small, 2.0 + angle**2 / 12.0, angle / np.where(small, 1.0, vector_norm))
    return q[..., :3] * ratio[..., None]


def quat_from_rotvec(rotvec: npt.ArrayLike) -> FloatArray:
    """Quaternions (..., 4) xyzw from rotation vectors (..., 3) (axis * angle, rad)."""
    r = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(r, axis=-1)
    small = angle < _SMALL_ANGLE
    # sin(angle/2) / angle, with its limit 1/2 (- angle^2/48) at zero.
    ratio = np.where(small, 0.5 - angle**2 / 48.0, np.sin(angle / 2.0) / np.where(small, 1.0, angle))
    return np.concatenate([r * ratio[..., None], np.cos(angle / 2.0)[..., None]], axis=-1)


def matrix_from_rotvec(rotvec: npt.ArrayLike) -> FloatArray:
    """Rotation matrices (..., 3, 3) from rotation vectors (..., 3)."""
    return matrix_from_quat(quat_from_rotvec(rotvec))


def matrix_from_axis_angle(axis: npt.ArrayLike, angle: npt.ArrayLike) -> FloatArray:
    """Rotation matrices (..., 3, 3) about unit ``axis`` (3,) by ``angle`` (...) rad (Rodrigues)."""
    k = np.asarray(axis, dtype=np.float64)
    t = np.asarray(angle, dtype=np.float64)
    cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    s = np.sin(t)[..., None, None]
    c = np.cos(t)[..., None, None]
    return np.eye(3) + s * cross + (1.0 - c) * (cross @ cross)


def matrix_from_rpy(rpy: npt.ArrayLike) -> FloatArray:
    """Rotation (3, 3) from URDF roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll) (fixed axes x, y, z)."""
    roll, pitch, yaw = np.asarray(rpy, dtype=np.float64)
    return (
        matrix_from_axis_angle([0.0, 0.0, 1.0], yaw)
        @ matrix_from_axis_angle([0.0, 1.0, 0.0], pitch)
        @ matrix_from_axis_angle([1.0, 0.0, 0.0], roll)
    )


def rpy_from_matrix(matrix: npt.ArrayLike) -> FloatArray:
    """URDF roll-pitch-yaw (..., 3) of rotations (..., 3, 3); the inverse of ``matrix_from_rpy``."""
    m = np.asarray(matrix, dtype=np.float64)
    pitch = np.arcsin(np.clip(-m[..., 2, 0], -1.0, 1.0))
    # Gimbal lock: only roll - yaw (or roll + yaw) is defined; put it all in yaw.
    locked = np.abs(m[..., 2, 0]) >= 1.0 - 1e-12
    roll = np.where(locked, 0.0, np.arctan2(m[..., 2, 1], m[..., 2, 2]))
    yaw = np.where(locked, np.arctan2(-m[..., 0, 1], m[..., 1, 1]), np.arctan2(m[..., 1, 0], m[..., 0, 0]))
    return np.stack([roll, pitch, yaw], axis=-1)


def pose_matrix(xyz: npt.ArrayLike, quat_xyzw: npt.ArrayLike) -> FloatArray:
    """Homogeneous poses (..., 4, 4) from positions (..., 3) m and quaternions (..., 4) xyzw."""
    p = np.asarray(xyz, dtype=np.float64)
    rotation = matrix_from_quat(quat_xyzw)
    shape = np.broadcast_shapes(p.shape[:-1], rotation.shape[:-2])
    out = np.zeros(shape + (4, 4))
    out[..., :3, :3] = rotation
    out[..., :3, 3] = p
    out[..., 3, 3] = 1.0
    return out


def invert_pose(matrix: npt.ArrayLike) -> FloatArray:
    """Inverse of rigid poses (..., 4, 4), using R^T rather than a general matrix inverse."""
    m = np.asarray(matrix, dtype=np.float64)
    out = np.zeros_like(m)
    rotation_t = np.swapaxes(m[..., :3, :3], -1, -2)
    out[..., :3, :3] = rotation_t
    out[..., :3, 3] = -(rotation_t @ m[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def transform_points(a_from_b: npt.ArrayLike, points: npt.ArrayLike) -> npt.NDArray[np.floating]:
    """Points (..., N, 3) in frame b mapped into frame a by the poses ``a_from_b`` (..., 4, 4).

    Returns (..., N, 3) in the dtype of floating ``points`` (float32 clouds stay float32), else float64.
    """
    p = np.asarray(points)
    if not np.issubdtype(p.dtype, np.floating):
        p = p.astype(np.float64)
    m = np.asarray(a_from_b).astype(p.dtype, copy=False)
    rotation, translation = m[..., :3, :3], m[..., :3, 3]
    # Column by column: a (N, 3) @ (3, 3) matmul measured 5-40x slower on 240k points.
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    moved = np.empty(np.broadcast_shapes(m.shape[:-2] + (1,), p.shape[:-1]) + (3,), dtype=p.dtype)
    for row in range(3):
        moved[..., row] = (
            x * rotation[..., row, 0, None]
            + y * rotation[..., row, 1, None]
            + z * rotation[..., row, 2, None]
            + translation[..., row, None]
        )
    return moved


def pose6_from_matrix(matrix: npt.ArrayLike, reference_rotation: npt.ArrayLike) -> FloatArray:
    """6-D EE poses (..., 6): position (m) + rotation vector of ``R_ref^T R`` (rad), from poses (..., 4, 4).

    ``reference_rotation`` (3, 3) is the rig's ``ee_reference`` in the arm base frame.
    """
    m = np.asarray(matrix, dtype=np.float64)
    reference = np.asarray(reference_rotation, dtype=np.float64)
    relative = reference.T @ m[..., :3, :3]
    return np.concatenate([m[..., :3, 3], rotvec_from_matrix(relative)], axis=-1)


def matrix_from_pose6(pose6: npt.ArrayLike, reference_rotation: npt.ArrayLike) -> FloatArray:
    """Poses (..., 4, 4) from 6-D EE poses (..., 6); the exact inverse of ``pose6_from_matrix``."""
    p = np.asarray(pose6, dtype=np.float64)
    reference = np.asarray(reference_rotation, dtype=np.float64)
    shape = p.shape[:-1]
    out = np.zeros(shape + (4, 4))
    out[..., :3, :3] = reference @ matrix_from_rotvec(p[..., 3:])
    out[..., :3, 3] = p[..., :3]
    out[..., 3, 3] = 1.0
    return out


def quat_slerp(a_xyzw: npt.ArrayLike, b_xyzw: npt.ArrayLike, t: npt.ArrayLike) -> FloatArray:
    """Spherical interpolation (..., 4) from ``a`` (t=0) to ``b`` (t=1) along the shorter arc."""
    a = quat_normalize(a_xyzw)
    b = quat_normalize(b_xyzw)
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0.0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-9
    safe = np.where(near, 1.0, sin_theta)
    wa = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(near, t, np.sin(t * theta) / safe)
    return quat_normalize(wa * a + wb * b)


def rotation_angle_between(a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray:
    """Geodesic angle (...) rad between rotation matrices (..., 3, 3)."""
    relative = np.swapaxes(np.asarray(a, dtype=np.float64), -1, -2) @ np.asarray(b, dtype=np.float64)
    return np.linalg.norm(rotvec_from_matrix(relative), axis=-1)


def tilt_from_vertical(pose: npt.ArrayLike) -> float:
    """Angle (rad) between the z axis of a (4, 4) or (3, 3) pose and the world's +z."""
    return float(np.arccos(np.clip(np.asarray(pose)[2, 2], -1.0, 1.0)))
