"""The controller service: its logic (gating, braking, the law; no Zenoh), its per-robot columns (``table``)
and its node (session, subscriptions, loop)."""
