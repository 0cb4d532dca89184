"""The controller service: its logic (no Zenoh) and its node (session, subscriptions, loop)."""
