"""zentrack's services and what they stand on.

* ``core``: the pure maths, vectorised over robots (numpy);
* ``runtime``: what every service node shares (the ``Service`` base, Zenoh transport, inboxes, counters);
* one folder per service, its logic (no Zenoh) apart from its node: ``planner``, ``controller``,
  ``robot_sim``, ``recorder``, ``viewer``, ``ros2`` (the ros2-adapter);
* ``fleet``: running a fleet's services as processes (``zentrack fleet launch``, ``zentrack router``);
* ``deploy``: a fleet spread over hosts, one folder per host (``zentrack deploy render``);
* ``logs``: MCAP recordings and their tools (``zentrack log``).
"""
