"""Classic libpcap captures of a Velodyne VLP-16: UDP data packets (port 2368) -> one Scan per revolution.

Supported: the classic pcap container (magic ``a1b2c3d4`` for microsecond or ``a1b23c4d`` for
nanosecond stamps, either byte order) with link types Ethernet (1, optionally one 802.1Q VLAN tag),
Linux cooked capture (113) and raw IPv4 (101); IPv4 / UDP, unfragmented. pcapng is refused with a
clear error. A revolution is every packet from one azimuth wrap to the next (the ROS driver's
convention: the cut falls on a packet boundary); the first and the last may be partial.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import BinaryIO

import numpy as np

from common.errors import InvalidInput
from common.kernels import velodyne
from tools.readers.scan import Scan

MAGIC_US, MAGIC_NS, MAGIC_PCAPNG = 0xA1B2C3D4, 0xA1B23C4D, 0x0A0D0D0A
LINKTYPE_ETHERNET, LINKTYPE_RAW, LINKTYPE_LINUX_SLL = 1, 101, 113
ETHERTYPE_IPV4, ETHERTYPE_VLAN = 0x0800, 0x8100
IPPROTO_UDP = 17


def _header(f: BinaryIO, path: Path) -> tuple[str, int, int]:
    """Byte order (``<``/``>``), ns per stamp fraction unit, link type."""
    head = f.read(24)
    if len(head) < 24:
        raise InvalidInput(str(path), f"{len(head)} bytes is too short for a pcap header", "format")
    for order in "<>":
        magic = struct.unpack(order + "I", head[:4])[0]
        if magic in (MAGIC_US, MAGIC_NS):
            linktype = struct.unpack(order + "I", head[20:24])[0] & 0x0FFFFFFF
            if linktype not in (LINKTYPE_ETHERNET, LINKTYPE_RAW, LINKTYPE_LINUX_SLL):
                raise InvalidInput(str(path), f"link type {linktype} is not supported (Ethernet 1, Linux SLL 113, "
                                   "raw IPv4 101)", "format")
            return order, 1000 if magic == MAGIC_US else 1, linktype
        if magic == MAGIC_PCAPNG:
            raise InvalidInput(str(path), "pcapng is not supported; convert it with 'editcap -F pcap IN OUT'", "format")
    raise InvalidInput(str(path), f"not a pcap file (magic {head[:4].hex()})", "format")


def _ip_payload(frame: bytes, linktype: int) -> bytes | None:
    """The IPv4 packet inside a link-layer frame, or None if the frame carries something else."""
    if linktype == LINKTYPE_RAW:
        return frame
    if linktype == LINKTYPE_ETHERNET:
        off, ethertype = 14, int.from_bytes(frame[12:14], "big") if len(frame) >= 14 else 0
        if ethertype == ETHERTYPE_VLAN and len(frame) >= 18:
            off, ethertype = 18, int.from_bytes(frame[16:18], "big")
    else:  # LINKTYPE_LINUX_SLL
        off, ethertype = 16, int.from_bytes(frame[14:16], "big") if len(frame) >= 16 else 0
    return frame[off:] if ethertype == ETHERTYPE_IPV4 else None


def _udp_payload(ip: bytes, port: int) -> bytes | None:
    """The payload of an unfragmented IPv4/UDP datagram to ``port``, else None."""
    if len(ip) < 20 or ip[0] >> 4 != 4 or ip[9] != IPPROTO_UDP:
        return None
    if int.from_bytes(ip[6:8], "big") & 0x3FFF:  # more-fragments flag or a fragment offset
        return None
    udp = ip[(ip[0] & 0x0F) * 4:]
    if len(udp) < 8 or int.from_bytes(udp[2:4], "big") != port:
        return None
    return udp[8:int.from_bytes(udp[4:6], "big")]


def udp_payloads(path: Path, port: int = velodyne.DATA_PORT) -> Iterator[tuple[int, bytes]]:
    """``(capture stamp [ns], payload)`` of every UDP datagram to ``port`` in a pcap file."""
    with path.open("rb") as f:
        order, frac_ns, linktype = _header(f, path)
        record = struct.Struct(order + "IIII")
        while head := f.read(16):
            if len(head) < 16:
                raise InvalidInput(str(path), "truncated record header at the end of the file", "format")
            sec, frac, incl, _orig = record.unpack(head)
            frame = f.read(incl)
            if len(frame) < incl:
                raise InvalidInput(str(path), f"truncated record: {len(frame)} of {incl} bytes", "format")
            ip = _ip_payload(frame, linktype)
            payload = None if ip is None else _udp_payload(ip, port)
            if payload is not None:
                yield sec * 1_000_000_000 + frac * frac_ns, payload


def _scan(path: Path, packets: list[bytes], stamps: list[int]) -> Scan:
    try:
        ret = velodyne.decode_packets(b"".join(packets))
    except InvalidInput as e:
        raise InvalidInput(str(path), f"in the revolution captured at {stamps[0]} ns: {e}", e.kind) from e
    return Scan(ret.points, np.eye(4), "lidar", stamps[0], path.stem, "velodyne", ret.intensity, ret.ring,
                ret.time_offset_s)


def read_pcap(path: Path) -> Iterator[Scan]:
    """One Scan per VLP-16 revolution (frame ``velodyne``; stamp = capture time of its first packet).

    Datagrams on port 2368 that are not 1206 bytes long are skipped.

    :raises InvalidInput: on a malformed file, a bad data packet, or a file without any data packet.
    """
    packets: list[bytes] = []
    stamps: list[int] = []
    last_azimuth = -1.0
    seen = 0
    for stamp, payload in udp_payloads(path):
        if len(payload) != velodyne.PACKET_SIZE:
            continue
        seen += 1
        azimuth = int.from_bytes(payload[2:4], "little") / 100.0
        if packets and azimuth < last_azimuth - 180.0:
            yield _scan(path, packets, stamps)
            packets, stamps = [], []
        packets.append(payload)
        stamps.append(stamp)
        last_azimuth = azimuth
    if not seen:
        raise InvalidInput(str(path), f"no {velodyne.PACKET_SIZE}-byte UDP packets to port {velodyne.DATA_PORT}",
                           "empty")
    yield _scan(path, packets, stamps)


def write_pcap(path: Path, payloads: Iterable[bytes], stamps_ns: Iterable[int], port: int = velodyne.DATA_PORT,
               src_ip: bytes = bytes((192, 168, 1, 201)), dst_ip: bytes = bytes((255, 255, 255, 255))) -> None:
    """Write UDP payloads as a classic microsecond pcap (Ethernet / IPv4 / UDP), as a VLP-16 sends them.

    The addresses only label the frames (the sensor's factory defaults); nothing is sent anywhere.
    """
    with path.open("wb") as f:
        f.write(struct.pack("<IHHiIII", MAGIC_US, 2, 4, 0, 0, 65535, LINKTYPE_ETHERNET))
        for payload, stamp in zip(payloads, stamps_ns, strict=True):
            udp = struct.pack(">HHHH", port, port, 8 + len(payload), 0) + payload
            ip = struct.pack(">BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0x4000, 64, IPPROTO_UDP, 0, src_ip, dst_ip)
            ip = ip[:10] + _ip_checksum(ip).to_bytes(2, "big") + ip[12:]
            eth = b"\xff" * 6 + bytes.fromhex("60768800002a") + ETHERTYPE_IPV4.to_bytes(2, "big")
            frame = eth + ip + udp
            f.write(struct.pack("<IIII", stamp // 1_000_000_000, stamp % 1_000_000_000 // 1000, len(frame),
                                len(frame)))
            f.write(frame)


def _ip_checksum(header: bytes) -> int:
    total = int(sum(struct.unpack(f">{len(header) // 2}H", header)))
    while total >> 16:
        total = (total & 0xFFFF) + (total >> 16)
    return ~total & 0xFFFF
