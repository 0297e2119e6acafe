"""``config/foxglove-layout.json``: the Foxglove layout for the bridge's topics (docs/foxglove.md), built
with the SDK's own layout types (``foxglove.layouts``) so the file follows Foxglove's layout schema.

Regenerate after changing it: ``python -m tools.foxglove_layout > config/foxglove-layout.json`` (a unit test
checks that the file in the repository is what this writes).

A 3D panel (the fused grid coloured by ``t_fused`` and raised by ``elevation``, the LiDAR clouds, the TF tree,
following ``base`` in ``odom``), the three cameras and their class images, the health log and the
parameters panel (the fuser's tunables).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence

import foxglove.layouts as fl

CAMERAS = ("front", "right", "rear")
LIDARS = ("front",)


def layout(cameras: Sequence[str] = CAMERAS, lidars: Sequence[str] = LIDARS) -> fl.Layout:
    topics: dict[str, fl.BaseRendererTopicSettings] = {
        "/tta/map/fused": fl.BaseRendererGridTopicSettings(
            visible=True, color_mode="gradient", color_field="t_fused", gradient=("#d7191cff", "#1a9641ff"),
            min_value=0.0, max_value=1.0, elevation_field="elevation", frame_locked=True),
        "/tta/map/elevation": fl.BaseRendererGridTopicSettings(visible=False, color_mode="colormap",
                                                               color_field="elevation", color_map="turbo",
                                                               elevation_field="elevation"),
        **{f"/tta/sensor/lidar/{n}": fl.BaseRendererPointCloudTopicSettings(visible=True, point_size=2.0)
           for n in lidars},
    }
    three_d = fl.ThreeDeePanel(title="map and clouds", config=fl.ThreeDeeConfig(
        follow_tf="base", fixed_frame="odom", follow_mode="follow-position", topics=topics))

    def image(topic: str, title: str) -> fl.SplitItem:
        return fl.SplitItem(content=fl.ImagePanel(title=title, config=fl.ImageConfig(
            image_mode=fl.ImageModeConfig(image_topic=topic))))

    cams = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=fl.SplitContainer(direction="row", items=[
            image(f"/tta/sensor/camera/{c}/image", f"camera {c}"),
            image(f"/tta/semantic/{c}", f"classes {c}")])) for c in cameras])
    side = fl.TabContainer(tabs=[
        fl.TabItem(title="cameras", content=cams),
        fl.TabItem(title="parameters", content=fl.ParametersPanel(title="tunables (fuser)")),
    ])
    return fl.Layout(content=fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=3, content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(proportion=3, content=three_d), fl.SplitItem(proportion=2, content=side)])),
        fl.SplitItem(proportion=1, content=fl.LogPanel(title="health", config=fl.LogConfig(
            topic_to_render="/tta/health", show_name=True, show_level=True))),
    ]))


def render() -> str:
    """The layout file's text: the SDK's JSON, indented, with a final newline."""
    return json.dumps(json.loads(layout().to_json()), indent=2) + "\n"


def main() -> int:
    sys.stdout.write(render())
    return 0


if __name__ == "__main__":
    sys.exit(main())
