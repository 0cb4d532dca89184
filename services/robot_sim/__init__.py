"""The robot-sim service: its logic (the robot model, the command watchdog; no Zenoh) and its node (session,
subscriptions, loop)."""
