"""Fetch the real test data that is not committed, through the ordinary package clients; idempotent.

    python scripts/fetch_data.py               # what the tests need: Middlebury Aloe from Debian opencv-doc
    python scripts/fetch_data.py --fixtures    # also re-extract the committed fixtures and check them
    python scripts/fetch_data.py --ascii-pcd F # write every 10th real VLP-16 point as an ASCII PCD (PCL's input)

Data lands in ``.cache/tta-data/`` (git-ignored; ``TTA_DATA_CACHE`` overrides it). Every file is
checked against its sha256; a file already there with the right hash is not fetched again. Needs
``apt-get`` and ``dpkg-deb`` (Debian) for the Debian packages and ``pip`` for the laspy sdist; it runs
``apt-get update`` once if ``apt-get download`` fails on a fresh machine. Exit status 0 when every
requested file is there, 1 otherwise (the reason is logged).
"""

from __future__ import annotations

import argparse
import gzip
import hashlib
import logging
import os
import subprocess
import sys
import tarfile
import tempfile
from dataclasses import dataclass
from pathlib import Path

from services.runtime import setup_logging

REPO = Path(__file__).resolve().parents[1]
CACHE = Path(os.environ.get("TTA_DATA_CACHE", REPO / ".cache" / "tta-data"))
FIXTURES = REPO / "tests" / "data" / "real"
log = logging.getLogger("fetch_data")


@dataclass(frozen=True)
class DebFile:
    """A file inside a Debian package (arch ``all``): unpacked from the .deb, never installed."""

    package: str
    member: str
    """Path inside the package, as ``dpkg-deb --fsys-tarfile`` lists it."""
    sha256: str


OPENCV_DOC = "./usr/share/doc/opencv-doc/examples/data/"
ALOE = tuple(DebFile("opencv-doc", OPENCV_DOC + name, digest) for name, digest in (
    ("aloeL.jpg", "cce5736808efe80d9f04b118dbb978c344d4345672b332718c3e039a3eeb8eee"),
    ("aloeR.jpg", "9b23100df31a846bc6e6a6545563b2b4120b948c9835c7d36cde00af77f4503e"),
    ("aloeGT.png", "39ce4f3cb48d797d1091c5152f93361d8104298c337f8a1c134d87dda3442c04"),
))
VLP16_RAWLOG = DebFile("mrpt-common", "./usr/share/mrpt/datasets/test_velodyne_VLP16.rawlog",
                       "d6f758987229c92b91df85ea33934495b7c886b7bd5767f2ed4b855eee2284dd")
VLP16_RUN = (138, 75 * 1206, "ef3a83bd4e4293a0d3ef7a57751362a274ca1f39d4b64b2cca244e3537034e9e")
LASPY_SDIST = ("laspy==2.7.0", "laspy-2.7.0/tests/data/file_with_both_wkt_and_geotiff_vlrs.las",
               "58bc14d3268eecf5f286d463b2de4d99e1d045bb6e0f626827d9c2f0ee6053c8")


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def have(path: Path, digest: str) -> bool:
    return path.is_file() and sha256(path) == digest


def _run(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    log.info("running %s", " ".join(cmd))
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=600, check=False)


def apt_download(package: str, into: Path) -> Path:
    """``apt-get download PACKAGE`` into ``into`` (``apt-get update`` first if it fails); the .deb path."""
    into.mkdir(parents=True, exist_ok=True)
    for attempt in range(2):
        out = _run(["apt-get", "download", package], into)
        debs = sorted(into.glob(f"{package}_*.deb"))
        if out.returncode == 0 and debs:
            return debs[-1]
        if attempt == 0:
            log.info("apt-get download failed (%s); running apt-get update", out.stderr.strip()[-200:])
            _run(["apt-get", "update", "-qq"], into)
    raise RuntimeError(f"apt-get download {package} failed: {out.stderr.strip()[-400:]}")


def extract_deb(deb: Path, members: dict[str, Path]) -> None:
    """Unpack ``members`` (inside-package path -> destination) from a .deb without installing it."""
    proc = subprocess.Popen(["dpkg-deb", "--fsys-tarfile", str(deb)], stdout=subprocess.PIPE)
    assert proc.stdout is not None
    todo = dict(members)
    with tarfile.open(fileobj=proc.stdout, mode="r|") as tar:
        for info in tar:
            if info.name in todo and info.isfile():
                dest = todo.pop(info.name)
                dest.parent.mkdir(parents=True, exist_ok=True)
                src = tar.extractfile(info)
                assert src is not None
                dest.write_bytes(src.read())
                if not todo:
                    break
    proc.stdout.close()
    proc.kill()
    proc.wait()
    if todo:
        raise RuntimeError(f"{deb.name} holds none of {sorted(todo)}")


