"""The served map keeps ageing, in whole seconds, while it is not replaced (DESIGN.md section 6)."""

from __future__ import annotations

import numpy as np

from common import layers as L
from common.gridmap import MapQuery
from common.messages import GridMap, decode
from services.mapserve import LatestMap


def grid(age: float) -> GridMap:
    a = np.full((4, 4), age, np.float32)
    a[0, 0] = np.nan  # unknown stays unknown
    return GridMap(stamp_ns=5, frame_id="odom", resolution=0.1, origin=(0.0, 0.0), shape=(4, 4), robot_xy=(0.0, 0.0),
                   seq=3, layers={L.ELEVATION: np.zeros((4, 4), np.float32), L.AGE_S: a})


def test_a_map_not_replaced_is_served_older_and_older() -> None:
    now = [100.0]
    served = LatestMap(clock=lambda: now[0])
    assert served.render(MapQuery(None, None)) is None
    served.set(grid(0.5))
    fresh = decode(served.render(MapQuery(None, None))[0], GridMap)  # type: ignore[index]
    assert float(fresh.layers[L.AGE_S][1, 1]) == 0.5
    now[0] += 7.0
    old = decode(served.render(MapQuery(None, None))[0], GridMap)  # type: ignore[index]
    assert float(old.layers[L.AGE_S][1, 1]) == 7.5 and np.isnan(old.layers[L.AGE_S][0, 0])
    assert (old.seq, old.stamp_ns) == (3, 5)  # the same map, only older
    now[0] += 0.4  # within the same one-second step: the same encoding again, not a new one
    assert served.render(MapQuery(None, None))[0] is served.render(MapQuery(None, None))[0]  # type: ignore[index]
    part = decode(served.render(MapQuery((L.AGE_S,), None))[0], GridMap)  # type: ignore[index]
    assert float(part.layers[L.AGE_S][2, 2]) == 7.5
    served.set(grid(0.0))
    assert float(decode(served.render(MapQuery(None, None))[0], GridMap).layers[L.AGE_S][1, 1]) == 0.0  # type: ignore[index]
