"""Roll-pitch-yaw: the batched inverse of ``matrix_from_rpy``, gimbal lock included."""

import numpy as np

from transdex.geometry.transforms import matrix_from_rpy, rpy_from_matrix


def test_rpy_round_trips_one_matrix_and_a_batch():
    rng = np.random.default_rng(0)
    rpy = np.stack(
        [rng.uniform(-np.pi, np.pi, 50), rng.uniform(-1.5, 1.5, 50), rng.uniform(-np.pi, np.pi, 50)], axis=1
    )
    matrices = np.stack([matrix_from_rpy(r) for r in rpy])
    batched = rpy_from_matrix(matrices.reshape(5, 10, 3, 3))
    assert batched.shape == (5, 10, 3)
    np.testing.assert_allclose(batched.reshape(50, 3), rpy, atol=1e-9)
    for matrix, row in zip(matrices, batched.reshape(50, 3)):
        np.testing.assert_array_equal(rpy_from_matrix(matrix), row)


def test_gimbal_lock_puts_the_rotation_in_yaw():
    matrix = matrix_from_rpy([0.3, np.pi / 2, 0.5])  # only yaw - roll is defined
    rpy = rpy_from_matrix(np.stack([matrix, np.eye(3)]))
    assert rpy[0, 0] == 0.0
    np.testing.assert_allclose(matrix_from_rpy(rpy[0]), matrix, atol=1e-9)
    np.testing.assert_array_equal(rpy[1], np.zeros(3))
