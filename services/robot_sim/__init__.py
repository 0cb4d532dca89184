"""The robot_sim service: its logic (no Zenoh) and its node (session, subscriptions, loop)."""
