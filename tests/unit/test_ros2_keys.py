"""common/ros2/keys.py: rmw_zenoh and bridge keys, liveliness tokens, attachments, against literal examples."""

from __future__ import annotations

import struct
from collections.abc import Callable

import pytest
import zenoh  # tests only: every key and token built must be valid Zenoh syntax

from common.errors import DecodeError
from common.ros2 import keys

PC2 = "sensor_msgs/msg/PointCloud2"
PC2_JAZZY_HASH = "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5"
GRID_MAP_HASH = "RIHS01_343b0e72887541beda6b035cc053f2d6fffaad9d6dcb2773c15a808dfca31fde"
VELODYNE_JAZZY = f"0/velodyne_points/sensor_msgs::msg::dds_::PointCloud2_/{PC2_JAZZY_HASH}"
GID = bytes(range(16))


# --- data keys --------------------------------------------------------------------------------------


def test_jazzy_pointcloud2_key_is_the_literal_example() -> None:
    assert keys.data_key("/velodyne_points", PC2, "jazzy") == VELODYNE_JAZZY
    assert keys.data_key("velodyne_points", PC2) == VELODYNE_JAZZY  # relative name, default distro jazzy


def test_kilted_hash_equals_jazzy_and_humble_uses_the_literal() -> None:
    assert keys.data_key("/velodyne_points", PC2, "kilted") == VELODYNE_JAZZY
    assert keys.data_key("/velodyne_points", PC2, "humble") == \
        "0/velodyne_points/sensor_msgs::msg::dds_::PointCloud2_/TypeHashNotSupported"


def test_grid_map_hash_is_computed_and_can_be_overridden() -> None:
    assert keys.type_hash("grid_map_msgs/msg/GridMap", "jazzy") == GRID_MAP_HASH
    assert keys.type_hash("grid_map_msgs/msg/GridMap", "kilted") == GRID_MAP_HASH
    other = "RIHS01_" + "ab" * 32
    assert keys.data_key("/tta/grid_map", "grid_map_msgs/msg/GridMap", type_hash_override=other) == \
        f"0/tta/grid_map/grid_map_msgs::msg::dds_::GridMap_/{other}"


def test_inner_slashes_and_domain_are_kept() -> None:
    assert keys.data_key("/robot/points", PC2, "humble", domain=7) == \
        "7/robot/points/sensor_msgs::msg::dds_::PointCloud2_/TypeHashNotSupported"


def test_subscription_expression_accepts_every_distro_and_no_other_type_or_topic() -> None:
    expr = keys.data_key_expr("/velodyne_points", PC2)
    assert expr == "0/velodyne_points/sensor_msgs::msg::dds_::PointCloud2_/*"
    sub = zenoh.KeyExpr(expr)
    for distro in ("humble", "jazzy", "kilted"):
        assert sub.intersects(zenoh.KeyExpr(keys.data_key("/velodyne_points", PC2, distro)))
    assert not sub.intersects(zenoh.KeyExpr(keys.data_key("/velodyne_points", "sensor_msgs/msg/Image")))
    assert not sub.intersects(zenoh.KeyExpr(keys.data_key("/robot/velodyne_points", PC2)))
    assert not sub.intersects(zenoh.KeyExpr(keys.data_key("/velodyne_points", PC2, domain=1)))


def test_parse_data_key_inverts_data_key() -> None:
    assert keys.parse_data_key(VELODYNE_JAZZY) == keys.DataKey(0, "/velodyne_points", PC2, PC2_JAZZY_HASH)
    k = keys.data_key("/robot/front/image_raw", "sensor_msgs/msg/Image", "humble", domain=3)
    assert keys.parse_data_key(k) == keys.DataKey(3, "/robot/front/image_raw", "sensor_msgs/msg/Image",
                                                  "TypeHashNotSupported")


