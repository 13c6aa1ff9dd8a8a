"""The TransDex robot: URDF parsing, the generated 16-DoF hand, and the combined arm + hand model."""

from transdex.robot.assembly import RobotModel, resolve_urdf_path
from transdex.robot.hand import HAND_JOINT_NAMES, hand_urdf

__all__ = ["HAND_JOINT_NAMES", "RobotModel", "hand_urdf", "resolve_urdf_path"]
