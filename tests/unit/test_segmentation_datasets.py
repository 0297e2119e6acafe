"""RUGD and RELLIS-3D in their published layouts (tiny fixtures written here): pairs per split, labels in our
classes pixel for pixel, bad input as ConfigError naming the path, and `tta train-segmenter --dataset`."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from common.classes import N_CLASSES, UNKNOWN, colorize
from common.classes import TerrainClass as T
from common.errors import ConfigError
from tools.segmentation import data, datasets
from tools.segmentation.datasets import (
    RELLIS_ONTOLOGY,
    RELLIS_TO_OURS,
    RUGD_SPLITS,
    RUGD_TO_OURS,
    load,
    open_layout,
    rugd_split,
)

#: The 25 names of the published RUGD colormap file, in its order.
RUGD_PUBLISHED_NAMES = ("void", "dirt", "sand", "grass", "tree", "pole", "water", "sky", "vehicle",
                        "container/generic-object", "asphalt", "gravel", "building", "mulch", "rock-bed", "log",
                        "bicycle", "person", "fence", "bush", "sign", "rock", "bridge", "concrete", "picnic-table")

#: A handful of RUGD classes with the colours of the published file (the fixture's colormap).
RUGD_FIXTURE_COLOURS = {"void": (0, 0, 0), "dirt": (108, 64, 20), "grass": (0, 102, 0), "sky": (0, 0, 255),
                        "rock-bed": (102, 102, 0), "concrete": (101, 101, 11), "rock": (153, 204, 255)}
UNMAPPED_RGB = (1, 2, 3)  # in no colormap: must become 255

#: One label row of colours and the class ids it must give (void and an unmapped colour: 255).
RUGD_ROW = [("dirt", T.SMOOTH_ROAD), ("grass", T.LOW_GRASS), ("sky", T.SKY), ("rock-bed", T.VERY_ROUGH_ROAD),
            ("concrete", T.PAVEMENT), ("rock", T.OBJECTS), ("void", UNKNOWN), ("unmapped", UNKNOWN)]


def write_png(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1]) if rgb.ndim == 3 else rgb)


def rugd_label(h: int, w: int) -> np.ndarray:
    """(h, w, 3): column block k shows RUGD_ROW[k]'s colour."""
    colours = [RUGD_FIXTURE_COLOURS.get(name, UNMAPPED_RGB) for name, _ in RUGD_ROW]
    cols = np.arange(w) * len(colours) // w
    return np.broadcast_to(np.asarray(colours, np.uint8)[cols], (h, w, 3)).copy()


