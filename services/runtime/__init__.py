"""What every service node shares.

* ``service``: the ``Service`` base (liveliness, the health answer, the loop), ``PeerWatch``, ``run_service``;
* ``transport``: Zenoh sessions and publishers; ``inbox``: decoding in the callback, queued for the loop;
* ``columnar``: the columnar batch wire; ``columns``: many robots' messages as numpy columns;
* ``counters``: received, sent, rejected by reason; ``robot_events``: per-robot events in a readable log;
* ``epoch``: the fleet's epoch, answered by the planner, asked by the others;
* ``scheduling``: observers in the idle class; ``stop_signals``: SIGINT and SIGTERM as a stop event;
* ``perf_stats``: command latency and missed periods; ``memory``: memory handed back after a backlog.
"""
