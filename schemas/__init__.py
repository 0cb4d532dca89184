"""The zentrack contract: configuration, messages and answers as msgspec Structs.

Nothing here imports numpy, Zenoh or any service: every other part of
zentrack imports this package, and it imports none of them.

* the fleet file: ``fleet`` (and ``config``: controller parameters, limits, robots; ``settings``: the
  services' timeouts; ``ros2``: its ROS 2 tables; ``trajectory``: a trajectory file);
* ``deploy``: the deployment plan (``zentrack deploy``);
* the protocol: ``messages``, ``columnar`` (the columnar batch wire), ``topics`` (the one registry of keys),
  ``health`` (the services' health answers); ``json_schema`` and ``jsonschema/``: their JSON Schemas;
  ``foxglove/``: Foxglove's published schemas, embedded in recordings;
* ``choices``, ``errors``: what the errors say.
"""
