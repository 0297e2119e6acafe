"""Training data sets in their published folder layouts, read as images + label maps in OUR 13 classes.

Kinds (``tta train-segmenter --dataset KIND DIR``):

- ``table1``: ``images/`` + Table-1 colour-coded ``labels/`` (:mod:`tools.segmentation.data`; ``--data DIR``);
- ``rugd``: ``DIR/RUGD_frames-with-annotations/<seq>/<seq>_<frame>.png`` with colour-coded
  ``DIR/RUGD_annotations/<seq>/<seq>_<frame>.png``; colours are read from
  ``DIR/RUGD_annotations/RUGD_annotation-colormap.txt`` (lines ``<index> <name> <R> <G> <B>``) and mapped
  by class NAME (:data:`RUGD_TO_OURS`); splits by sequence as in the RUGD paper (:data:`RUGD_SPLITS`);
- ``rellis3d``: ``DIR/{train,val,test}.lst`` (lines ``<image> <label>``, relative to the list's folder or
  to its ``Rellis-3D/`` subfolder) naming ``Rellis-3D/<seq>/pylon_camera_node/frame*.jpg`` and
  single-channel id labels ``Rellis-3D/<seq>/pylon_camera_node_label_id/frame*.png``; ids are mapped
  by their ontology name (:data:`RELLIS_ONTOLOGY`, :data:`RELLIS_TO_OURS`). DIR may also be the
  ``Rellis-3D`` folder itself (lists inside it or beside it).

Classes mapped to ``None`` (void) and colours or ids outside the tables become 255 (ignored in the loss
and the metrics). Everything here is numpy + OpenCV (no torch); errors are :class:`ConfigError` naming
the file or folder. docs/segmentation.md, "Public off-road datasets", gives the tables' reasons.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cache, partial
from pathlib import Path
from typing import Final

import cv2
import numpy as np
from numpy.typing import NDArray

from common.classes import UNKNOWN, TerrainClass
from common.errors import ConfigError
from tools.segmentation import data

T = TerrainClass
KINDS: Final = ("table1", "rugd", "rellis3d")
SPLITS: Final = ("train", "val", "test")

Pair = tuple[Path, Path]
LabelReader = Callable[[Path], NDArray[np.uint8]]
#: Sorted 24-bit colour codes (R << 16 | G << 8 | B) and our class id of each.
ColourLut = tuple[NDArray[np.int32], NDArray[np.uint8]]

RUGD_FRAMES: Final = "RUGD_frames-with-annotations"
RUGD_ANNOTATIONS: Final = "RUGD_annotations"
RUGD_COLORMAP: Final = "RUGD_annotation-colormap.txt"

#: Sequences per split (Wigness et al., IROS 2019); a sequence in no list goes to train.
RUGD_SPLITS: Final[Mapping[str, tuple[str, ...]]] = {
    "train": ("park-2", "trail", "trail-3", "trail-4", "trail-6", "trail-9", "trail-10", "trail-11", "trail-12",
              "trail-14", "trail-15", "village"),
    "val": ("park-8", "trail-5"),
    "test": ("creek", "park-1", "trail-7", "trail-13"),
}

#: RUGD class name (as in the colormap file) -> our class; ``None``: ignored (255).
RUGD_TO_OURS: Final[Mapping[str, TerrainClass | None]] = {
    "void": None,
    "dirt": T.SMOOTH_ROAD,
    "sand": T.ROUGH_ROAD,
    "grass": T.LOW_GRASS,
    "tree": T.VEGETATION,
    "pole": T.OBJECTS,
    "water": T.MUD,
    "sky": T.SKY,
    "vehicle": T.VEHICLE,
    "container/generic-object": T.OBJECTS,
    "asphalt": T.ASPHALT_ROAD,
    "gravel": T.ROUGH_ROAD,
    "building": T.HOUSE,
    "mulch": T.ROUGH_ROAD,
    "rock-bed": T.VERY_ROUGH_ROAD,
    "log": T.OBJECTS,
    "bicycle": T.VEHICLE,
    "person": T.PERSON,
    "fence": T.OBJECTS,
    "bush": T.VEGETATION,
    "sign": T.OBJECTS,
    "rock": T.OBJECTS,
    "bridge": T.HOUSE,
    "concrete": T.PAVEMENT,
    "picnic-table": T.OBJECTS,
}

RELLIS_FOLDER: Final = "Rellis-3D"

#: RELLIS-3D ontology: label id (grey value of ``pylon_camera_node_label_id``) -> class name.
RELLIS_ONTOLOGY: Final[Mapping[int, str]] = {
    0: "void", 1: "dirt", 3: "grass", 4: "tree", 5: "pole", 6: "water", 7: "sky", 8: "vehicle", 9: "object",
    10: "asphalt", 12: "building", 15: "log", 17: "person", 18: "fence", 19: "bush", 23: "concrete",
    27: "barrier", 31: "puddle", 33: "mud", 34: "rubble",
}

#: Ids outside the published ontology that the dataset's own benchmark loaders (HRNet, GSCNN) fold into
#: grass (29, 30) and water (32).
RELLIS_EXTRA_IDS: Final[Mapping[int, str]] = {29: "grass", 30: "grass", 32: "water"}

#: RELLIS-3D class name -> our class; ``None``: ignored (255).
RELLIS_TO_OURS: Final[Mapping[str, TerrainClass | None]] = {
    "void": None,
    "dirt": T.SMOOTH_ROAD,
    "grass": T.LOW_GRASS,
    "tree": T.VEGETATION,
    "pole": T.OBJECTS,
    "water": T.MUD,
    "sky": T.SKY,
    "vehicle": T.VEHICLE,
    "object": T.OBJECTS,
    "asphalt": T.ASPHALT_ROAD,
    "building": T.HOUSE,
    "log": T.OBJECTS,
    "person": T.PERSON,
    "fence": T.OBJECTS,
    "bush": T.VEGETATION,
    "concrete": T.PAVEMENT,
    "barrier": T.OBJECTS,
    "puddle": T.MUD,
    "mud": T.MUD,
    "rubble": T.VERY_ROUGH_ROAD,
}


@dataclass(frozen=True, slots=True)
class Layout:
    """One data set on disk: (image, label) pairs per split and how a label file becomes our class ids.

    ``splits`` holds the splits this copy declares (a RUGD split may be empty if its sequences are not
    there; a RELLIS-3D split exists when its list file does); ``where`` says where each came from, for
    messages. ``video``: consecutive frames at camera resolution (RUGD, RELLIS-3D), so a limit takes
    frames spread over the split rather than the first ones.
    """

    kind: str
    root: Path
    splits: Mapping[str, tuple[Pair, ...]]
    read_labels: LabelReader
    where: Mapping[str, str] = field(default_factory=dict)
    video: bool = False

    def has(self, split: str) -> bool:
        return split in self.splits

    def pairs(self, split: str) -> list[Pair]:
        """The split's pairs; raises ConfigError naming the split when it is missing or empty."""
        if split not in self.splits:
            raise ConfigError(f"{self.root}: this {self.kind} data set has no {split!r} split")
        if not self.splits[split]:
            raise ConfigError(f"{self.root}: {self.kind} split {split!r} is empty ({self.where.get(split, '')})")
        return list(self.splits[split])


