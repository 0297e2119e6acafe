"""One deterministic example of every wire message (shared by the round-trip and golden tests)."""

from __future__ import annotations

import numpy as np

from common.messages import (
    Config,
    GridMap,
    Health,
    Image,
    MapPreview,
    Message,
    Odometry,
    PointCloud,
    SemanticImage,
    StereoPair,
)

STAMP = 1_700_000_000_123_456_789


def _pose() -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (1.0, -2.0, 0.5)
    return T


def _ramp(shape: tuple[int, ...], scale: float, dtype: str) -> np.ndarray:
    """Deterministic values without a random generator (golden bytes must not depend on numpy's RNG)."""
    n = int(np.prod(shape))
    return (np.sin(np.arange(n) * 1.7) * scale).reshape(shape).astype(dtype)


def examples() -> dict[str, Message]:
    K = np.array([[200.0, 0.0, 4.0], [0.0, 200.0, 3.0], [0.0, 0.0, 1.0]])
    dist = np.array([0.1, -0.05, 0.001, 0.002, 0.0])
    rgb = (np.arange(6 * 8 * 3) * 37 % 256).reshape(6, 8, 3).astype(np.uint8)
    elev = _ramp((4, 5), 0.1, 'float32')
    elev[0, 0] = np.nan
    return {
        "PointCloud": PointCloud(stamp_ns=STAMP, frame_id="lidar_front", sensor="front", kind="lidar",
                                 points=_ramp((10, 3), 5.0, 'float32'), T_odom_sensor=_pose(),
                                 intensity=np.abs(_ramp((10,), 1.0, 'float32'))),
        "Image": Image(stamp_ns=STAMP, frame_id="camera_front", camera="front", rgb=rgb, K=K, dist=dist,
                       T_odom_camera=_pose(), depth=1.5 + _ramp((6, 8), 1.0, 'float32')),
        "StereoPair": StereoPair(stamp_ns=STAMP, frame_id="camera_front", camera="front", left=rgb[..., 0].copy(),
                                 right=rgb[..., 1].copy(), K=K, baseline_m=0.12, T_odom_camera=_pose()),
        "Odometry": Odometry(stamp_ns=STAMP, frame_id="odom", T_odom_base=_pose(), cov=np.eye(6) * 0.01,
                             twist=np.array([0.3, 0, 0, 0, 0, 0.1])),
        "SemanticImage": SemanticImage(stamp_ns=STAMP, frame_id="camera_front", camera="front",
                                       classes=(np.arange(48) % 13).reshape(6, 8).astype(np.uint8), K=K, dist=dist,
                                       T_odom_camera=_pose(), model="prototype", tier="sparse", density=0.125,
                                       latency_ms=3.5, confidence=np.abs(_ramp((6, 8), 1.0, 'float32'))),
        "GridMap": GridMap(stamp_ns=STAMP, frame_id="odom", resolution=0.05, origin=(-0.1, -0.2), shape=(4, 5),
                           robot_xy=(0.0, 0.0), seq=42, layers={"elevation": elev, "variance": np.abs(elev) / 10}),
        # Layer bytes as zlib wrote them (literal: golden bytes must not depend on the zlib build):
        # t_fused = |ramp| and elevation = ramp * 0.1 of the GridMap example, NaN at [0, 0].
        "MapPreview": MapPreview(stamp_ns=STAMP, frame_id="odom", map="fused", resolution=0.05, origin=(-0.1, -0.2),
                                 shape=(4, 5), robot_xy=(0.0, 0.0), seq=42, codec="zlib", layers={
                                     "t_fused": {"q": "unit8", "data": bytes.fromhex(
                                         "78dafbffc7f175dde94d736fa57e51fb27f33dfafed49d4700917e0d76")},
                                     "elevation": {"q": "f16", "data": bytes.fromhex(
                                         "78da012800d7ff007e592e8ba6edad532a1c2d7baceaab802d142927aea1a3662e90a138ae"
                                         "9928a12d7faba9acf32c6054122e")}}),
        "Health": Health(stamp_ns=STAMP, frame_id="", service="mapper", status="degraded",
                         sensors={"lidar/front": {"age_s": 0.7, "state": "stale"}},
                         counters={"received": 10, "rejected": 1}, config_version=3, detail="stale: lidar/front",
                         info={"tier": "sparse"}),
        "Config": Config(stamp_ns=STAMP, frame_id="", version=2, body={"fusion": {"mode": "min"}}),
    }
