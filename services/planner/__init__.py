"""The planner service: its logic (each robot's reference along its path; no Zenoh) and its node (session,
publishers, the epoch it answers, loop)."""
