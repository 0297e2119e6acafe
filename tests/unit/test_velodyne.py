"""VLP-16 packet decoding (common/kernels/velodyne.py) on a real revolution and on hand-made packets.

The real packets are tests/data/real/vlp16_75packets.bin (Debian mrpt-common, see its README).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from common.errors import InvalidInput
from common.kernels import velodyne as v

PACKETS = Path(__file__).resolve().parents[1] / "data" / "real" / "vlp16_75packets.bin"


@pytest.fixture(scope="module")
def real() -> bytes:
    return PACKETS.read_bytes()


def make_packet(azimuths_cdeg: list[int], distance_raw: int = 0, stamp_us: int = 1000, mode: int = 0x37,
                laser: int | None = None) -> bytearray:
    """A VLP-16 packet whose blocks sit at the given azimuths [0.01 deg]; every return (or only
    ``laser``'s) at ``distance_raw`` [2 mm] with reflectivity 7."""
    pkt = bytearray(v.PACKET_SIZE)
    for b, az in enumerate(azimuths_cdeg):
        o = b * 100
        pkt[o:o + 4] = bytes((0xFF, 0xEE)) + int(az).to_bytes(2, "little")
        for k in range(32):
            if laser is None or k % 16 == laser:
                pkt[o + 4 + 3 * k:o + 7 + 3 * k] = distance_raw.to_bytes(2, "little") + bytes((7,))
    pkt[1200:1204] = stamp_us.to_bytes(4, "little")
    pkt[1204:1206] = bytes((mode, 0x22))
    return pkt


def test_real_revolution_decodes_to_the_documented_cloud(real: bytes) -> None:
    r = v.decode_packets(real)
    rng = np.linalg.norm(r.points, axis=1)
    assert r.points.shape == (22591, 3) and r.points.dtype == np.float32
    assert set(np.unique(r.ring).tolist()) == set(range(16))
    assert 2.4 < rng.min() < 2.5 and 108.0 < rng.max() < 108.5 and 9.3 < np.median(rng) < 9.5
    # The first return: laser 0 (-15 deg) of block 0 at azimuth 3.43 deg, so slightly to the right (-y).
    np.testing.assert_allclose(r.points[0], [7.7059, -0.4619, -2.0573], atol=2e-3)
    assert r.ring[0] == 0 and r.intensity[0] == 13.0


def test_elevation_table_and_rings_match_the_manual() -> None:
    assert v.ELEVATION_DEG[:4] == (-15, 1, -13, 3) and v.ELEVATION_DEG[-1] == 15
    assert v.RING == (0, 8, 1, 9, 2, 10, 3, 11, 4, 12, 5, 13, 6, 14, 7, 15)


def test_return_geometry_is_rep103_with_clockwise_azimuth() -> None:
    # Azimuth 90 deg (clockwise from forward) is to the right, i.e. -y; laser 1 is +1 deg up.
    pkt = make_packet([9000 + 40 * b for b in range(12)], distance_raw=5000, laser=1)  # 10 m
    r = v.decode_packets(bytes(pkt))
    first = r.points[0]
    elev = math.radians(1.0)
    az = math.radians(90.0 + 0.4 * 2.304 / 110.592)  # laser 1 fires 2.304 us into the block
    np.testing.assert_allclose(first, [10 * math.cos(elev) * math.cos(az), -10 * math.cos(elev) * math.sin(az),
                                       10 * math.sin(elev) - 0.0007], atol=1e-5)
    assert r.ring[0] == 8


def test_second_firing_is_interpolated_half_way_to_the_next_block() -> None:
    pkt = make_packet([1000 + 40 * b for b in range(12)], distance_raw=1000, laser=0)
    r = v.decode_packets(bytes(pkt))
    # Block 0: laser 0 at 10.00 deg (firing 0), then 10.20 deg (firing 1: 55.296 of 110.592 us).
    np.testing.assert_allclose(r.azimuth_deg[:2], [10.0, 10.2], atol=1e-4)
    np.testing.assert_allclose(r.time_offset_s[:2], [0.0, 55.296e-6], atol=1e-12)
    # The last block has no successor: it reuses the previous gap.
    np.testing.assert_allclose(r.azimuth_deg[-1], 10.0 + 0.4 * 11 + 0.2, atol=1e-4)


def test_zero_distances_are_dropped() -> None:
    r = v.decode_packets(bytes(make_packet([40 * b for b in range(12)], distance_raw=0)))
    assert r.points.shape == (0, 3)


def test_timestamps_unwrap_the_hour() -> None:
    a = make_packet([40 * b for b in range(12)], 500, stamp_us=v.HOUR_US - 100)
    b = make_packet([500 + 40 * b for b in range(12)], 500, stamp_us=1227)
    r = v.decode_packets(bytes(a + b))
    t_b = r.time_offset_s[r.packet_index == 1]
    np.testing.assert_allclose(t_b.min(), 1327e-6, atol=1e-9)


def test_dual_return_keeps_distinct_second_returns_only() -> None:
    az = [1000 + 40 * (b // 2) for b in range(12)]
    pkt = make_packet(az, 1000, mode=0x39)
    for k in range(32):  # block 1 (strongest) differs from block 0 (last) only for laser 0
        o = 100 + 4 + 3 * k
        if k % 16 == 0:
            pkt[o:o + 2] = (2000).to_bytes(2, "little")
    r = v.decode_packets(bytes(pkt))
    assert len(r.points) == 6 * 32 + 2  # 6 "last" blocks, plus laser 0's two distinct strongest returns
    np.testing.assert_allclose(r.time_offset_s[r.packet_index == 0].max(), 5 * 110.592e-6 + 55.296e-6 + 15 * 2.304e-6,
                               atol=1e-12)


@pytest.mark.parametrize(("offset", "value", "kind"), [(0, 0x00, "flag"), (1205, 0x21, "model"), (1204, 0x40, "mode")])
def test_bad_packets_are_rejected_with_a_typed_error(real: bytes, offset: int, value: int, kind: str) -> None:
    bad = bytearray(real[:v.PACKET_SIZE])
    bad[offset] = value
    with pytest.raises(InvalidInput) as e:
        v.decode_packets(bytes(bad))
    assert e.value.kind == kind


def test_a_partial_packet_is_rejected() -> None:
    with pytest.raises(InvalidInput, match="multiple of 1206"):
        v.decode_packets(b"\xff\xee" * 10)


def test_split_revolutions_cuts_at_the_azimuth_wrap_only() -> None:
    az = np.array([350.0, 355.0, 359.9, 0.3, 5.0, 4.99, 10.0, 359.0, 1.0])
    assert v.split_revolutions(az) == [slice(0, 3), slice(3, 8), slice(8, 9)]
    assert v.split_revolutions(np.zeros(0)) == []


def test_the_real_run_is_one_revolution_by_packets_and_wraps_inside_its_last_packet(real: bytes) -> None:
    p = v.as_packets(real)
    first_azimuths = v.packet_azimuths_deg(p)[:, 0]
    assert v.split_revolutions(first_azimuths) == [slice(0, 75)]
    by_point = v.split_revolutions(v.decode_packets(p).azimuth_deg)
    assert len(by_point) == 2 and by_point[1].stop - by_point[1].start < 200


def test_matches_velodyne_decoder_point_for_point(real: bytes) -> None:
    """Cross-check against the PyPI ``velodyne-decoder`` package when it is installed (not a dependency).

    It interpolates the azimuth at a fixed nominal rate and rounds to 0.01 deg, so the azimuths agree to
    0.03 deg, while range, elevation, z, intensity, ring and relative times agree exactly.
    """
    vd = pytest.importorskip("velodyne_decoder")
    cfg = vd.Config(model=vd.Model.VLP16)
    cfg.min_range = 0.0
    packets = vd.PacketVector()
    for i in range(len(real) // v.PACKET_SIZE):
        packets.append(vd.VelodynePacket(i * 1e-3, real[i * v.PACKET_SIZE:(i + 1) * v.PACKET_SIZE]))
    _, ref = vd.ScanDecoder(cfg).decode(packets)
    ours = v.decode_packets(real)
    assert ref.shape[0] == ours.points.shape[0]
    np.testing.assert_allclose(ours.points[:, 2], ref[:, 2], atol=1e-4)
    np.testing.assert_allclose(np.hypot(ours.points[:, 0], ours.points[:, 1]), np.hypot(ref[:, 0], ref[:, 1]),
                               atol=1e-4)
    ref_az = np.degrees(np.arctan2(-ref[:, 1], ref[:, 0])) % 360.0
    d_az = (ours.azimuth_deg - ref_az + 180.0) % 360.0 - 180.0
    assert np.abs(d_az).max() < 0.03
    np.testing.assert_array_equal(ours.intensity, ref[:, 3])
    np.testing.assert_array_equal(ours.ring, ref[:, 6].astype(np.uint8))
    np.testing.assert_allclose(ours.time_offset_s - ours.time_offset_s[0], ref[:, 4] - ref[0, 4], atol=1e-6)
