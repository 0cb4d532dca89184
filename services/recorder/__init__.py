"""The recorder service: its logic (``FleetRecording``, the MCAP write path; no Zenoh), the batches it reads
from either wire (``batches``), its pairing of odometry with references for the derived errors (``pairing``)
and its node (session, subscriptions, loop)."""