def open_layout(kind: str, root: Path) -> Layout:
    """The data set of ``kind`` (one of :data:`KINDS`) under ``root``; raises ConfigError when unusable."""
    if kind not in _OPENERS:
        raise ConfigError(f"unknown data set kind {kind!r}; expected one of {', '.join(KINDS)}")
    if not root.is_dir():
        raise ConfigError(f"{root}: no such folder")
    return _OPENERS[kind](root)


def load(layout: Layout, split: str, limit: int | None = None,
         size: tuple[int, int] | None = None) -> tuple[list[NDArray[np.uint8]], list[NDArray[np.uint8]]]:
    """Images (H, W, 3) uint8 RGB and label maps (H, W) uint8 of our class ids of one split, in memory.

    :param limit: at most this many pairs (the first ones; spread evenly over the split for video sets).
    :param size: (H, W) [px] to resize both to (area for images, nearest for labels); ``None``: as stored.
    :raises ConfigError: a missing or empty split, an unreadable file, a label of another size than its image.
    """
    ps = _take(layout.pairs(split), limit, layout.video)
    images, labels = [], []
    for img_path, lab_path in ps:
        rgb, lab = data.read_rgb(img_path), layout.read_labels(lab_path)
        if rgb.shape[:2] != lab.shape:
            raise ConfigError(f"{lab_path}: label {lab.shape} differs in size from image {img_path} {rgb.shape[:2]}")
        images.append(rgb if size is None else _resize(rgb, size, cv2.INTER_AREA))
        labels.append(lab if size is None else _resize(lab, size, cv2.INTER_NEAREST))
    return images, labels


