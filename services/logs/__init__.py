"""MCAP logs: the layout of a recording, its Foxglove messages, writing, reading, recovery, replay and checks."""
