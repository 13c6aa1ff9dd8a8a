"""RealSense recordings as rosbag2 folders, the way ``ros2 bag record`` stores the RealSense ROS 2 wrapper.

The wrapper (realsense2_camera, launched with ``align_depth.enable:=true``) publishes under the camera's
namespace ``<camera_namespace>/<camera_name>`` (``/camera/camera`` by default):

- ``<ns>/aligned_depth_to_color/image_raw``: sensor_msgs/msg/Image, 16UC1 depth units (1 mm on a D400),
  registered to the color camera, so depth and color share the color intrinsics;
- ``<ns>/aligned_depth_to_color/camera_info`` and ``<ns>/color/camera_info``: sensor_msgs/msg/CameraInfo;
- ``<ns>/color/image_raw``: rgb8;
- ``/tf_static``: tf2_msgs/msg/TFMessage, the camera's own frames (link -> color optical frame). The rig
  profile holds where the camera is on the robot, so readers need nothing from it; the writer records it
  as the wrapper does.

The folder holds ``metadata.yaml`` and the storage files, sqlite3 (``.db3``, ROS 2 Humble's default) or
MCAP (Jazzy's), messages in CDR. They are read by the same ``RealSenseBag`` as ROS1 bags
(formats/realsense_bag.py): the same topic, camera_info, encoding, size and stamp checks and errors. Image
times are ``header.stamp``; the wrapper publishes no depth-units topic, so the depth scale is 1 mm.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt
from rosbags.typesys.store import Typestore

from formats.camera import CameraIntrinsics
from formats.realsense_bag import (
    IMAGE_TYPE,
    INFO_TYPE,
    NS_PER_S,
    BagCodec,
    BagLayout,
    RealSenseBag,
    RealSenseBagWriter,
    _ImageHeader,
    _Stream,
)
from formats.rosbags_io import (
    ROSBAG2_ERRORS,
    ROSBAG2_EXPECTED,
    cdr_aligned,
    cdr_header,
    create_rosbag2,
    open_rosbag2,
    require_stored,
    ros2_typestore,
    write_cdr,
)

DEFAULT_NAMESPACE = "/camera/camera"  # the wrapper's camera_namespace/camera_name defaults
TF_STATIC_TOPIC = "/tf_static"
TF_TYPE = "tf2_msgs/msg/TFMessage"
# The optical frame's rotation from the camera's body frame (x forward, z up) to OpenCV's
# (x right, y down, z forward), as the wrapper's /tf_static gives it.
OPTICAL_FROM_BODY_XYZW = (-0.5, 0.5, -0.5, 0.5)


def ros2_layout(namespace: str = DEFAULT_NAMESPACE) -> BagLayout:
    """The topics of the wrapper's camera at ``namespace`` (``/camera/camera``); no depth-units topic."""
    name = namespace.rstrip("/").rsplit("/", 1)[-1]
    frame = f"{name}_color_optical_frame"  # aligned depth is stamped in the color optical frame
    depth = _Stream(
        f"{namespace}/aligned_depth_to_color/image_raw",
        f"{namespace}/aligned_depth_to_color/camera_info",
        "16UC1",
        "<u2",
        1,
        "depth",
        frame,
    )
    color = _Stream(
        f"{namespace}/color/image_raw", f"{namespace}/color/camera_info", "rgb8", "u1", 3, "color", frame
    )
    return BagLayout(depth, color, None)


def _cdr_image_header(raw: bytes | memoryview) -> _ImageHeader:
    """Parse a CDR sensor_msgs/msg/Image's fields before its pixels, without copying them."""
    stamp_ns, offset = cdr_header(raw)
    offset = cdr_aligned(offset)
    height, width, encoding_length = struct.unpack_from("<III", raw, offset)
    offset += 12
    encoding = bytes(raw[offset : offset + max(encoding_length - 1, 0)]).decode("ascii", errors="replace")
    offset += encoding_length
    is_bigendian = raw[offset]
    step, data_length = struct.unpack_from("<II", raw, cdr_aligned(offset + 1))
    return _ImageHeader(
        stamp_ns,
        height,
        width,
        encoding,
        is_bigendian,
        step,
        data_length,
        cdr_aligned(offset + 1) + 8,
    )


