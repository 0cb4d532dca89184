"""What every service node shares: the service base, Zenoh transport, inboxes, stop signals, performance counters."""
