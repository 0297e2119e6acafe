"""The pure layer of the ROS 2 bridge (issue #14): no Zenoh session, no I/O, numpy and bytes in and out.

Facts this package builds on are in the project's research note on ROS 2 over Zenoh (rmw_zenoh key
and liveliness formats, attachments, the zenoh-bridge-ros2dds key, grid_map's layout).

- :mod:`common.ros2.keys`: rmw_zenoh data keys and their parser, zenoh-bridge-ros2dds keys, liveliness
  tokens with the QoS string, the sample attachment (compact and legacy forms).
- :mod:`common.ros2.typestore`: the rosbags typestores per distro (grid_map_msgs registered), CDR
  (de)serialisation that raises only :class:`common.errors.DecodeError`, header stamps.
- :mod:`common.ros2.pointcloud2`: PointCloud2 field layout -> numpy columns (no rosbags needed).
- :mod:`common.ros2.convert`: CDR of PointCloud2, Image, CameraInfo, Odometry, TFMessage -> our data.
- :mod:`common.ros2.gridmaps`: our GridMap -> nav_msgs/OccupancyGrid and grid_map_msgs/GridMap CDR,
  and the inverse decoders.
- :mod:`common.ros2.tf`: a TF buffer (static and dynamic edges, interpolation, chain lookup).

Importing this package imports nothing; :mod:`typestore`, :mod:`keys`, :mod:`convert` and :mod:`gridmaps`
need ``rosbags`` (``pip install 'tta[ros2]'``).
"""
