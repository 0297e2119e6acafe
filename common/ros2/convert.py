"""CDR of ROS 2 sensor messages -> this project's data (PointCloud2, Image, CameraInfo, Odometry, TFMessage).

Every decoder takes one CDR payload (encapsulation header included) and raises
:class:`common.errors.DecodeError`, and only DecodeError, for any bad input; its ``kind`` names the
problem (``cdr``, ``field``, ``dtype``, ``shape``, ``encoding``, ``pose``, ...). Frame ids lose a
leading '/' (as tf2 does). Stamps are integer nanoseconds; lengths are metres.

The decoders do not know the TF tree: a cloud or image is returned in its own ``frame_id``, and
:func:`point_cloud` / :func:`image_message` build our wire messages once the caller has looked up
``T_odom_<frame>`` (:mod:`common.ros2.tf`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final, Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

from common.errors import DecodeError
from common.messages import Image, Odometry, PointCloud
from common.ros2.pointcloud2 import FLOAT_DATATYPES, pointcloud2_fields
from common.ros2.tf import TransformStamped, transform_matrix
from common.ros2.typestore import (
    CAMERA_INFO,
    DEFAULT_DISTRO,
    IMAGE,
    ODOMETRY,
    POINTCLOUD2,
    TF_MESSAGE,
    Distro,
    checked,
    deserialize,
    frame_of,
    quaternion_of,
    stamp_of,
    xyz_of,
)

#: Image encodings read as colour (-> RGB) and as depth (-> float32 metres).
COLOR_ENCODINGS: Final = ("rgb8", "bgr8", "mono8")
DEPTH_ENCODINGS: Final = ("32FC1", "16UC1")


# --- PointCloud2 ------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CloudData:
    """The points of one PointCloud2 in its ``frame_id``: ``points`` (N, 3) float32 [m], optional
    ``intensity`` (N,) float32, ``shape`` the message's (height, width)."""

    stamp_ns: int
    frame_id: str
    points: NDArray[np.float32]
    intensity: NDArray[np.float32] | None
    shape: tuple[int, int]


@checked(POINTCLOUD2)
def decode_pointcloud2(raw: bytes, distro: Distro = DEFAULT_DISTRO, drop_nonfinite: bool = True) -> CloudData:
    """CDR sensor_msgs/PointCloud2 -> :class:`CloudData`.

    Any layout: fields at any offset, any ``point_step`` and row padding, organised clouds read row by
    row, ``is_bigendian`` honoured; ``x``, ``y``, ``z`` must be FLOAT32 or FLOAT64, ``intensity`` (any
    numeric datatype) is read when present. With ``drop_nonfinite`` the rows whose x, y or z is NaN or
    infinite (PointCloud2's "no return") are dropped, as every reader of this project does; otherwise
    they are kept (our PointCloud allows them; the mapper drops or rejects them by its settings).
    """
    m = deserialize(raw, POINTCLOUD2, distro)
    by_name = {f.name: f for f in m.fields}
    for axis in "xyz":
        f = by_name.get(axis)
        if f is None:
            raise DecodeError("PointCloud2.fields", "fields x, y and z", sorted(by_name), "field")
        if f.datatype not in FLOAT_DATATYPES:
            raise DecodeError(f"PointCloud2.fields.{axis}.datatype", "FLOAT32 (7) or FLOAT64 (8)", f.datatype, "dtype")
    names = ["x", "y", "z"] + (["intensity"] if "intensity" in by_name else [])
    cols = pointcloud2_fields(m.fields, m.point_step, m.row_step, m.height, m.width, bool(m.is_bigendian), m.data,
                              names)
    pts = np.stack([cols["x"], cols["y"], cols["z"]], axis=1).astype(np.float32)
    intensity = cols["intensity"].astype(np.float32) if "intensity" in cols else None
    if drop_nonfinite:
        keep = np.isfinite(pts).all(axis=1)
        if not keep.all():
            pts = pts[keep]
            intensity = intensity[keep] if intensity is not None else None
    return CloudData(stamp_of(m.header), frame_of(m.header.frame_id), pts, intensity, (int(m.height), int(m.width)))


def point_cloud(cloud: CloudData, T_odom_sensor: NDArray[np.float64], sensor: str,
                kind: Literal["lidar", "stereo", "depth"] = "lidar") -> PointCloud:
    """Our PointCloud message from decoded points and the pose of their frame in ``odom`` at the stamp."""
    return PointCloud(cloud.stamp_ns, cloud.frame_id, sensor, kind, cloud.points,
                      np.asarray(T_odom_sensor, np.float64), cloud.intensity)


# --- Image and CameraInfo ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ImageData:
    """One decoded sensor_msgs/Image: ``rgb`` (H, W, 3) uint8 for colour encodings, ``depth`` (H, W)
    float32 metres along the optical axis (NaN = no measurement) for depth encodings."""

    stamp_ns: int
    frame_id: str
    encoding: str
    rgb: NDArray[np.uint8] | None = None
    depth: NDArray[np.float32] | None = None


