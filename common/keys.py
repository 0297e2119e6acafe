"""The Zenoh key space of DESIGN.md section 4. Every key the project uses is built here.

Keys are plain strings (``common/`` imports no zenoh outside ``transport``); each chunk is checked
so a robot or sensor name cannot inject wildcards or separators.
"""

from __future__ import annotations

import re
from typing import Final

PREFIX: Final = "tta"
#: Characters of one key chunk (robot, sensor and camera names): the one definition.
CHUNK_CHARS: Final = r"[A-Za-z0-9_\-.]+"
#: A whole name that may stand as a key chunk (for pydantic ``pattern=``).
CHUNK_PATTERN: Final = f"^{CHUNK_CHARS}$"
_CHUNK = re.compile(CHUNK_PATTERN)

#: Services that publish health and hold a liveliness token.
SERVICES: Final = ("segmenter", "mapper", "fuser")
#: Services a deployment may add (``tta up --ros2``, ``--foxglove``): their health is accepted and listed once
#: heard from.
OPTIONAL_SERVICES: Final = ("ros2", "foxglove")
#: Map names served on ``map/<name>``.
MAPS: Final = ("elevation", "fused")


def chunk(name: str, what: str = "name") -> str:
    """Validate one key chunk (letters, digits, ``_-.``); raises ValueError otherwise."""
    if not isinstance(name, str) or not _CHUNK.match(name) or name.startswith("@"):
        raise ValueError(f"{what} {name!r} is not a valid key chunk (letters, digits, '_', '-', '.')")
    return name


def root(robot: str) -> str:
    """``tta/<robot>``."""
    return f"{PREFIX}/{chunk(robot, 'robot')}"


def lidar(robot: str, name: str) -> str:
    return f"{root(robot)}/sensor/lidar/{chunk(name, 'lidar')}"


def camera_image(robot: str, camera: str) -> str:
    return f"{root(robot)}/sensor/camera/{chunk(camera, 'camera')}/image"


def camera_stereo(robot: str, camera: str) -> str:
    return f"{root(robot)}/sensor/camera/{chunk(camera, 'camera')}/stereo"


def odom(robot: str) -> str:
    return f"{root(robot)}/odom"


def semantic(robot: str, camera: str) -> str:
    return f"{root(robot)}/semantic/{chunk(camera, 'camera')}"


def map_key(robot: str, name: str) -> str:
    if name not in MAPS:
        raise ValueError(f"map {name!r} is not one of {MAPS}")
    return f"{root(robot)}/map/{name}"


def map_preview(robot: str, name: str) -> str:
    """``map/<name>/preview``: the map quantised and compressed for remote links (MapPreview)."""
    return f"{map_key(robot, name)}/preview"


def config(robot: str) -> str:
    return f"{root(robot)}/config"


def health(robot: str, service: str) -> str:
    return f"{root(robot)}/health/{chunk(service, 'service')}"


def alive(robot: str, service: str) -> str:
    return f"{root(robot)}/alive/{chunk(service, 'service')}"


# Wildcard expressions for subscriptions.
def all_lidars(robot: str) -> str:
    return f"{root(robot)}/sensor/lidar/*"


def all_camera_images(robot: str) -> str:
    return f"{root(robot)}/sensor/camera/*/image"


def all_camera_stereo(robot: str) -> str:
    return f"{root(robot)}/sensor/camera/*/stereo"


def all_semantic(robot: str) -> str:
    return f"{root(robot)}/semantic/*"


def all_health(robot: str) -> str:
    return f"{root(robot)}/health/*"


def all_alive(robot: str) -> str:
    return f"{root(robot)}/alive/*"


def last_chunk(key: str, depth: int = 1) -> str:
    """The chunk ``depth`` places from the end (1 = last): the sensor or camera name of a concrete key."""
    return key.split("/")[-depth]
