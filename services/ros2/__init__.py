"""The ROS 2 bridge service (issue #14): ``python -m services.ros2``; see docs/ros2.md."""
