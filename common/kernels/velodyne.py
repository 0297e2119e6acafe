"""Velodyne VLP-16 data packets -> points in the sensor frame (pure: bytes in, arrays out).

A data packet is the 1206-byte UDP payload the sensor sends to port 2368: 12 blocks of 100 bytes
(flag ``FF EE``, azimuth uint16 [0.01 deg], then 32 returns of (distance uint16 [2 mm], reflectivity
uint8) = two firings of the 16 lasers), a uint32 timestamp [us past the top of the hour] of the first
firing of the first block, and two factory bytes (return mode 0x37 strongest / 0x38 last / 0x39 dual,
product id 0x22 = VLP-16). Layout, timing and the laser table follow the VLP-16 user manual.

Output frame: REP-103 sensor frame, x forward (azimuth 0), y left, z up [m]. The sensor measures
azimuth clockwise seen from above, so ``x = r cos(w) cos(a)``, ``y = -r cos(w) sin(a)``,
``z = r sin(w) + c`` with elevation ``w`` and vertical correction ``c`` of each laser from the manual's
table (``c``: the beams leave the optics at slightly different heights) and azimuth ``a``; as in the ROS
``velodyne_pointcloud`` driver the azimuth of every laser is interpolated along the block from the
firing time (``a = a_block + gap * (firing * 55.296 + laser * 2.304) / 110.592`` [us]).
"""

from __future__ import annotations

from typing import Final, NamedTuple

import numpy as np
from numpy.typing import NDArray

from common.errors import InvalidInput

PACKET_SIZE: Final = 1206
DATA_PORT: Final = 2368
BLOCKS: Final = 12
LASERS: Final = 16
FIRINGS_PER_BLOCK: Final = 2
PRODUCT_VLP16: Final = 0x22
MODE_STRONGEST, MODE_LAST, MODE_DUAL = 0x37, 0x38, 0x39
#: Elevation of laser id 0..15 [deg] (interleaved: -15, 1, -13, 3, ...).
ELEVATION_DEG: Final = (-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15)
#: Vertical correction of laser id 0..15 [mm], added to z (the VLP-16 manual's laser table).
VERTICAL_CORRECTION_MM: Final = (11.2, -0.7, 9.7, -2.2, 8.1, -3.7, 6.6, -5.1, 5.1, -6.6, 3.7, -8.1, 2.2, -9.7, 0.7,
                                 -11.2)
#: Ring number (0 = lowest beam) of laser id 0..15.
RING: Final = tuple(int(r) for r in np.argsort(np.argsort(ELEVATION_DEG)))
LASER_US: Final = 2.304
FIRING_US: Final = 55.296
BLOCK_US: Final = 2 * FIRING_US
DISTANCE_M: Final = 0.002
HOUR_US: Final = 3_600_000_000


class VelodyneReturns(NamedTuple):
    """Decoded returns in acquisition order (packet, block, firing, laser); all fields (N,) or (N, 3)."""

    points: NDArray[np.float32]
    """(N, 3) [m] in the sensor frame (x forward, y left, z up)."""
    intensity: NDArray[np.float32]
    """(N,) calibrated reflectivity, 0..255."""
    ring: NDArray[np.uint8]
    """(N,) ring 0 (-15 deg) .. 15 (+15 deg)."""
    azimuth_deg: NDArray[np.float32]
    """(N,) interpolated azimuth in [0, 360), clockwise from +x seen from above [deg]."""
    time_offset_s: NDArray[np.float64]
    """(N,) firing time relative to the first packet's timestamp [s] (hour roll-over unwrapped)."""
    packet_index: NDArray[np.int64]
    """(N,) index of the packet each return came from."""