@pytest.mark.parametrize("bad", [
    "", "velodyne_points", "x/velodyne_points/sensor_msgs::msg::dds_::PointCloud2_/TypeHashNotSupported",
    "0/sensor_msgs::msg::dds_::PointCloud2_/TypeHashNotSupported",  # no topic
    "0/velodyne_points/sensor_msgs::msg::dds_::PointCloud2_/RIHS01_zz",  # not a hash
    "0/velodyne_points/sensor_msgs::msg::dds_::PointCloud2_/*",  # a wildcard, not a received key
    "0/velodyne_points/PointCloud2/TypeHashNotSupported",  # not a DDS type name
    "0/velo dyne/sensor_msgs::msg::dds_::PointCloud2_/TypeHashNotSupported",
])
def test_parse_data_key_rejects_malformed_keys(bad: str) -> None:
    with pytest.raises(DecodeError):
        keys.parse_data_key(bad)


def test_bridge_key_strips_the_slash_and_applies_the_namespace() -> None:
    assert keys.bridge_key("/robot/points") == "robot/points"
    assert keys.bridge_key("/robot/points", "/botX") == "botX/robot/points"
    assert keys.bridge_key("/tf", "botX") == "botX/tf"
    assert keys.bridge_key("/tf", "/") == keys.bridge_key("/tf", "") == keys.bridge_key("/tf") == "tf"


@pytest.mark.parametrize("topic", ["", "/", "/a//b", "/a b", "/1abc", "/a/", "/a/*", "a/**"])
def test_bad_topic_names_are_refused(topic: str) -> None:
    with pytest.raises(ValueError):
        keys.data_key(topic, PC2)


def test_bad_types_distros_domains_and_hashes_are_refused() -> None:
    calls: list[Callable[[], object]] = [
        lambda: keys.data_key("/t", "PointCloud2"), lambda: keys.data_key("/t", "sensor_msgs/srv/X"),
        lambda: keys.data_key("/t", PC2, "rolling"),  # type: ignore[arg-type]
        lambda: keys.data_key("/t", PC2, domain=-1), lambda: keys.data_key("/t", PC2, type_hash_override="RIHS01_*"),
        lambda: keys.type_hash("unknown_msgs/msg/Thing")]
    for call in calls:
        with pytest.raises(ValueError):
            call()


# --- liveliness tokens ------------------------------------------------------------------------------


def test_qos_strings_are_the_literal_examples() -> None:
    assert keys.qos_string(keys.LATCHED) == ":1:,1:,:,:,,"  # TRANSIENT_LOCAL, depth 1, reliable
    assert keys.qos_string(keys.SENSOR) == "2::,5:,:,:,,"  # best effort, depth 5
    assert keys.qos_string(keys.Qos()) == "::,:,:,:,,"  # every field at rmw_zenoh's default


def test_qos_string_parses_back_with_every_field() -> None:
    q = keys.Qos(reliability=2, durability=1, history=2, depth=7, deadline=(1, 500), lifespan=(0, 20),
                 liveliness=3, lease=(4, 0))
    s = keys.qos_string(q)
    assert s == "2:1:2,7:1,500:,20:3,4,"
    assert keys.parse_qos(s) == q
    assert keys.parse_qos(":1:,1:,:,:,,") == keys.LATCHED


@pytest.mark.parametrize("bad", ["", "1:2:1,10", ":1:,1:,:,:,", ":1:,1:,:,:,,:", "x:1:,1:,:,:,,", ":1:,-1:,:,:,,"])
def test_bad_qos_strings_are_rejected(bad: str) -> None:
    with pytest.raises(DecodeError):
        keys.parse_qos(bad)


def test_publisher_token_of_the_latched_costmap() -> None:
    tok = keys.endpoint_token("MP", "1f2e3d4c", 0, 10, "tta_bridge", "/tta/costmap", "nav_msgs/msg/OccupancyGrid",
                              keys.LATCHED, distro="humble")
    assert tok == ("@ros2_lv/0/1f2e3d4c/0/10/MP/%/%/tta_bridge/%tta%costmap/"
                   "nav_msgs::msg::dds_::OccupancyGrid_/TypeHashNotSupported/:1:,1:,:,:,,")