def rugd_expected(h: int, w: int) -> np.ndarray:
    ids = np.asarray([int(c) for _, c in RUGD_ROW], np.uint8)
    return np.broadcast_to(ids[np.arange(w) * len(RUGD_ROW) // w], (h, w)).copy()


def write_colormap(root: Path, names: list[str] | None = None) -> Path:
    names = list(RUGD_FIXTURE_COLOURS) if names is None else names
    path = root / "RUGD_annotations" / "RUGD_annotation-colormap.txt"
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [f"{RUGD_PUBLISHED_NAMES.index(n) if n in RUGD_PUBLISHED_NAMES else 99} {n} "
             f"{' '.join(str(v) for v in RUGD_FIXTURE_COLOURS.get(n, (9, 9, 9)))}" for n in names]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_rugd(root: Path, frames: dict[str, int], h: int = 8, w: int = 12) -> None:
    """RUGD layout: ``frames[seq]`` frames per sequence; frame k of all is filled with grey 10 * k."""
    write_colormap(root)
    k = 0
    for seq, n in frames.items():
        for i in range(n):
            name = f"{seq}_{i * 5:05d}.png"
            write_png(root / "RUGD_frames-with-annotations" / seq / name, np.full((h, w, 3), 10 * k, np.uint8))
            write_png(root / "RUGD_annotations" / seq / name, rugd_label(h, w))
            k += 1


RELLIS_IDS = [0, 1, 3, 4, 7, 10, 23, 31, 33, 34, 29, 2, 200]  # 2 and 200 are outside the ontology
RELLIS_EXPECTED = [UNKNOWN, T.SMOOTH_ROAD, T.LOW_GRASS, T.VEGETATION, T.SKY, T.ASPHALT_ROAD, T.PAVEMENT, T.MUD,
                   T.MUD, T.VERY_ROUGH_ROAD, T.LOW_GRASS, UNKNOWN, UNKNOWN]


def rellis_ids(h: int, w: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(RELLIS_IDS, np.uint8)[np.arange(w) * len(RELLIS_IDS) // w], (h, w)).copy()


def write_rellis_frame(folder: Path, seq: str, i: int, h: int = 8, w: int = 13) -> tuple[str, str]:
    """One frame under ``folder`` (the Rellis-3D folder); returns (image, label) relative to it."""
    stem = f"frame{i:06d}-1581624652_{i:03d}"
    img, lab = f"{seq}/pylon_camera_node/{stem}.jpg", f"{seq}/pylon_camera_node_label_id/{stem}.png"
    write_png(folder / img, np.full((h, w, 3), 100, np.uint8))
    write_png(folder / lab, rellis_ids(h, w))
    return img, lab


def write_rellis(root: Path) -> dict[str, list[tuple[Path, Path]]]:
    """``root/Rellis-3D`` with train.lst relative to root and val.lst relative to Rellis-3D; no test.lst."""
    folder = root / "Rellis-3D"
    train = [write_rellis_frame(folder, "00000", i) for i in range(3)]
    val = [write_rellis_frame(folder, "00004", i) for i in range(2)]
    (root / "train.lst").write_text("".join(f"Rellis-3D/{i} Rellis-3D/{lab}\n" for i, lab in train))
    (root / "val.lst").write_text("".join(f"{i} {lab}\n" for i, lab in val) + "\n")
    return {"train": [(folder / i, folder / lab) for i, lab in train],
            "val": [(folder / i, folder / lab) for i, lab in val]}


# --- mapping tables -----------------------------------------------------------------------------------------


def test_mapping_tables_cover_every_published_class_and_nothing_else() -> None:
    assert set(RUGD_TO_OURS) == set(RUGD_PUBLISHED_NAMES)
    assert set(RELLIS_TO_OURS) == set(RELLIS_ONTOLOGY.values())
    assert RUGD_TO_OURS["void"] is None and RELLIS_TO_OURS["void"] is None
    assert all(c is None or 0 <= c < N_CLASSES for c in [*RUGD_TO_OURS.values(), *RELLIS_TO_OURS.values()])


def test_rugd_sequences_split_as_in_the_paper_and_unlisted_ones_train() -> None:
    assert rugd_split("park-8") == "val" and rugd_split("trail-13") == "test" and rugd_split("village") == "train"
    assert rugd_split("some-new-sequence") == "train"
    listed = [s for seqs in RUGD_SPLITS.values() for s in seqs]
    assert len(listed) == len(set(listed)) == 18


# --- RUGD ---------------------------------------------------------------------------------------------------


def test_rugd_pairs_per_split_follow_the_sequences(tmp_path: Path) -> None:
    write_rugd(tmp_path, {"trail": 2, "park-8": 1, "creek": 1, "my-extra": 1})
    layout = open_layout("rugd", tmp_path)
    frames, ann = tmp_path / "RUGD_frames-with-annotations", tmp_path / "RUGD_annotations"
    names = {"train": ["my-extra/my-extra_00000.png", "trail/trail_00000.png", "trail/trail_00005.png"],
             "val": ["park-8/park-8_00000.png"], "test": ["creek/creek_00000.png"]}
    for split, rel in names.items():
        assert layout.pairs(split) == [(frames / r, ann / r) for r in rel], split
    assert layout.video


def test_rugd_labels_map_by_name_pixel_for_pixel_unmapped_and_void_to_255(tmp_path: Path) -> None:
    write_rugd(tmp_path, {"trail": 1})
    images, labels = load(open_layout("rugd", tmp_path), "train")
    assert images[0].shape == (8, 12, 3) and labels[0].dtype == np.uint8
    np.testing.assert_array_equal(labels[0], rugd_expected(8, 12))


def test_rugd_colours_come_from_the_colormap_file_not_from_the_code(tmp_path: Path) -> None:
    write_rugd(tmp_path, {"trail": 1})
    cm = tmp_path / "RUGD_annotations" / "RUGD_annotation-colormap.txt"
    cm.write_text("0 void 0 0 0\n3 grass 108 64 20\n")  # "dirt"'s published colour, here named grass
    _, labels = load(open_layout("rugd", tmp_path), "train")
    assert np.all(labels[0][:, :2] == T.LOW_GRASS)  # the first block shows (108, 64, 20)
    assert np.all(labels[0][:, 2:] == UNKNOWN)  # the other colours are not in this colormap


def test_rugd_limit_spreads_over_the_video_and_size_resizes(tmp_path: Path) -> None:
    write_rugd(tmp_path, {"trail": 5})
    images, labels = load(open_layout("rugd", tmp_path), "train", limit=3, size=(4, 6))
    assert [int(im[0, 0, 0]) for im in images] == [0, 20, 40]  # frames 0, 2, 4 of 5
    assert images[0].shape == (4, 6, 3) and labels[0].shape == (4, 6)
    assert set(np.unique(labels[0])) <= set(np.unique(rugd_expected(8, 12)))  # nearest: no blended ids


def test_rugd_missing_colormap_is_an_error_naming_it(tmp_path: Path) -> None:
    write_rugd(tmp_path, {"trail": 1})
    cm = tmp_path / "RUGD_annotations" / "RUGD_annotation-colormap.txt"
    cm.unlink()
    with pytest.raises(ConfigError, match=re.escape(str(cm))):
        open_layout("rugd", tmp_path)


def test_rugd_colormap_with_a_name_we_cannot_map_is_an_error(tmp_path: Path) -> None:
    write_rugd(tmp_path, {"trail": 1})
    write_colormap(tmp_path, ["void", "lava"])
    with pytest.raises(ConfigError, match="lava"):
        open_layout("rugd", tmp_path)


def test_rugd_malformed_colormap_line_is_an_error_naming_the_line(tmp_path: Path) -> None:
    write_rugd(tmp_path, {"trail": 1})
    cm = tmp_path / "RUGD_annotations" / "RUGD_annotation-colormap.txt"
    cm.write_text("0 void 0 0 0\n1 dirt 108 64\n")
    with pytest.raises(ConfigError, match=re.escape(f"{cm}:2")):
        open_layout("rugd", tmp_path)


def test_rugd_label_of_another_size_is_an_error_naming_it(tmp_path: Path) -> None:
    write_rugd(tmp_path, {"trail": 1})
    lab = tmp_path / "RUGD_annotations" / "trail" / "trail_00000.png"
    write_png(lab, rugd_label(8, 10))
    with pytest.raises(ConfigError, match=re.escape(str(lab))):
        load(open_layout("rugd", tmp_path), "train")


def test_rugd_missing_annotation_or_folder_is_an_error_naming_it(tmp_path: Path) -> None:
    write_rugd(tmp_path, {"trail": 1})
    lab = tmp_path / "RUGD_annotations" / "trail" / "trail_00000.png"
    lab.unlink()
    with pytest.raises(ConfigError, match=re.escape(str(lab))):
        open_layout("rugd", tmp_path)
    with pytest.raises(ConfigError, match=re.escape(str(tmp_path / "nothing-here"))):
        open_layout("rugd", tmp_path / "nothing-here")  # not a folder at all
    (tmp_path / "other").mkdir()
    with pytest.raises(ConfigError, match=re.escape(str(tmp_path / "other" / "RUGD_frames-with-annotations"))):
        open_layout("rugd", tmp_path / "other")


def test_rugd_empty_split_is_an_error_naming_the_split(tmp_path: Path) -> None:
    write_rugd(tmp_path, {"trail": 1})
    layout = open_layout("rugd", tmp_path)
    with pytest.raises(ConfigError, match="'val'.*park-8"):
        layout.pairs("val")


# --- RELLIS-3D ----------------------------------------------------------------------------------------------


def test_rellis_pairs_from_lists_relative_to_dir_or_to_rellis_3d(tmp_path: Path) -> None:
    want = write_rellis(tmp_path)
    layout = open_layout("rellis3d", tmp_path)
    assert layout.pairs("train") == want["train"] and layout.pairs("val") == want["val"]
    assert not layout.has("test")  # no test.lst
    with pytest.raises(ConfigError, match="'test'"):
        layout.pairs("test")


@pytest.mark.parametrize("lists_inside", [False, True])
def test_rellis_dir_may_be_the_rellis_3d_folder_itself(tmp_path: Path, lists_inside: bool) -> None:
    want = write_rellis(tmp_path)
    if lists_inside:  # lists inside Rellis-3D, paths relative to it
        for s in ("train", "val"):
            lines = (tmp_path / f"{s}.lst").read_text().replace("Rellis-3D/", "")
            (tmp_path / f"{s}.lst").unlink()
            (tmp_path / "Rellis-3D" / f"{s}.lst").write_text(lines)
    layout = open_layout("rellis3d", tmp_path / "Rellis-3D")
    assert layout.pairs("train") == want["train"] and layout.pairs("val") == want["val"]


def test_rellis_ids_map_by_ontology_pixel_for_pixel_void_and_unknown_to_255(tmp_path: Path) -> None:
    write_rellis(tmp_path)
    images, labels = load(open_layout("rellis3d", tmp_path), "val")
    expected = np.broadcast_to(np.asarray([int(c) for c in RELLIS_EXPECTED], np.uint8)[
        np.arange(13) * len(RELLIS_IDS) // 13], (8, 13))
    assert len(images) == 2 and images[0].shape == (8, 13, 3)
    np.testing.assert_array_equal(labels[0], expected)


def test_rellis_colour_label_is_an_error_naming_it(tmp_path: Path) -> None:
    write_rellis(tmp_path)
    lab = tmp_path / "Rellis-3D" / "00004" / "pylon_camera_node_label_id" / "frame000000-1581624652_000.png"
    write_png(lab, np.dstack([rellis_ids(8, 13), np.zeros((8, 13), np.uint8), np.zeros((8, 13), np.uint8)]))
    with pytest.raises(ConfigError, match=re.escape(str(lab))):
        load(open_layout("rellis3d", tmp_path), "val")


def test_rellis_label_of_another_size_is_an_error_naming_it(tmp_path: Path) -> None:
    write_rellis(tmp_path)
    lab = tmp_path / "Rellis-3D" / "00000" / "pylon_camera_node_label_id" / "frame000001-1581624652_001.png"
    write_png(lab, rellis_ids(8, 12))
    with pytest.raises(ConfigError, match=re.escape(str(lab))):
        load(open_layout("rellis3d", tmp_path), "train")


def test_rellis_missing_lists_or_files_are_errors_naming_them(tmp_path: Path) -> None:
    (tmp_path / "Rellis-3D").mkdir()
    with pytest.raises(ConfigError, match="train.lst"):
        open_layout("rellis3d", tmp_path)
    write_rellis(tmp_path)
    with (tmp_path / "train.lst").open("a") as f:
        f.write("Rellis-3D/00000/pylon_camera_node/gone.jpg Rellis-3D/00000/pylon_camera_node_label_id/gone.png\n")
    with pytest.raises(ConfigError, match=re.escape(f"{tmp_path / 'train.lst'}:4") + ".*gone"):
        open_layout("rellis3d", tmp_path)
    (tmp_path / "train.lst").write_text("just-one-column.jpg\n")
    with pytest.raises(ConfigError, match=re.escape(f"{tmp_path / 'train.lst'}:1")):
        open_layout("rellis3d", tmp_path)


def test_rellis_empty_list_is_an_error_naming_the_split(tmp_path: Path) -> None:
    write_rellis(tmp_path)
    (tmp_path / "test.lst").write_text("\n")
    with pytest.raises(ConfigError, match="'test'.*test.lst"):
        open_layout("rellis3d", tmp_path).pairs("test")


# --- table1 and dispatch ------------------------------------------------------------------------------------


def test_table1_kind_is_the_images_labels_layout_as_before(tmp_path: Path) -> None:
    d = tmp_path / "train"
    rng = np.random.default_rng(0)
    for i in range(2):
        write_png(d / "images" / f"{i:06d}.png", rng.integers(0, 256, (8, 12, 3), dtype=np.uint8))
        write_png(d / "labels" / f"{i:06d}.png", colorize(rng.integers(0, N_CLASSES, (8, 12), dtype=np.uint8)))
    layout = open_layout("table1", tmp_path)
    assert layout.pairs("train") == data.pairs(tmp_path, "train") and not layout.has("val") and not layout.video
    images, labels = load(layout, "train", limit=1)
    want_images, want_labels = data.load(tmp_path, "train", 1)
    np.testing.assert_array_equal(images[0], want_images[0])
    np.testing.assert_array_equal(labels[0], want_labels[0])


def test_unknown_kind_is_an_error() -> None:
    with pytest.raises(ConfigError, match="kitti"):
        open_layout("kitti", Path("."))
    assert datasets.KINDS == ("table1", "rugd", "rellis3d")


# --- tta train-segmenter (torch) ----------------------------------------------------------------------------


def test_cli_parser_takes_dataset_kind_and_dir_and_rejects_bad_kinds(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from tools.segmentation.train import parse_args, parser

    assert "--dataset rugd|rellis3d|table1 DIR" in parser().format_usage()
    rest = ["--arch", "erfnet", "-o", str(tmp_path / "m.onnx")]
    a = parse_args(["--dataset", "rugd", str(tmp_path), *rest])
    assert (a.kind, a.root) == ("rugd", tmp_path)
    a = parse_args(["--data", str(tmp_path), *rest])
    assert (a.kind, a.root) == ("table1", tmp_path)
    for bad in (["--dataset", str(tmp_path)], ["--dataset", "kitti", str(tmp_path)], [],
                ["--data", str(tmp_path), "--dataset", "rugd", str(tmp_path)]):
        with pytest.raises(SystemExit) as e:
            parse_args([*bad, *rest])
        assert e.value.code == 2, bad


def test_train_segmenter_runs_one_epoch_on_a_rugd_layout(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    onnx = pytest.importorskip("onnx")
    from tools.segmentation import train

    write_rugd(tmp_path / "rugd", {"trail": 3, "park-8": 1}, h=16, w=24)
    out = tmp_path / "m.onnx"
    rc = train.main(["--dataset", "rugd", str(tmp_path / "rugd"), "--arch", "erfnet", "-o", str(out), "--epochs", "1",
                     "--limit", "2", "--batch", "2", "--val-limit", "1", "--size", "16x24", "--export-size", "16x24"])
    assert rc == 0 and out.is_file()
    meta = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert '"dataset": "rugd"' in meta["tta.train"] and '"train_images": 2' in meta["tta.train"]


def test_train_segmenter_reports_a_bad_data_set_and_exits_2(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    pytest.importorskip("torch")
    from tools.segmentation import train

    write_rugd(tmp_path, {"trail": 1})
    cm = tmp_path / "RUGD_annotations" / "RUGD_annotation-colormap.txt"
    cm.unlink()
    assert train.main(["--dataset", "rugd", str(tmp_path), "--arch", "erfnet", "-o", str(tmp_path / "m.onnx")]) == 2
    assert str(cm) in caplog.text