def as_packets(data: bytes | NDArray[np.uint8]) -> NDArray[np.uint8]:
    """View raw payload bytes (a multiple of 1206) or a (P, 1206) uint8 array as (P, 1206) packets.

    :raises InvalidInput: on a length that is not a whole number of packets or a wrong array shape.
    """
    a = np.frombuffer(data, np.uint8) if isinstance(data, bytes | bytearray | memoryview) else np.asarray(data)
    if a.dtype != np.uint8:
        raise InvalidInput("velodyne packets", f"dtype {a.dtype}, expected uint8", "dtype")
    if a.ndim == 1:
        if a.size % PACKET_SIZE:
            raise InvalidInput("velodyne packets", f"{a.size} bytes is not a multiple of {PACKET_SIZE}", "shape")
        a = a.reshape(-1, PACKET_SIZE)
    if a.ndim != 2 or a.shape[1] != PACKET_SIZE:
        raise InvalidInput("velodyne packets", f"shape {a.shape}, expected (P, {PACKET_SIZE})", "shape")
    return a


def packet_timestamps_us(packets: NDArray[np.uint8]) -> NDArray[np.int64]:
    """(P,) device timestamps [us past the top of the hour] of (P, 1206) packets."""
    p = as_packets(packets)
    return np.ascontiguousarray(p[:, 1200:1204]).view("<u4").ravel().astype(np.int64)


def packet_azimuths_deg(packets: NDArray[np.uint8]) -> NDArray[np.float64]:
    """(P, 12) block azimuths [deg] of (P, 1206) packets, as sent (0.01 deg steps, not interpolated)."""
    p = as_packets(packets)
    hundredths = np.ascontiguousarray(p[:, :1200].reshape(-1, BLOCKS, 100)[..., 2:4]).view("<u2")[..., 0]
    out: NDArray[np.float64] = hundredths / 100.0
    return out


def _check(p: NDArray[np.uint8]) -> int:
    blocks = p[:, :1200].reshape(-1, BLOCKS, 100)
    bad = ~((blocks[..., 0] == 0xFF) & (blocks[..., 1] == 0xEE))
    if bad.any():
        pi, bi = (int(v) for v in np.argwhere(bad)[0])
        raise InvalidInput("velodyne packet", f"packet {pi} block {bi}: flag is not FF EE", "flag")
    products = np.unique(p[:, 1205])
    if products.size != 1 or int(products[0]) != PRODUCT_VLP16:
        raise InvalidInput("velodyne packet", f"product byte(s) {[hex(v) for v in products]}, expected 0x22 (VLP-16)",
                           "model")
    modes = np.unique(p[:, 1204])
    if modes.size != 1 or int(modes[0]) not in (MODE_STRONGEST, MODE_LAST, MODE_DUAL):
        raise InvalidInput("velodyne packet", f"return mode byte(s) {[hex(v) for v in modes]}, expected one of "
                           "0x37, 0x38, 0x39", "mode")
    return int(modes[0])


def _block_azimuth_gap(az: NDArray[np.float64], dual: bool) -> NDArray[np.float64]:
    """(P, 12) azimuth advance over one block's two firings [deg]; the last step repeats the one before."""
    step = 2 if dual else 1  # dual-return blocks come in pairs that share one azimuth
    gap = np.empty_like(az)
    gap[:, :-step] = np.mod(az[:, step:] - az[:, :-step], 360.0)
    gap[:, -step:] = gap[:, -2 * step:-step]
    return gap