def test_subscriber_token_with_a_namespace_and_the_jazzy_hash() -> None:
    tok = keys.endpoint_token("MS", "ab12", 3, 4, "tta_bridge", "/velodyne_points", PC2, keys.SENSOR,
                              namespace="/robot1", domain=2)
    assert tok == ("@ros2_lv/2/ab12/3/4/MS/%/%robot1/tta_bridge/%velodyne_points/"
                   f"sensor_msgs::msg::dds_::PointCloud2_/{PC2_JAZZY_HASH}/2::,5:,:,:,,")


def test_node_token_and_every_token_is_a_valid_key_under_the_admin_space() -> None:
    node = keys.node_token("ab12", 3, "tta_bridge")
    assert node == "@ros2_lv/0/ab12/3/3/NN/%/%/tta_bridge"
    assert keys.node_token("ab12", 3, "tta_bridge", namespace="/a/b") == "@ros2_lv/0/ab12/3/3/NN/%/%a%b/tta_bridge"
    admin = zenoh.KeyExpr("@ros2_lv/0/**")
    pub = keys.endpoint_token("MP", "ab12", 3, 5, "tta_bridge", "/tta/grid_map", "grid_map_msgs/msg/GridMap",
                              keys.LATCHED)
    for tok in (node, pub):
        assert admin.includes(zenoh.KeyExpr(tok))
    assert pub.endswith(f"/grid_map_msgs::msg::dds_::GridMap_/{GRID_MAP_HASH}/:1:,1:,:,:,,")


def test_bad_token_arguments_are_refused() -> None:
    calls: list[Callable[[], object]] = [lambda: keys.endpoint_token("SS", "ab", 0, 1, "n", "/t", PC2, keys.SENSOR),  # type: ignore[arg-type]
                 lambda: keys.endpoint_token("MP", "AB*", 0, 1, "n", "/t", PC2, keys.SENSOR),
                 lambda: keys.endpoint_token("MP", "ab", -1, 1, "n", "/t", PC2, keys.SENSOR),
                                         lambda: keys.node_token("ab", 0, "my/node")]
    for call in calls:
        with pytest.raises(ValueError):
            call()


# --- attachments ------------------------------------------------------------------------------------


def test_compact_attachment_is_the_documented_bytes() -> None:
    raw = keys.encode_attachment(1, 1_700_000_000_123_456_789, GID)
    assert raw == struct.pack("<qqB", 1, 1_700_000_000_123_456_789, 16) + GID
    assert len(raw) == 33
    assert keys.decode_attachment(raw) == keys.Attachment(1, 1_700_000_000_123_456_789, GID)


def test_legacy_attachment_is_decoded_from_hand_written_bytes() -> None:
    raw = (b"\x0fsequence_number" + struct.pack("<q", 5) + b"\x10source_timestamp" + struct.pack("<q", -77)
           + b"\x0asource_gid" + b"\x10" + GID)
    assert keys.encode_attachment(5, -77, GID, legacy=True) == raw
    assert keys.decode_attachment(raw) == keys.Attachment(5, -77, GID)
    assert keys.decode_attachment(memoryview(raw)) == keys.Attachment(5, -77, GID)


@pytest.mark.parametrize("bad", [
    b"", b"\x00" * 33, struct.pack("<qqB", 1, 2, 16) + GID + b"\x00", struct.pack("<qqB", 1, 2, 16) + GID[:15],
    b"garbage that is not an attachment at all, no",
    keys.encode_attachment(5, 7, GID, legacy=True)[:-1],  # truncated GID
    keys.encode_attachment(5, 7, GID, legacy=True) + b"\x00",  # trailing byte
    keys.encode_attachment(5, 7, GID, legacy=True)[:20],  # truncated inside the first value
    keys.encode_attachment(5, 7, GID, legacy=True).replace(b"source_timestamp", b"source_timestamq"),  # label
])
def test_garbage_attachments_raise_decode_error(bad: bytes) -> None:
    with pytest.raises(DecodeError):
        keys.decode_attachment(bad)


def test_attachment_encoder_refuses_bad_values() -> None:
    calls: list[Callable[[], object]] = [lambda: keys.encode_attachment(1, 2, GID[:15]),
                                         lambda: keys.encode_attachment(1 << 63, 2, GID)]
    for call in calls:
        with pytest.raises(ValueError):
            call()