def _take(ps: list[Pair], limit: int | None, spread: bool) -> list[Pair]:
    if limit is None or limit >= len(ps):
        return ps
    if not spread:
        return ps[:limit]
    return [ps[int(i)] for i in np.linspace(0, len(ps) - 1, max(limit, 0)).round()]


def _resize(a: NDArray[np.uint8], size: tuple[int, int], interpolation: int) -> NDArray[np.uint8]:
    h, w = size
    return a if a.shape[:2] == (h, w) else np.asarray(cv2.resize(a, (w, h), interpolation=interpolation), np.uint8)


# --- table1 -------------------------------------------------------------------------------------------------


def table1(root: Path) -> Layout:
    """``images/`` + ``labels/`` (Table-1 colours): train, and val / test where ``root/val`` / ``root/test`` exist."""
    splits = {s: tuple(data.pairs(root, s)) for s in SPLITS if s == "train" or (root / s).is_dir()}
    return Layout("table1", root, splits, data.read_labels)


# --- RUGD ---------------------------------------------------------------------------------------------------


def rugd(root: Path) -> Layout:
    """The RUGD layout under ``root``, split by sequence (:data:`RUGD_SPLITS`)."""
    frames, annotations = root / RUGD_FRAMES, root / RUGD_ANNOTATIONS
    for d in (frames, annotations):
        if not d.is_dir():
            raise ConfigError(f"{d}: no such folder (RUGD layout: {RUGD_FRAMES}/ and {RUGD_ANNOTATIONS}/)")
    lut = rugd_lut(read_rugd_colormap(annotations / RUGD_COLORMAP))
    by_split: dict[str, list[Pair]] = {s: [] for s in SPLITS}
    for seq in sorted(p for p in frames.iterdir() if p.is_dir()):
        by_split[rugd_split(seq.name)] += _rugd_sequence_pairs(seq, annotations / seq.name)
    where = {s: f"sequences {', '.join(RUGD_SPLITS[s])} under {frames}" for s in SPLITS}
    return Layout("rugd", root, {s: tuple(p) for s, p in by_split.items()}, partial(rugd_labels, lut=lut),
                  where, video=True)


def rugd_split(sequence: str) -> str:
    """The split of a RUGD sequence; sequences the paper does not list go to train."""
    return next((s for s in SPLITS if sequence in RUGD_SPLITS[s]), "train")


def _rugd_sequence_pairs(seq: Path, labels: Path) -> list[Pair]:
    out = []
    for img in sorted(p for p in seq.iterdir() if p.suffix.lower() == ".png"):
        lab = labels / img.name
        if not lab.is_file():
            raise ConfigError(f"{img}: no annotation {lab}")
        out.append((img, lab))
    return out


def read_rugd_colormap(path: Path) -> dict[tuple[int, int, int], str]:
    """``<index> <name> <R> <G> <B>`` lines -> {(R, G, B): name}; raises ConfigError naming the file."""
    if not path.is_file():
        raise ConfigError(f"{path}: no RUGD colormap file")
    colours: dict[tuple[int, int, int], str] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 5 or not all(p.isdigit() and int(p) < 256 for p in parts[2:]):
            raise ConfigError(f"{path}:{n}: expected '<index> <name> <R> <G> <B>', got {line!r}")
        colours[(int(parts[2]), int(parts[3]), int(parts[4]))] = parts[1]
    if not colours:
        raise ConfigError(f"{path}: no colours")
    return colours


