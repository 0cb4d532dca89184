"""The ros2-adapter: ROS 2 robots on rmw_zenoh (or zenoh-bridge-ros2dds) driven by a zentrack fleet.

* ``logic``: its decisions without Zenoh (frames, states); ``velocity``: velocity commands from the
  acceleration commands (eq. 9), the stop ramp;
* ``cdr``: the ROS 2 messages in CDR (rosbags); ``wire``: rmw_zenoh's keys, attachments and graph tokens;
* ``node``: two Zenoh sessions, the ROS 2 graph on one and the fleet on the other.
"""
