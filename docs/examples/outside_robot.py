"""An outside robot joining a zentrack fleet over plain Zenoh (no zentrack import).

Usage: python outside_robot.py ENDPOINT FLEET ROBOT X Y THETA V OMEGA
(the start pose and velocities, e.g. those of the robot's ex0/ey0/etheta0/v0/omega0 in the fleet file)
"""

import json
import math
import sys
import time

import zenoh

endpoint, fleet, robot = sys.argv[1:4]
x, y, theta, v, omega = (float(arg) for arg in sys.argv[4:9])
dt, command = 0.02, {}  # 50 Hz; the newest command: until the first one, hold the start pose

config = zenoh.Config()
config.insert_json5("mode", '"peer"')
config.insert_json5("connect/endpoints", json.dumps([endpoint]))
config.insert_json5("scouting/multicast/enabled", "false")
with zenoh.open(config) as session:
    odom = session.declare_publisher(f"zentrack/{fleet}/{robot}/odom", encoding=zenoh.Encoding.APPLICATION_JSON)
    cmd = session.declare_subscriber(f"zentrack/{fleet}/{robot}/cmd", lambda s: command.update(json.loads(s.payload.to_bytes())))
    alive = session.liveliness().declare_token(f"zentrack/{fleet}/@alive/robot/{robot}")
    seq, tick = 0, time.time()
    while True:
        pose = {"x": x, "y": y, "theta": theta, "v": v, "omega": omega}
        odom.put(json.dumps({"robot_id": robot, "seq": seq, "stamp": tick, **pose}))
        seq, tick = seq + 1, tick + dt
        time.sleep(max(0.0, tick - time.time()))
        if command:  # eq. 9: v += a dt, omega += beta dt; then the pose along the arc of (v, omega) over dt
            v, omega = v + command["linear_accel"] * dt, omega + command["angular_accel"] * dt
            half = 0.5 * omega * dt
            chord = v * dt * (math.sin(half) / half if half else 1.0)
            x, y = x + chord * math.cos(theta + half), y + chord * math.sin(theta + half)
            theta = math.atan2(math.sin(theta + omega * dt), math.cos(theta + omega * dt))
