"""MCAP logs of fleet runs, one concern per module.

* ``layout``: channel topics, schema names and lookup, metadata records, limits, versions;
* ``errors``: ``LogError``; ``magic``: what a file given as a recording is (empty, not MCAP, cut short);
* ``messages``: the zentrack Structs of the recorder's own channels (tracking errors, rejected payloads);
* ``foxglove``: the Foxglove message Structs; ``scene``: the reference paths drawn as a ``SceneUpdate``;
* ``json_rows``: JSON arrays of objects written from numpy columns;
* ``writer``: ``LogWriter``; ``reader``: ``McapLog`` (its metadata: the fleet, the settings, the clock);
  ``recover``: ``recover`` of a file cut short;
* ``streams``: each robot's decoded messages and its rebuilt run; ``columns``: the same as numpy columns
  (``log report``); ``replay``: republishing onto Zenoh;
* ``process_replay``: a recording fed through a fresh controller (``zentrack log check``).
"""
