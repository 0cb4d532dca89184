"""Stand-ins for what a fleet meets outside zentrack, written without zentrack, for the tests to drive it against.

* ``ros2_standin``: a ROS 2 robot that speaks rmw_zenoh's wire protocol (zenoh-python and rosbags only),
  run as a process by tests/test_ros2.py (``python tests/fakes/ros2_standin.py --help``).
"""