def _deserialize_cdr(typestore: Typestore, raw: bytes, msgtype: str) -> object:
    return typestore.deserialize_cdr(raw, msgtype)


CDR_CODEC = BagCodec(ROSBAG2_EXPECTED, ROSBAG2_ERRORS, _deserialize_cdr, _cdr_image_header, "k")


def open_realsense_rosbag2(path: str | Path, namespace: str = DEFAULT_NAMESPACE) -> RealSenseBag:
    """Open the camera at ``namespace`` in the rosbag2 folder ``path``, with every check of a ROS1 bag."""
    path = Path(path)
    reader = open_rosbag2(path)
    layout = ros2_layout(namespace)
    try:
        # The camera's topics that the bag has (a missing one is RealSenseBag's one-line error).
        topics = {topic for s in (layout.depth, layout.color) for topic in (s.topic, s.info_topic)}
        require_stored(path, reader, [c for c in reader.connections if c.topic in topics])
        return RealSenseBag(path, reader, ros2_typestore(), layout, CDR_CODEC)
    except BaseException:
        reader.close()
        raise


class RealSenseRosbag2Writer(RealSenseBagWriter):
    """Writes depth and color frames as the ROS 2 wrapper records them: one rosbag2 folder, written under a
    temporary name and renamed at close. camera_info goes with every frame, as the wrapper publishes it."""

    layout = ros2_layout()
    info_arrays = ("d", "k", "r", "p")
    header_seq = False

    @classmethod
    def create(  # type: ignore[override]
        cls,
        path: str | Path,
        intrinsics: CameraIntrinsics,
        storage: Literal["sqlite3", "mcap"] = "mcap",
    ) -> RealSenseRosbag2Writer:
        """Start the bag folder ``path``; ``storage`` is sqlite3 (Humble's default) or mcap (Jazzy's)."""
        path = Path(path)
        stack, bag = create_rosbag2(path, storage)
        writer = cls(path, intrinsics, stack, bag, ros2_typestore())
        topics = [(TF_STATIC_TOPIC, TF_TYPE)] + [
            (topic, msgtype)
            for stream in (cls.layout.depth, cls.layout.color)
            for topic, msgtype in ((stream.info_topic, INFO_TYPE), (stream.topic, IMAGE_TYPE))
        ]
        for topic, msgtype in topics:
            writer._connections[topic] = bag.add_connection(topic, msgtype, typestore=writer._typestore)
        writer._write(TF_STATIC_TOPIC, 0, writer._tf_static())
        return writer

    def add_frame(self, t_s: float, depth_mm: npt.NDArray[np.uint16], color: npt.NDArray[np.uint8]) -> None:
        """Append one frame as ``RealSenseBagWriter.add_frame``, with both streams' camera_info at its stamp."""
        super().add_frame(t_s, depth_mm, color)
        stamp_ns = round(t_s * NS_PER_S)
        for stream in (self.layout.depth, self.layout.color):
            self._write(stream.info_topic, stamp_ns, self._camera_info(stream, stamp_ns))

    def _write(self, topic: str, stamp_ns: int, message: object) -> None:
        write_cdr(self._bag, self._connections[topic], self._typestore, stamp_ns, message)

    def _tf_static(self) -> object:
        types = self._typestore.types
        name = self.layout.color.frame_id.removesuffix("_color_optical_frame")

        def transform(parent: str, child: str, quat_xyzw: tuple[float, ...]) -> object:
            x, y, z, w = quat_xyzw
            return types["geometry_msgs/msg/TransformStamped"](
                header=self._header(0, 0, parent),
                child_frame_id=child,
                transform=types["geometry_msgs/msg/Transform"](
                    translation=types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                    rotation=types["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
                ),
            )

        return types[TF_TYPE](
            transforms=[
                transform(f"{name}_link", f"{name}_color_frame", (0.0, 0.0, 0.0, 1.0)),
                transform(f"{name}_color_frame", f"{name}_color_optical_frame", OPTICAL_FROM_BODY_XYZW),
            ]
        )