def decode_packets(data: bytes | NDArray[np.uint8]) -> VelodyneReturns:
    """Decode VLP-16 data packets into points; zero distances (no return) are dropped.

    In dual-return mode both returns are kept, except a second return identical to the first.

    :param data: raw payloads (a whole number of 1206-byte packets) or a (P, 1206) uint8 array.
    :returns: :class:`VelodyneReturns` in acquisition order.
    :raises InvalidInput: on a wrong size, a block without ``FF EE``, a product other than the VLP-16,
        or an unknown or mixed return mode.
    """
    p = as_packets(data)
    if p.shape[0] == 0:
        return _empty()
    dual = _check(p) == MODE_DUAL
    blocks = p[:, :1200].reshape(-1, BLOCKS, 100)
    az = packet_azimuths_deg(p)
    ret = np.ascontiguousarray(blocks[..., 4:]).reshape(-1, BLOCKS, FIRINGS_PER_BLOCK, LASERS, 3)
    dist = (ret[..., 0].astype(np.float64) + 256.0 * ret[..., 1]) * DISTANCE_M
    refl = ret[..., 2].astype(np.float32)
    firing_us = (np.arange(FIRINGS_PER_BLOCK)[:, None] * FIRING_US + np.arange(LASERS)[None, :] * LASER_US)
    azimuth = np.mod(az[..., None, None] + _block_azimuth_gap(az, dual)[..., None, None] * firing_us / BLOCK_US,
                     360.0)
    block_slot = np.arange(BLOCKS) // 2 if dual else np.arange(BLOCKS)
    t_us = (_unwrapped_offsets_us(p)[:, None, None, None] + block_slot[None, :, None, None] * BLOCK_US
            + firing_us[None, None])
    keep = dist > 0
    if dual:
        keep[:, 1::2] &= dist[:, 1::2] != dist[:, 0::2]
    elev = np.deg2rad(np.asarray(ELEVATION_DEG, np.float64))
    elev_b = np.broadcast_to(elev, dist.shape)[keep]
    r, a = dist[keep], np.deg2rad(azimuth[keep])
    xy = r * np.cos(elev_b)
    dz = np.broadcast_to(np.asarray(VERTICAL_CORRECTION_MM, np.float64) * 1e-3, dist.shape)[keep]
    pts = np.stack((xy * np.cos(a), -xy * np.sin(a), r * np.sin(elev_b) + dz), axis=1)
    ring = np.broadcast_to(np.asarray(RING, np.uint8), dist.shape)[keep]
    pidx = np.broadcast_to(np.arange(p.shape[0])[:, None, None, None], dist.shape)[keep]
    return VelodyneReturns(pts.astype(np.float32), refl[keep], ring.copy(), azimuth[keep].astype(np.float32),
                           t_us[keep] * 1e-6, pidx.astype(np.int64))


def _unwrapped_offsets_us(p: NDArray[np.uint8]) -> NDArray[np.float64]:
    """(P,) packet timestamps relative to the first one [us], unwrapping the hourly roll-over."""
    ts = packet_timestamps_us(p)
    step = np.diff(ts)
    step = np.where(step < -HOUR_US // 2, step + HOUR_US, step)
    return np.concatenate(([0.0], np.cumsum(step, dtype=np.float64)))


def _empty() -> VelodyneReturns:
    return VelodyneReturns(np.zeros((0, 3), np.float32), np.zeros(0, np.float32), np.zeros(0, np.uint8),
                           np.zeros(0, np.float32), np.zeros(0, np.float64), np.zeros(0, np.int64))


def split_revolutions(azimuth_deg: NDArray[np.floating]) -> list[slice]:
    """Split a sequence in acquisition order into revolutions where the azimuth wraps past 0 deg.

    Pass each packet's first-block azimuth (``packet_azimuths_deg(p)[:, 0]``) to split packets, as the
    ROS driver does (a revolution is every packet from one wrap to the next, so the cut falls on a
    packet boundary), or :attr:`VelodyneReturns.azimuth_deg` to cut exactly at 0 deg between returns.
    A new revolution starts where the azimuth drops by more than 180 deg from the previous entry
    (small backward steps do not split). The first and last slices may be partial revolutions; they
    are returned like the others and the caller decides.

    :param azimuth_deg: (N,) azimuths in [0, 360) [deg], in acquisition order.
    :returns: consecutive slices covering ``0 .. N``; an empty list for N = 0.
    """
    a = np.asarray(azimuth_deg, np.float64).ravel()
    if a.size == 0:
        return []
    starts = np.concatenate(([0], np.flatnonzero(np.diff(a) < -180.0) + 1, [a.size]))
    return [slice(int(s), int(e)) for s, e in zip(starts[:-1], starts[1:], strict=True)]