_BYTES_PER_PIXEL: Final = {"rgb8": 3, "bgr8": 3, "mono8": 1, "32FC1": 4, "16UC1": 2}


def _pixels(m: Any) -> NDArray[np.uint8]:
    """The image's rows without their ``step`` padding: (height, width * bytes per pixel) uint8."""
    if m.encoding not in _BYTES_PER_PIXEL:
        raise DecodeError("Image.encoding", COLOR_ENCODINGS + DEPTH_ENCODINGS, m.encoding, "encoding")
    h, w, step, bpp = int(m.height), int(m.width), int(m.step), _BYTES_PER_PIXEL[m.encoding]
    if h < 1 or w < 1 or step < w * bpp:
        raise DecodeError("Image.step", f">= width {w} x {bpp} bytes, height >= 1", f"step {step}, height {h}",
                          "shape")
    buf = np.frombuffer(m.data, np.uint8)
    if buf.size != h * step:
        raise DecodeError("Image.data", f"height {h} x step {step} = {h * step} bytes", f"{buf.size} bytes", "shape")
    return buf.reshape(h, step)[:, :w * bpp]


@checked(IMAGE)
def decode_image(raw: bytes, distro: Distro = DEFAULT_DISTRO) -> ImageData:
    """CDR sensor_msgs/Image -> :class:`ImageData`.

    ``rgb8``, ``bgr8`` and ``mono8`` (grey copied to the three channels) give ``rgb``; ``32FC1`` [m] and
    ``16UC1`` [mm] give ``depth`` in float32 metres, with 0, negative and non-finite values (REP 117's
    NaN and +-Inf) as NaN; ``is_bigendian`` is honoured for depth; row ``step`` padding is skipped.
    """
    m = deserialize(raw, IMAGE, distro)
    px = _pixels(m)
    h, w = px.shape[0], int(m.width)
    stamp, frame = stamp_of(m.header), frame_of(m.header.frame_id)
    if m.encoding in COLOR_ENCODINGS:
        c = px.reshape(h, w, -1)
        rgb = np.repeat(c, 3, axis=2) if m.encoding == "mono8" else c[..., ::-1] if m.encoding == "bgr8" else c
        return ImageData(stamp, frame, m.encoding, rgb=np.ascontiguousarray(rgb))
    order = ">" if m.is_bigendian else "<"
    if m.encoding == "32FC1":
        depth = np.ascontiguousarray(px).view(order + "f4").astype(np.float32)
    else:
        depth = np.ascontiguousarray(px).view(order + "u2").astype(np.float32) * np.float32(0.001)
    with np.errstate(invalid="ignore"):
        depth[~(np.isfinite(depth) & (depth > 0))] = np.nan
    return ImageData(stamp, frame, m.encoding, depth=depth.reshape(h, w))


@dataclass(frozen=True, eq=False)
class CameraIntrinsics:
    """sensor_msgs/CameraInfo: focal lengths and principal point [px], image size [px], ``K`` (3, 3),
    plumb-bob ``dist`` (k1, k2, p1, p2, k3), in the camera's optical ``frame_id``."""

    stamp_ns: int
    frame_id: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    K: NDArray[np.float64]
    dist: NDArray[np.float64]
    distortion_model: str


def _plumb_bob(model: str, d: NDArray[np.float64]) -> NDArray[np.float64]:
    """``d`` as 5 plumb-bob coefficients: empty = none; rational_polynomial only if k4..k6 are 0."""
    if d.size == 0:
        return np.zeros(5)
    if model == "plumb_bob" and d.size == 5:
        return d.copy()
    if model == "rational_polynomial" and d.size == 8 and not d[5:].any():
        return d[:5].copy()
    raise DecodeError("CameraInfo.d", "plumb_bob with 5 coefficients (or rational_polynomial with k4..k6 = 0)",
                      f"{model!r} with {d.size}", "distortion")


@checked(CAMERA_INFO)
def decode_camera_info(raw: bytes, distro: Distro = DEFAULT_DISTRO) -> CameraIntrinsics:
    """CDR sensor_msgs/CameraInfo -> :class:`CameraIntrinsics` (``k`` row-major, ROS 2's lower-case fields).

    :raises DecodeError: kind ``uncalibrated`` when fx or fy is not finite and > 0, ``shape`` for a
        zero image size, ``distortion`` for a distortion model other than plumb-bob.
    """
    m = deserialize(raw, CAMERA_INFO, distro)
    K = np.asarray(m.k, np.float64).reshape(3, 3)
    if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0):
        raise DecodeError("CameraInfo.k", "finite, fx > 0, fy > 0", K.ravel().tolist(), "uncalibrated")
    if int(m.width) < 1 or int(m.height) < 1:
        raise DecodeError("CameraInfo.width", "width, height >= 1", (int(m.width), int(m.height)), "shape")
    dist = _plumb_bob(str(m.distortion_model), np.asarray(m.d, np.float64))
    return CameraIntrinsics(stamp_of(m.header), frame_of(m.header.frame_id), int(m.width), int(m.height),
                            float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), K, dist,
                            str(m.distortion_model))


