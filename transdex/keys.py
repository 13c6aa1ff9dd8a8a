"""Every dataset key, stream name, MCAP topic and Rerun entity name, defined once.

The paper's names where it has them; the zarr key of the global cloud stays ``point_cloud`` so that
DP3 / diffusion_policy loaders read our datasets unchanged.
"""

# Observation and action keys (zarr `data/<key>`, MCAP topic suffix, Rerun entity, config field).
GLOBAL_CLOUD = "global_cloud"
GLOBAL_CLOUD_ZARR = "point_cloud"  # DP3's name for the same array
HAND_OBJECT_CLOUD = "hand_object_cloud"
HAND_OBJECT_CLOUD_VISION = "hand_object_cloud_vision"  # P_ho^v: the same crop without the tactile points
TACTILE_POINTS = "tactile_points"
TACTILE_POINTS_MASK = "tactile_points_mask"
TACTILE_POINT_FORCES = "tactile_point_forces"
TACTILE_FORCES = "tactile_forces"
TAXEL_POSITIONS = "taxel_positions"
FORCE_IMAGE = "force_image"
STATE = "state"
JOINT_POSITIONS = "joint_positions"
ACTION = "action"
ARM_ACTION = "arm_action"
HAND_ACTION = "hand_action"
GLOVE = "glove"
GLOVE_VALID = "glove_valid"
MOCAP = "mocap"
MOCAP_VALID = "mocap_valid"
TIMESTAMP = "timestamp"
# Simulation only: the task object's pose at the episode's start (transdex/sim/privileged.py), derived from
# the episode's session source; the input of the privileged-state policy, never a dataset array.
OBJECT_POSE = "object_pose"
OBJECT_SHAPE = "object_shape"  # likewise: its rim height, mouth and widest radii, neck height
# Training batches only: F_[cls] of the frozen pre-trained encoder, computed once per frame of a dataset.
HAND_OBJECT_CLS = "hand_object_cls"

# Stream names inside a raw session (manifest `streams.<name>`).
STREAM_ROBOT = "robot"
STREAM_GLOVE = "glove"
STREAM_MOCAP = "mocap"
STREAM_TACTILE = "tactile"
CAMERA_STREAM_PREFIX = "camera/"  # followed by the camera name from the rig, e.g. camera/wrist

# Tasks of the paper.
TASKS = ("pour", "shake", "rotate")
UNKNOWN_TASK = "unknown"  # the task of an episode whose source does not name it (the authors' files)