def fetch_deb_files(files: tuple[DebFile, ...], dest_dir: Path) -> list[Path]:
    """Each file into ``dest_dir/<basename>``, verified; the .deb is downloaded only if one is missing."""
    dests = [dest_dir / Path(f.member).name for f in files]
    missing = {f.member: d for f, d in zip(files, dests, strict=True) if not have(d, f.sha256)}
    if missing:
        with tempfile.TemporaryDirectory(dir=CACHE) as tmp:
            extract_deb(apt_download(files[0].package, Path(tmp)), missing)
    for f, d in zip(files, dests, strict=True):
        if not have(d, f.sha256):
            raise RuntimeError(f"{d} has sha256 {sha256(d)}, expected {f.sha256} ({f.package} changed?)")
    return dests


def aloe() -> list[Path]:
    """Middlebury 2006 Aloe (left, right, GT disparity) from Debian opencv-doc."""
    return fetch_deb_files(ALOE, CACHE / "opencv-doc")


def vlp16_fixture() -> Path:
    """The 75 raw VLP-16 packets (one revolution) from Debian mrpt-common, checked against the fixture."""
    rawlog = fetch_deb_files((VLP16_RAWLOG,), CACHE / "mrpt-common")[0]
    start, size, digest = VLP16_RUN
    run = gzip.decompress(rawlog.read_bytes())[start:start + size]
    if hashlib.sha256(run).hexdigest() != digest:
        raise RuntimeError(f"the packet run at byte {start} of {rawlog.name} changed (sha256 mismatch)")
    out = FIXTURES / "vlp16_75packets.bin"
    out.write_bytes(run)
    return out


def vlp16_pcap_fixture(packets: Path) -> Path:
    """The packets as a classic pcap, written by our own writer (host stamps = device stamps on the
    capture's hour, 2018-02-26 09:00 UTC, which puts the first packet at the rawlog's 09:24:21.085268)."""
    sys.path.insert(0, str(REPO))
    from common.kernels import velodyne
    from tools.readers.pcap import write_pcap

    p = velodyne.as_packets(packets.read_bytes())
    hour_ns = 1_519_635_600_000_000_000
    stamps = [hour_ns + int(t) * 1000 for t in velodyne.packet_timestamps_us(p)]
    out = FIXTURES / "vlp16_one_revolution.pcap"
    write_pcap(out, [bytes(row) for row in p], stamps)
    return out


def vlp16_ascii_pcd(packets: Path, out: Path) -> Path:
    """Every 10th return of the real revolution (x y z intensity) as an ASCII PCD with the sensor's
    mounting height as VIEWPOINT; PCL's ``pcl_convert_pcd_ascii_binary`` made the committed PCDs from it."""
    sys.path.insert(0, str(REPO))
    from common.kernels import velodyne

    r = velodyne.decode_packets(packets.read_bytes())
    p, i = r.points[::10], r.intensity[::10]
    head = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\n"
            f"TYPE F F F F\nCOUNT 1 1 1 1\nWIDTH {len(p)}\nHEIGHT 1\nVIEWPOINT 0 0 0.09 1 0 0 0\nPOINTS {len(p)}\n"
            "DATA ascii\n")
    rows = "".join(f"{float(a)!r} {float(b)!r} {float(c)!r} {float(d)!r}\n" for (a, b, c), d in zip(p, i, strict=True))
    out.write_text(head + rows)
    return out


def laspy_tile() -> Path:
    """The dense LAS 1.4 tile from the laspy 2.7.0 sdist (pip download), checked against the fixture."""
    spec, member, digest = LASPY_SDIST
    out = FIXTURES / Path(member).name
    if have(out, digest):
        return out
    with tempfile.TemporaryDirectory(dir=CACHE) as tmp:
        res = _run([sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--no-binary", ":all:", "-d", tmp,
                    spec], Path(tmp))
        sdists = list(Path(tmp).glob("*.tar.gz"))
        if res.returncode != 0 or not sdists:
            raise RuntimeError(f"pip download {spec} failed: {res.stderr.strip()[-400:]}")
        with tarfile.open(sdists[0]) as tar:
            src = tar.extractfile(member)
            assert src is not None
            out.write_bytes(src.read())
    if not have(out, digest):
        raise RuntimeError(f"{out} has sha256 {sha256(out)}, expected {digest}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fixtures", action="store_true", help="also re-extract and check the committed fixtures")
    ap.add_argument("--ascii-pcd", type=Path, metavar="FILE", help="write the ASCII PCD that PCL converted")
    a = ap.parse_args(argv)
    setup_logging()
    CACHE.mkdir(parents=True, exist_ok=True)
    if a.ascii_pcd:
        log.info("wrote %s", vlp16_ascii_pcd(FIXTURES / "vlp16_75packets.bin", a.ascii_pcd))
        return 0
    try:
        for path in aloe():
            log.info("ok %s", path)
        if a.fixtures:
            packets = vlp16_fixture()
            for path in (packets, vlp16_pcap_fixture(packets), laspy_tile()):
                log.info("ok %s (sha256 %s)", path, sha256(path))
    except (RuntimeError, OSError, subprocess.SubprocessError) as e:
        log.error("%s", e)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