def image_message(color: ImageData, info: CameraIntrinsics, T_odom_camera: NDArray[np.float64], camera: str,
                  depth: ImageData | None = None) -> Image:
    """Our Image message from a colour image, its CameraInfo and the optical frame's pose in ``odom``.

    :raises DecodeError: kind ``shape`` when the colour image, the depth image and CameraInfo differ in
        size, ``encoding`` when ``color`` has no RGB or ``depth`` no depth.
    """
    if color.rgb is None or (depth is not None and depth.depth is None):
        raise DecodeError("Image.encoding", "a colour image and optionally a depth image",
                          (color.encoding, depth.encoding if depth else None), "encoding")
    h, w = color.rgb.shape[:2]
    if (info.height, info.width) != (h, w) or (depth is not None and depth.depth is not None
                                               and depth.depth.shape != (h, w)):
        raise DecodeError("Image.shape", f"CameraInfo's {info.height}x{info.width} for every image",
                          (h, w, None if depth is None or depth.depth is None else depth.depth.shape), "shape")
    return Image(color.stamp_ns, color.frame_id, camera, color.rgb, info.K, info.dist,
                 np.asarray(T_odom_camera, np.float64), depth.depth if depth is not None else None)


# --- Odometry and TF --------------------------------------------------------------------------------


class OdometryData(NamedTuple):
    """Our Odometry (``frame_id`` = the message's, e.g. ``odom``) and the ROS child frame (``base_link``)."""

    odometry: Odometry
    child_frame_id: str


@checked(ODOMETRY)
def decode_odometry(raw: bytes, distro: Distro = DEFAULT_DISTRO) -> OdometryData:
    """CDR nav_msgs/Odometry -> :class:`OdometryData`.

    ``T_odom_base`` from ``pose.pose``; ``cov`` (6, 6) from ``pose.covariance`` (x, y, z, rot x, rot y,
    rot z), None when all zero or not finite (ROS's "unknown"); ``twist`` (vx, vy, vz, wx, wy, wz) in
    the child frame, None when not finite.

    :raises DecodeError: kind ``pose`` for a non-finite position or a zero quaternion.
    """
    m = deserialize(raw, ODOMETRY, distro)
    t = xyz_of(m.pose.pose.position)
    if not np.isfinite(t).all():
        raise DecodeError("Odometry.pose.pose.position", "finite", t.tolist(), "pose")
    T = transform_matrix(t, quaternion_of(m.pose.pose.orientation, "Odometry.pose.pose.orientation"))
    cov = np.asarray(m.pose.covariance, np.float64).reshape(6, 6)
    twist = np.concatenate([xyz_of(m.twist.twist.linear), xyz_of(m.twist.twist.angular)])
    odo = Odometry(stamp_of(m.header), frame_of(m.header.frame_id), T,
                   cov if np.isfinite(cov).all() and cov.any() else None,
                   twist if np.isfinite(twist).all() else None)
    return OdometryData(odo, frame_of(m.child_frame_id))


@checked(TF_MESSAGE)
def decode_tf_message(raw: bytes, distro: Distro = DEFAULT_DISTRO) -> list[TransformStamped]:
    """CDR tf2_msgs/TFMessage (of /tf or /tf_static) -> one :class:`TransformStamped` per transform:
    (parent, child, stamp_ns, translation (3,) [m], unit quaternion (x, y, z, w)), child in parent.

    :raises DecodeError: kind ``pose`` for a non-finite translation or a zero quaternion, ``frame``
        for an empty or equal parent and child frame id.
    """
    m = deserialize(raw, TF_MESSAGE, distro)
    out: list[TransformStamped] = []
    for i, ts in enumerate(m.transforms):
        parent, child = frame_of(ts.header.frame_id), frame_of(ts.child_frame_id)
        if not parent or not child or parent == child:
            raise DecodeError(f"TFMessage.transforms[{i}]", "two different frame ids", (parent, child), "frame")
        t = xyz_of(ts.transform.translation)
        if not np.isfinite(t).all():
            raise DecodeError(f"TFMessage.transforms[{i}].translation", "finite", t.tolist(), "pose")
        q = quaternion_of(ts.transform.rotation, f"TFMessage.transforms[{i}].rotation")
        out.append(TransformStamped(parent, child, stamp_of(ts.header), t, q))
    return out


#: ROS type -> its decoder here, for a bridge that dispatches on the type name of a key.
DECODERS: Final[dict[str, Callable[..., Any]]] = {
    POINTCLOUD2: decode_pointcloud2, IMAGE: decode_image, CAMERA_INFO: decode_camera_info,
    ODOMETRY: decode_odometry, TF_MESSAGE: decode_tf_message,
}
