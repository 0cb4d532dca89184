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
dt, command, key = 0.02, {}, f"zentrack/{fleet}/{robot}"  # 50 Hz; command: the newest one received

config = zenoh.Config()
config.insert_json5("mode", '"peer"')
config.insert_json5("connect/endpoints", json.dumps([endpoint]))
config.insert_json5("scouting/multicast/enabled", "false")
with zenoh.open(config) as session:
    odom = session.declare_publisher(f"{key}/odom", encoding=zenoh.Encoding.APPLICATION_JSON)
    cmd = session.declare_subscriber(f"{key}/cmd", lambda sample: command.update(json.loads(sample.payload.to_bytes())))
    alive = session.liveliness().declare_token(f"zentrack/{fleet}/@alive/robot/{robot}")
    seq, tick = 0, time.time()
    while True:
        pose = {"x": x, "y": y, "theta": theta, "v": v, "omega": omega}
        odom.put(json.dumps({"robot_id": robot, "seq": seq, "stamp": tick, **pose}))
        seq, tick = seq + 1, tick + dt
        time.sleep(max(0.0, tick - time.time()))
        if command:  # until the first command, hold the start pose; then eq. 9 and the arc of (v, omega)
            v, omega = v + command["linear_accel"] * dt, omega + command["angular_accel"] * dt
            half = 0.5 * omega * dt
            chord = v * dt * (math.sin(half) / half if half else 1.0)
            x, y = x + chord * math.cos(theta + half), y + chord * math.sin(theta + half)
            theta = math.atan2(math.sin(theta + omega * dt), math.cos(theta + omega * dt))
