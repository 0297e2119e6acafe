"""common/preview.py: a map quantised and compressed for a narrow link, and back, within the
quantisation's stated error; bad data is refused by kind, a compression bomb stops at the map's size."""

from __future__ import annotations

import dataclasses
import zlib

import numpy as np
import pytest

from common import keys
from common import layers as L
from common.errors import DecodeError
from common.messages import GridMap, MapPreview, decode, decode_any, encode
from common.preview import DEFAULT_LAYERS, expand, make_preview, quantisation
from tests.contract.examples import examples


def fused_like(nx: int = 120, ny: int = 90) -> GridMap:
    """A fused map as the fuser makes them: unknown outside a disc, a ramp of heights, scores, classes."""
    x, y = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    inside = (x - nx / 2) ** 2 + (y - ny / 2) ** 2 < (0.4 * nx) ** 2
    elev = np.where(inside, 0.02 * x - 0.5 + 0.003 * np.sin(y), np.nan).astype(np.float32)
    t = np.where(inside, (x % 17) / 16.0, np.nan).astype(np.float32)
    cls = np.where(inside, (x // 10) % 13, 255).astype(np.uint8)
    n = np.where(inside, x * 1000, 0).astype(np.uint32)
    var = np.where(inside, 1e-4 + 1e-6 * y, np.nan).astype(np.float32)
    return GridMap(stamp_ns=1_700_000_000_000_000_001, frame_id="odom", resolution=0.05, origin=(-3.0, -2.2),
                   shape=(nx, ny), robot_xy=(0.1, 0.2), seq=7,
                   layers={L.T_FUSED: t, L.ELEVATION: elev, L.CLASS_ID: cls, L.N_POINTS: n, L.VARIANCE: var})


def test_layers_come_back_within_their_quantisation() -> None:
    m = fused_like()
    p = decode(encode(make_preview(m, "fused", None)), MapPreview)
    back = expand(p)
    assert (back.shape, back.origin, back.resolution, back.stamp_ns, back.seq, back.frame_id) == (
        m.shape, m.origin, m.resolution, m.stamp_ns, m.seq, m.frame_id)
    assert {n: v["q"] for n, v in p.layers.items()} == {L.T_FUSED: "unit8", L.ELEVATION: "f16", L.CLASS_ID: "u8",
                                                         L.N_POINTS: "u16", L.VARIANCE: "f16"}
    for name in (L.T_FUSED, L.ELEVATION, L.VARIANCE):  # NaN exactly where it was
        np.testing.assert_array_equal(np.isnan(back.layers[name]), np.isnan(m.layers[name]), err_msg=name)
    ok = np.isfinite(m.layers[L.T_FUSED])
    assert np.abs(back.layers[L.T_FUSED][ok] - m.layers[L.T_FUSED][ok]).max() <= 1 / 508 + 1e-7
    e_true, e_back = m.layers[L.ELEVATION][ok], back.layers[L.ELEVATION][ok]
    rel = np.abs(e_back - e_true) / np.maximum(np.abs(e_true), 1e-3)
    assert rel.max() <= 2.0 ** -11
    np.testing.assert_array_equal(back.layers[L.CLASS_ID], m.layers[L.CLASS_ID])
    assert back.layers[L.CLASS_ID].dtype == np.uint8
    np.testing.assert_array_equal(back.layers[L.N_POINTS], np.minimum(m.layers[L.N_POINTS], 65535))


def test_the_default_three_layers_are_far_smaller_than_the_map() -> None:
    m = fused_like(200, 200)
    full = len(encode(m))
    small = len(encode(make_preview(m, "fused")))
    assert set(make_preview(m, "fused").layers) == set(DEFAULT_LAYERS) & set(m.layers)
    assert small < full / 8, (small, full)


def test_quantisation_table() -> None:
    assert quantisation(L.T_GEOMETRIC_LOWER, np.dtype("f4")) == "unit8"
    assert quantisation(L.SOURCES, np.dtype("u1")) == "u8"
    assert quantisation(L.SLOPE_DEG, np.dtype("f4")) == "f16"
    assert keys.map_preview("r1", "fused") == "tta/r1/map/fused/preview"


@pytest.mark.parametrize(("data", "kind"), [
    (b"not zlib", "compression"),
    (zlib.compress(bytes(10)), "shape"),  # too short
    (zlib.compress(bytes(4 * 5 * 2 + 1)), "shape"),  # one byte too many
    (zlib.compress(bytes(4 * 5 * 2))[:-4], "shape"),  # truncated stream
])
def test_bad_layer_data_is_refused_by_kind(data: bytes, kind: str) -> None:
    ex = examples()["MapPreview"]
    assert isinstance(ex, MapPreview)
    bad = dataclasses.replace(ex, layers={"elevation": {"q": "f16", "data": data}})
    with pytest.raises(DecodeError) as e:
        expand(decode_any(encode(bad)))  # type: ignore[arg-type]
    assert e.value.kind == kind


def test_a_compression_bomb_stops_at_the_maps_size() -> None:
    ex = examples()["MapPreview"]
    assert isinstance(ex, MapPreview)
    bomb = zlib.compress(bytes(50_000_000), 9)  # 50 MB of zeros in ~50 kB
    with pytest.raises(DecodeError) as e:
        expand(dataclasses.replace(ex, layers={"elevation": {"q": "f16", "data": bomb}}))
    assert e.value.kind == "shape"


def test_a_malformed_layer_entry_is_refused_when_decoding() -> None:
    ex = examples()["MapPreview"]
    assert isinstance(ex, MapPreview)
    for entry in ({"q": "f32", "data": b""}, {"q": "f16"}, {"q": "f16", "data": "text"}):
        bad = encode(dataclasses.replace(ex, layers={"elevation": entry}))  # type: ignore[dict-item]
        with pytest.raises(DecodeError) as e:
            decode(bad, MapPreview)
        assert e.value.kind == "type"


def test_the_contract_example_expands_to_the_gridmap_example() -> None:
    ex, grid = examples()["MapPreview"], examples()["GridMap"]
    assert isinstance(ex, MapPreview) and isinstance(grid, GridMap)
    back = expand(ex)
    np.testing.assert_allclose(back.layers["elevation"], grid.layers["elevation"], rtol=2.0 ** -11, atol=1e-6)
