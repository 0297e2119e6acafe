"""The three services in-process on one loopback router, as several integration tests run them."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import zenoh

from common.transport import MSGPACK
from services.fuser.service import Fuser
from services.fuser.settings import FuserParams, FuserSettings
from services.mapper.service import Mapper
from services.mapper.settings import MapperSettings
from services.segmenter.service import Segmenter
from services.segmenter.settings import SegmenterParams, SegmenterSettings
from tests.conftest import zenoh_settings

ROOT = Path(__file__).resolve().parents[2]


@dataclass
class Fleet:
    """Mapper, segmenter (the prototype model in every slot) and fuser, and a publisher for the test."""

    mapper: Mapper
    segmenter: Segmenter
    fuser: Fuser
    put: Callable[[str, bytes], None]

    def stop(self) -> None:
        for svc in (self.mapper, self.segmenter, self.fuser):
            svc.stop()


def start_fleet(client: Callable[[], zenoh.Session], endpoint: str, state_dir: Path,
                health_period_s: float = 0.2) -> Fleet:
    z = zenoh_settings(endpoint)
    m = Mapper(client(), MapperSettings(zenoh=z, health_period_s=health_period_s))
    s = Segmenter(client(), SegmenterSettings(zenoh=z, health_period_s=health_period_s, segmenter=SegmenterParams(
        model_path=ROOT / "models" / "prototype.onnx")))
    f = Fuser(client(), FuserSettings(zenoh=z, health_period_s=health_period_s, http={"port": 0},
                                      fuser=FuserParams(state_path=state_dir / "tunables.json")))
    for svc in (m, s, f):
        svc.start()
    pub = client()
    return Fleet(m, s, f, lambda key, payload: pub.put(key, payload, encoding=MSGPACK))