def rugd_lut(colours: Mapping[tuple[int, int, int], str]) -> ColourLut:
    """The colour -> our class table of a colormap; raises ConfigError for a name with no mapping."""
    unknown = sorted(set(colours.values()) - set(RUGD_TO_OURS))
    if unknown:
        raise ConfigError(f"RUGD colormap: no mapping to our classes for {unknown}; known: {sorted(RUGD_TO_OURS)}")
    items = sorted(((r << 16) | (g << 8) | b, _id(RUGD_TO_OURS[name])) for (r, g, b), name in colours.items())
    return np.array([c for c, _ in items], np.int32), np.array([i for _, i in items], np.uint8)


def rugd_labels(path: Path, lut: ColourLut) -> NDArray[np.uint8]:
    """A RUGD colour-coded annotation -> (H, W) our class ids; colours not in the colormap give 255."""
    rgb = data.read_rgb(path)
    code = (rgb[..., 0].astype(np.int32) << 16) | (rgb[..., 1].astype(np.int32) << 8) | rgb[..., 2]
    keys, ids = lut
    i = np.minimum(np.searchsorted(keys, code), len(keys) - 1)
    return np.where(keys[i] == code, ids[i], np.uint8(UNKNOWN)).astype(np.uint8)


# --- RELLIS-3D ----------------------------------------------------------------------------------------------


def rellis3d(root: Path) -> Layout:
    """The RELLIS-3D image layout under ``root`` (or ``root`` = the ``Rellis-3D`` folder), split by its lists."""
    homes = (root,) if (root / RELLIS_FOLDER).is_dir() else (root, root.parent)
    lists = {s: next((h / f"{s}.lst" for h in homes if (h / f"{s}.lst").is_file()), None) for s in SPLITS}
    found = {s: p for s, p in lists.items() if p is not None}
    if not found:
        raise ConfigError(f"{root}: no RELLIS-3D split list ({', '.join(f'{s}.lst' for s in SPLITS)}) in "
                          f"{' or '.join(str(h) for h in homes)}")
    splits = {s: tuple(read_rellis_list(p, (p.parent, p.parent / RELLIS_FOLDER, root))) for s, p in found.items()}
    return Layout("rellis3d", root, splits, rellis_labels, {s: str(p) for s, p in found.items()}, video=True)


def read_rellis_list(path: Path, bases: tuple[Path, ...]) -> list[Pair]:
    """``<image> <label>`` lines, each path taken under the first of ``bases`` where the image exists."""
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 2:
            raise ConfigError(f"{path}:{n}: expected '<image path> <label path>', got {line!r}")
        base = next((b for b in bases if (b / parts[0]).is_file()), None)
        if base is None:
            raise ConfigError(f"{path}:{n}: image {parts[0]} not found under {', '.join(str(b) for b in bases)}")
        if not (base / parts[1]).is_file():
            raise ConfigError(f"{path}:{n}: label {base / parts[1]} not found")
        out.append((base / parts[0], base / parts[1]))
    return out


@cache
def rellis_lut() -> NDArray[np.uint8]:
    """(256,) uint8: RELLIS-3D label id -> our class id (255 for void and ids outside the ontology)."""
    lut = np.full(256, UNKNOWN, np.uint8)
    for rid, name in {**RELLIS_ONTOLOGY, **RELLIS_EXTRA_IDS}.items():
        lut[rid] = _id(RELLIS_TO_OURS[name])
    lut.setflags(write=False)  # built once, shared
    return lut


def rellis_labels(path: Path) -> NDArray[np.uint8]:
    """A RELLIS-3D id label (8-bit grey PNG) -> (H, W) our class ids; raises ConfigError naming the file."""
    ids = data.read_image(path, cv2.IMREAD_UNCHANGED)
    if ids.ndim == 3 and ids.shape[2] >= 3 and np.array_equal(ids[..., 0], ids[..., 1]) \
            and np.array_equal(ids[..., 0], ids[..., 2]):
        ids = ids[..., 0]
    if ids.ndim != 2 or ids.dtype != np.uint8:
        raise ConfigError(f"{path}: expected a single-channel 8-bit id image (pylon_camera_node_label_id), "
                          f"got {ids.dtype} {ids.shape}")
    return np.ascontiguousarray(rellis_lut()[np.asarray(ids, np.uint8)])


def _id(c: TerrainClass | None) -> int:
    return UNKNOWN if c is None else int(c)


_OPENERS: Final[Mapping[str, Callable[[Path], Layout]]] = {"table1": table1, "rugd": rugd, "rellis3d": rellis3d}
