"""The simulated rig: PyBullet (DIRECT) with the rig's arm + hand, a table and its two cameras.

The same scene serves recording (scripted experts), the pre-training corpus and closed-loop
evaluation. The world frame is the arm base frame; the table top is at ``rig.table_top_z_m``.
Control is the real rig's: an EE pose target (through inverse kinematics) for the arm and joint
targets for the hand, both tracked by joint position controllers.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pybullet

from formats.rig import CameraSpec, Rig
from transdex.geometry.transforms import matrix_from_quat, quat_from_matrix
from transdex.robot.assembly import RobotModel
from transdex.sim.camera import CameraRender, render_camera
from transdex.sim.tactile_model import Contact, contacts_from_pybullet


@dataclass(frozen=True)
class SceneConfig:
    """Physics and control settings of the simulated rig."""

    time_step_s: float = 1.0 / 240.0  # pybullet's default, stable for the hand's capsules
    solver_iterations: int = 60  # more than the default 50: grasps hold without slipping
    gravity_m_s2: float = 9.81
    table_half_extents_m: tuple[float, float, float] = (0.45, 0.6, 0.02)
    table_centre_xy_m: tuple[float, float] = (0.65, 0.0)
    table_friction: float = 0.6
    arm_force_n: float = 300.0  # per joint, the iiwa's effort limit in its URDF
    arm_position_gain: float = 0.3
    hand_force_n: float = 4.0  # per joint: strong enough to hold a 0.5 kg glass with 4-5 fingers
    hand_position_gain: float = 0.2
    finger_friction: float = 1.2  # silicone fingertip skin on glass
    # pybullet's friction anchors on the hand links: static contacts stop creeping under a steady load
    # (a glass held upside down); a sliding push (rotate) is tuned without them.
    friction_anchor: bool = False
    ik_iterations: int = 100
    ik_residual_m: float = 1e-5


class RigScene:
    """One pybullet world holding the rig. Close it with ``close()`` (or use it as a context manager)."""

    def __init__(self, rig: Rig, config: SceneConfig = SceneConfig()):
        self.rig = rig
        self.config = config
        self.model = RobotModel.from_rig(rig)
        self.client = pybullet.connect(pybullet.DIRECT)
        p = self.client
        pybullet.resetSimulation(physicsClientId=p)
        pybullet.setGravity(0, 0, -config.gravity_m_s2, physicsClientId=p)
        pybullet.setPhysicsEngineParameter(
            fixedTimeStep=config.time_step_s, numSolverIterations=config.solver_iterations, physicsClientId=p
        )
        self.table = self._add_table()
        with tempfile.TemporaryDirectory(prefix="transdex-rig-") as folder:
            urdf = self.model.write_combined_urdf(folder)
            self.robot = pybullet.loadURDF(
                str(urdf), useFixedBase=True, flags=pybullet.URDF_USE_INERTIA_FROM_FILE, physicsClientId=p
            )
        joints = {}
        links = {}
        for index in range(pybullet.getNumJoints(self.robot, physicsClientId=p)):
            info = pybullet.getJointInfo(self.robot, index, physicsClientId=p)
            joints[info[1].decode()] = index
            links[info[12].decode()] = index
        self.joint_indices = np.array([joints[name] for name in rig.joint_names], dtype=np.int64)
        self.link_indices = links  # link name -> pybullet link index (the base link is -1)
        self.ee_index = links[rig.ee_link]
        self.arm_joint_indices = self.joint_indices[:7]
        self.hand_joint_indices = self.joint_indices[rig.hand_action_indices]
        # IK works over every movable joint: pybullet returns one value per movable joint in index order.
        self._movable = [
            i
            for i in range(pybullet.getNumJoints(self.robot, physicsClientId=p))
            if pybullet.getJointInfo(self.robot, i, physicsClientId=p)[2] != pybullet.JOINT_FIXED
        ]
        self._ik_slot = {joint: slot for slot, joint in enumerate(self._movable)}
        hand_links = {
            links[name] for name in self.model.link_names if name in links and self._is_hand_link(name)
        }
        for link in hand_links:
            pybullet.changeDynamics(
                self.robot,
                link,
                lateralFriction=config.finger_friction,
                frictionAnchor=int(config.friction_anchor),
                physicsClientId=p,
            )
        self.hand_links = frozenset(hand_links)
        self.objects: list[int] = []

    def _is_hand_link(self, name: str) -> bool:
        return name == self.rig.hand.root_link or any(
            name.startswith(f) for f in ("thumb", "index", "middle", "ring", "pinky")
        )

    def _add_table(self) -> int:
        c, p = self.config, self.client
        half = c.table_half_extents_m
        collision = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half, physicsClientId=p)
        visual = pybullet.createVisualShape(
            pybullet.GEOM_BOX, halfExtents=half, rgbaColor=[0.55, 0.42, 0.3, 1.0], physicsClientId=p
        )
        top = self.rig.table_top_z_m
        body = pybullet.createMultiBody(
            0.0,
            collision,
            visual,
            basePosition=[c.table_centre_xy_m[0], c.table_centre_xy_m[1], top - half[2]],
            physicsClientId=p,
        )
        pybullet.changeDynamics(body, -1, lateralFriction=c.table_friction, physicsClientId=p)
        return body

    # -- state ---------------------------------------------------------------------------------

    def reset_joints(self, q: npt.ArrayLike) -> None:
        """Teleport the robot to q (23,) rad and hold it there."""
        q = np.asarray(q, dtype=np.float64)
        for index, value in zip(self.joint_indices, q):
            pybullet.resetJointState(self.robot, int(index), float(value), physicsClientId=self.client)
        self.command_joints(q[:7], q[self.rig.hand_action_indices])

    def teleport(
        self, base_from_ee: npt.NDArray[np.float64], q: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float64]:
        """Teleport the arm towards the EE pose ``base_from_ee`` (4, 4), iterating IK from the current
        joints until it settles (30 rounds; 10 left the shake expert's palm up to 33 mm short), the hand
        at ``q``'s (23,) values, which it updates; return the EE pose it reached.

        A pose out of the arm's reach (the iiwa's elbow at its limit) settles short of it: experts plan
        from the pose returned, so that a recording's first action is its state.
        """
        for _ in range(30):
            q[:7] = self.arm_ik(base_from_ee)
            self.reset_joints(q)
        return self.ee_pose()

    def joint_positions(self) -> npt.NDArray[np.float64]:
        """Measured q (23,) rad in rig order."""
        states = pybullet.getJointStates(self.robot, self.joint_indices.tolist(), physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def link_pose(self, name: str) -> npt.NDArray[np.float64]:
        """(4, 4) world pose of a robot link frame."""
        state = pybullet.getLinkState(
            self.robot, self.link_indices[name], computeForwardKinematics=True, physicsClientId=self.client
        )
        pose = np.eye(4)
        pose[:3, :3] = matrix_from_quat(state[5])
        pose[:3, 3] = state[4]
        return pose

    def ee_pose(self) -> npt.NDArray[np.float64]:
        """(4, 4) world pose of the EE link (the palm)."""
        return self.link_pose(self.rig.ee_link)

    def body_pose(self, body: int) -> npt.NDArray[np.float64]:
        """(4, 4) world pose of a body's base (centre-of-mass frame)."""
        position, orientation = pybullet.getBasePositionAndOrientation(body, physicsClientId=self.client)
        pose = np.eye(4)
        pose[:3, :3] = matrix_from_quat(orientation)
        pose[:3, 3] = position
        return pose

    # -- control -------------------------------------------------------------------------------

    def arm_ik(
        self, base_from_ee: npt.NDArray[np.float64], rest: npt.ArrayLike | None = None
    ) -> npt.NDArray[np.float64]:
        """Arm joint positions (7,) that put the EE link at ``base_from_ee`` (4, 4)."""
        p = self.client
        lower = self.rig.joint_lower[:7]
        upper = self.rig.joint_upper[:7]
        current = self.joint_positions()
        rest = current[:7] if rest is None else np.asarray(rest, dtype=np.float64)
        n = len(self._movable)
        full_lower, full_upper, full_range, full_rest = (
            np.full(n, -10.0),
            np.full(n, 10.0),
            np.full(n, 20.0),
            np.zeros(n),
        )
        for k, joint in enumerate(self.arm_joint_indices):
            slot = self._ik_slot[int(joint)]
            full_lower[slot], full_upper[slot] = lower[k], upper[k]
            full_range[slot], full_rest[slot] = upper[k] - lower[k], rest[k]
        solution = pybullet.calculateInverseKinematics(
            self.robot,
            self.ee_index,
            base_from_ee[:3, 3].tolist(),
            quat_from_matrix(base_from_ee[:3, :3]).tolist(),
            lowerLimits=full_lower.tolist(),
            upperLimits=full_upper.tolist(),
            jointRanges=full_range.tolist(),
            restPoses=full_rest.tolist(),
            maxNumIterations=self.config.ik_iterations,
            residualThreshold=self.config.ik_residual_m,
            physicsClientId=p,
        )
        return np.clip(
            np.array([solution[self._ik_slot[int(j)]] for j in self.arm_joint_indices]), lower, upper
        )

    def command_joints(self, arm_q: npt.ArrayLike, hand_q: npt.ArrayLike) -> None:
        """Position targets for the 7 arm joints and the 16 hand action joints (rad)."""
        c, p = self.config, self.client
        arm_q = np.clip(
            np.asarray(arm_q, dtype=np.float64), self.rig.joint_lower[:7], self.rig.joint_upper[:7]
        )
        hand_idx = self.rig.hand_action_indices
        hand_q = np.clip(
            np.asarray(hand_q, dtype=np.float64),
            self.rig.joint_lower[hand_idx],
            self.rig.joint_upper[hand_idx],
        )
        pybullet.setJointMotorControlArray(
            self.robot,
            self.arm_joint_indices.tolist(),
            pybullet.POSITION_CONTROL,
            targetPositions=arm_q.tolist(),
            forces=[c.arm_force_n] * 7,
            positionGains=[c.arm_position_gain] * 7,
            physicsClientId=p,
        )
        pybullet.setJointMotorControlArray(
            self.robot,
            self.hand_joint_indices.tolist(),
            pybullet.POSITION_CONTROL,
            targetPositions=hand_q.tolist(),
            forces=[c.hand_force_n] * len(hand_q),
            positionGains=[c.hand_position_gain] * len(hand_q),
            physicsClientId=p,
        )

    def step(self, count: int = 1) -> None:
        for _ in range(count):
            pybullet.stepSimulation(physicsClientId=self.client)

    # -- sensing -------------------------------------------------------------------------------

    def contacts(self) -> list[Contact]:
        """Contacts between the robot's hand links and any other body, forces on the robot (N)."""
        points = pybullet.getContactPoints(bodyA=self.robot, physicsClientId=self.client)
        return [c for c in contacts_from_pybullet(points, self.robot) if c.link_index in self.hand_links]

    def object_contacts(self, body: int) -> set[int]:
        """pybullet link indices of the robot touching ``body``."""
        return {
            point[3]
            for point in pybullet.getContactPoints(bodyA=self.robot, bodyB=body, physicsClientId=self.client)
        }

    def camera_pose(self, camera: CameraSpec) -> npt.NDArray[np.float64]:
        """(4, 4) world pose of a camera's optical frame (its true mounting, no calibration error)."""
        parent = np.eye(4) if camera.parent == "base" else self.link_pose(camera.parent)
        return parent @ camera.parent_from_camera.matrix()

    def render(self, camera: CameraSpec, hidden: tuple[int, ...] = ()) -> CameraRender:
        """Depth (m), colour and segmentation of one camera of the rig."""
        return render_camera(self.client, camera.intrinsics, self.camera_pose(camera), hidden_bodies=hidden)

    def close(self) -> None:
        pybullet.disconnect(physicsClientId=self.client)

    def __enter__(self) -> RigScene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def home_configuration(rig: Rig) -> npt.NDArray[np.float64]:
    """A comfortable start pose (23,): elbow up, hand open, palm in front of the robot."""
    q = np.zeros(len(rig.joint_names))
    q[:7] = [0.0, 0.55, 0.0, -1.45, 0.0, 1.1, 0.0]
    return np.clip(q, rig.joint_lower, rig.joint_upper)
