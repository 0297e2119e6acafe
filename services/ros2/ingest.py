"""ROS 2 CDR in, our messages out: the TF tree, camera intrinsics and depth images kept between
messages, and every cloud and image placed in ``odom`` with the transform at its own stamp.

No Zenoh here: the service hands payloads in and publishes what comes out. Every method raises
:class:`common.errors.TerrainError` subclasses (DecodeError, InvalidInput, TransformError) for a
message it cannot use, and nothing else on purpose.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from common.errors import DecodeError, InvalidInput, TransformError
from common.messages import Image, Odometry, PointCloud
from common.ros2.convert import (
    DEPTH_ENCODINGS,
    CameraIntrinsics,
    CloudData,
    ImageData,
    decode_camera_info,
    decode_image,
    decode_odometry,
    decode_pointcloud2,
    decode_tf_message,
    image_message,
)
from common.ros2.tf import TfBuffer, TransformStamped, matrix_quaternion
from services.ros2.settings import Ros2Params

F64 = NDArray[np.float64]
#: Our names of the robot's odometry and base frames (docs/conventions.md).
ODOM: str = "odom"
BASE: str = "base"


def convert_or_wait(convert: Callable[[bool], None], expired: bool) -> bool:
    """Run ``convert(True)`` (TF must bracket the stamp); once ``expired``, fall back to ``convert(False)``
    (TF's end samples within the tolerance). The bridge and ``tta replay`` place waiting messages so.

    :returns: whether the tolerance was needed. :raises TransformError: not placeable (yet).
    """
    try:
        convert(True)
        return False
    except TransformError:
        if not expired:
            raise
    convert(False)
    return True


class Ingest:
    """The state the bridge keeps between ROS messages, and their conversion to ours."""

    def __init__(self, p: Ros2Params) -> None:
        self.p = p
        self.tf = TfBuffer(p.tf_history_s, p.tf_tolerance_s)
        self.infos: dict[str, CameraIntrinsics] = {}
        self.depths: dict[str, ImageData] = {}

    # --- frames ---------------------------------------------------------------------------------
    def our_frame(self, ros_frame: str) -> str:
        """The robot's odometry and base frames under our names; any other frame keeps its ROS name."""
        return {self.p.odom_frame: ODOM, self.p.base_frame: BASE}.get(ros_frame, ros_frame)

    def pose(self, frame: str, stamp_ns: int, strict: bool = False) -> F64:
        """``T_odom_<frame>`` (4, 4) at ``stamp_ns`` from the TF tree (identity for the odometry frame).

        :param strict: every dynamic edge must have samples on both sides of the stamp (no use of
            ``tf_tolerance_s``): what a message waiting for its transform asks first.
        :raises TransformError: the frame is not (yet) connected to the odometry frame at that stamp.
        """
        if frame == self.p.odom_frame:
            return np.eye(4)
        return self.tf.lookup(self.p.odom_frame, frame, stamp_ns, strict)

    # --- TF and odometry ------------------------------------------------------------------------
    def tf_message(self, raw: bytes, static: bool) -> int:
        """A /tf or /tf_static TFMessage into the tree; returns the number of transforms."""
        transforms = decode_tf_message(raw, self.p.distro)
        self._add(transforms, static)
        return len(transforms)

    def _add(self, transforms: list[TransformStamped], static: bool) -> None:
        try:
            self.tf.add(transforms, static)
        except ValueError as e:  # the decoders check the same; a second line of defence, counted as a frame error
            raise InvalidInput("TFMessage", str(e), "frame") from None

    def odometry(self, raw: bytes) -> Odometry:
        """nav_msgs/Odometry -> our Odometry (``T_odom_base``), its pose also a TF edge with ``odom_to_tf``.

        A ``child_frame_id`` other than the base frame is composed with TF's ``child -> base`` at the
        stamp (the twist, which is in the child frame, is then dropped).

        :raises InvalidInput: kind ``frame`` when ``header.frame_id`` is not the odometry frame.
        """
        d = decode_odometry(raw, self.p.distro)
        o, child = d.odometry, d.child_frame_id
        if o.frame_id != self.p.odom_frame or not child or child == o.frame_id:
            raise InvalidInput("Odometry.header.frame_id", f"frame {o.frame_id!r} -> child {child!r}; expected "
                               f"{self.p.odom_frame!r} -> another frame (settings odom_frame)", "frame")
        if self.p.odom_to_tf:
            T = o.T_odom_base
            q = matrix_quaternion(T[:3, :3])
            self._add([TransformStamped(o.frame_id, child, o.stamp_ns, T[:3, 3].copy(), q)], static=False)
        if child == self.p.base_frame:
            return dataclasses.replace(o, frame_id=ODOM)
        T_odom_base = o.T_odom_base @ self.tf.lookup(child, self.p.base_frame, o.stamp_ns)
        return Odometry(o.stamp_ns, ODOM, T_odom_base, o.cov, None)

    # --- clouds ---------------------------------------------------------------------------------
    def cloud(self, raw: bytes) -> CloudData:
        """Decode a PointCloud2 (rows with a non-finite x, y or z dropped).

        :raises InvalidInput: kind ``too_large`` beyond ``max_points``, ``empty`` without a finite point.
        """
        c = decode_pointcloud2(raw, self.p.distro)
        n = c.shape[0] * c.shape[1]
        if n > self.p.max_points:
            raise InvalidInput("PointCloud2", f"{n} points, limit {self.p.max_points}", "too_large")
        if len(c.points) == 0:
            raise InvalidInput("PointCloud2", f"no finite point among {n}", "empty")
        return c

    def point_cloud(self, c: CloudData, sensor: str, strict: bool = False) -> PointCloud:
        """Our PointCloud: the points in their own frame with that frame's pose in odom at the stamp."""
        return PointCloud(c.stamp_ns, self.our_frame(c.frame_id), sensor, "lidar", c.points,
                          self.pose(c.frame_id, c.stamp_ns, strict), c.intensity)

    # --- cameras --------------------------------------------------------------------------------
    def camera_info(self, raw: bytes, camera: str) -> None:
        self.infos[camera] = decode_camera_info(raw, self.p.distro)

    def depth(self, raw: bytes, camera: str) -> None:
        """A depth image (32FC1 [m] or 16UC1 [mm]) kept for the next colour image of the camera."""
        d = decode_image(raw, self.p.distro)
        if d.depth is None:
            raise DecodeError("Image.encoding", f"a depth encoding {DEPTH_ENCODINGS}", d.encoding, "encoding")
        self.depths[camera] = d

    def color(self, raw: bytes, camera: str) -> ImageData:
        """Decode a colour image (rgb8, bgr8, mono8); its camera's CameraInfo must have arrived.

        :raises InvalidInput: kind ``no_camera_info`` before the first CameraInfo of the camera.
        """
        d = decode_image(raw, self.p.distro)
        if d.rgb is None:
            raise DecodeError("Image.encoding", "a colour encoding (rgb8, bgr8, mono8) on the image topic; depth "
                              "goes on the camera's depth topic", d.encoding, "encoding")
        if camera not in self.infos:
            raise InvalidInput("CameraInfo", f"none received yet for camera {camera!r}", "no_camera_info")
        return d

    def image(self, color: ImageData, camera: str, strict: bool = False) -> tuple[Image, bool]:
        """Our Image of a colour image at its stamp, with the camera's latest depth image when that one
        has the same frame and size and a stamp within ``depth_sync_s``; returns (image, depth paired)."""
        info = self.infos[camera]
        T = self.pose(color.frame_id, color.stamp_ns, strict)
        d = self.depths.get(camera)
        assert color.rgb is not None
        paired = (d is not None and d.depth is not None and d.frame_id == color.frame_id
                  and d.depth.shape == color.rgb.shape[:2]
                  and abs(d.stamp_ns - color.stamp_ns) <= self.p.depth_sync_s * 1e9)
        img = image_message(color, info, T, camera, d if paired else None)
        return dataclasses.replace(img, frame_id=self.our_frame(img.frame_id)), paired
