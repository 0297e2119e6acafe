"""``tta eval --live``: start the whole system with the simulator (exact odometry), listen to its
``map/elevation`` and ``map/fused`` over Zenoh, and score them against the course's ground truth."""

from __future__ import annotations

import threading
import time

import msgpack
import zenoh

from common import keys
from common import layers as L
from common.gridmap import geometry_of
from common.messages import GridMap, decode
from common.settings import Tunables, ZenohSettings
from common.transport import open_session
from services.mapper.settings import MapperParams
from services.sim.world import default_world
from tools.evaluation.metrics import Accuracy
from tools.evaluation.truth import truth_on
from tools.launch import start_system


class Listener:
    """Keeps the latest elevation and fused maps, and the stamp of the first odometry (sim time 0)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.lock = threading.Lock()
        self.t0_ns: int | None = None
        self.fused: GridMap | None = None
        self.subs = [session.declare_subscriber(keys.odom("robot"), self._odom),
                     session.declare_subscriber(keys.map_key("robot", "fused"), self._fused)]

    def _odom(self, sample: zenoh.Sample) -> None:
        if self.t0_ns is None:
            self.t0_ns = int(msgpack.unpackb(sample.payload.to_bytes(), raw=False)["stamp_ns"])

    def _fused(self, sample: zenoh.Sample) -> None:
        m = decode(sample.payload.to_bytes(), GridMap)
        with self.lock:
            self.fused = m


def run_live(seed: int, duration_s: float, start_s_m: float, depth_inputs: bool,
             env: dict[str, str] | None = None) -> dict[str, object]:
    """One run of the running system (``env``: more TTA_* settings); its maps sampled once a second."""
    system = start_system({**(env or {}), "TTA_SIM__SEED": str(seed), "TTA_SIM__START_S_M": str(start_s_m),
                           "TTA_SIM__ODOM__DRIFT_XY_M_PER_SQRT_M": "0", "TTA_SIM__ODOM__DRIFT_YAW_DEG_PER_SQRT_M": "0",
                           "TTA_MAPPER__DEPTH_INPUTS": "true" if depth_inputs else "false"})
    try:
        return _listen(system.router, seed, duration_s)
    finally:
        system.stop()


def _listen(router: str, seed: int, duration_s: float) -> dict[str, object]:
    world, tunables, params = default_world(seed), Tunables(), MapperParams()
    acc = Accuracy()
    deadline = time.monotonic() + 60.0
    session = None
    while session is None:  # the router comes up with the system
        try:
            session = open_session(ZenohSettings(mode="client", connect=[router]))
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)
    with session:
        listener = Listener(session)
        end = None
        while end is None or time.monotonic() < end:
            time.sleep(1.0)
            with listener.lock:
                m = listener.fused
            if m is None or listener.t0_ns is None:
                continue
            end = end or time.monotonic() + duration_s
            t_s = (m.stamp_ns - listener.t0_ns) / 1e9
            g = geometry_of(m)
            truth = truth_on(g, world, t_s, tunables, params)
            acc.add(g, dict(m.layers), truth, m.robot_xy, world.patches())
        for s in listener.subs:
            s.undeclare()
    out = acc.summary()
    seen = sorted(m.layers) if m is not None else []
    assert L.T_FUSED in seen
    out["layers_seen"] = seen
    return out
