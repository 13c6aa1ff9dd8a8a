"""Vectorised forward kinematics of a kinematic tree: joint angles (F, J) -> link poses (F, L, 4, 4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from transdex.geometry.transforms import matrix_from_axis_angle

FIXED, REVOLUTE, PRISMATIC = 0, 1, 2


@dataclass(frozen=True)
class KinematicTree:
    """Links in topological order (root first), each attached to an earlier link by one joint.

    For link i > 0: ``parent[i]`` (an earlier index), ``parent_from_joint[i]`` (4, 4), ``axis[i]`` (3,)
    unit vector in the joint frame, ``kind[i]`` (FIXED, REVOLUTE or PRISMATIC) and ``q_index[i]``, the
    column of q that drives it (-1 for fixed joints). Entries at index 0 (the root) are unused.
    """

    link_names: tuple[str, ...]
    parent: npt.NDArray[np.int64]
    parent_from_joint: npt.NDArray[np.float64]
    axis: npt.NDArray[np.float64]
    kind: npt.NDArray[np.int64]
    q_index: npt.NDArray[np.int64]
    dof: int

    def link_index(self, name: str) -> int:
        """Index of link ``name`` in ``link_names`` (KeyError if absent)."""
        try:
            return self.link_names.index(name)
        except ValueError:
            raise KeyError(name) from None

    def link_poses(self, q: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Root-frame poses (F, L, 4, 4) float64 of every link for joint positions q (F, dof) rad or m."""
        q = np.asarray(q, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != self.dof:
            raise ValueError(f"q has shape {q.shape}, expected (F, {self.dof})")
        frames = q.shape[0]
        poses = np.empty((frames, len(self.link_names), 4, 4))
        poses[:, 0] = np.eye(4)
        # One pass over the links (tree order), each vectorised over all F frames.
        for i in range(1, len(self.link_names)):
            joint_pose = poses[:, self.parent[i]] @ self.parent_from_joint[i]  # (F, 4, 4)
            if self.kind[i] == REVOLUTE:
                motion = np.zeros((frames, 4, 4))
                motion[:, :3, :3] = matrix_from_axis_angle(self.axis[i], q[:, self.q_index[i]])
                motion[:, 3, 3] = 1.0
                joint_pose = joint_pose @ motion
            elif self.kind[i] == PRISMATIC:
                joint_pose = joint_pose.copy()
                joint_pose[:, :3, 3] += (joint_pose[:, :3, :3] @ self.axis[i]) * q[:, self.q_index[i], None]
            poses[:, i] = joint_pose
        return poses
